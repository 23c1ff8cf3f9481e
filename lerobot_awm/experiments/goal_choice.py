"""Goal-choice scenes in the tables: how often a policy did the task it was not asked for, what each
instruction of a pair led to on the very same scene, and what each phrasing led to."""

from __future__ import annotations

import numpy as np

from lerobot_awm.envs.metaworld.tasks import GOAL_COLOURS
from lerobot_awm.experiments.results_file import cells_of
from lerobot_awm.experiments.stats import percent


def other_task_text(cells: list[dict]) -> str:
    """The suffix " (other task N%)": in goal-choice scenes, how often the policy did the task it was not
    asked for over `cells`' episodes; empty elsewhere."""
    other = [s for c in cells for per_task in c.get("did_other_task", {}).values() for s in per_task]
    return f" (other task {percent(float(np.mean(other)))})" if other else ""


def instruction_pairs(cells: list[dict]) -> dict[str, int]:
    """Scenes that the two tasks of a goal-choice pair (`reach-blue`, `reach-green`: one scene per seed, two
    instructions) share, counted by which marker each instruction led to. Success over both tasks cannot tell
    a policy that ignores the words (the same marker under both) from one that guesses (either, at random);
    these counts can. Keys: `pairs` (scenes of a pair), `both_reached` (a marker under both instructions),
    of those `named` (each instruction's own), `same` (one marker whatever was said) and `swapped`."""
    counts = dict.fromkeys(("pairs", "both_reached", "named", "same", "swapped"), 0)
    for cell in cells:
        other_task = cell.get("did_other_task", {})
        families: dict[str, dict[str, str]] = {}  # family -> colour -> task
        for task in other_task:
            for colour in GOAL_COLOURS:
                if task.endswith("-" + colour):
                    families.setdefault(task.removesuffix("-" + colour), {})[colour] = task
        for by_colour in families.values():
            if len(by_colour) != 2:
                continue
            (first, first_task), (second, second_task) = sorted(by_colour.items())
            for a_named, a_other, b_named, b_other in zip(
                cell["successes"][first_task], other_task[first_task],
                cell["successes"][second_task], other_task[second_task],
                strict=True,
            ):  # fmt: skip
                counts["pairs"] += 1
                reached_a = first if a_named else second if a_other else None
                reached_b = second if b_named else first if b_other else None
                if reached_a is None or reached_b is None:
                    continue
                counts["both_reached"] += 1
                if reached_a == reached_b:
                    counts["same"] += 1
                else:
                    counts["named" if reached_a == first else "swapped"] += 1
    return counts


def instruction_pair_table(results: dict, dataset_key: str, budget: int) -> list[str]:
    """`instruction_pairs` of every row with goal-choice pairs, over its finished seeds."""
    rows = []
    for row in results["experiment"]["rows"]:
        cells = cells_of(results, row["name"], dataset_key, budget)
        counts = instruction_pairs(cells)
        if counts["pairs"]:
            rows.append(
                f"| {row['name']} | {len(cells)} | {counts['pairs']} | {counts['both_reached']} | "
                f"{counts['named']} | {counts['same']} | {counts['swapped']} |"
            )
    if not rows:
        return []
    return [
        "",
        "Goal-choice scenes by the marker each instruction of a pair led to (same scene, the two colours; "
        "a policy that ignores the words reaches the same marker under both):",
        "",
        "| row | seeds | scenes | a marker under both | the named one under both | the same one under both "
        "| the other one under both |",
        "|---|---|---|---|---|---|---|",
        *rows,
    ]


def phrasing_counts(cells: list[dict]) -> dict[tuple[str, str], dict[str, int]]:
    """{(task, instruction): {episodes, named, other}} over goal-choice cells' episodes: which phrasings send
    the policy to the named goal (cells from before instructions were recorded are skipped)."""
    counts: dict[tuple[str, str], dict[str, int]] = {}
    for cell in cells:
        for task, other in cell.get("did_other_task", {}).items():
            instructions = cell.get("instructions", {}).get(task)
            if instructions is None:
                continue
            named = cell["successes"][task]
            for sentence, success, went_other in zip(instructions, named, other, strict=True):
                count = counts.setdefault((task, sentence), {"episodes": 0, "named": 0, "other": 0})
                count["episodes"] += 1
                count["named"] += int(success)
                count["other"] += int(went_other)
    return counts


def phrasing_table(results: dict, dataset_key: str, budget: int) -> list[str]:
    """`phrasing_counts` of every row with recorded instructions, over its finished seeds."""
    rows = []
    for row in results["experiment"]["rows"]:
        cells = cells_of(results, row["name"], dataset_key, budget)
        for (task, sentence), count in sorted(phrasing_counts(cells).items()):
            rows.append(
                f"| {row['name']} | {task} | {sentence} | {count['episodes']} | {count['named']} | "
                f"{count['other']} |"
            )
    if not rows:
        return []
    return [
        "",
        "Goal-choice episodes by the phrasing they were given (over the row's seeds): how many reached the "
        "named goal and how many the other one.",
        "",
        "| row | task | instruction | episodes | named goal | other goal |",
        "|---|---|---|---|---|---|",
        *rows,
    ]
