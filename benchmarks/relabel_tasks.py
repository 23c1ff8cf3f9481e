"""A copy of a recorded Meta-World dataset with other instruction strings, for open-loop diagnostics.

    python benchmarks/relabel_tasks.py --src outputs/heldout_reach_table_96 --dst outputs/heldout_phrasings \
        --to heldout
    python benchmarks/relabel_tasks.py --src DATA --dst outputs/colour_words --to colour_word

`--to heldout`: each training phrasing becomes the held-out phrasing of the same task at the same position
(modulo their number), so `open_loop_error.py` scores new sentences on recorded frames. `--to colour_word`:
each instruction becomes the goal colour it names first ("blue"); LeRobot needs distinct task strings, so the
phrasings of one colour become case and punctuation variants ("blue", "Blue", "BLUE", "blue.", "Blue."),
which the uncased sentence encoder reads as almost the same. Only `meta/tasks.parquet` differs from the
source.
"""

from __future__ import annotations

import argparse
import re
import shutil
from pathlib import Path

import pandas as pd

from lerobot_awm.envs.metaworld.tasks import TASKS

COLOUR_WORD_FORMS = ("{w}", "{W}", "{U}", "{w}.", "{W}.", "{w}!", "{W}!", "{U}.")


def to_heldout(text: str) -> str:
    for task in TASKS.values():
        if text in task.train_instructions and task.heldout_instructions:
            index = task.train_instructions.index(text) % len(task.heldout_instructions)
            return task.heldout_instructions[index]
    raise SystemExit(f"--to heldout: {text!r} is no Meta-World task's training phrasing")


def colour_words(texts: list[str]) -> list[str]:
    colours = sorted({task.goal_choice for task in TASKS.values() if task.goal_choice})
    pattern = re.compile(rf"\b({'|'.join(colours)})\b")
    used: dict[str, int] = {}
    out = []
    for text in texts:
        match = pattern.search(text)
        if match is None:
            raise SystemExit(f"--to colour_word: {text!r} names no goal colour ({', '.join(colours)})")
        word = match.group(1)
        count = used.get(word, 0)
        if count == len(COLOUR_WORD_FORMS):
            raise SystemExit(f"--to colour_word: more than {count} phrasings name {word!r}")
        used[word] = count + 1
        out.append(COLOUR_WORD_FORMS[count].format(w=word, W=word.capitalize(), U=word.upper()))
    return out


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--src", required=True, type=Path, help="a dataset recorded by lerobot_awm")
    parser.add_argument("--dst", required=True, type=Path, help="where the copy goes (must not exist)")
    parser.add_argument("--to", required=True, choices=("heldout", "colour_word"))
    args = parser.parse_args()
    tasks_file = args.src / "meta" / "tasks.parquet"
    if not tasks_file.is_file():
        raise SystemExit(f"--src: {tasks_file} does not exist; expected a LeRobot dataset")
    if args.dst.exists():
        raise SystemExit(f"--dst: {args.dst} exists; choose a new folder")
    tasks = pd.read_parquet(tasks_file)
    texts = list(tasks.index)
    new = [to_heldout(text) for text in texts] if args.to == "heldout" else colour_words(texts)
    if len(set(new)) != len(new):
        raise SystemExit(f"--to {args.to}: two tasks would share a string ({new})")
    partial = args.dst.with_name(args.dst.name + ".partial")
    shutil.rmtree(partial, ignore_errors=True)
    shutil.copytree(args.src, partial)
    tasks.index = pd.Index(new, name=tasks.index.name)
    tasks.to_parquet(partial / "meta" / "tasks.parquet")
    partial.rename(args.dst)
    for old, text in zip(texts, new, strict=True):
        print(f"{old!r} -> {text!r}")


if __name__ == "__main__":
    main()
