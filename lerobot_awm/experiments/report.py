"""The success tables of a results file: per row, success with its 95% interval, the paired difference with
the first row, and the training cost.

Only complete groups are tabulated: a (row, dataset, budget) appears once every seed has been evaluated, so a
partial run never shows a mean over fewer seeds than the experiment asks for (the table says what is missing).
"""

from __future__ import annotations

from collections import Counter

import numpy as np

from lerobot_awm.experiments.diagnostic_tables import loss_weighting_table, world_model_table
from lerobot_awm.experiments.goal_choice import instruction_pair_table, other_task_text, phrasing_table
from lerobot_awm.experiments.results_file import cells_of
from lerobot_awm.experiments.spec import dataset_from_json
from lerobot_awm.experiments.stats import METHOD, interval, paired_difference, percent, summarize

DATA_PATHS = {"frame_cache": "lerobot_awm's frame cache", "lerobot": "LeRobot's own reader"}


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
    for i, fields in enumerate(experiment["datasets"]):
        dataset = dataset_from_json(fields, f"datasets[{i}]", experiment["name"])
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
                    done = {c["seed"]: c for c in cells_of(results, row["name"], key, budget)}
                    so_far = ", ".join(
                        f"seed {s}: {percent(done[s]['success_rate'])}{other_task_text([done[s]])}"
                        for s in sorted(done)
                    )
                    status = f"incomplete ({len(done)}/{len(seeds)} seeds)"
                    cost = f"{np.mean([c['train_s_per_step'] for c in done.values()]):.2f}" if done else ""
                    lines.append(f"| {row['name']} | {status} | | | {so_far} | | {cost} |")
                    continue
                overall = entry["all"]
                delta = entry.get("difference_vs_" + reference)
                delta_text = f"{percent(delta['mean'])} {interval(delta)}" if delta else "—"
                per_seed = ", ".join(percent(v) for v in overall["per_seed"])
                cells = cells_of(results, row["name"], key, budget)
                success = percent(overall["mean"]) + other_task_text(cells)
                lines.append(
                    f"| {row['name']} | {success} | {percent(overall['std_over_seeds'])} "
                    f"| {interval(overall)} | {per_seed} | {delta_text} | {entry['train_s_per_step']:.2f} |"
                )
            lines += instruction_pair_table(results, key, budget)
            lines += phrasing_table(results, key, budget)
            lines += world_model_table(results, key, budget)
            lines += loss_weighting_table(results, key, budget)
    return "\n".join(lines) + "\n"
