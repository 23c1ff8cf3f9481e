"""What the world-model parts cost: parameters, inference latency and training-step time, as ratios.

Every ratio compares policies measured in this one run, on this machine, with the same torch thread count,
interleaving the variants so that background load hits all of them alike. Usage:

    .venv/bin/python benchmarks/bench_policy_overhead.py \
        [--threads 2] [--batch 32] [--image 96] [--repeats 15]

Variants (the `awm_vla` defaults otherwise: width 128, 8 DiT blocks, M=32, 4 objects with boxes):
  full_ub      global + object alignment, MGDA-UB weights (the default)
  full_fixed   global + object alignment, fixed weights 0.2
  full_exact   global + object alignment, exact MGDA over the shared parameters
  global       global alignment only, fixed weight 0.2 (FLARE)
  policy_only  no alignment: the same DiT with its future tokens unsupervised (GR00T N1.5 style)
  no_tokens    no alignment and no future tokens (num_future_tokens=0)
"""

from __future__ import annotations

import argparse
import statistics
import time

import torch
from lerobot.configs.types import FeatureType, PolicyFeature

from lerobot_awm import AWMVLAConfig, AWMVLAPolicy

NUM_OBJECTS = 4
BOX = "observation.objects.box.image"
VARIANTS = {
    "full_ub": dict(loss_weighting="mgda_ub"),
    "full_fixed": dict(loss_weighting="fixed"),
    "full_exact": dict(loss_weighting="mgda"),
    "global": dict(object_alignment=False, loss_weighting="fixed"),
    "policy_only": dict(global_alignment=False, object_alignment=False),
    "no_tokens": dict(global_alignment=False, object_alignment=False, num_future_tokens=0),
}


def build(image: int, **overrides) -> AWMVLAPolicy:
    inputs = {
        "observation.image": PolicyFeature(FeatureType.VISUAL, (3, image, image)),
        "observation.state": PolicyFeature(FeatureType.STATE, (4,)),
        "observation.objects.present": PolicyFeature(FeatureType.STATE, (NUM_OBJECTS,)),
        "observation.objects.class_id": PolicyFeature(FeatureType.STATE, (NUM_OBJECTS,)),
        "observation.objects.pose": PolicyFeature(FeatureType.STATE, (NUM_OBJECTS, 7)),
        BOX: PolicyFeature(FeatureType.STATE, (NUM_OBJECTS, 4)),
    }
    outputs = {"action": PolicyFeature(FeatureType.ACTION, (4,))}
    torch.manual_seed(0)
    return AWMVLAPolicy(
        AWMVLAConfig(device="cpu", input_features=inputs, output_features=outputs, **overrides)
    )


def trainable(module: torch.nn.Module) -> int:
    return sum(p.numel() for p in module.parameters() if p.requires_grad)


def world_model_parts(policy: AWMVLAPolicy) -> int:
    """The alignment objectives' heads: the projector, Psi and the readout."""
    objectives = (policy.model.global_alignment, policy.model.object_alignment)
    return sum(trainable(objective) for objective in objectives if objective is not None)


def batch_for(policy: AWMVLAPolicy, batch_size: int, image: int, training: bool) -> dict:
    future = training and policy.config.uses_future_frames
    lead = (batch_size, 2) if future else (batch_size,)
    batch = {
        "observation.image": torch.rand(*lead, 3, image, image),
        "observation.state": torch.randn(*lead, 4),
        "task": [f"push the puck to goal {i % 4}" for i in range(batch_size)],
    }
    if training:
        batch["action"] = torch.randn(batch_size, policy.config.chunk_size, 4)
        batch["action_is_pad"] = torch.zeros(batch_size, policy.config.chunk_size, dtype=torch.bool)
    if future:
        pose = torch.zeros(*lead, NUM_OBJECTS, 7)
        pose[..., :3] = torch.rand(*lead, NUM_OBJECTS, 3) * 0.5
        pose[..., 3] = 1.0
        corner = torch.rand(*lead, NUM_OBJECTS, 2) * 0.6
        batch.update({
            "observation.objects.present": torch.ones(*lead, NUM_OBJECTS),
            "observation.objects.class_id": torch.arange(NUM_OBJECTS).float().expand(*lead, NUM_OBJECTS),
            "observation.objects.pose": pose,
            BOX: torch.cat([corner, corner + 0.3], dim=-1),
        })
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


def infer_fn(policy: AWMVLAPolicy, batch: dict, read: bool = False):
    """One chunk; with `read`, the rationale is also decoded into words (what --policy.rationale_dir does).
    Unread, a rationale costs nothing: the policy keeps the future-token activations and decodes on access."""
    def run():
        policy.predict_action_chunk(batch)
        if read:
            assert policy.last_rationale is not None

    policy.eval()
    return run


def interleaved_medians(fns: dict, repeats: int, warmup: int = 3) -> dict[str, float]:
    for fn in fns.values():
        for _ in range(warmup):
            fn()
    samples: dict[str, list[float]] = {name: [] for name in fns}
    names = list(fns)
    for repeat in range(repeats):
        # Each round starts at another variant: the first after a switch of model runs with cold caches.
        for name in names[repeat % len(names):] + names[: repeat % len(names)]:
            start = time.perf_counter()
            fns[name]()
            samples[name].append(time.perf_counter() - start)
    return {name: statistics.median(values) for name, values in samples.items()}


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--batch", type=int, default=32)
    parser.add_argument("--image", type=int, default=96)
    parser.add_argument("--repeats", type=int, default=15)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    policies = {name: build(args.image, **overrides) for name, overrides in VARIANTS.items()}
    print(f"torch {torch.__version__}, {args.threads} threads, batch {args.batch}, {args.image} px, "
          f"medians of interleaved repeats")

    print("\n# Trainable parameters")
    for name, policy in policies.items():
        print(f"{name:12s} {trainable(policy):>10,d}   world-model heads {world_model_parts(policy):>8,d}")
    full, policy_only, no_tokens = policies["full_ub"], policies["policy_only"], policies["no_tokens"]
    print(f"all world-model parts (projector + Psi + readout) vs policy_only: "
          f"{trainable(full) / trainable(policy_only) - 1:+.2%}  (goal < 2%)")
    print(f"the same plus the {full.model.action_head.future_tokens.numel():,d} future-token values, "
          "vs no_tokens: "
          f"{trainable(full) / trainable(no_tokens) - 1:+.2%}")
    print(f"global alignment parts only (FLARE) vs policy_only: "
          f"{trainable(policies['global']) / trainable(policy_only) - 1:+.2%}")
    ema = sum(p.numel() for p in full.model.target_encoder.parameters())
    print(f"not trained, not used at inference: EMA target copy {ema:,d} values "
          "(stored in checkpoints for resume)")

    print("\n# predict_action_chunk latency, batch 1")
    latency = interleaved_medians({
        "full, rationales read": infer_fn(full, batch_for(full, 1, args.image, False), read=True),
        "full": infer_fn(full, batch_for(full, 1, args.image, False)),
        "policy_only": infer_fn(policy_only, batch_for(policy_only, 1, args.image, False)),
        "no_tokens": infer_fn(no_tokens, batch_for(no_tokens, 1, args.image, False)),
    }, args.repeats * 4)
    for name, value in latency.items():
        print(f"{name:22s} {value * 1e3:8.2f} ms")
    print(f"rationales read / not read   : {latency['full, rationales read'] / latency['full']:.3f}x  "
          "(decoded into words every chunk, as with --policy.rationale_dir)")
    print(f"full / policy_only           : {latency['full'] / latency['policy_only']:.3f}x  (goal <= 1.02x)")
    print(f"policy_only / no_tokens      : {latency['policy_only'] / latency['no_tokens']:.3f}x  "
          "(cost of carrying M future tokens)")

    print(f"\n# Training step (forward + backward + AdamW + EMA update), batch {args.batch}")
    steps = interleaved_medians(
        {name: train_step_fn(p, batch_for(p, args.batch, args.image, True)) for name, p in policies.items()},
        args.repeats,
    )
    for name, value in steps.items():
        print(f"{name:12s} {value * 1e3:8.1f} ms")
    print(f"full_ub / full_fixed  : {steps['full_ub'] / steps['full_fixed']:.3f}x  (goal <= 1.10x)")
    print(f"full_exact / full_fixed: {steps['full_exact'] / steps['full_fixed']:.3f}x  (reported)")
    print(f"global / policy_only  : {steps['global'] / steps['policy_only']:.3f}x  (goal <= 1.10x)")
    print(f"full_ub / policy_only : {steps['full_ub'] / steps['policy_only']:.3f}x")


if __name__ == "__main__":
    main()
