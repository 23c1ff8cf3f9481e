"""Paraphrases of the goal-choice tasks' training instructions, for instruction augmentation in training.

With 5 phrasings per task a policy can learn the sentences instead of the one word that names the goal; the
sentences built here vary the verb, the object's and the goal's nouns, the word order and add negations ("not
the green one") while keeping the colour that decides the goal. With `--lexicon` the object's names and the
action verbs also range over a lexicon (`LEXICON`), so that the policy hears other words a new instruction
may use for them. Any sentence within `MIN_WORD_DISTANCE` words of a held-out phrasing is dropped, so that
those stay new (`tests/test_paraphrases.py` checks it).

    python -m lerobot_awm.envs.metaworld.paraphrases --tasks goal-choice6 [--lexicon] --out paraphrases.json

writes `{training phrasing: [paraphrases]}`, the file `--policy.instruction_paraphrases` reads.
"""

from __future__ import annotations

import argparse
import functools
import itertools
import random
import re
import string
from pathlib import Path

from lerobot_awm.envs.metaworld.tasks import GOAL_COLOURS, SUITE, TASKS
from lerobot_awm.utils.files import write_json_atomically

MIN_WORD_DISTANCE = 3  # every paraphrase differs from every held-out phrasing in at least this many words
MAX_PARAPHRASES = 3000  # per task: a fixed sample of the lexicon's 13416 push sentences keeps the table small

GOAL_NOUNS = ("goal", "target", "marker", "spot", "mark", "point")
# Other words for the object and the actions, from WordNet 3.0 (Debian's wordnet-base): a sense's synonyms,
# the object's hypernym (what else it is called) and an action's one-word hyponyms (ways of doing it). Each
# is the sense the scene means; none was chosen by word.
LEXICON = {
    "object": ("puck", "hockey puck", "disk", "disc"),  # puck.n.02 and its hypernym disk.n.02
    "push": (  # push.v.01 and its hyponyms
        "push", "force", "nudge", "prod", "press", "repel", "drive", "repulse", "shove", "jerk", "flick",
        "jostle", "nose", "obtrude", "thrust", "jam", "stuff", "squeeze", "topple", "tumble", "tip",
    ),
    "put": ("put", "set", "place", "pose", "position", "lay"),  # put.v.01
}
# How each family's action is said; `{goal}` is the goal's noun phrase, the other fields take LEXICON's first
# word, or each of its words with the lexicon.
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
        "{push} the {object} to {goal}",
        "send the {object} to {goal}",
        "shove the {object} onto {goal}",
        "move the {object} to {goal} by pushing",
        "push the {object} all the way to {goal}",
        "roll the {object} to {goal}",
    ),
    "pick-place": (
        "pick up the {object} and place it at {goal}",
        "grab the {object} and {put} it on {goal}",
        "lift the {object} and drop it at {goal}",
        "pick the {object} up and carry it to {goal}",
        "lift the {object} and bring it to {goal}",
        "pick the {object} up and put it down on {goal}",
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


def actions(family_name: str, lexicon: bool) -> list[str]:
    """A family's ACTIONS with their LEXICON fields filled (in every way, with `lexicon`), `{goal}` left."""
    vocabulary = LEXICON if lexicon else {name: options[:1] for name, options in LEXICON.items()}
    filled = []
    for template in ACTIONS[family_name]:
        fields = [name for _, name, _, _ in string.Formatter().parse(template) if name and name != "goal"]
        for values in itertools.product(*(vocabulary[name] for name in fields)):
            filled.append(template.format(goal="{goal}", **dict(zip(fields, values, strict=True))))
    return list(dict.fromkeys(filled))


@functools.cache
def paraphrases(task: str, lexicon: bool = False) -> list[str]:
    """The paraphrases of goal-choice task `task` in a fixed order: none near a held-out phrasing of any
    goal-choice task, and at most MAX_PARAPHRASES of them (a sample seeded by the task's name)."""
    colour = TASKS[task].goal_choice
    other = next(c for c in GOAL_COLOURS if c != colour)
    held_out = [words(h) for spec in TASKS.values() if spec.goal_choice for h in spec.heldout_instructions]
    sentences = (
        frame.format(action=action.format(goal=phrase.format(c=colour, o=other, n=noun)), o=other, n=noun)
        for action, phrase, noun, frame in itertools.product(
            actions(family(task), lexicon), GOAL_PHRASES, GOAL_NOUNS, FRAMES
        )
    )
    kept = [s for s in dict.fromkeys(sentences) if not near_any(words(s), held_out)]  # distinct, in order
    if len(kept) <= MAX_PARAPHRASES:
        return kept
    chosen = set(random.Random(task).sample(range(len(kept)), MAX_PARAPHRASES))
    return [s for i, s in enumerate(kept) if i in chosen]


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


def paraphrase_table(task_names: list[str], lexicon: bool = False) -> dict[str, list[str]]:
    """{training phrasing: paraphrases} over goal-choice tasks; a phrasing two tasks share (reach and
    reach-table) gets both tasks' paraphrases, which name the same colour."""
    check_goal_choice(task_names)
    table: dict[str, list[str]] = {}
    for task in task_names:
        sentences = paraphrases(task, lexicon)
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
    parser.add_argument("--lexicon", action="store_true", help="fill the object and verbs from LEXICON")
    parser.add_argument("--out", type=Path, required=True)
    args = parser.parse_args(argv)
    try:
        table = paraphrase_table(goal_choice_tasks(args.tasks), args.lexicon)
    except ValueError as error:
        raise SystemExit(f"--tasks: {error}") from None
    write_json_atomically(args.out, table)
    print(f"{args.out}: {len(table)} training phrasings, {sum(map(len, table.values()))} paraphrases")


if __name__ == "__main__":
    main()
