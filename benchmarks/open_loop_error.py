"""Open-loop action error of trained LeRobot policies on held-out expert episodes.

    python benchmarks/open_loop_error.py --dataset-root outputs/heldout \
        --policy awm_vla=outputs/.../checkpoints/000400/pretrained_model --policy act=... --frames 256

Separates two reasons a policy fails in closed loop: if its predicted chunks are far from the expert's on
frames the expert itself visited, it has not fitted the demonstrations; if they are close, the failure comes
from the loop (drift into states the data never shows, or chunk-to-chunk switching). For every sampled frame
each policy predicts a chunk `--samples` times (different noise for a sampling policy, identical for ACT) and
the script prints, in the dataset's action units, over the executed part of the chunk (`n_action_steps`):
  - l1: mean |predicted - expert| per action dimension and overall;
  - spread: mean standard deviation between the samples of one frame (0 for a deterministic policy), i.e. how
    much two consecutive re-plans from the same state can disagree.
Any policy type with a LeRobot checkpoint works (the type is read from its config.json).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import torch
from lerobot.configs.policies import PreTrainedConfig
from lerobot.datasets.lerobot_dataset import LeRobotDataset, LeRobotDatasetMetadata
from lerobot.policies.factory import get_policy_class, make_pre_post_processors
from lerobot.utils.constants import ACTION

import lerobot_awm  # noqa: F401  (registers awm_vla)


def load(path: str, overrides: dict):
    config = PreTrainedConfig.from_pretrained(path)
    config.device = "cpu"
    for field, value in overrides.items():
        if not hasattr(config, field):
            raise ValueError(f"--set {field}: {config.type} has no such config field")
        setattr(config, field, value)
    policy = get_policy_class(config.type).from_pretrained(path, config=config).eval()
    preprocessor, postprocessor = make_pre_post_processors(config, pretrained_path=path)
    return policy, preprocessor, postprocessor


def open_loop_error(
    path: str, dataset_root: str, frames: int, samples: int, seed: int, overrides: dict
) -> dict:
    policy, preprocessor, postprocessor = load(path, overrides)
    cfg = policy.config
    repo_id = f"local/{Path(dataset_root).name}"
    meta = LeRobotDatasetMetadata(repo_id, root=dataset_root)
    executed = cfg.n_action_steps
    dataset = LeRobotDataset(
        repo_id, root=dataset_root, delta_timestamps={ACTION: [i / meta.fps for i in range(executed)]}
    )
    chosen = torch.randperm(len(dataset), generator=torch.Generator().manual_seed(seed))[:frames].tolist()
    loader = torch.utils.data.DataLoader(torch.utils.data.Subset(dataset, chosen), batch_size=32)
    torch.manual_seed(seed)
    errors, spreads = [], []
    for raw in loader:
        expert = raw[ACTION]  # (B, executed, A) in dataset units
        valid = ~raw[f"{ACTION}_is_pad"]  # (B, executed)
        with torch.inference_mode():
            batch = preprocessor({k: v for k, v in raw.items() if not k.startswith(ACTION)})
            chunks = torch.stack(
                [postprocessor(policy.predict_action_chunk(batch))[:, :executed] for _ in range(samples)]
            )  # (S, B, executed, A)
        errors.append((chunks[0] - expert).abs()[valid])  # (N, A)
        spreads.append(chunks.std(dim=0)[valid] if samples > 1 else torch.zeros_like(errors[-1]))
    error, spread = torch.cat(errors), torch.cat(spreads)
    return {
        "policy": cfg.type,
        "path": path,
        "overrides": overrides,
        "frames": len(chosen),
        "executed_actions": executed,
        "l1": round(error.mean().item(), 4),
        "l1_per_dim": [round(v, 4) for v in error.mean(0).tolist()],
        "spread": round(spread.mean().item(), 4),
        "spread_per_dim": [round(v, 4) for v in spread.mean(0).tolist()],
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--dataset-root", required=True, help="held-out expert episodes (e.g. --seed 1000)")
    parser.add_argument("--policy", action="append", required=True, help="NAME=CHECKPOINT (pretrained_model)")
    parser.add_argument("--frames", type=int, default=256)
    parser.add_argument("--samples", type=int, default=4, help="chunks predicted per frame")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="FIELD=JSON",
        help="config override for every policy, e.g. inference_noise_scale=0",
    )
    parser.add_argument("--output", help="also write the results here as JSON")
    args = parser.parse_args()
    overrides = {}
    for spec in args.set:
        field, _, value = spec.partition("=")
        if not value:
            parser.error(f"--set {spec!r}: expected FIELD=JSON_VALUE")
        overrides[field] = json.loads(value)
    results = {}
    for spec in args.policy:
        name, _, path = spec.partition("=")
        if not path:
            parser.error(f"--policy {spec!r}: expected NAME=CHECKPOINT")
        results[name] = open_loop_error(
            path, args.dataset_root, args.frames, args.samples, args.seed, overrides
        )
        r = results[name]
        print(
            f"{name:28s} l1 {r['l1']:.4f} {r['l1_per_dim']}  spread {r['spread']:.4f} {r['spread_per_dim']}"
        )
    if args.output:
        Path(args.output).write_text(json.dumps(results, indent=1) + "\n")


if __name__ == "__main__":
    main()
