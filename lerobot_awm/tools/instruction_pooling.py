"""Fit FiLM's instruction pooling with L_words alone, and score where new sentences land.

    HF_HUB_OFFLINE=1 python -m lerobot_awm.tools.instruction_pooling \
        [--tasks reach-table-blue,reach-table-green] [--context-layers 0,1] [--steps 1500] [--seeds 0]

A closed-loop run of a pooling design takes an hour on this CPU; this takes a minute for a pair (about five
for goal-choice6), because the pooling is all that L_words trains. It fits `InstructionFiLM`'s pooling (keys,
query, `instruction_film_layers` context layers) to a goal-choice pair's generated paraphrases as the policy's
training would draw them (half the samples a paraphrase, the rest a training phrasing), with every paraphrase
that contains `--choose-on` left out: those are the forms a setting is chosen on. Then, for each sentence, the
margin: the cosine of its pooled vector to its own goal's mean pooled paraphrase minus that to the nearest
other goal's (2 at best, 0 undecided, below 0 on the wrong side). `--tasks` takes a pair or a whole suite
(goal-choice6), where a sentence can also fall to another task family's goal of its colour. Printed: the
chosen-on forms' accuracy and mean margin, and each held-out phrasing's margin, which the choice must not be
made on.
"""

from __future__ import annotations

import argparse
import random
from dataclasses import dataclass

import torch
import torch.nn.functional as F  # noqa: N812
from torch import Tensor

from lerobot_awm.envs.metaworld.paraphrases import goal_choice_tasks, paraphrase_table
from lerobot_awm.envs.metaworld.tasks import TASKS
from lerobot_awm.policy.components.language import InstructionEmbedder
from lerobot_awm.policy.components.vl_encoder import InstructionFiLM
from lerobot_awm.policy.instruction_augmentation import InstructionAugmenter
from lerobot_awm.policy.objectives import InstructionContrastObjective

LEARNING_RATE = 3e-4  # the policy's optimizer_lr
BATCH_SIZE = 32


@dataclass
class TrainingPassOfWords:
    """What `InstructionContrastObjective` reads of a training pass."""

    instruction: Tensor  # (B, E) the FiLM's pooling
    goal_ids: Tensor  # (B,)


def fit_pooling(
    embedder: InstructionEmbedder, augmenter: InstructionAugmenter, instructions: list[str], *,
    context_layers: int, steps: int, seed: int, learning_rate: float = LEARNING_RATE,
) -> InstructionFiLM:
    """A FiLM whose pooling L_words alone trained for `steps` batches drawn from `instructions` (the
    dataset's task strings), each augmented as in training."""
    torch.manual_seed(seed)
    draw = random.Random(seed)
    film = InstructionFiLM(embedder.embed_dim, 1, context_layers=context_layers)
    objective = InstructionContrastObjective()
    pooling = [p for name, p in film.named_parameters() if not name.startswith("to_scale_shift")]
    optimizer = torch.optim.AdamW(pooling, lr=learning_rate)
    for _ in range(steps):
        tasks = [draw.choice(instructions) for _ in range(BATCH_SIZE)]
        words = embedder(augmenter(tasks), torch.device("cpu"))
        loss = objective(TrainingPassOfWords(film.pool(*words), augmenter.goal_ids(tasks))).loss
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
    return film.eval()


@torch.no_grad()
def margins(
    embedder: InstructionEmbedder, film: InstructionFiLM, goal_sentences: list[list[str]],
    sentences: list[list[str]],
) -> list[list[float]]:
    """goal_sentences[g] define goal g's mean pooled vector; returns, for each sentence of sentences[g], its
    cosine to goal g's mean minus the largest cosine to another goal's."""
    def pooled(texts: list[str]) -> Tensor:
        return F.normalize(film.pool(*embedder(texts, torch.device("cpu"))), dim=-1)  # (N, E)

    centres = F.normalize(torch.stack([pooled(texts).mean(0) for texts in goal_sentences]), dim=-1)  # (G, E)
    result = []
    for goal, cosines in enumerate(pooled(texts) @ centres.T for texts in sentences):  # (N, G)
        others = torch.cat([cosines[:, :goal], cosines[:, goal + 1:]], dim=1)  # (N, G - 1)
        result.append((cosines[:, goal] - others.max(dim=1).values).tolist())
    return result


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(
        prog="python -m lerobot_awm.tools.instruction_pooling",
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument(
        "--tasks", default="reach-table-blue,reach-table-green",
        help="a suite (goal-choice6) or comma-separated goal-choice tasks, at least two",
    )
    parser.add_argument("--context-layers", default="0,1", help="comma-separated instruction_film_layers")
    parser.add_argument("--steps", type=int, default=1500, help="batches of 32, as in training")
    parser.add_argument("--seeds", default="0", help="comma-separated seeds")
    parser.add_argument("--choose-on", default="rather than", help="paraphrases with this text are left out")
    args = parser.parse_args(argv)
    try:
        names = goal_choice_tasks(args.tasks)
    except ValueError as error:
        raise SystemExit(f"--tasks: {error}") from None
    if len(names) < 2:
        raise SystemExit(f"--tasks: expected a suite or at least two goal-choice tasks, got {args.tasks!r}")
    table = paraphrase_table(names)
    fitted = {task: [s for s in options if args.choose_on not in s] for task, options in table.items()}
    # Every phrasing of one task maps to the same paraphrases, so its first phrasing's entry is the task's.
    first_phrasings = [TASKS[name].train_instructions[0] for name in names]
    goal_sentences = [fitted[phrasing] for phrasing in first_phrasings]
    chosen_on = [[s for s in table[phrasing] if args.choose_on in s] for phrasing in first_phrasings]
    if not all(chosen_on):
        raise SystemExit(f"--choose-on: no paraphrase of {names} contains {args.choose_on!r}")
    held_out = [list(TASKS[name].instructions("heldout")) for name in names]
    instructions = [phrasing for name in names for phrasing in TASKS[name].train_instructions]
    embedder = InstructionEmbedder(None)
    augmenter = InstructionAugmenter(fitted)
    for layers in map(int, args.context_layers.split(",")):
        for seed in map(int, args.seeds.split(",")):
            film = fit_pooling(embedder, augmenter, instructions, context_layers=layers, steps=args.steps,
                               seed=seed)
            chosen = [m for per_goal in margins(embedder, film, goal_sentences, chosen_on) for m in per_goal]
            print(f"instruction_film_layers={layers} seed {seed}: {len(chosen)} paraphrases with "
                  f"{args.choose_on!r}: right side {sum(m > 0 for m in chosen) / len(chosen):.0%}, "
                  f"mean margin {sum(chosen) / len(chosen):.2f}; held-out phrasings:")
            for sentences, per_goal in zip(held_out, margins(embedder, film, goal_sentences, held_out),
                                           strict=True):
                for sentence, margin in zip(sentences, per_goal, strict=True):
                    print(f"  {margin:5.2f}  {sentence}")


if __name__ == "__main__":
    main()
