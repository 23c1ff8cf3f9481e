"""Per-episode outcomes of an evaluation beyond success, which lerobot-eval does not record.

`lerobot-eval --env.type=awm_metaworld --env.task=goal-choice6 --env.outcomes_file=F ...` makes every env
append one JSON line per finished episode to F (task, scene seed, the instruction it was given, success, and
for goal-choice tasks whether the episode went to the goal the instruction did not name); then

    python -m lerobot_awm.envs.outcomes F [--by-instruction]

prints per task (or per task and phrasing) the share of episodes that succeeded, did the other task, or
neither. Lines are appended with
one write each, so the envs of an async vector env (separate processes) can share the file. Every line names
its evaluation (one id per `create_envs`: a lerobot-eval run, or one evaluation inside lerobot-train), and
what is read back is the file's last evaluation, so a file reused by several runs never mixes them.
lerobot-eval runs whole batches of `eval.batch_size` episodes and keeps the first `n_episodes`: the file holds
every episode run, so choose `n_episodes` a multiple of the batch size to count the same episodes.
"""

from __future__ import annotations

import argparse
import json
import os
from collections import defaultdict
from pathlib import Path


def append_outcome(path: str | os.PathLike, outcome: dict) -> None:
    """Append `outcome` as one JSON line (a single write, safe beside other processes appending)."""
    line = (json.dumps(outcome, sort_keys=True) + "\n").encode()
    Path(path).parent.mkdir(parents=True, exist_ok=True)  # lerobot-eval creates its output folder late
    fd = os.open(path, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)
    try:
        os.write(fd, line)
    finally:
        os.close(fd)


def read_other_task(path: str | os.PathLike) -> dict[str, list[int]] | None:
    """Per task, the 0/1 "did the other task" of each episode of the last evaluation in the order they ended;
    None when the file is absent or its tasks have no other task (ordinary scenes)."""
    if not Path(path).exists():
        return None
    per_task: dict[str, list[int]] = defaultdict(list)
    for outcome in last_evaluation(path):
        if "did_other_task" in outcome:
            per_task[outcome["task"]].append(int(bool(outcome["did_other_task"])))
    return dict(per_task) or None


def read_instructions(path: str | os.PathLike) -> dict[str, list[str]] | None:
    """Per task, the instruction of each episode of the last evaluation in the order they ended; None when the
    file is absent or its lines carry no instruction."""
    if not Path(path).exists():
        return None
    per_task: dict[str, list[str]] = defaultdict(list)
    for outcome in last_evaluation(path):
        if "instruction" in outcome:
            per_task[outcome["task"]].append(outcome["instruction"])
    return dict(per_task) or None


def last_evaluation(path: str | os.PathLike) -> list[dict]:
    """The outcomes of the file's last evaluation (lines without an evaluation id count as one)."""
    outcomes = _outcomes(path)
    last = outcomes[-1].get("evaluation") if outcomes else None
    return [outcome for outcome in outcomes if outcome.get("evaluation") == last]


def _outcomes(path: str | os.PathLike) -> list[dict]:
    outcomes = []
    for number, line in enumerate(Path(path).read_text().splitlines(), start=1):
        try:
            outcome = json.loads(line)
        except json.JSONDecodeError:
            outcome = None
        if not isinstance(outcome, dict) or not {"task", "is_success"} <= outcome.keys():
            raise ValueError(f"{path}, line {number}: expected a JSON outcome with task and is_success")
        outcomes.append(outcome)
    return outcomes


def summarize(path: str | os.PathLike, by_instruction: bool = False) -> dict[str, dict[str, float]]:
    """{task: {episodes, success, did_other_task, neither}} (shares of that task's episodes) in the file's
    last evaluation; `by_instruction`: keyed by "task: instruction" instead."""
    counts: dict[str, dict[str, int]] = defaultdict(
        lambda: {"episodes": 0, "success": 0, "did_other_task": 0}
    )
    for outcome in last_evaluation(path):
        key = f"{outcome['task']}: {outcome.get('instruction', '?')}" if by_instruction else outcome["task"]
        count = counts[key]
        count["episodes"] += 1
        count["success"] += bool(outcome["is_success"])
        count["did_other_task"] += bool(outcome.get("did_other_task", False))
    out = {}
    for task, count in counts.items():
        n = count["episodes"]
        out[task] = {
            "episodes": n,
            "success": count["success"] / n,
            "did_other_task": count["did_other_task"] / n,
            "neither": (n - count["success"] - count["did_other_task"]) / n,
        }
    return out


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="python -m lerobot_awm.envs.outcomes", description=__doc__)
    parser.add_argument("outcomes_file", type=Path, help="the file given to --env.outcomes_file")
    parser.add_argument("--by-instruction", action="store_true", help="one line per task and phrasing")
    args = parser.parse_args(argv)
    summary = summarize(args.outcomes_file, args.by_instruction)
    width = max([24, *map(len, summary)])
    print(f"{'task':<{width}} {'episodes':>8} {'success':>8} {'other':>8} {'neither':>8}")
    for task, row in sorted(summary.items()):
        shares = " ".join(f"{100 * row[k]:>7.0f}%" for k in ("success", "did_other_task", "neither"))
        print(f"{task:<{width}} {row['episodes']:>8} {shares}")


if __name__ == "__main__":
    main()
