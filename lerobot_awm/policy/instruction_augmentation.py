"""Instruction augmentation: in training, a sample's instruction is often replaced by one of its paraphrases.

A dataset with a few phrasings per task lets the policy learn the sentences rather than the word that names
the goal. The paraphrases come from a JSON file `{task string: [paraphrase, ...]}`
(`--policy.instruction_paraphrases`): a user writes one for their dataset's `task` strings; for this
repository's goal-choice tasks `python -m lerobot_awm.envs.metaworld.paraphrases` builds it. Instructions the
file does not name pass unchanged, and evaluation never augments.
"""

from __future__ import annotations

import json
from pathlib import Path

import torch

PARAPHRASE_PROBABILITY = 0.5  # share of samples whose dataset instruction is replaced by a paraphrase


class InstructionAugmenter:
    """Draws, per sample, the dataset's own instruction or (with PARAPHRASE_PROBABILITY) one of its
    paraphrases uniformly; draws use torch's generator, so LeRobot's `--seed` fixes them."""

    def __init__(self, paraphrases: dict[str, list[str]]):
        self.paraphrases = {task: list(options) for task, options in paraphrases.items() if options}
        # Task strings with the same set of paraphrases name the same goal (e.g. a dataset's five phrasings
        # of one colour); a task the file does not name is a goal of its own.
        groups: dict[frozenset[str], int] = {}
        self._goal_of_task = {
            task: groups.setdefault(frozenset(options), len(groups))
            for task, options in self.paraphrases.items()
        }

    def goal_ids(self, instructions: list[str]) -> torch.Tensor:
        """(B,) an integer per instruction, equal exactly when two instructions name the same goal."""
        others: dict[str, int] = {}
        first_other = len(self._goal_of_task)
        return torch.tensor([
            self._goal_of_task[text] if text in self._goal_of_task
            else others.setdefault(text, first_other + len(others))
            for text in instructions
        ])

    @classmethod
    def from_file(cls, path: str | Path) -> InstructionAugmenter:
        """The file `instruction_paraphrases` names; errors name the field and what was expected."""
        where = f"awm_vla config: `instruction_paraphrases` = {str(path)!r}"
        try:
            table = json.loads(Path(path).read_text())
        except OSError as error:
            raise FileNotFoundError(f"{where}: cannot read it ({error.strerror})") from error
        except json.JSONDecodeError as error:
            raise ValueError(f"{where}: not JSON ({error})") from error
        if not isinstance(table, dict) or not all(
            isinstance(options, list) and all(isinstance(s, str) and s.strip() for s in options)
            for options in table.values()
        ):
            raise ValueError(f"{where}: expected a JSON object {{task string: [non-empty strings]}}")
        return cls(table)

    def __call__(self, instructions: list[str]) -> list[str]:
        augmented = []
        for instruction in instructions:
            options = self.paraphrases.get(instruction)
            if options and torch.rand(()).item() < PARAPHRASE_PROBABILITY:
                instruction = options[int(torch.randint(len(options), ()).item())]
            augmented.append(instruction)
        return augmented
