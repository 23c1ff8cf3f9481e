"""What a `lerobot-train` step and an inference chunk cost end to end: the CNN against the frozen trunk.

Each variant trains with LeRobot's own `lerobot-train` on one recorded dataset (the frame cache on, as the
experiment runner has it), and its step time is LeRobot's logged `updt_s + data_s`, the median over the log
lines after the first epoch (by then the trunk's feature cache holds every frame; the first epoch's steps
are reported apart). Inference is `predict_action_chunk` at batch 1 on the trained checkpoint, a dataset
frame through the checkpoint's own preprocessor. Ratios compare variants measured in this one run. Usage:

    .venv/bin/python benchmarks/bench_train_step.py [--steps 150] [--batch 32] \
        [--dataset-root outputs/demo/data_button-press-topdown_30_96px]

The dataset is recorded first (30 expert episodes of button-press-topdown at 96 px, as `make demo`) when it
is missing.
"""

from __future__ import annotations

import argparse
import os
import re
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import torch

POLICY_ONLY = ["--policy.global_alignment=false", "--policy.object_alignment=false"]
EFFICIENTNET = ["--policy.vision_backbone=efficientnet_lite0"]
VARIANTS = {
    "cnn_full": [],
    "cnn_policy_only": POLICY_ONLY,
    "efficientnet_full": EFFICIENTNET,
    "efficientnet_policy_only": EFFICIENTNET + POLICY_ONLY,
}
LOG_FREQ = 10
LOG_LINE = re.compile(r"step:(\d+)\S* .*?epch:([\d.]+) .*?updt_s:([\d.]+) data_s:([\d.]+)")


def record(root: Path, bin_dir: Path) -> None:
    subprocess.run(
        [
            str(bin_dir / "python"),
            "-m",
            "lerobot_awm.envs.recording",
            "--suite",
            "metaworld:button-press-topdown",
            "--episodes-per-task",
            "30",
            "--root",
            str(root),
            "--repo-id",
            f"local/{root.name}",
            "--render-size",
            "96",
        ],
        check=True,
    )


def train(variant: list[str], root: Path, out: Path, steps: int, batch: int, bin_dir: Path) -> dict:
    """One lerobot-train run; its logged step times split at the end of the first epoch."""
    env = {**os.environ, "HF_HUB_OFFLINE": "1", "WANDB_MODE": "disabled", "LEROBOT_AWM_FRAME_CACHE": "1"}
    command = [
        str(bin_dir / "lerobot-train"),
        "--policy.type=awm_vla",
        *variant,
        "--policy.device=cpu",
        "--policy.push_to_hub=false",
        f"--dataset.repo_id=local/{root.name}",
        f"--dataset.root={root}",
        f"--output_dir={out}",
        f"--steps={steps}",
        f"--batch_size={batch}",
        "--num_workers=1",
        f"--save_freq={steps}",
        f"--log_freq={LOG_FREQ}",
        "--wandb.enable=false",
        "--seed=0",
    ]
    start = time.monotonic()
    log = subprocess.run(command, env=env, capture_output=True, text=True, check=True)
    wall = time.monotonic() - start
    rows = [
        (int(s), float(e), float(u) + float(d))
        for s, e, u, d in LOG_LINE.findall(log.stdout + log.stderr)
    ]
    if not rows:
        raise RuntimeError(f"no step lines in lerobot-train's log of {variant}")
    # The first logged interval holds the warm-up; after epoch 1 every feature comes from the cache.
    later = [seconds for _, epoch, seconds in rows if epoch > 1.0]
    first = [seconds for _, epoch, seconds in rows[1:] if epoch <= 1.0]
    return {
        "step_s": statistics.median(later) if later else float("nan"),
        "first_epoch_step_s": statistics.median(first) if first else float("nan"),
        "wall_s": wall,
        "checkpoint": out / "checkpoints" / f"{steps:06d}" / "pretrained_model",
    }


@torch.inference_mode()
def chunk_latency_ms(checkpoint: Path, root: Path, repeats: int = 60) -> float:
    from lerobot.datasets.lerobot_dataset import LeRobotDataset
    from lerobot.policies.factory import make_pre_post_processors

    from lerobot_awm import AWMVLAPolicy

    policy = AWMVLAPolicy.from_pretrained(checkpoint).eval()
    preprocessor, _ = make_pre_post_processors(policy.config, pretrained_path=str(checkpoint))
    frame = LeRobotDataset(f"local/{root.name}", root=root)[0]
    keys = [*policy.config.image_features, "observation.state"]
    batch = preprocessor({**{k: frame[k].unsqueeze(0) for k in keys}, "task": [frame["task"]]})
    samples = []
    for repeat in range(repeats + 5):
        start = time.perf_counter()
        policy.predict_action_chunk(batch)
        if repeat >= 5:
            samples.append(time.perf_counter() - start)
    return statistics.median(samples) * 1e3


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument(
        "--dataset-root", type=Path, default=Path("outputs/demo/data_button-press-topdown_30_96px")
    )
    parser.add_argument("--steps", type=int, default=150)
    parser.add_argument("--batch", type=int, default=32)
    parser.add_argument("--threads", type=int, default=2, help="torch threads for the inference timing")
    args = parser.parse_args()
    bin_dir = Path(sys.executable).parent
    if not (args.dataset_root / "meta" / "info.json").is_file():
        record(args.dataset_root, bin_dir)
    torch.set_num_threads(args.threads)
    print(
        f"torch {torch.__version__}, {os.cpu_count()} CPUs, batch {args.batch}, "
        f"{args.steps} steps per variant, dataset {args.dataset_root}"
    )
    results = {}
    with tempfile.TemporaryDirectory() as tmp:
        for name, variant in VARIANTS.items():
            result = train(variant, args.dataset_root, Path(tmp) / name, args.steps, args.batch, bin_dir)
            result["chunk_ms"] = chunk_latency_ms(result["checkpoint"], args.dataset_root)
            results[name] = result
            print(
                f"{name:25s} step {result['step_s']:.3f} s "
                f"(first epoch {result['first_epoch_step_s']:.3f} s)  "
                f"run {result['wall_s']:.0f} s  chunk {result['chunk_ms']:.1f} ms"
            )

    def ratio(a: str, b: str) -> float:
        return results[a]["step_s"] / results[b]["step_s"]

    print(
        f"efficientnet_full / cnn_full             : "
        f"{ratio('efficientnet_full', 'cnn_full'):.3f}x  (goal <= 0.5x)"
    )
    print(
        f"efficientnet_full / efficientnet_policy_only: "
        f"{ratio('efficientnet_full', 'efficientnet_policy_only'):.3f}x  (goal <= 1.25x)"
    )
    print(f"cnn_full / cnn_policy_only               : {ratio('cnn_full', 'cnn_policy_only'):.3f}x")
    print(
        f"inference, efficientnet_full             : "
        f"{results['efficientnet_full']['chunk_ms']:.1f} ms a chunk (goal <= 30 ms)"
    )


if __name__ == "__main__":
    main()
