"""Tables and charts from a results file: success per row with 95% intervals, paired differences, cost.

Only complete groups are tabulated: a (row, dataset, budget) appears once every seed has been evaluated, so a
partial run never shows a mean over fewer seeds than the experiment asks for (the table says what is missing).
"""

from __future__ import annotations

from collections import Counter
from pathlib import Path

import numpy as np

from lerobot_awm.envs.metaworld.tasks import GOAL_COLOURS
from lerobot_awm.experiments.spec import Dataset
from lerobot_awm.experiments.stats import METHOD, paired_difference, summarize


def success_matrices(results: dict) -> dict[tuple[str, str, int], dict[str, np.ndarray]]:
    """{(row, dataset, budget): {task: (seeds, scenes) 0/1 matrix, "all": tasks side by side}} for the groups
    in which every seed of the experiment has been evaluated."""
    experiment = results["experiment"]
    seeds = experiment["seeds"]
    groups: dict[tuple[str, str, int], dict[int, dict]] = {}
    for cell in results["cells"].values():
        groups.setdefault((cell["row"], cell["dataset"], cell["budget"]), {})[cell["seed"]] = cell
    out = {}
    for key, by_seed in groups.items():
        if sorted(by_seed) != sorted(seeds):
            continue
        tasks = sorted(by_seed[seeds[0]]["successes"])
        per_task = {
            task: np.array([by_seed[s]["successes"][task] for s in seeds], dtype=float) for task in tasks
        }
        per_task["all"] = np.concatenate([per_task[t] for t in tasks], axis=1)
        out[key] = per_task
    return out


def _percent(value: float) -> str:
    return f"{100 * value:.1f}"


def _interval(summary: dict) -> str:
    low, high = summary["ci95"]
    return f"[{_percent(low)}, {_percent(high)}]"


def summary(results: dict) -> dict:
    """Per complete (row, dataset, budget): success summaries per task and overall, paired differences against
    the first row, and the mean training cost per step."""
    experiment = results["experiment"]
    reference = experiment["rows"][0]["name"]
    matrices = success_matrices(results)
    cost: dict[tuple[str, str], list[float]] = {}
    for cell in results["cells"].values():
        cost.setdefault((cell["row"], cell["dataset"]), []).append(cell["train_s_per_step"])
    out = {}
    for (row, dataset, budget), per_task in sorted(matrices.items()):
        entry = {task: summarize(matrix) for task, matrix in per_task.items()}
        base = matrices.get((reference, dataset, budget))
        if row != reference and base is not None:
            entry["difference_vs_" + reference] = paired_difference(per_task["all"], base["all"])
        entry["train_s_per_step"] = float(np.mean(cost[(row, dataset)]))
        out[f"{row}|{dataset}|{budget}"] = entry
    return out


POOLED_PROTOCOL = ("datasets", "budgets", "batch_size", "eval_episodes", "scenes", "instruction_split")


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
        for field in POOLED_PROTOCOL:
            if experiment.get(field) != first["experiment"].get(field):
                raise ValueError(
                    f"pool: {experiment['name']!r} has {field}={experiment.get(field)!r}, expected "
                    f"{first['experiment'].get(field)!r} as in {first['experiment']['name']!r}"
                )
        if other["scene_seeds"] != first["scene_seeds"]:
            raise ValueError(
                f"pool: {experiment['name']!r} was evaluated on scene_seeds={other['scene_seeds']!r}, "
                f"expected {first['scene_seeds']!r}"
            )
        shared = sorted(set(seeds) & set(experiment["seeds"]))
        if shared:
            raise ValueError(f"pool: training seeds {shared} appear in more than one results file")
        seeds += experiment["seeds"]
        own = {row["name"]: row for row in experiment["rows"]}
        rows = {name: row for name, row in rows.items() if own.get(name) == row}
        cells |= other["cells"]
    names = " + ".join(other["experiment"]["name"] for other in results)
    return {
        **first,
        "experiment": {**first["experiment"], "name": names, "seeds": seeds, "rows": list(rows.values())},
        "cells": {key: cell for key, cell in cells.items() if cell["row"] in rows},
    }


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
            f"  {first} - {second}: {100 * difference['mean']:+.1f} points {_interval(difference)} "
            f"(per seed {per_seed}; {METHOD})",
        ]
    return "\n".join(lines)


def markdown(results: dict) -> str:
    experiment = results["experiment"]
    reference = experiment["rows"][0]["name"]
    scenes = results["scene_seeds"]
    seeds = experiment["seeds"]
    lines = [
        f"# {experiment['name']}",
        "",
        f"Success (%) on {experiment['eval_episodes']} **{experiment['scenes']}** scenes per task "
        f"(lerobot-eval seeds {scenes['seeds'][0]}-{scenes['seeds'][1]}, seed_split={scenes['seed_split']}, "
        f"{experiment['instruction_split']} phrasings) for each of {len(seeds)} training seeds {seeds}; "
        f"batch {experiment['batch_size']}; one training run per seed to {max(experiment['budgets'])} steps, "
        f"evaluated at {experiment['budgets']} steps. Mean over seeds and scenes, seed standard deviation, "
        f"and 95% interval: {METHOD}. Δ: paired difference with `{reference}` on the same seeds and scenes.",
    ]
    if experiment.get("notes"):
        lines += ["", experiment["notes"]]
    paths = Counter(cell.get("data_path", "lerobot") for cell in results["cells"].values())
    if paths:
        described = ", ".join(f"{DATA_PATHS[path]} ({count} cells)" for path, count in sorted(paths.items()))
        lines += ["", f"s/step: training wall-clock per step; datasets read through {described}."]
    table = summary(results)
    for dataset in (Dataset(**fields) for fields in experiment["datasets"]):
        key = dataset.key
        for budget in experiment["budgets"]:
            lines += [
                "",
                f"## {dataset.title}, {budget} steps",
                "",
                f"| row | success | seed std | 95% interval | per seed | Δ vs {reference} [95%] | s/step |",
                "|---|---|---|---|---|---|---|",
            ]
            for row in experiment["rows"]:
                entry = table.get(f"{row['name']}|{key}|{budget}")
                if entry is None:  # not every seed yet: the seeds done so far, without a mean or interval
                    done = {
                        c["seed"]: c
                        for c in results["cells"].values()
                        if (c["row"], c["dataset"], c["budget"]) == (row["name"], key, budget)
                    }
                    so_far = ", ".join(
                        f"seed {s}: {_percent(done[s]['success_rate'])}{_other_task_text([done[s]])}"
                        for s in sorted(done)
                    )
                    status = f"incomplete ({len(done)}/{len(seeds)} seeds)"
                    cost = f"{np.mean([c['train_s_per_step'] for c in done.values()]):.2f}" if done else ""
                    lines.append(f"| {row['name']} | {status} | | | {so_far} | | {cost} |")
                    continue
                overall = entry["all"]
                delta = entry.get("difference_vs_" + reference)
                delta_text = f"{_percent(delta['mean'])} {_interval(delta)}" if delta else "—"
                per_seed = ", ".join(_percent(v) for v in overall["per_seed"])
                cells = [
                    c
                    for c in results["cells"].values()
                    if (c["row"], c["dataset"], c["budget"]) == (row["name"], key, budget)
                ]
                success = _percent(overall["mean"]) + _other_task_text(cells)
                lines.append(
                    f"| {row['name']} | {success} | {_percent(overall['std_over_seeds'])} "
                    f"| {_interval(overall)} | {per_seed} | {delta_text} | {entry['train_s_per_step']:.2f} |"
                )
            lines += _instruction_pair_table(results, key, budget)
            lines += _world_model_table(results, key, budget)
            lines += _loss_weighting_table(results, key, budget)
    return "\n".join(lines) + "\n"


def _other_task_text(cells: list[dict]) -> str:
    """" (other task N%)": in goal-choice scenes, how often the policy did the task it was not asked for
    over `cells`' episodes; empty elsewhere."""
    other = [s for c in cells for per_task in c.get("did_other_task", {}).values() for s in per_task]
    return f" (other task {_percent(float(np.mean(other)))})" if other else ""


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


def _instruction_pair_table(results: dict, dataset_key: str, budget: int) -> list[str]:
    """`instruction_pairs` of every row with goal-choice pairs, over its finished seeds."""
    rows = []
    for row in results["experiment"]["rows"]:
        cells = [
            c
            for c in results["cells"].values()
            if (c["row"], c["dataset"], c["budget"]) == (row["name"], dataset_key, budget)
        ]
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


def _loss_weighting_table(results: dict, dataset_key: str, budget: int) -> list[str]:
    """The loss weights and gradient cosines each row's training logged (mean over logged steps, then over
    seeds): whether MGDA moved the weights away from a plain sum, and why."""
    by_row: dict[str, list[dict]] = {}
    for cell in results["cells"].values():
        if (cell["dataset"], cell["budget"]) == (dataset_key, budget) and cell.get("loss_weighting"):
            by_row.setdefault(cell["row"], []).append(cell["loss_weighting"])
    if not by_row:
        return []
    names = sorted({name for logs in by_row.values() for log in logs for name in log},
                   key=lambda name: (not name.startswith("weight_"), name))  # fmt: skip
    lines = [
        "",
        "Loss weighting through training (lerobot-train's logged `weight_*` and, under MGDA, `grad_cos_*`: "
        "the cosine between two losses' gradients on MGDA's inputs; mean over logged steps and seeds):",
        "",
        "| row | seeds | " + " | ".join(f"`{name}`" for name in names) + " |",
        "|---|---|" + "---|" * len(names),
    ]
    for row, logs in by_row.items():
        cells = [
            f"{np.mean(values):.3f}" if (values := [log[n] for log in logs if n in log]) else "—"
            for n in names
        ]
        lines.append(f"| {row} | {len(logs)} | " + " | ".join(cells) + " |")
    return lines


def _world_model_table(results: dict, dataset_key: str, budget: int) -> list[str]:
    """Diagnose's scores of the rows that have them (mean over seeds), each against the baseline it must
    beat: a world model that predicts the future has positive gaps and a position ratio below 1."""
    by_row: dict[str, list[dict]] = {}
    for cell in results["cells"].values():
        if (cell["dataset"], cell["budget"]) == (dataset_key, budget) and "world_model" in cell:
            by_row.setdefault(cell["row"], []).append(cell["world_model"])
    if not by_row:
        return []

    def mean(scores: list[dict], value) -> str:
        values = [v for v in (value(s) for s in scores) if v is not None]
        return f"{np.mean(values):+.3f}" if values else "—"

    def gap(a: str, b: str):
        return lambda s: None if s.get(a) is None or s.get(b) is None else s[a] - s[b]

    def ratio(a: str, b: str):
        return lambda s: None if s.get(a) is None or not s.get(b) else s[a] / s[b]

    def readout_cells(scores: list[dict]) -> str:  # position / slot mean | moves - majority | direction
        return " | ".join(
            mean(scores, value)
            for value in (
                ratio("position_error_future_m", "position_error_future_slot_mean_m"),
                gap("moving_object_accuracy", "moving_object_majority_baseline"),
                lambda s: s.get("direction_cosine"),
            )
        )

    def complement(a: str):
        return lambda s: None if s.get(a) is None else 1.0 - s[a]

    episodes = results["experiment"].get("diagnose_episodes")
    lines = [
        "",
        f"World model (`lerobot_awm.tools.diagnose`, {episodes} held-out expert episodes per task, mean over "
        "seeds): cosine of the future tokens with the future frame's target minus that with the current "
        "frame's; the ceiling of that gap (1 − cosine of the two frames' targets: what a perfect predictor "
        "would score); minus another sample's; object cosine minus shuffled; future position error / "
        "slot-mean error (< 1 beats the baseline); 'moves or not' accuracy minus the majority; direction "
        "cosine (these three as the object readout reads them); future positions read linearly from Psi's "
        "predictions, error / slot-mean error (what a readout could read); object positions now read "
        "linearly from the EMA target's tokens, error / slot-mean error (does the target know the scene?); "
        "swap faithfulness: cosine between the changes of the predicted gripper motion and of the gripper "
        "actions when a frame's future tokens are replaced by another frame's (do the actions follow the "
        "world model?).",
        "",
        "| row | seeds | future − current | ceiling | future − shuffled | objects − shuffled "
        "| position / slot mean | moves − majority | direction | Psi probe / slot mean "
        "| target probe / slot mean | swap faithfulness |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for row, scores in by_row.items():
        if all(s.get("align_cosine") is None and s.get("obj_cosine") is None for s in scores):
            continue  # policy-only: the token probe's table below has its only scores
        lines.append(
            f"| {row} | {len(scores)} "
            f"| {mean(scores, gap('align_cosine', 'align_cosine_current_frame'))} "
            f"| {mean(scores, complement('align_target_current_vs_future'))} "
            f"| {mean(scores, gap('align_cosine', 'align_cosine_shuffled'))} "
            f"| {mean(scores, gap('obj_cosine', 'obj_cosine_shuffled'))} "
            f"| {readout_cells(scores)} "
            f"| {mean(scores, lambda s: s.get('predicted_object_probe_error_ratio'))} "
            f"| {mean(scores, lambda s: s.get('target_probe_error_ratio'))} "
            f"| {mean(scores, lambda s: s.get('faithfulness_swap_cosine'))} |"
        )
    probed = {
        row: [s["token_probe"] for s in scores if s.get("token_probe")] for row, scores in by_row.items()
    }
    if any(probed.values()):
        lines += [
            "",
            "The future tokens themselves read linearly (diagnose's `token_probe`: ridge regression from the "
            "future-token activations to the objects' positions now and H steps ahead, fit on other held-out "
            "episodes), scored as the readout is above: the same instrument for every row, policy-only "
            "included, whose future tokens only the action loss trains (the floor alignment must beat).",
            "",
            "| row | seeds | position / slot mean | moves − majority | direction |",
            "|---|---|---|---|---|",
        ]
        for row, scores in probed.items():
            if scores:
                lines.append(f"| {row} | {len(scores)} | {readout_cells(scores)} |")
    return lines


def readme_section(document: str, results: dict, results_path: str) -> str:
    """`document` with the block between `<!-- results: NAME -->` and `<!-- /results: NAME -->` replaced by
    the tables of `results` (NAME: the experiment's name), so that a README's figures come from the file."""
    name = results["experiment"]["name"]
    start, end = f"<!-- results: {name} -->", f"<!-- /results: {name} -->"
    if document.count(start) != 1 or document.count(end) != 1 or document.index(start) > document.index(end):
        raise ValueError(f"readme: expected one `{start}` ... `{end}` block, in that order")
    # Without the file's own title; its section headings become minor ones under the README's.
    tables = markdown(results).split("\n", 2)[2].replace("\n## ", "\n#### ")
    origin = f"*Generated from `{results_path}` by `python -m lerobot_awm.experiments readme`.*"
    body = f"{start}\n{origin}\n\n{tables}"
    before, rest = document.split(start, 1)
    return before + body + end + rest.split(end, 1)[1]


DATA_PATHS = {"frame_cache": "lerobot_awm's frame cache", "lerobot": "LeRobot's own reader"}


def chart(results: dict, path: Path) -> Path:
    """Success against training steps per row and dataset, with 95% intervals; written atomically."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    experiment = results["experiment"]
    table = summary(results)
    datasets = experiment["datasets"]
    figure, axes = plt.subplots(1, len(datasets), figsize=(5 * len(datasets), 3.6), squeeze=False)
    for axis, dataset in zip(axes[0], datasets, strict=True):
        key = Dataset(**dataset).key
        for index, row in enumerate(experiment["rows"]):
            colour = f"C{index}"
            cells = [c for c in results["cells"].values() if (c["row"], c["dataset"]) == (row["name"], key)]
            for seed in sorted({c["seed"] for c in cells}):  # every seed's own curve, faint
                curve = sorted((c["budget"], 100 * c["success_rate"]) for c in cells if c["seed"] == seed)
                axis.plot(*zip(*curve, strict=True), color=colour, alpha=0.3, linewidth=1, marker=".")
            points = [
                (b, table[f"{row['name']}|{key}|{b}"]["all"])
                for b in experiment["budgets"]
                if f"{row['name']}|{key}|{b}" in table
            ]
            label = row["name"] if points else f"{row['name']} (seeds so far)"
            if not points:
                axis.plot([], [], color=colour, alpha=0.3, label=label)
                continue
            steps = [b for b, _ in points]
            means = np.array([100 * s["mean"] for _, s in points])
            lows = means - np.array([100 * s["ci95"][0] for _, s in points])
            highs = np.array([100 * s["ci95"][1] for _, s in points]) - means
            axis.errorbar(steps, means, yerr=[lows, highs], marker="o", capsize=4, color=colour, label=label)
        axis.set_title(f"{dataset['suite_spec']} ({experiment['scenes']} scenes)", fontsize=9)
        axis.set_xlabel("training steps")
        axis.set_ylabel("success (%)")
        axis.set_ylim(0, 100)
        axis.grid(alpha=0.3)
        axis.legend(fontsize=7, title="faint: one seed; bars: mean, 95%", title_fontsize=7)
    figure.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    partial = path.with_name(path.name + ".partial.png")
    figure.savefig(partial, dpi=110)
    plt.close(figure)
    partial.replace(path)
    return path
