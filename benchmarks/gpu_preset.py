"""Issue 11's GPU preset: the full policy and policy-only at `configs/gpu.json`'s size on ten Meta-World
tasks, on one CUDA GPU, through the experiment runner (resumable; the results file names the card).

    python benchmarks/gpu_preset.py           # on a CUDA machine: benchmarks/results/gpu_preset.json
    python benchmarks/gpu_preset.py --tiny    # anywhere: the same pipeline at a tiny size, on the CPU

The experiment is `benchmarks/experiments/gpu_preset.json` (data, steps, scenes); it is sized to finish in
under 8 minutes on one H100 by estimate, not yet by measurement: the script prints how long recording,
training and evaluation took, so that the first GPU run says where its time went. `--tiny` keeps every
step (record, lerobot-train with the preset's config file, lerobot-eval, results file, table) and shrinks
the data, model and steps, so that the CPU checks the script before a GPU machine runs it.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import time
from pathlib import Path

from lerobot_awm.experiments.__main__ import write_report
from lerobot_awm.experiments.results_file import machine
from lerobot_awm.experiments.runner import ExperimentRunner
from lerobot_awm.experiments.spec import Dataset, Experiment, load_experiment

REPO = Path(__file__).resolve().parent.parent
EXPERIMENT = REPO / "benchmarks" / "experiments" / "gpu_preset.json"
# Appended to every row's flags with --tiny: later flags override the preset's config file.
TINY_FLAGS = (
    "--policy.image_resize_shape=[32,32]",
    "--policy.hidden_dim=32",
    "--policy.num_heads=2",
    "--policy.cnn_channels=[8,16]",
    "--policy.fuser_layers=1",
    "--policy.qformer_layers=1",
    "--policy.num_vl_queries=8",
    "--policy.num_future_tokens=8",
    "--policy.dit_layers=4",
    "--policy.alignment_layer=3",
    "--policy.chunk_size=4",
    "--policy.n_action_steps=2",
    "--policy.future_offset=3",
    "--policy.scheduler_warmup_steps=1",
)


def tiny(experiment: Experiment) -> Experiment:
    """The preset at a size a CPU runs in a few minutes: same rows and pipeline, tiny data and model."""
    return dataclasses.replace(
        experiment,
        name=f"{experiment.name}_tiny",
        rows=tuple(dataclasses.replace(row, flags=(*row.flags, *TINY_FLAGS)) for row in experiment.rows),
        datasets=(Dataset("metaworld:reach", episodes_per_task=1, render_size=32),),
        budgets=(4,),
        batch_size=4,
        num_workers=0,
        eval_episodes=1,
        device="cpu",
    )


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--tiny", action="store_true", help="a tiny size on the CPU (checks the pipeline)")
    parser.add_argument(
        "--results-dir",
        type=Path,
        default=None,
        help="default: benchmarks/results (commit it), or the work directory with --tiny",
    )
    parser.add_argument("--work-dir", type=Path, default=REPO / "outputs" / "experiments")
    args = parser.parse_args(argv)

    os.chdir(REPO)  # the rows name configs/gpu.json relative to the repository
    experiment = load_experiment(EXPERIMENT)
    if args.tiny:
        experiment = tiny(experiment)
    default_results = args.work_dir / experiment.name if args.tiny else REPO / "benchmarks" / "results"
    results_path = (args.results_dir or default_results) / f"{experiment.name}.json"
    runner = ExperimentRunner(
        experiment,
        results_path,
        args.work_dir / experiment.name,
        on_save=lambda results: write_report(results, results_path),
    )
    start = time.monotonic()
    results = runner.run()
    total = time.monotonic() - start
    write_report(results, results_path)
    cells = list(results["cells"].values())
    train_s = sum({(c["row"], c["seed"]): c["train_s"] for c in cells}.values())
    eval_s = sum(c["eval_s"] for c in cells)
    print(results_path.with_suffix(".md").read_text())
    print(f"device: {experiment.device} ({machine(experiment.device).get('gpu', 'no GPU')})")
    print(
        f"wall-clock of this run: {total:.0f} s; of all its cells: training {train_s:.0f} s, evaluation "
        f"{eval_s:.0f} s (the rest of this run: recording data, or nothing if every cell was done)"
    )
    return results


if __name__ == "__main__":
    main()
