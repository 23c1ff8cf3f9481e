"""Paraphrases of the goal-choice tasks' training instructions, for instruction augmentation in training.

With 5 phrasings per task a policy can learn the sentences instead of the one word that names the goal; the
sentences built here vary the verb, the goal's noun, the word order and add negations ("not the green one")
while keeping the colour that decides the goal. Any sentence within `MIN_WORD_DISTANCE` words of a held-out
phrasing is dropped, so that those stay new (`tests/test_paraphrases.py` checks it).

    python -m lerobot_awm.envs.metaworld.paraphrases --tasks goal-choice6 --out paraphrases.json

writes `{training phrasing: [paraphrases]}`, the file `--policy.instruction_paraphrases` reads.
"""

from __future__ import annotations

import argparse
import functools
import itertools
import re
from pathlib import Path

from lerobot_awm.envs.metaworld.tasks import GOAL_COLOURS, SUITE, TASKS
from lerobot_awm.utils.files import write_json_atomically

MIN_WORD_DISTANCE = 3  # every paraphrase differs from every held-out phrasing in at least this many words

GOAL_NOUNS = ("goal", "target", "marker", "spot", "mark", "point")
# How each family's action is said; `{goal}` is the goal's noun phrase.
ACTIONS = {
    "reach": (
        "reach {goal}",
        "go to {goal}",
        "move the gripper to {goal}",
        "move the hand to {goal}",
        "bring the gripper to {goal}",
        "head for {goal}",
        "steer the gripper to {goal}",
        "put the gripper at {goal}",
        "position the hand at {goal}",
        "make your way to {goal}",
    ),
    "push": (
        "push the puck to {goal}",
        "send the puck to {goal}",
        "shove the puck onto {goal}",
        "move the puck to {goal} by pushing",
        "push the puck all the way to {goal}",
        "roll the puck to {goal}",
    ),
    "pick-place": (
        "pick up the puck and place it at {goal}",
        "grab the puck and put it on {goal}",
        "lift the puck and drop it at {goal}",
        "pick the puck up and carry it to {goal}",
        "lift the puck and bring it to {goal}",
        "pick the puck up and put it down on {goal}",
    ),
}
# The goal's noun phrase: c is the named colour, o the other one, n a noun.
GOAL_PHRASES = (
    "the {c} {n}",
    "the {n} that is {c}",
    "the {c} one",
    "the {c} {n}, never the {o} {n}",
    "the {c} {n} and not the {o} {n}",
    "the {c} {n} rather than the {o} one",
)
# Sentence frames around an action.
FRAMES = ("{action}", "please {action}", "{action} now", "ignore the {o} {n} and {action}")


def family(task: str) -> str:
    """reach-blue, reach-table-green -> reach; push-blue -> push; pick-place-green -> pick-place."""
    base = task.rsplit("-", 1)[0]
    return "reach" if base.startswith("reach") else base


def words(sentence: str) -> list[str]:
    """The lower-case words of `sentence`, punctuation dropped."""
    return re.findall(r"[a-z]+", sentence.lower())


def word_distance(a: list[str], b: list[str]) -> int:
    """Levenshtein distance between two sentences' words."""
    row = list(range(len(b) + 1))
    for i, x in enumerate(a, 1):
        previous, row[0] = row[:], i
        for j, y in enumerate(b, 1):
            row[j] = min(previous[j] + 1, row[j - 1] + 1, previous[j - 1] + (x != y))
    return row[-1]


def near_any(sentence: list[str], others: list[list[str]]) -> bool:
    """Whether `sentence` is within MIN_WORD_DISTANCE words of one of `others`. The distance is at least the
    difference in length and the number of distinct words of one missing from the other, which rules most
    pairs out cheaply."""
    present = set(sentence)
    return any(
        abs(len(sentence) - len(other)) < MIN_WORD_DISTANCE
        and len(set(other) - present) < MIN_WORD_DISTANCE
        and word_distance(sentence, other) < MIN_WORD_DISTANCE
        for other in others
    )


@functools.cache
def paraphrases(task: str) -> list[str]:
    """The paraphrases of goal-choice task `task` in a fixed order, none near a held-out phrasing of any
    goal-choice task (cached: the check against every held-out phrasing runs once per task)."""
    colour = TASKS[task].goal_choice
    other = next(c for c in GOAL_COLOURS if c != colour)
    held_out = [words(h) for spec in TASKS.values() if spec.goal_choice for h in spec.heldout_instructions]
    sentences = (
        frame.format(action=action.format(goal=phrase.format(c=colour, o=other, n=noun)), o=other, n=noun)
        for action, phrase, noun, frame in itertools.product(
            ACTIONS[family(task)], GOAL_PHRASES, GOAL_NOUNS, FRAMES
        )
    )
    return [s for s in dict.fromkeys(sentences) if not near_any(words(s), held_out)]  # distinct, in order


def check_goal_choice(task_names: list[str]) -> None:
    """A ValueError naming the first of `task_names` that is not a goal-choice task."""
    for task in task_names:
        if TASKS[task].goal_choice is None:
            raise ValueError(
                f"paraphrases: {task!r} is not a goal-choice task (expected one of "
                f"{sorted(t for t, spec in TASKS.items() if spec.goal_choice)})"
            )


def goal_choice_tasks(spec: str) -> list[str]:
    """The tasks of `spec` (a task set such as goal-choice6, or comma-separated tasks), all goal-choice ones;
    the tools that take such a spec share this check."""
    names = SUITE.resolve_tasks(spec)
    check_goal_choice(names)
    return names


def paraphrase_table(task_names: list[str]) -> dict[str, list[str]]:
    """{training phrasing: paraphrases} over goal-choice tasks; a phrasing two tasks share (reach and
    reach-table) gets both tasks' paraphrases, which name the same colour."""
    check_goal_choice(task_names)
    table: dict[str, list[str]] = {}
    for task in task_names:
        sentences = paraphrases(task)
        for phrasing in TASKS[task].train_instructions:
            table[phrasing] = list(dict.fromkeys([*table.get(phrasing, []), *sentences]))
    return table


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(
        prog="python -m lerobot_awm.envs.metaworld.paraphrases",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--tasks", required=True, help="a task set (goal-choice6) or comma-separated tasks")
    parser.add_argument("--out", type=Path, required=True)
    args = parser.parse_args(argv)
    try:
        table = paraphrase_table(goal_choice_tasks(args.tasks))
    except ValueError as error:
        raise SystemExit(f"--tasks: {error}") from None
    write_json_atomically(args.out, table)
    print(f"{args.out}: {len(table)} training phrasings, {sum(map(len, table.values()))} paraphrases")


if __name__ == "__main__":
    main()
