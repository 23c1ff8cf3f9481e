"""How much of the future a trained policy's world model predicts, measured on a held-out dataset.

    python -m lerobot_awm.diagnose --policy-path outputs/train/checkpoints/last/pretrained_model \
        --dataset-root outputs/heldout --frames 512

The dataset must be recorded like the training data (same suite, cameras and size) but from scenes the policy
never saw (e.g. `python -m lerobot_awm.envs.recording ... --seed 1000`). For every sampled frame the policy
predicts an action chunk from the current frame only, exactly as at inference, and its future-token activations
(last Euler step) are compared with the real frame `future_offset` steps ahead:
  - global alignment: cosine of the projected activations with the centred EMA target of the future frame
    (what training maximises), the same against another sample's target (a prediction that ignores the input
    scores the same on both) and against the current frame's target (a model that only sees the present scores
    higher there), and `target_spread` (1.0: every frame has the same raw target);
  - objects (state source): the same matched / shuffled cosines for the decoded per-object embeddings;
  - readout: whether each slot holds an object (accuracy); position error of every present object now and H steps ahead, against predicting each slot's
    mean position and (future) against the policy's own "now" prediction, i.e. predicting no motion; "moves or
    not" accuracy against always answering the majority; direction cosine of the predicted vs the real
    displacement of the objects that really moved.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F  # noqa: N812

from lerobot.datasets.factory import resolve_delta_timestamps
from lerobot.datasets.lerobot_dataset import LeRobotDataset, LeRobotDatasetMetadata
from lerobot.policies.factory import make_pre_post_processors

from .alignment import pool_targets, target_spread
from .files import write_json_atomically
from .modeling_awm_vla import AWMVLAPolicy
from .objects import OBJECTS_CLASS_ID, OBJECTS_POSE, OBJECTS_PRESENT


def _matched_and_shuffled(predicted: torch.Tensor, target: torch.Tensor, valid: torch.Tensor) -> tuple[list, list]:
    """Cosines (over valid rows) with each sample's own target and with the next sample's. (B, T, D), valid (B, T)."""
    matched = F.cosine_similarity(predicted, target, dim=-1)
    shuffled = F.cosine_similarity(predicted, target.roll(1, dims=0), dim=-1)
    both = valid & valid.roll(1, dims=0)
    return matched[valid].tolist(), shuffled[both].tolist()


def _mean(values) -> float | None:
    return float(np.mean(values)) if len(values) else None


def diagnose(policy_path: str, dataset_root: str, frames: int, batch_size: int, seed: int) -> dict:
    torch.manual_seed(seed)
    policy = AWMVLAPolicy.from_pretrained(policy_path)
    policy.config.device = "cpu"
    cfg = policy.config
    if not cfg.uses_future_frames:
        raise ValueError(f"{policy_path}: a policy-only checkpoint has no world model to diagnose.")
    preprocessor, _ = make_pre_post_processors(cfg, pretrained_path=policy_path)
    repo_id = f"local/{Path(dataset_root).name}"
    meta = LeRobotDatasetMetadata(repo_id, root=dataset_root)
    dataset = LeRobotDataset(repo_id, root=dataset_root, delta_timestamps=resolve_delta_timestamps(cfg, meta))
    chosen = torch.randperm(len(dataset), generator=torch.Generator().manual_seed(seed))[:frames].tolist()
    loader = torch.utils.data.DataLoader(torch.utils.data.Subset(dataset, chosen), batch_size=batch_size)

    align, align_shuffled, align_current, spreads, obj, obj_shuffled = [], [], [], [], [], []
    real_now, real_future, predicted_now, predicted_future, present, presence_correct = [], [], [], [], [], []
    for raw in loader:
        batch = preprocessor(raw)
        with torch.inference_mode():
            policy.predict_action_chunk(batch)  # reads the current frame only
            activations = policy.last_future_activations  # (B, M, D)
            images, _, (future_images, future_valid) = policy._current_and_future(batch, need_future=True)
            language = policy._instruction_tokens(batch, activations.shape[0])
            if cfg.global_alignment:
                target = pool_targets(policy.target_encoder(future_images, *language), cfg.num_future_tokens)  # (B, M, D)
                valid = future_valid[:, None].expand(target.shape[:2])
                predicted = policy.future_projector(activations)
                matched, shuffled = _matched_and_shuffled(predicted, policy.target_centering(target, valid), valid)
                align += matched
                align_shuffled += shuffled
                current = policy.target_centering(pool_targets(policy.target_encoder(images, *language), cfg.num_future_tokens), valid)
                align_current += F.cosine_similarity(predicted, current, dim=-1)[valid].tolist()
                if bool(future_valid.any()):
                    spreads.append(target_spread(target, valid))
            if cfg.object_alignment:
                is_present = (batch[OBJECTS_PRESENT] > 0.5) & torch.stack([torch.ones_like(future_valid), future_valid], 1)[..., None]
                pose = batch[OBJECTS_POSE]  # (B, 2, K, 7)
                if cfg.object_target_source == "state":
                    targets = policy.object_embedding(pose, torch.where(is_present, batch[OBJECTS_CLASS_ID], 0))  # (B, 2, K, D)
                    decoded = torch.stack(policy.object_decoder(activations), dim=1)  # (B, 2, K, D)
                    matched, shuffled = _matched_and_shuffled(decoded.flatten(1, 2), targets.flatten(1, 2), is_present.flatten(1, 2))
                    obj += matched
                    obj_shuffled += shuffled
                now, future = policy.decode_objects(activations)
                predicted_now.append(now["position"].numpy())
                predicted_future.append(future["position"].numpy())
                real_now.append(pose[:, 0, :, :3].numpy())
                real_future.append(pose[:, 1, :, :3].numpy())
                present.append(is_present.numpy())
                presence_correct += ((now["presence_logit"] > 0) == is_present[:, 0]).flatten().tolist()

    report = {
        "policy": str(policy_path), "dataset": str(dataset_root), "frames": len(chosen), "seed": seed,
        "horizon": cfg.future_offset,
        "align_cosine": _mean(align), "align_cosine_shuffled": _mean(align_shuffled),
        "align_cosine_current_frame": _mean(align_current), "align_target_spread": _mean(spreads),
        "obj_cosine": _mean(obj), "obj_cosine_shuffled": _mean(obj_shuffled),
    }
    if cfg.object_alignment:
        report["slot_presence_accuracy"] = _mean(presence_correct)
        report.update(_readout_report(np.concatenate(real_now), np.concatenate(real_future), np.concatenate(predicted_now),
                                      np.concatenate(predicted_future), np.concatenate(present), cfg.rationale_move_threshold))
    return report


def _readout_report(real_now, real_future, predicted_now, predicted_future, present, threshold) -> dict:
    """All arrays (N, K, 3) except present (N, 2, K) bool."""
    now_ok, both_ok = present[:, 0], present[:, 0] & present[:, 1]
    slot_mean = lambda real, ok: (real * ok[..., None]).sum(0) / np.maximum(ok.sum(0), 1)[:, None]  # noqa: E731  (K, 3)
    slot_mean_now, slot_mean_future = slot_mean(real_now, now_ok), slot_mean(real_future, both_ok)
    error = lambda predicted, real, ok: float(np.linalg.norm(predicted - real, axis=-1)[ok].mean())  # noqa: E731
    real_motion, predicted_motion = real_future - real_now, predicted_future - predicted_now
    really_moves = np.linalg.norm(real_motion, axis=-1) > threshold  # (N, K)
    said_moves = np.linalg.norm(predicted_motion, axis=-1) > threshold
    movers = both_ok & really_moves
    norms = np.linalg.norm(predicted_motion, axis=-1) * np.linalg.norm(real_motion, axis=-1)
    cosine = (predicted_motion * real_motion).sum(-1) / np.maximum(norms, 1e-9)
    moved_fraction = float(really_moves[both_ok].mean())
    return {
        "position_error_now_m": error(predicted_now, real_now, now_ok),
        "position_error_now_slot_mean_m": error(slot_mean_now[None], real_now, now_ok),
        "position_error_future_m": error(predicted_future, real_future, both_ok),
        "position_error_future_slot_mean_m": error(slot_mean_future[None], real_future, both_ok),
        "position_error_future_if_static_m": error(predicted_now, real_future, both_ok),
        "moving_object_accuracy": float((said_moves == really_moves)[both_ok].mean()),
        "moving_object_majority_baseline": max(moved_fraction, 1 - moved_fraction),
        "direction_cosine": float(cosine[movers].mean()) if movers.any() else None,
        "moving_objects_scored": int(movers.sum()), "objects_scored": int(both_ok.sum()), "move_threshold_m": threshold,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--policy-path", required=True, help="checkpoint directory (pretrained_model)")
    parser.add_argument("--dataset-root", required=True, help="held-out LeRobotDataset recorded like the training data")
    parser.add_argument("--frames", type=int, default=512, help="frames sampled from the dataset")
    parser.add_argument("--batch-size", type=int, default=32)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, default=None, help="also write the report here (JSON)")
    args = parser.parse_args()
    report = diagnose(args.policy_path, args.dataset_root, args.frames, args.batch_size, args.seed)
    print(write_json_atomically(args.out, report) if args.out else json.dumps(report, indent=1))


if __name__ == "__main__":
    main()
