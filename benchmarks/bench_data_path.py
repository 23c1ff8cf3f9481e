"""What data loading costs inside `lerobot-train`, with LeRobot's reader and with the frame cache.

For each policy (awm_vla full, awm_vla policy-only, ACT as the runner trains it) this runs real
`lerobot-train` jobs on one recorded dataset and reads LeRobot's own meters from the log (`updt_s`: the
optimisation step; `data_s`: the wait for the next batch), averaged over the steps after the first window:

  lerobot   LeRobot's reader, 2 DataLoader workers (what a plain `lerobot-train` does)
  cache     the frame cache (LEROBOT_AWM_FRAME_CACHE=1), 2 workers
  bare      the frame cache, no workers: `updt_s` is the model's step with no loader competing for the CPU

and prints the absolute seconds per step and the ratios issue 10 asks for (end to end / bare per policy;
awm_vla full / policy-only end to end). Everything is measured in this one run, one job at a time; run it on
an otherwise idle machine. Usage:

    .venv/bin/python benchmarks/bench_data_path.py [--dataset outputs/demo/data_button-press-topdown_30_96px]
        [--steps 60] [--window 20] [--batch 32]

A missing dataset is recorded first (30 expert episodes of button-press-topdown at 96 px).
"""

from __future__ import annotations

import argparse
import os
import re
import shutil
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

from lerobot_awm.utils import frame_cache

BIN = Path(sys.executable).parent
POLICIES = {
    "awm_vla": ["--policy.type=awm_vla"],
    "awm_vla_policy_only": [
        "--policy.type=awm_vla", "--policy.global_alignment=false", "--policy.object_alignment=false"
    ],
    "act": [
        "--policy.type=act", "--policy.chunk_size=16", "--policy.n_action_steps=8",
        "--policy.pretrained_backbone_weights=null",
    ],
}  # fmt: skip
SETTINGS = {"lerobot": (False, 2), "cache": (True, 2), "bare": (True, 0)}  # frame cache, workers
DEFAULT_DATASET = Path("outputs/demo/data_button-press-topdown_30_96px")
METER = re.compile(r"step:(\d+) .*?updt_s:([\d.]+) data_s:([\d.]+)")


def record_if_missing(dataset: Path) -> None:
    if dataset.exists():
        return
    print(f"recording {dataset} (30 expert episodes of button-press-topdown, 96 px)", flush=True)
    subprocess.run(
        [
            str(BIN / "python"), "-m", "lerobot_awm.envs.recording", "--suite",
            "metaworld:button-press-topdown", "--episodes-per-task", "30", "--root", str(dataset),
            "--repo-id", "local/bench_data_path", "--render-size", "96",
        ],
        check=True,
    )  # fmt: skip


def train(policy_flags: list[str], dataset: Path, cached: bool, workers: int, args, out: Path) -> list:
    """One lerobot-train job; returns (step, updt_s, data_s) for every logged window."""
    shutil.rmtree(out, ignore_errors=True)
    env = {**os.environ, "HF_HUB_OFFLINE": "1", "WANDB_MODE": "disabled"}
    env[frame_cache.ENV_VAR] = str(int(cached))
    command = [
        str(BIN / "lerobot-train"), *policy_flags, "--policy.device=cpu", "--policy.push_to_hub=false",
        "--dataset.repo_id=local/bench_data_path", f"--dataset.root={dataset}", f"--output_dir={out}",
        f"--steps={args.steps}", f"--batch_size={args.batch}", f"--num_workers={workers}",
        f"--save_freq={args.steps}", f"--log_freq={args.window}", "--wandb.enable=false", "--seed=0",
    ]  # fmt: skip
    result = subprocess.run(command, env=env, capture_output=True, text=True, check=False)
    if result.returncode != 0:
        raise RuntimeError(f"lerobot-train failed:\n{result.stderr[-4000:]}")
    return [(int(s), float(u), float(d)) for s, u, d in METER.findall(result.stdout + result.stderr)]


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--dataset", type=Path, default=DEFAULT_DATASET)
    parser.add_argument("--steps", type=int, default=60)
    parser.add_argument("--window", type=int, default=20, help="steps per logged average (first dropped)")
    parser.add_argument("--batch", type=int, default=32)
    args = parser.parse_args(argv)
    if args.steps < 2 * args.window:
        parser.error("--steps must cover at least two --window's (the first window is warm-up)")
    record_if_missing(args.dataset)
    print(f"machine: {os.cpu_count()} CPUs, load {os.getloadavg()[0]:.2f}; batch {args.batch}; "
          f"steps {args.window + 1}-{args.steps} of {args.steps}", flush=True)  # fmt: skip
    rows = {}
    with tempfile.TemporaryDirectory() as tmp:
        for policy, flags in POLICIES.items():
            for setting, (cached, workers) in SETTINGS.items():
                meters = [m for m in train(flags, args.dataset, cached, workers, args, Path(tmp) / "run")
                          if m[0] > args.window]  # fmt: skip
                update = statistics.fmean(m[1] for m in meters)
                wait = statistics.fmean(m[2] for m in meters)
                rows[policy, setting] = (update, wait)
                print(f"  {policy:20s} {setting:8s} updt_s {update:.3f}  data_s {wait:.3f}  "
                      f"step {update + wait:.3f} s", flush=True)  # fmt: skip

    def step(policy, setting):
        return sum(rows[policy, setting])

    print("\nend-to-end step / bare model step (issue 10 target <= 1.15):")
    for policy in POLICIES:
        bare = rows[policy, "bare"][0]
        lerobot, cache = step(policy, "lerobot"), step(policy, "cache")
        print(f"  {policy:20s} bare {bare:.3f} s | lerobot {lerobot:.3f} s = {lerobot / bare:.2f}x | "
              f"cache {cache:.3f} s = {cache / bare:.2f}x | speedup {lerobot / cache:.2f}x")  # fmt: skip
    for setting in ("lerobot", "cache"):
        ratio = step("awm_vla", setting) / step("awm_vla_policy_only", setting)
        print(f"awm_vla full / policy-only end to end, {setting}: {ratio:.2f} (target <= 1.25)")


if __name__ == "__main__":
    main()
