"""What the world-model parts cost: parameters, inference latency and training-step time, as ratios.

Every ratio compares two policies measured in this one run, on this machine, with the same torch thread
count, interleaving the two so that background load hits both alike. Usage:

    .venv/bin/python benchmarks/bench_policy_overhead.py [--threads 2] [--batch 32] [--image 96] [--repeats 20]

Compared variants (same width and depth, defaults of `awm_vla`):
  full        global alignment on (future tokens + projector + EMA target, reads the future frame)
  no_align    the same architecture with alignment off: future tokens kept but unsupervised (GR00T N1.5 style)
  no_tokens   no future tokens at all (global_alignment=false, num_future_tokens=0)
"""

from __future__ import annotations

import argparse
import statistics
import time

import torch
from lerobot.configs.types import FeatureType, PolicyFeature

from lerobot_awm import AWMVLAConfig, AWMVLAPolicy


def build(image: int, **overrides) -> AWMVLAPolicy:
    inputs = {
        "observation.image": PolicyFeature(FeatureType.VISUAL, (3, image, image)),
        "observation.state": PolicyFeature(FeatureType.STATE, (4,)),
    }
    outputs = {"action": PolicyFeature(FeatureType.ACTION, (4,))}
    torch.manual_seed(0)
    return AWMVLAPolicy(AWMVLAConfig(device="cpu", input_features=inputs, output_features=outputs, **overrides))


def trainable(policy: AWMVLAPolicy) -> int:
    return sum(p.numel() for p in policy.parameters() if p.requires_grad)


def stored(policy: AWMVLAPolicy) -> int:
    return sum(t.numel() for t in policy.state_dict().values())


def batch_for(policy: AWMVLAPolicy, batch_size: int, image: int, training: bool) -> dict:
    frames = 2 if training and policy.config.global_alignment else 1
    shape = (batch_size, frames) if frames == 2 else (batch_size,)
    batch = {
        "observation.image": torch.rand(*shape, 3, image, image),
        "observation.state": torch.randn(*shape, 4),
        "task": [f"push the puck to goal {i % 4}" for i in range(batch_size)],
    }
    if training:
        batch["action"] = torch.randn(batch_size, policy.config.chunk_size, 4)
        batch["action_is_pad"] = torch.zeros(batch_size, policy.config.chunk_size, dtype=torch.bool)
    return batch


def train_step_fn(policy: AWMVLAPolicy, batch: dict):
    optimizer = torch.optim.AdamW(policy.get_optim_params(), lr=1e-4)
    policy.train()

    def step():
        loss, _ = policy.forward(batch)
        loss.backward()
        optimizer.step()
        optimizer.zero_grad(set_to_none=True)
        policy.update()

    return step


def infer_fn(policy: AWMVLAPolicy, batch: dict):
    policy.eval()
    return lambda: policy.predict_action_chunk(batch)


def interleaved_medians(fns: dict, repeats: int, warmup: int = 3) -> dict[str, float]:
    for fn in fns.values():
        for _ in range(warmup):
            fn()
    samples: dict[str, list[float]] = {name: [] for name in fns}
    for _ in range(repeats):
        for name, fn in fns.items():
            start = time.perf_counter()
            fn()
            samples[name].append(time.perf_counter() - start)
    return {name: statistics.median(values) for name, values in samples.items()}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--batch", type=int, default=32)
    parser.add_argument("--image", type=int, default=96)
    parser.add_argument("--repeats", type=int, default=20)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)

    policies = {"full": build(args.image), "no_align": build(args.image, global_alignment=False),
                "no_tokens": build(args.image, global_alignment=False, num_future_tokens=0)}
    full, no_align, no_tokens = policies["full"], policies["no_align"], policies["no_tokens"]
    print(f"torch {torch.__version__}, {args.threads} threads, batch {args.batch}, {args.image} px, median of {args.repeats}")

    print("\n# Parameters")
    for name, policy in policies.items():
        print(f"{name:10s} trainable {trainable(policy):>10,d}   stored (incl. EMA target) {stored(policy):>10,d}")
    projector = sum(p.numel() for p in full.future_projector.parameters())
    tokens = full.action_head.future_tokens.numel()
    print(f"world-model trainable parts: future tokens {tokens:,d} + projector {projector:,d}")
    print(f"overhead vs no_align (projector)        : {trainable(full) / trainable(no_align) - 1:+.2%}  (goal < 2%)")
    print(f"overhead vs no_tokens (tokens+projector): {trainable(full) / trainable(no_tokens) - 1:+.2%}  (goal < 2%)")
    print(f"EMA target copy (stored, not trained, unused at inference): {stored(full) - trainable(full):,d}")

    print("\n# predict_action_chunk latency, batch 1")
    latency = interleaved_medians({n: infer_fn(p, batch_for(p, 1, args.image, False)) for n, p in policies.items()}, args.repeats * 3)
    for name, value in latency.items():
        print(f"{name:10s} {value * 1e3:8.2f} ms")
    print(f"full / no_align  : {latency['full'] / latency['no_align']:.3f}x  (goal <= 1.02x)")
    print(f"full / no_tokens : {latency['full'] / latency['no_tokens']:.3f}x")

    print(f"\n# training step (forward + backward + AdamW + update), batch {args.batch}")
    steps = interleaved_medians(
        {n: train_step_fn(p, batch_for(p, args.batch, args.image, True)) for n, p in policies.items()}, args.repeats
    )
    for name, value in steps.items():
        print(f"{name:10s} {value * 1e3:8.1f} ms")
    print(f"full / no_align  : {steps['full'] / steps['no_align']:.3f}x  (goal <= 1.10x)")
    print(f"full / no_tokens : {steps['full'] / steps['no_tokens']:.3f}x")


if __name__ == "__main__":
    main()
