"""How much of the future a trained policy's world model predicts, measured on a held-out dataset.

    python -m lerobot_awm.tools.diagnose --policy-path outputs/train/checkpoints/last/pretrained_model \
        --dataset-root outputs/heldout --frames 512

The dataset must be recorded like the training data (same suite, cameras and size) but from scenes the policy
never saw (e.g. `python -m lerobot_awm.envs.recording ... --seed 1000`). For every sampled frame the policy
predicts an action chunk from the current frame only, exactly as at inference, and its future-token
activations (last Euler step) are compared with the real frame `future_offset` steps ahead:
  - global alignment: cosine of the projected activations with the centred EMA target of the future frame
    (what training maximises), the same against another sample's target (a prediction that ignores the input
    scores the same on both) and against the current frame's target (a model that only sees the present scores
    higher there), `target_spread` (1.0: every frame has the same raw target), and the cosine between the
    centred targets of the current and the future frame (1 minus it is the most that a perfect predictor can
    score above the current frame's target: a horizon over which the target barely changes cannot show one);
  - objects: the same matched / shuffled cosines for the decoded per-object embeddings;
  - readout: whether each slot holds an object (accuracy); position error of every present object now and
    H steps ahead, against predicting each slot's mean position and (future) against the policy's own "now"
    prediction, i.e. predicting no motion; "moves or not" accuracy against always answering the majority;
    direction cosine of the predicted vs the real displacement of the objects that really moved
    (lerobot_awm.tools.metrics);
  - scene_probe: how well each object's position now can be read linearly from the tokens of the online
    encoder (what the DiT sees) and of the target g (what alignment aims at), on the held-out episodes,
    against each slot's mean position (`metrics.position_probe`). With `--fit-dataset-root` (the training
    data) the probe is fit there, so that it measures the features and not how few scenes the held-out
    episodes show;
  - object_probe: the same linear read of the future positions from Psi's predicted future object embeddings
    and from the target embeddings of the future frame: what a readout could get out of the world model, to
    tell a world model that does not know where objects go from a readout head that cannot read it;
  - faithfulness_swap_cosine (suites whose slot 0 is the gripper that action[:3] moves, i.e. Meta-World): each
    frame's future-token activations at the alignment layer are replaced by another frame's (the previous one
    in the batch); the cosine between the change of the readout's predicted gripper motion and the change of
    the chunk's summed gripper actions (same noise) says whether the actions go where the world model says
    (faithfulness.py; `explain` measures the same in closed loop);
  - token_probe: the readout scores (positions now and ahead, moves or not, direction) of a linear read of the
    future-token activations themselves, fit on other episodes. It needs no alignment head, so a policy-only
    checkpoint (whose future tokens only the action loss trains) gets it too: the floor that alignment must
    beat. For such a checkpoint it is the whole report.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F  # noqa: N812

from lerobot_awm.policy.components.alignment import target_spread
from lerobot_awm.policy.components.rationale import MOVE_THRESHOLD
from lerobot_awm.policy.objects import OBJECTS_CLASS_ID, OBJECTS_POSE, OBJECTS_PRESENT
from lerobot_awm.tools.faithfulness import GRIPPER_CLASS, swap_faithfulness
from lerobot_awm.tools.metrics import (
    matched_and_shuffled,
    mean_or_none,
    position_probe,
    readout_report,
    token_probe,
)
from lerobot_awm.tools.offline import load_checkpoint, sample_frames
from lerobot_awm.utils.files import write_json_atomically


def diagnose(
    policy_path: str,
    dataset_root: str,
    frames: int,
    batch_size: int,
    seed: int,
    fit_dataset_root: str | None = None,
) -> dict:
    """The report described above; `fit_dataset_root` (the training data): where scene_probe is fit."""
    torch.manual_seed(seed)
    policy, preprocessor = load_checkpoint(policy_path)
    cfg = policy.config
    if cfg.num_future_tokens == 0:
        raise ValueError(f"{policy_path}: num_future_tokens = 0; there are no future tokens to diagnose.")
    world_model = cfg.uses_future_frames  # False: policy-only, whose future tokens only the token probe reads
    loader = sample_frames(cfg, dataset_root, frames, batch_size, seed, objects_offset=cfg.future_offset)

    align, align_shuffled, align_current, spreads, obj, obj_shuffled = [], [], [], [], [], []
    target_now_future = []
    real_now, real_future, predicted_now, predicted_future, present, presence_correct = [], [], [], [], [], []
    swap_cosines = []
    scene = {"online": [], "target": []}
    future_objects = {"predicted": [], "target": []}  # (B, K * D) per batch
    episodes, tokens, annotated = [], [], []  # annotated: (B, 2, K, 3) positions and (B, 2, K) presence
    for raw in loader:
        with torch.inference_mode():  # both predict from the current frame only
            batch = preprocessor(raw)
            if world_model:
                probe = policy.probe_world_model(batch)
                activations = probe.future_activations
            else:
                policy.predict_action_chunk(batch)
                activations = policy.last_future_activations
        tokens.append(activations.flatten(1).numpy())
        annotated.append(annotated_positions(batch))
        episodes.append(raw["episode_index"].numpy())
        if not world_model:
            continue
        add_scene_tokens(scene, probe)
        if probe.global_predicted is not None:
            valid = probe.future_valid[:, None].expand(probe.global_target.shape[:2])  # (B, M)
            matched, shuffled = matched_and_shuffled(probe.global_predicted, probe.global_target, valid)
            align += matched
            align_shuffled += shuffled
            align_current += F.cosine_similarity(probe.global_predicted, probe.global_target_current, dim=-1)[
                valid
            ].tolist()
            target_now_future += F.cosine_similarity(
                probe.global_target, probe.global_target_current, dim=-1
            )[valid].tolist()
            if bool(probe.future_valid.any()):
                spreads.append(target_spread(probe.global_target_raw, valid))
        if probe.object_predicted is not None:
            matched, shuffled = matched_and_shuffled(
                probe.object_predicted.flatten(1, 2),
                probe.object_target.flatten(1, 2),
                probe.object_valid.flatten(1, 2),
            )
            obj += matched
            obj_shuffled += shuffled
            future_objects["predicted"].append(probe.object_predicted[:, 1].flatten(1).numpy())
            future_objects["target"].append(probe.object_target[:, 1].flatten(1).numpy())
            if bool((batch[OBJECTS_CLASS_ID][:, 0, 0] == GRIPPER_CLASS).all()):
                swap_cosines += swap_with_previous_frame(policy, batch)
            predicted_now.append(probe.readout_now["position"].numpy())
            predicted_future.append(probe.readout_future["position"].numpy())
            real_now.append(probe.object_pose[:, 0, :, :3].numpy())
            real_future.append(probe.object_pose[:, 1, :, :3].numpy())
            present.append(probe.object_present.numpy())
            presence_correct += (
                ((probe.readout_now["presence"] >= 0.5) == probe.object_present[:, 0]).flatten().tolist()
            )

    report = {
        "policy": str(policy_path),
        "dataset": str(dataset_root),
        "frames": len(loader.dataset),
        "seed": seed,
        "horizon": cfg.future_offset,
        "world_model": world_model,
        "token_probe": token_probe_report(tokens, annotated, episodes, MOVE_THRESHOLD),
    }
    if not world_model:
        return report
    report |= {
        "align_cosine": mean_or_none(align),
        "align_cosine_shuffled": mean_or_none(align_shuffled),
        "align_cosine_current_frame": mean_or_none(align_current),
        "align_target_spread": mean_or_none(spreads),
        "align_target_current_vs_future": mean_or_none(target_now_future),
        "obj_cosine": mean_or_none(obj),
        "obj_cosine_shuffled": mean_or_none(obj_shuffled),
    }
    if swap_cosines:
        report["faithfulness_swap_cosine"] = mean_or_none(swap_cosines)
        report["faithfulness_swap_pairs"] = len(swap_cosines)
    if cfg.object_alignment:
        report["slot_presence_accuracy"] = mean_or_none(presence_correct)
        report.update(
            readout_report(
                np.concatenate(real_now),
                np.concatenate(real_future),
                np.concatenate(predicted_now),
                np.concatenate(predicted_future),
                np.concatenate(present),
                MOVE_THRESHOLD,
            )
        )
        # What the encoders know of the scene: object positions now, read linearly from their tokens.
        positions, now_present = np.concatenate(real_now), np.concatenate(present)[:, 0]
        fit = None
        if fit_dataset_root is not None:
            fit_loader = sample_frames(cfg, fit_dataset_root, frames, batch_size, seed)
            fit = scene_features(policy, preprocessor, fit_loader)
        report["scene_probe"] = {
            name: position_probe(
                np.concatenate(tokens),
                positions,
                now_present,
                np.concatenate(episodes),
                fit=(fit[0][name], *fit[1:]) if fit is not None else None,
            )
            for name, tokens in scene.items()
            if tokens
        }
        future_scored = np.concatenate(present).all(axis=1)  # present now and in the (unpadded) future frame
        report["object_probe"] = {
            name: position_probe(
                np.concatenate(embeddings),
                np.concatenate(real_future),
                future_scored,
                np.concatenate(episodes),
            )
            for name, embeddings in future_objects.items()
        }
    return report


def add_scene_tokens(scene: dict[str, list], probe) -> None:
    """Append a probe's scene tokens, flattened per frame: the online encoder's and the target g's."""
    scene["online"].append(probe.scene_tokens.flatten(1).numpy())
    if probe.target_scene_tokens is not None:
        scene["target"].append(probe.target_scene_tokens.flatten(1).numpy())


def scene_features(policy, preprocessor, loader) -> tuple[dict[str, np.ndarray], np.ndarray, ...]:
    """Scene tokens of each frame ({"online", "target"} -> (N, F)), with the objects' positions now (N, K, 3),
    their presence now (N, K) and each frame's episode (N,): what scene_probe is fit on."""
    scene: dict[str, list] = {"online": [], "target": []}
    positions, present, episodes = [], [], []
    for raw in loader:
        with torch.inference_mode():
            probe = policy.probe_world_model(preprocessor(raw))
        add_scene_tokens(scene, probe)
        positions.append(probe.object_pose[:, 0, :, :3].numpy())
        present.append(probe.object_present[:, 0].numpy())
        episodes.append(raw["episode_index"].numpy())
    tokens = {name: np.concatenate(rows) for name, rows in scene.items() if rows}
    return tokens, np.concatenate(positions), np.concatenate(present), np.concatenate(episodes)


@torch.inference_mode()
def swap_with_previous_frame(policy, batch: dict) -> list[float]:
    """Swap faithfulness (faithfulness.py) of each frame given the previous frame's future tokens."""
    batch_size = batch[OBJECTS_POSE].shape[0]
    if batch_size < 2:
        return []
    noise = torch.randn(batch_size, policy.config.chunk_size, policy.config.action_feature.shape[0])
    return swap_faithfulness(policy, batch, noise, lambda own: own.roll(1, dims=0))


def annotated_positions(batch: dict) -> tuple[np.ndarray, np.ndarray] | None:
    """Object positions (B, 2, K, 3) of the current and the future frame, and presence (B, 2, K) (False in a
    future frame past the episode's end); None when the dataset has no object annotations."""
    if OBJECTS_POSE not in batch:
        return None
    present = batch[OBJECTS_PRESENT] > 0.5  # (B, 2, K)
    present[:, 1] &= ~batch[f"{OBJECTS_POSE}_is_pad"][:, 1, None]
    return batch[OBJECTS_POSE][..., :3].numpy(), present.numpy()


def token_probe_report(tokens: list, annotated: list, episodes: list, threshold: float) -> dict | None:
    """`metrics.token_probe` of the future-token activations (None without object annotations)."""
    if not annotated or annotated[0] is None:
        return None
    positions = np.concatenate([a[0] for a in annotated])  # (N, 2, K, 3)
    return token_probe(
        np.concatenate(tokens),
        positions[:, 0],
        positions[:, 1],
        np.concatenate([a[1] for a in annotated]),
        np.concatenate(episodes),
        threshold,
    )


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--policy-path", required=True, help="checkpoint directory (pretrained_model)")
    parser.add_argument(
        "--dataset-root", required=True, help="held-out LeRobotDataset recorded like the training data"
    )
    parser.add_argument(
        "--fit-dataset-root",
        default=None,
        help="the training dataset: scene_probe is fit on its frames and scored on the held-out ones "
        "(without it, on folds of the held-out episodes)",
    )
    parser.add_argument("--frames", type=int, default=512, help="frames sampled from each dataset")
    parser.add_argument("--batch-size", type=int, default=32)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, default=None, help="also write the report here (JSON)")
    args = parser.parse_args()
    report = diagnose(
        args.policy_path, args.dataset_root, args.frames, args.batch_size, args.seed, args.fit_dataset_root
    )
    print(write_json_atomically(args.out, report) if args.out else json.dumps(report, indent=1))


if __name__ == "__main__":
    main()
