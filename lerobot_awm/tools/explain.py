"""Check a trained policy's rationales against the real future, and draw them on rollout frames.

    python -m lerobot_awm.tools.explain --policy-path outputs/train/checkpoints/last/pretrained_model \
        --suite metaworld:button-press-topdown --episodes 5 --out outputs/explain

Runs closed-loop episodes on evaluation seeds with held-out phrasings (never seen in training). At every new
action chunk it records the rationale and the true object poses, and H = future_offset steps later the poses
the objects really reached. Automatic metrics, in place of the paper's human raters:
  - moving-object accuracy: per present object, "moves" in the rationale vs moved more than the threshold
    (next to the accuracy of always giving the more frequent answer);
  - direction cosine: predicted vs real displacement, over objects that really moved;
  - destination error: distance between the predicted and the real position H steps ahead;
  - faithfulness (Meta-World, whose action[:3] moves the gripper): each chunk is sampled again with the
    future tokens of `--draws` earlier chunks of the run in place of its own (same noise); the cosine between
    the change of the predicted gripper motion and of the chunk's summed gripper actions says whether the
    actions follow what the world model predicts (faithfulness.py, the same swap as diagnose's);
  - empty slots named: chunks whose sentence names an object in a slot that the scene leaves empty.
It writes `metrics.json`, the rationales per episode, and `rationale_<episode>.png`: rollout frames with the
predicted motion of each moving object drawn as an arrow and the sentence under it.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import torch
from lerobot.envs.utils import preprocess_observation
from lerobot.policies.factory import make_pre_post_processors
from tqdm import tqdm

from lerobot_awm.envs.suites import parse_suite_spec
from lerobot_awm.policy.components.rationale import MOVE_THRESHOLD, box_centers, draw_rationale
from lerobot_awm.policy.configuration_awm_vla import camera_name
from lerobot_awm.policy.inputs import TASK
from lerobot_awm.policy.modeling_awm_vla import AWMVLAPolicy
from lerobot_awm.tools.faithfulness import GRIPPER_CLASS, swap_faithfulness
from lerobot_awm.tools.metrics import motion_metrics
from lerobot_awm.utils.files import write_images_atomically, write_json_atomically


def policy_batch(obs: dict, instruction: str, preprocessor) -> dict:
    """A suite env observation and its instruction as the preprocessed batch a policy reads."""
    batch = preprocess_observation({k: v for k, v in obs.items() if k in ("pixels", "agent_pos")})
    batch[TASK] = [instruction]
    return preprocessor(batch)


def _swap_with_earlier_chunks(
    policy: AWMVLAPolicy, batch: dict, earlier: list[torch.Tensor], draws: int, generator: torch.Generator
) -> list[float]:
    """Swap faithfulness (faithfulness.py) of this chunk's frame given the future tokens (1, M, D) of up to
    `draws` earlier chunks of the run, drawn without replacement, as one batch."""
    picks = torch.randperm(len(earlier), generator=generator)[:draws].tolist()
    if not picks:
        return []
    cfg = policy.config
    noise = torch.randn(1, cfg.chunk_size, cfg.action_feature.shape[0], generator=generator)
    repeated = {key: _repeat(value, len(picks)) for key, value in batch.items()}
    others = torch.cat([earlier[i] for i in picks])  # (draws, M, D)
    return swap_faithfulness(policy, repeated, noise.expand(len(picks), -1, -1), lambda own: others)


def _repeat(value, times: int):
    """A batch entry of one frame as `times` identical frames."""
    if torch.is_tensor(value):
        return value.expand(times, *value.shape[1:])
    if isinstance(value, list):
        return value * times
    return value


def explain(
    policy_path: str,
    suite_spec: str,
    episodes: int,
    out: Path,
    episode_length: int | None,
    draws: int,
    seed: int,
) -> dict:
    policy = AWMVLAPolicy.from_pretrained(policy_path)
    if not policy.explains:
        raise ValueError(
            f"{policy_path}: this checkpoint has no object alignment, so it gives no rationales."
        )
    policy.config.device = "cpu"
    preprocessor, postprocessor = make_pre_post_processors(policy.config, pretrained_path=policy_path)
    suite, tasks = parse_suite_spec(suite_spec)
    horizon = policy.config.future_offset
    threshold = MOVE_THRESHOLD
    cameras = [camera_name(k) for k in policy.config.box_camera_keys()]
    trained_cameras = [camera_name(k) for k in policy.config.image_features]  # render what the policy saw
    image_size = next(iter(policy.config.image_features.values())).shape[-1]
    generator = torch.Generator().manual_seed(seed)
    torch.manual_seed(seed)  # the flow-matching noise: reruns give the same rollouts
    out.mkdir(parents=True, exist_ok=True)

    scored = {
        "real_now": [],
        "real_future": [],
        "predicted_now": [],
        "predicted_future": [],
        "present": [],
        "said": [],
    }
    faithfulness, successes = [], []
    earlier = []  # the future tokens of every chunk so far, the swaps' replacements
    chunks, named_empty = 0, 0  # chunks, and those whose sentence names a slot the scene leaves empty
    for episode in tqdm(range(episodes), desc="explain", unit="episode"):
        task = tasks[episode % len(tasks)]
        kwargs = {
            "seed_split": "eval",
            "instruction_split": "heldout",
            "render_size": image_size,
            "cameras": trained_cameras,
        }
        if episode_length:
            kwargs["episode_length"] = episode_length
        env = suite.make_env(task, **kwargs)
        obs, _ = env.reset(seed=seed + episode)
        policy.reset()
        records, frames, poses, boxes, success, step = [], [], [], [], False, 0
        done = False
        while not done:
            batch = policy_batch(obs, env.task_description, preprocessor)
            new_chunk = policy.needs_new_chunk
            with torch.inference_mode():
                action = policy.select_action(batch)
            if new_chunk:
                rationale = policy.last_rationale[0]
                records.append({"step": step, "rationale": rationale})
                if cameras:
                    frames.append(obs["pixels"][cameras[0]].copy())
                if draws and int(obs["objects.class_id"][0]) == GRIPPER_CLASS:  # action[:3] moves slot 0
                    chunk_activations = policy.last_future_activations  # (1, M, D)
                    faithfulness += _swap_with_earlier_chunks(policy, batch, earlier, draws, generator)
                    earlier.append(chunk_activations)
            poses.append((obs["objects.pose"][:, :3].copy(), obs["objects.present"].copy()))
            if cameras:
                boxes.append(obs[f"objects.box.{cameras[0]}"].copy())
            action = postprocessor(action)[0].numpy()
            obs, _, terminated, truncated, info = env.step(action)
            success |= bool(info.get("is_success", False))
            done = terminated or truncated
            step += 1
        poses.append((obs["objects.pose"][:, :3].copy(), obs["objects.present"].copy()))
        if cameras:
            boxes.append(obs[f"objects.box.{cameras[0]}"].copy())
        env.close()
        successes.append(success)

        for record in records:
            start, end = record["step"], min(record["step"] + horizon, len(poses) - 1)
            now, present = poses[start]
            future = poses[end][0]
            objects = record["rationale"]["objects"]
            for name, values in (
                ("real_now", now),
                ("real_future", future),
                ("present", present >= 0.5),
                ("predicted_now", [o["position_now"] for o in objects]),
                ("predicted_future", [o["position_future"] for o in objects]),
                ("said", [o["moves"] for o in objects]),
            ):
                scored[name].append(np.asarray(values))
            record["real_displacement"] = (future - now).round(4).tolist()
            named_empty += any(present[k] < 0.5 for k in record["rationale"]["named_slots"])
            chunks += 1
        write_json_atomically(
            out / f"rationales_{episode:03d}.json", {"task": task, "success": success, "chunks": records}
        )
        if frames:
            panels = [
                draw_rationale(
                    frame,
                    record["rationale"],
                    cameras[0],
                    step=record["step"],
                    horizon=horizon,
                    real_future_centers=real_centers(boxes, poses, record["step"] + horizon),
                )
                for frame, record in zip(frames, records, strict=True)
            ]
            save_pictures(panels, out / f"rationale_{episode:03d}")

    arrays = {name: np.stack(values) for name, values in scored.items()}  # (chunks, K, ...)
    motion = motion_metrics(
        arrays["real_now"],
        arrays["real_future"],
        arrays["predicted_now"],
        arrays["predicted_future"],
        arrays["present"],
        threshold,
        said_moves=arrays["said"],
    )
    metrics = {
        "policy": str(policy_path),
        "suite": suite_spec,
        "episodes": episodes,
        "success_rate": float(np.mean(successes)),
        **motion,
        "faithfulness_cosine": float(np.mean(faithfulness)) if faithfulness else None,
        "faithfulness_draws": len(faithfulness),
        "chunks": chunks,
        "chunks_naming_an_empty_slot": named_empty,
        "horizon": horizon,
    }
    write_json_atomically(out / "metrics.json", metrics)
    return metrics


def real_centers(boxes: list[np.ndarray], poses: list[tuple], step: int) -> np.ndarray:
    """(K, 2) box centres at `step` (the last step if the episode ended before), NaN for empty slots."""
    step = min(step, len(boxes) - 1)
    centers = box_centers(boxes[step])
    centers[poses[step][1] < 0.5] = np.nan
    return centers


def save_pictures(panels: list[np.ndarray], stem: Path) -> None:
    """`stem`.png: the first four chunks side by side; `stem`.gif: every chunk, 0.8 s each."""
    height = max(panel.shape[0] for panel in panels)
    padded = [np.pad(p, ((0, height - p.shape[0]), (0, 0), (0, 0))) for p in panels]
    write_images_atomically(stem.with_suffix(".png"), [np.concatenate(padded[:4], axis=1)])
    write_images_atomically(stem.with_suffix(".gif"), padded)


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--policy-path", required=True, help="checkpoint directory (pretrained_model)")
    parser.add_argument("--suite", required=True, help="suite spec, e.g. metaworld:button-press-topdown")
    parser.add_argument("--episodes", type=int, default=3)
    parser.add_argument("--episode-length", type=int, default=None)
    parser.add_argument(
        "--draws",
        type=int,
        default=4,
        help="earlier chunks whose future tokens each chunk is given, for faithfulness (0: skip)",
    )
    parser.add_argument(
        "--seed",
        type=int,
        default=1000,
        help="first evaluation seed (lerobot-eval's default --seed is 1000: the same scenes)",
    )
    parser.add_argument("--out", type=Path, default=Path("outputs/explain"))
    args = parser.parse_args()
    metrics = explain(
        args.policy_path,
        args.suite,
        args.episodes,
        args.out,
        args.episode_length,
        args.draws,
        args.seed,
    )
    print(json.dumps(metrics, indent=1))


if __name__ == "__main__":
    main()
