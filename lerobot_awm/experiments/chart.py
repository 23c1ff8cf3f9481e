"""The chart of a results file: success against training steps, every seed's curve and the mean's interval."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from lerobot_awm.experiments.report import summary
from lerobot_awm.experiments.spec import dataset_from_json


def chart(results: dict, path: Path) -> Path:
    """Success against training steps per row and dataset, with 95% intervals; written atomically."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    experiment = results["experiment"]
    table = summary(results)
    datasets = experiment["datasets"]
    figure, axes = plt.subplots(1, len(datasets), figsize=(5 * len(datasets), 3.6), squeeze=False)
    for i, (axis, dataset) in enumerate(zip(axes[0], datasets, strict=True)):
        key = dataset_from_json(dataset, f"datasets[{i}]", experiment["name"]).key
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
