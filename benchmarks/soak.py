"""Soak check: a long awm_vla training run whose memory must stay flat and whose losses must stay finite.

Trains with LeRobot's own `update_policy` (forward with MGDA inside, accelerator.backward, clipping, AdamW,
cosine schedule, policy.update() for the EMA target) on synthetic batches that exercise every code path that
could accumulate state or blow up over time:

* a stream of never-repeating instructions (plus empty ones), so the instruction-embedding cache is filled far
  beyond `--cache-size` and must evict (LRU), with a few recurring instructions that must stay cached;
* three losses (flow matching, global and object alignment) combined by MGDA-UB, with random future-frame
  padding, padded action steps, absent objects, and now and then a batch whose future frames are all padding;
* periodic eval-mode inference (`select_action` with the action queue, `predict_action_chunk`).

Every `--report-every` seconds it prints the resident memory (RSS, after gc), the instruction-cache size and
the window's mean losses and MGDA weights. After `--warmup` reports it takes the RSS as the baseline; at the
end it fails (exit code 1) if the RSS grew by more than `--max-growth-mb`, if a loss was ever non-finite, or
if the cache exceeded its bound. Usage:

    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/soak.py --minutes 30 [--csv soak.csv]
"""

from __future__ import annotations

import argparse
import csv
import gc
import math
import os
import sys
import time
from collections import defaultdict

import psutil
import torch
from lerobot.configs.types import FeatureType, PolicyFeature

from lerobot_awm import AWMVLAConfig, AWMVLAPolicy
from lerobot_awm.policy.components import language

IMAGE = "observation.image"
BOX = "observation.objects.box.image"
OBJECTS = 3
STATE_DIM = ACTION_DIM = 4
RECURRING = ["push the puck to the goal", "open the drawer", "press the button"]


def build_policy(args) -> AWMVLAPolicy:
    inputs = {
        IMAGE: PolicyFeature(FeatureType.VISUAL, (3, args.image, args.image)),
        "observation.state": PolicyFeature(FeatureType.STATE, (STATE_DIM,)),
        "observation.objects.present": PolicyFeature(FeatureType.STATE, (OBJECTS,)),
        "observation.objects.class_id": PolicyFeature(FeatureType.STATE, (OBJECTS,)),
        "observation.objects.pose": PolicyFeature(FeatureType.STATE, (OBJECTS, 7)),
        BOX: PolicyFeature(FeatureType.STATE, (OBJECTS, 4)),
    }
    config = AWMVLAConfig(
        device="cpu", input_features=inputs,
        output_features={"action": PolicyFeature(FeatureType.ACTION, (ACTION_DIM,))},
        hidden_dim=args.width, num_heads=4, cnn_channels=(16, 32), num_vl_queries=16, num_future_tokens=16,
        dit_layers=4, alignment_layer=3, chunk_size=8, n_action_steps=4, future_offset=8,
        scheduler_warmup_steps=50, scheduler_decay_steps=100_000,
    )
    torch.manual_seed(0)
    return AWMVLAPolicy(config)


class Batches:
    """Synthetic training batches with random masks and an endless stream of new instructions."""

    def __init__(self, config: AWMVLAConfig, batch_size: int, seed: int = 0):
        self.config, self.batch_size = config, batch_size
        self.g = torch.Generator().manual_seed(seed)
        self.counter = 0

    def instruction(self) -> str:
        draw = torch.rand((), generator=self.g).item()
        if draw < 0.05:
            return ""
        if draw < 0.35:
            return RECURRING[int(draw * 100) % len(RECURRING)]
        self.counter += 1
        return (f"move object {self.counter} {self.counter % 7} steps "
                f"to the left of marker {self.counter * 31 % 997}")

    def __call__(self, step: int) -> dict:
        b, chunk, g = self.batch_size, self.config.chunk_size, self.g
        h = self.config.image_features[IMAGE].shape[1]
        future_pad = torch.rand(b, generator=g) < 0.2
        if step % 25 == 0:
            future_pad[:] = True  # a whole batch past the episode ends
        present = (torch.rand(b, 2, OBJECTS, generator=g) < 0.8).float()
        if step % 40 == 0:
            present.zero_()  # no object anywhere
        corner = torch.rand(b, 2, OBJECTS, 2, generator=g) * 0.6
        pose = torch.zeros(b, 2, OBJECTS, 7)
        pose[..., :3] = torch.rand(b, 2, OBJECTS, 3, generator=g) * 0.4
        pose[..., 3] = 1.0
        action_pad = torch.zeros(b, chunk, dtype=torch.bool)
        action_pad[torch.rand(b, generator=g) < 0.3, -(chunk // 4):] = True
        return {
            IMAGE: torch.rand(b, 2, 3, h, h, generator=g),
            f"{IMAGE}_is_pad": torch.stack([torch.zeros(b, dtype=torch.bool), future_pad], dim=1),
            "observation.state": torch.randn(b, 2, STATE_DIM, generator=g),
            "action": torch.randn(b, chunk, ACTION_DIM, generator=g),
            "action_is_pad": action_pad,
            "observation.objects.present": present,
            "observation.objects.class_id": torch.tensor([0.0, 1.0, 2.0]).expand(b, 2, OBJECTS).clone(),
            "observation.objects.pose": pose,
            BOX: torch.cat([corner, corner + 0.3], dim=-1),
            "task": [self.instruction() for _ in range(b)],
        }


def rss_mb() -> float:
    gc.collect()
    return psutil.Process(os.getpid()).memory_info().rss / 2**20


def main() -> int:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--minutes", type=float, default=10.0, help="wall-clock length of the run")
    parser.add_argument("--max-steps", type=int, default=0, help="stop after this many steps (0: no limit)")
    parser.add_argument("--batch", type=int, default=8)
    parser.add_argument("--image", type=int, default=64)
    parser.add_argument("--width", type=int, default=64, help="hidden_dim")
    parser.add_argument("--cache-size", type=int, default=256, help="instruction embeddings kept (LRU)")
    parser.add_argument("--threads", type=int, default=1, help="torch threads")
    parser.add_argument("--report-every", type=float, default=30.0, help="seconds between reports")
    parser.add_argument("--warmup", type=int, default=2, help="reports before the RSS baseline is taken")
    parser.add_argument("--max-growth-mb", type=float, default=40.0,
                        help="RSS growth after warm-up that fails the run")
    parser.add_argument("--csv", default=None,
                        help="also append every report to this CSV file (flushed each row)")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)

    from accelerate import Accelerator
    from lerobot.scripts.lerobot_train import update_policy
    from lerobot.utils.logging_utils import AverageMeter, MetricsTracker

    accelerator = Accelerator(cpu=True, step_scheduler_with_optimizer=False)
    language.CACHE_SIZE = args.cache_size  # a small bound, so that the soak exercises eviction
    policy = build_policy(args)
    config = policy.config
    optimizer = config.get_optimizer_preset().build(policy.get_optim_params())
    scheduler = config.get_scheduler_preset().build(optimizer, 100_000)
    batches = Batches(config, args.batch)
    meters = {k: AverageMeter(k, ":.3f") for k in ("loss", "grad_norm", "lr", "update_s")}
    tracker = MetricsTracker(args.batch, 10_000, 10, meters, accelerator=accelerator)
    params = sum(p.numel() for p in policy.get_optim_params())
    print(f"soak: {params / 1e6:.2f}M trainable parameters, batch {args.batch}, {args.image}px, "
          f"{args.threads} thread(s), instruction cache bound {args.cache_size}, {args.minutes:g} min",
          flush=True)

    writer = None
    csv_file = open(args.csv, "a", newline="") if args.csv else None
    header = ["elapsed_s", "step", "rss_mb", "cache", "loss", "loss_fm", "loss_align", "loss_obj",
              "weight_fm", "weight_align", "weight_obj", "step_s"]
    print(" ".join(f"{h:>11}" for h in header), flush=True)

    start = last_report = time.perf_counter()
    window: dict[str, list[float]] = defaultdict(list)
    reports, non_finite, step = [], 0, 0
    baseline = None
    cache_overflow = False
    try:
        while (time.perf_counter() - start < args.minutes * 60
               and (not args.max_steps or step < args.max_steps)):
            t0 = time.perf_counter()
            tracker, info = update_policy(tracker, policy, batches(step), optimizer,
                                          config.get_optimizer_preset().grad_clip_norm, accelerator,
                                          lr_scheduler=scheduler)
            window["step_s"].append(time.perf_counter() - t0)
            loss = tracker.loss.val
            non_finite += not math.isfinite(loss) or not all(math.isfinite(v) for v in info.values())
            window["loss"].append(loss)
            for key in header[5:11]:
                window[key].append(info.get(key, float("nan")))
            cache_overflow |= len(policy.model.instructions) > language.CACHE_SIZE
            if step % 20 == 0:  # eval-mode inference with the action queue, as lerobot-eval runs it
                inference = batches(step)
                observation = {IMAGE: inference[IMAGE][:2, 0],
                               "observation.state": inference["observation.state"][:2, 0],
                               "task": inference["task"][:2]}
                policy.reset()
                with torch.no_grad():
                    for _ in range(config.n_action_steps + 1):
                        non_finite += not bool(torch.isfinite(policy.select_action(observation)).all())
                policy.train()
            step += 1

            now = time.perf_counter()
            if now - last_report >= args.report_every:
                last_report = now
                row = [now - start, step, rss_mb(), len(policy.model.instructions)]
                row += [sum(window[k]) / len(window[k]) for k in header[4:]]
                window.clear()
                reports.append(row)
                if len(reports) == args.warmup:
                    baseline = row[2]
                print(" ".join(f"{v:>11.4g}" if isinstance(v, float) else f"{v:>11}" for v in row),
                      flush=True)
                if csv_file is not None:
                    if writer is None:
                        writer = csv.writer(csv_file)
                        if csv_file.tell() == 0:
                            writer.writerow(header)
                    writer.writerow(row)
                    csv_file.flush()
    finally:
        if csv_file is not None:
            csv_file.close()

    final = rss_mb()
    growth = final - baseline if baseline is not None else float("nan")
    print(f"soak: {step} steps in {time.perf_counter() - start:.0f} s; instructions seen: "
          f"{batches.counter + len(RECURRING) + 1} distinct, "
          f"cache holds {len(policy.model.instructions)} (bound {args.cache_size})")
    print(f"soak: RSS baseline {baseline if baseline is not None else float('nan'):.1f} MiB "
          f"(after {args.warmup} reports), "
          f"final {final:.1f} MiB, growth {growth:+.1f} MiB; non-finite losses/actions: {non_finite}")
    failures = []
    if baseline is None:
        failures.append(f"run too short for a baseline (needs more than {args.warmup} reports)")
    elif growth > args.max_growth_mb:
        failures.append(f"RSS grew {growth:.1f} MiB > {args.max_growth_mb} MiB")
    if non_finite:
        failures.append(f"{non_finite} non-finite losses or actions")
    if cache_overflow:
        failures.append("instruction cache exceeded its bound")
    print("soak: " + ("FAILED: " + "; ".join(failures) if failures else "OK"), flush=True)
    return 1 if failures else 0


if __name__ == "__main__":
    sys.exit(main())
