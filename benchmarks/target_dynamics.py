"""How much an awm_vla checkpoint's alignment targets change between a frame and the frame H steps later.

    python benchmarks/target_dynamics.py --policy-path CKPT/pretrained_model --dataset-root HELDOUT \
        --frames 192 [--horizon 48] [--out dynamics.json]

A future-token prediction can only beat "the present" by as much as the target of the future differs from the
target of the present. For sampled frames with a future frame, the script prints the mean cosine between the
centred (over all sampled frames, now and future) representations of the frame and of the frame `horizon`
steps later, next to that of two different samples, for:
  - target_vl, online_vl: the EMA target's / online encoder's vision-language tokens,
  - the same with one fixed instruction for every sample ("_fixed_instruction"): what the scene alone moves,
  - target_camera, online_camera: their camera tokens before the instruction is fused in (the global
    alignment target),
  - pixels: the frames themselves.
1.0 means the representation does not change over the horizon; values near the "other sample" column mean it
changes as much as between unrelated frames.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import torch
import torch.nn.functional as F  # noqa: N812
from lerobot.datasets.lerobot_dataset import LeRobotDataset, LeRobotDatasetMetadata
from lerobot.policies.factory import make_pre_post_processors

from lerobot_awm import AWMVLAPolicy
from lerobot_awm.policy.inputs import read_observation
from lerobot_awm.utils.files import write_json_atomically

FIXED_INSTRUCTION = "do the task"


def centred_cosines(now: torch.Tensor, future: torch.Tensor) -> dict[str, float]:
    """now, future: (N, F). Cosines after removing the mean of both: matched pairs and a shifted pairing."""
    mean = torch.cat([now, future]).mean(0, keepdim=True)
    now, future = now - mean, future - mean
    other = torch.roll(future, 1, dims=0)
    return {
        "now_vs_future": F.cosine_similarity(now, future, dim=-1).mean().item(),
        "now_vs_other_sample": F.cosine_similarity(now, other, dim=-1).mean().item(),
    }


def target_dynamics(policy_path: str, dataset_root: str, frames: int, horizon: int | None, seed: int) -> dict:
    torch.manual_seed(seed)
    policy = AWMVLAPolicy.from_pretrained(policy_path)
    policy.config.device = "cpu"
    cfg = policy.config
    if policy.model.target_encoder is None:
        raise ValueError(f"{policy_path}: a policy-only checkpoint has no target encoder.")
    horizon = horizon or cfg.future_offset
    preprocessor, _ = make_pre_post_processors(cfg, pretrained_path=policy_path)
    repo_id = f"local/{Path(dataset_root).name}"
    meta = LeRobotDatasetMetadata(repo_id, root=dataset_root)
    window = [0.0, horizon / meta.fps]
    delta = {key: window for key in cfg.image_features}
    dataset = LeRobotDataset(repo_id, root=dataset_root, delta_timestamps=delta)
    chosen = torch.randperm(len(dataset), generator=torch.Generator().manual_seed(seed))[:frames].tolist()
    loader = torch.utils.data.DataLoader(torch.utils.data.Subset(dataset, chosen), batch_size=32)
    encoders = {"target": policy.model.target_encoder, "online": policy.model.vl_encoder}
    collected: dict[str, tuple[list, list]] = {}

    def add(name: str, now: torch.Tensor, future: torch.Tensor) -> None:
        pair = collected.setdefault(name, ([], []))
        pair[0].append(now.flatten(1))
        pair[1].append(future.flatten(1))

    policy.eval()
    with torch.inference_mode():
        for raw in loader:
            batch = preprocessor(raw)
            mask = torch.stack([~batch[f"{key}_is_pad"][:, -1].bool() for key in cfg.image_features]).all(0)
            if not mask.any():
                continue
            observation = read_observation(batch, cfg, need_future=True)
            current = {k: v[mask] for k, v in observation.current.images.items()}
            future = {k: v[mask] for k, v in observation.future.images.items()}
            count = int(mask.sum())
            kept = zip(observation.instructions, mask.tolist(), strict=True)
            instructions = [text for text, keep in kept if keep]
            for label, words in (("", instructions), ("_fixed_instruction", [FIXED_INSTRUCTION] * count)):
                language = policy.model.instructions(words, "cpu")
                for name, encoder in encoders.items():
                    now_vl, now_camera = encoder(current, *language, return_camera_tokens=True)
                    future_vl, future_camera = encoder(future, *language, return_camera_tokens=True)
                    add(f"{name}_vl{label}", now_vl, future_vl)
                    if not label:
                        add(f"{name}_camera", now_camera, future_camera)
            add("pixels", torch.cat(list(current.values()), 1), torch.cat(list(future.values()), 1))
    scored = {name: centred_cosines(torch.cat(now), torch.cat(fut)) for name, (now, fut) in collected.items()}
    pairs = len(torch.cat(collected["pixels"][0]))
    return {"policy": policy_path, "dataset": dataset_root, "horizon": horizon, "pairs": pairs, **scored}


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument(
        "--policy-path", required=True, help="awm_vla checkpoint directory (pretrained_model)"
    )
    parser.add_argument(
        "--dataset-root", required=True, help="held-out dataset, recorded like the training data"
    )
    parser.add_argument(
        "--frames", type=int, default=192, help="frames sampled (those with a future are kept)"
    )
    parser.add_argument("--horizon", type=int, default=None, help="frames ahead (default: the policy's H)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, default=None, help="also write the report here (JSON)")
    args = parser.parse_args()
    report = target_dynamics(args.policy_path, args.dataset_root, args.frames, args.horizon, args.seed)
    for name, scores in report.items():
        if isinstance(scores, dict):
            print(f"{name:28s} now vs future {scores['now_vs_future']:+.3f}   "
                  f"now vs another sample {scores['now_vs_other_sample']:+.3f}")  # fmt: skip
    print(f"{report['pairs']} frame pairs, horizon {report['horizon']} frames")
    if args.out:
        write_json_atomically(args.out, report)


if __name__ == "__main__":
    main()
