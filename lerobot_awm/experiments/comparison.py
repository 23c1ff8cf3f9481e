"""Two rows of a results file side by side, on the same seeds and scenes, optionally pooled with the same
protocol's results on other training seeds: the pairs the table's "Δ vs the first row" does not show."""

from __future__ import annotations

import numpy as np

from lerobot_awm.experiments.report import success_matrices
from lerobot_awm.experiments.spec import Dataset, dataset_from_json
from lerobot_awm.experiments.stats import METHOD, interval, paired_difference, summarize

POOLED_PROTOCOL = ("datasets", "budgets", "batch_size", "eval_episodes", "scenes", "instruction_split")
# `against` pairs the same training seeds on datasets that may be recorded differently.
AGAINST_PROTOCOL = ("seeds", *(field for field in POOLED_PROTOCOL if field != "datasets"))
# What the datasets of `against` must share: their scenes, episodes and images; they may differ in how the
# expert's episodes were recorded (DART noise, or a recording option of another commit).
RECORDED_ALIKE = ("suite_spec", "episodes_per_task", "render_size", "cameras")


def _require_same_protocol(first: dict, other: dict, protocol: tuple[str, ...], command: str) -> None:
    """`other` (a results dict) ran `first`'s protocol, fields `protocol`, on `first`'s scene seeds."""
    mine, theirs = first["experiment"], other["experiment"]
    for field in protocol:
        if theirs.get(field) != mine.get(field):
            raise ValueError(
                f"{command}: {theirs['name']!r} has {field}={theirs.get(field)!r}, expected "
                f"{mine.get(field)!r} as in {mine['name']!r}"
            )
    if other["scene_seeds"] != first["scene_seeds"]:
        raise ValueError(
            f"{command}: {theirs['name']!r} was evaluated on scene_seeds={other['scene_seeds']!r}, "
            f"expected {first['scene_seeds']!r}"
        )


def pooled(results: list[dict]) -> dict:
    """One results dict from experiments that ran the same protocol on disjoint training seeds (e.g. more
    seeds of two rows, added later as their own experiment), so that `comparison` bootstraps over all of
    them. A row is pooled only where every file defines it alike (policy, flags, eval flags, trained_as)."""
    first = results[0]
    seeds = list(first["experiment"]["seeds"])
    cells = dict(first["cells"])
    rows = {row["name"]: row for row in first["experiment"]["rows"]}
    for other in results[1:]:
        experiment = other["experiment"]
        _require_same_protocol(first, other, POOLED_PROTOCOL, "pool")
        # A file may declare seeds it ran for other rows only: what may not repeat is a cell.
        shared = sorted({cells[key]["seed"] for key in cells.keys() & other["cells"].keys()})
        if shared:
            raise ValueError(f"pool: training seeds {shared} appear in more than one results file")
        seeds += [seed for seed in experiment["seeds"] if seed not in seeds]
        own = {row["name"]: row for row in experiment["rows"]}
        rows = {name: row for name, row in rows.items() if own.get(name) == row}
        cells |= other["cells"]
    names = " + ".join(other["experiment"]["name"] for other in results)
    return {
        **first,
        "experiment": {**first["experiment"], "name": names, "seeds": seeds, "rows": list(rows.values())},
        "cells": {key: cell for key, cell in cells.items() if cell["row"] in rows},
    }


def against(results: dict, other: dict, row: str) -> tuple[dict, str]:
    """`results` with `other`'s row `row` added under the name `row@<other's experiment>`: the same
    protocol and training seeds on datasets recorded from the same scenes in another way, so that
    `comparison` pairs the two recordings' rows cell by cell. -> (merged results, the added row's name)."""
    _require_same_protocol(results, other, AGAINST_PROTOCOL, "against")
    mine, theirs = results["experiment"], other["experiment"]
    if row not in {r["name"] for r in theirs["rows"]}:
        raise ValueError(f"against: {theirs['name']!r} has no row {row!r}")

    def parsed(experiment: dict) -> list[Dataset]:
        return [
            dataset_from_json(d, f"datasets[{i}]", experiment["name"])
            for i, d in enumerate(experiment["datasets"])
        ]

    def alike(dataset: Dataset) -> tuple:
        return tuple(getattr(dataset, field) for field in RECORDED_ALIKE)

    own_keys = {alike(d): d.key for d in parsed(mine)}
    key_for = {d.key: own_keys.get(alike(d)) for d in parsed(theirs)}
    name = f"{row}@{theirs['name']}"
    added = {
        f"{name}|{key}": {**cell, "row": name, "dataset": key_for[cell["dataset"]]}
        for key, cell in other["cells"].items()
        if cell["row"] == row and key_for.get(cell["dataset"]) is not None
    }
    if not added:
        raise ValueError(
            f"against: {theirs['name']!r} has no cells of row {row!r} on a dataset recorded from the same "
            f"scenes as one of {mine['name']!r} (alike in {', '.join(RECORDED_ALIKE)})"
        )
    return {**results, "cells": {**results["cells"], **added}}, name


def comparison(results: dict, first: str, second: str) -> str:
    """Row `first` against row `second` wherever both are complete: successes per task (summed over seeds)
    and the paired difference with its interval, for pairs the table's "Δ vs the first row" does not show."""
    matrices = success_matrices(results)
    groups = sorted((d, b) for (row, d, b) in matrices if row == first and (second, d, b) in matrices)
    if not groups:
        rows = sorted({row for row, _, _ in matrices})
        raise ValueError(
            f"compare: rows {first!r} and {second!r} share no complete (dataset, budget); "
            f"complete rows: {rows}"
        )
    lines = []
    for dataset, budget in groups:
        ours, theirs = matrices[(first, dataset, budget)], matrices[(second, dataset, budget)]
        tasks = [task for task in ours if task != "all"]
        difference = paired_difference(ours["all"], theirs["all"])
        per_seed = ", ".join(f"{100 * v:+.1f}" for v in difference["per_seed"])
        scenes = ours[tasks[0]].shape[1]
        lines += [
            f"{dataset}, {budget} steps ({difference['seeds']} seeds x {scenes} scenes per task)",
            f"  successes per task ({' / '.join(tasks)}): {first} "
            f"{' / '.join(str(int(ours[t].sum())) for t in tasks)}, {second} "
            f"{' / '.join(str(int(theirs[t].sum())) for t in tasks)}",
            f"  {first} - {second}: {100 * difference['mean']:+.1f} points {interval(difference)} "
            f"(per seed {per_seed}; {METHOD})",
        ]
    return "\n".join(lines)


def across_suites(sources: list[tuple[dict, str]], first: str) -> str:
    """Row `first` against a second row pooled over several suites, each from its own results file and
    protocol: per (seed, scene) the paired difference averaged over the file's budgets, every suite's scenes
    side by side in one (seeds, scenes) matrix, and one mean and two-way interval over all of them, so that a
    default is decided once on every suite rather than on each suite's narrower sample.

    sources: (results, name of the second row in them); every file must have run the same training seeds.
    A scene weighs the same wherever it comes from (a suite with more scenes counts more).
    """
    seeds = sources[0][0]["experiment"]["seeds"]
    columns, lines = [], []
    for results, second in sources:
        experiment = results["experiment"]
        if experiment["seeds"] != seeds:
            raise ValueError(
                f"pool: {experiment['name']!r} has seeds={experiment['seeds']!r}, expected {seeds!r} as in "
                f"{sources[0][0]['experiment']['name']!r}"
            )
        matrices = success_matrices(results)
        budgets = experiment["budgets"]
        datasets = sorted({d for (row, d, _) in matrices if row == first})
        complete = [
            d for d in datasets if all((r, d, b) in matrices for r in (first, second) for b in budgets)
        ]
        if not complete:
            raise ValueError(
                f"pool: {experiment['name']!r} has no dataset on which rows {first!r} and {second!r} are "
                f"complete at every budget {budgets}"
            )
        for dataset in complete:
            differences = [
                matrices[(first, dataset, b)]["all"] - matrices[(second, dataset, b)]["all"] for b in budgets
            ]  # each (seeds, scenes)
            difference = np.mean(differences, axis=0)  # (seeds, scenes)
            columns.append(difference)
            own = summarize(difference)
            lines.append(
                f"  {dataset} ({experiment['name']}, budgets {budgets}, {own['scenes']} scenes): "
                f"{100 * own['mean']:+.1f} {interval(own)}"
            )
    total = summarize(np.concatenate(columns, axis=1))
    per_seed = ", ".join(f"{100 * v:+.1f}" for v in total["per_seed"])
    return "\n".join(
        [
            f"{first} - the second row, pooled over {len(columns)} suite{'s' * (len(columns) != 1)} "
            f"({total['seeds']} seeds x "
            f"{total['scenes']} scenes, each the mean over its file's budgets):",
            *lines,
            f"  pooled: {100 * total['mean']:+.1f} points {interval(total)} (per seed {per_seed}; {METHOD})",
        ]
    )
