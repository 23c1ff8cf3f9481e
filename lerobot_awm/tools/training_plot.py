"""Plot a `lerobot-train` log: sub-losses, loss weights, alignment monitors and optimisation over steps.

LeRobot prints one line per `--log_freq` steps (`step:200 ... loss:3.2 ... loss_fm:0.21 weight_fm:1.00 ...`);
this reads those lines from a saved log (the experiment runner keeps one as `train.log` beside every run;
`lerobot-train ... 2>&1 | tee train.log` keeps one by hand), or the history of a wandb run file
(`--wandb.enable=true --wandb.mode=offline`), and draws one panel per group. Usage:

    python -m lerobot_awm.tools.training_plot outputs/experiments/NAME/runs/ROW/DATA/seed0/train.log \
        [--out x.png]
"""

from __future__ import annotations

import argparse
import re
from pathlib import Path

from lerobot_awm.utils.files import write_images_atomically

LOG_LINE = re.compile(r"\bstep:(\d+)\b(.*)")
FIELD = re.compile(r"(?<!\S)([\w/]+):(-?\d+(?:\.\d*)?(?:e[-+]?\d+)?)(?=\s|$)")
# LeRobot's progress counters (console names, then wandb's): not curves worth drawing.
COUNTERS = {"smpl", "ep", "epch", "smp/s", "samples", "episodes", "epochs", "samples_per_s"}
PANELS = {  # title -> which logged names go in it
    "losses": lambda name: name == "loss" or name.startswith("loss_"),
    "loss weights": lambda name: name.startswith("weight_"),
    "gradient cosines": lambda name: name.startswith("grad_cos_"),  # why MGDA weighs the losses as it does
    "alignment monitors": lambda name: any(w in name for w in ("cosine", "spread", "valid_fraction")),
    "optimisation": lambda name: (
        name in {"lr", "grdn", "updt_s", "data_s", "grad_norm", "update_s", "dataloading_s"}
    ),
}


def parse_training_log(text: str) -> dict[str, list[tuple[int, float]]]:
    """Every numeric field of LeRobot's training log lines -> [(step, value), ...] in log order."""
    series: dict[str, list[tuple[int, float]]] = {}
    for line in text.splitlines():
        match = LOG_LINE.search(line)
        if match is None:
            continue
        step = int(match.group(1))
        for name, value in FIELD.findall(match.group(2)):
            if name not in COUNTERS:
                series.setdefault(name, []).append((step, float(value)))
    return series


def read_wandb_run(path: Path) -> dict[str, list[tuple[int, float]]]:
    """The training history of a wandb run file (`--wandb.mode=offline` writes
    `<output_dir>/wandb/offline-run-*/run-*.wandb`): every numeric `train/*` value -> [(step, value), ...]."""
    import json

    from wandb.proto import wandb_internal_pb2
    from wandb.sdk.internal import datastore

    store = datastore.DataStore()
    store.open_for_scan(str(path))
    series: dict[str, list[tuple[int, float]]] = {}
    while (data := store.scan_data()) is not None:
        record = wandb_internal_pb2.Record()
        record.ParseFromString(data)
        if record.WhichOneof("record_type") != "history":
            continue
        row = {
            item.key or "/".join(item.nested_key): json.loads(item.value_json) for item in record.history.item
        }
        step = row.get("train/steps", row.get("_step"))
        for key, value in row.items():
            name = key.removeprefix("train/")
            if (
                key.startswith("train/")
                and name not in COUNTERS | {"steps"}
                and isinstance(value, int | float)
            ):
                series.setdefault(name, []).append((int(step), float(value)))
    return series


def plot_training_log(series: dict[str, list[tuple[int, float]]], out: Path, title: str = "") -> Path:
    """One panel per non-empty group of `PANELS`; written atomically as a PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    groups = {panel: sorted(name for name in series if belongs(name)) for panel, belongs in PANELS.items()}
    groups = {panel: names for panel, names in groups.items() if names}
    if not groups:
        raise ValueError("training log: no `step:N ... name:value` lines with losses, weights or monitors")
    figure, axes = plt.subplots(1, len(groups), figsize=(4.2 * len(groups), 3.4), squeeze=False)
    for ax, (panel, names) in zip(axes[0], groups.items(), strict=True):
        for name in names:
            steps, values = zip(*series[name], strict=True)
            ax.plot(steps, values, marker=".", label=name)
        if panel == "optimisation" and "lr" in names:
            ax.set_yscale("log")
        ax.set_title(panel)
        ax.set_xlabel("step")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    if title:
        figure.suptitle(title, fontsize=9)
    figure.tight_layout()
    figure.canvas.draw()
    pixels = np.asarray(figure.canvas.buffer_rgba())[..., :3].copy()
    plt.close(figure)
    write_images_atomically(out, [pixels])
    return out


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("log", type=Path, help="a saved lerobot-train output, or a wandb run file (.wandb)")
    parser.add_argument("--out", type=Path, default=None, help="PNG to write (default: beside the log)")
    args = parser.parse_args(argv)
    if not args.log.is_file():
        parser.error(f"log: {args.log} is not a file")
    if args.log.suffix == ".wandb":
        series = read_wandb_run(args.log)
    else:
        series = parse_training_log(args.log.read_text(errors="replace"))
    out = plot_training_log(series, args.out or args.log.with_suffix(".png"), title=str(args.log))
    print(f"{out}: {', '.join(sorted(series))}")


if __name__ == "__main__":
    main()
