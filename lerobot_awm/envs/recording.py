"""Record a LeRobotDataset v3.0 from a suite's scripted expert: only successful episodes, all or nothing.

    python -m lerobot_awm.envs.recording --suite metaworld:easy3 --episodes-per-task 50 \
        --root data/mw_easy3 --repo-id local/mw_easy3 [--action-noise 0.1] [--seed 0]

Scenes come from the suite's train seed range (disjoint from lerobot-eval's) and phrasings from the train
split only. Attempt i of a task uses seed `seed + i`, and its action noise is drawn from an RNG fixed by
(seed, task, i): a recording is reproducible. The dataset is written to a hidden directory beside `--root`
and renamed onto it only once finalized, so an interrupted or failed run leaves no dataset behind.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import logging
import shutil
import uuid
import zlib
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import datasets
import numpy as np
from lerobot.datasets.lerobot_dataset import LeRobotDataset
from lerobot.utils.constants import ACTION, OBS_IMAGES, OBS_STATE, OBS_STR
from tqdm import tqdm

from lerobot_awm.envs.suites import Suite, parse_suite_spec

RECORDING_INFO = "meta/awm_recording.json"  # provenance written next to LeRobot's own metadata
# What a frame's action is: the one executed (noise included) or the expert's own (DART's labels).
ACTION_LABELS = ("executed", "expert")


def policy_key(env_key: str) -> str:
    """Policy/dataset key of a top-level env observation key (LeRobot's preprocess_observation mapping)."""
    if env_key == "agent_pos":
        return OBS_STATE
    return f"{OBS_STR}.{env_key}"


def dataset_features(observation_space: Any, action_space: Any, use_videos: bool = False) -> dict[str, dict]:
    """LeRobotDataset features for an env, derived from its gymnasium spaces so both always agree."""
    features: dict[str, dict] = {}
    for key, space in observation_space.spaces.items():
        if key == "pixels":
            for cam, cam_space in space.spaces.items():
                features[f"{OBS_IMAGES}.{cam}"] = {
                    "dtype": "video" if use_videos else "image",
                    "shape": tuple(cam_space.shape),
                    "names": ["height", "width", "channels"],
                }
        else:
            features[policy_key(key)] = {"dtype": "float32", "shape": tuple(space.shape), "names": None}
    features[ACTION] = {"dtype": "float32", "shape": tuple(action_space.shape), "names": None}
    return features


def obs_to_frame(obs: dict[str, Any]) -> dict[str, np.ndarray]:
    """One env observation -> the observation part of a dataset frame (keys as in `dataset_features`)."""
    frame: dict[str, np.ndarray] = {}
    for key, value in obs.items():
        if key == "pixels":
            for cam, img in value.items():
                frame[f"{OBS_IMAGES}.{cam}"] = img
        else:
            frame[policy_key(key)] = np.asarray(value, dtype=np.float32)
    return frame


@dataclass
class TaskCount:
    kept: int = 0
    attempted: int = 0
    kept_frames: int = 0


@dataclass
class RecordingSummary:
    suite: str
    tasks: list[str]
    episodes_per_task: int
    seed: int
    action_noise: float
    action_labels: str
    env_kwargs: dict
    counts: dict[str, TaskCount] = field(default_factory=dict)

    def report(self) -> str:
        lines = [f"{'task':24s} kept/attempted  frames"]
        for task, c in self.counts.items():
            lines.append(f"{task:24s} {c.kept:4d}/{c.attempted:<9d} {c.kept_frames}")
        kept = sum(c.kept for c in self.counts.values())
        tried = sum(c.attempted for c in self.counts.values())
        lines.append(
            f"{'total':24s} {kept:4d}/{tried:<9d} {sum(c.kept_frames for c in self.counts.values())}"
        )
        return "\n".join(lines)


def _noise_rng(seed: int, task: str, attempt: int) -> np.random.Generator:
    return np.random.default_rng([seed, zlib.crc32(task.encode()), attempt])


def run_episode(
    env, expert, seed: int, action_noise: float, rng: np.random.Generator, action_labels: str = "executed"
) -> tuple[list[dict], bool]:
    """One expert episode -> (frames, success); each frame pairs an observation with its action label: the
    action executed, or with `action_labels="expert"` the expert's own action before the noise (DART: the
    noise takes the episode to states the expert alone never visits, and the labels show it recovering)."""
    obs, _ = env.reset(seed=seed)
    expert.reset()
    low, high = env.action_space.low, env.action_space.high
    frames: list[dict] = []
    while True:
        raw = expert.act()
        noise = rng.normal(0.0, action_noise, size=raw.shape) if action_noise > 0 else 0.0
        action = np.clip(raw + noise, low, high).astype(np.float32)  # (A,) what the env actually executes
        intended = np.clip(raw, low, high).astype(np.float32)  # (A,) the expert's own
        frame = obs_to_frame(obs)
        frame[ACTION] = intended if action_labels == "expert" else action
        frame["task"] = env.task_description
        frames.append(frame)
        obs, _, terminated, truncated, info = env.step(action)
        if terminated or truncated:
            return frames, bool(info["is_success"])


def _check_args(
    episodes_per_task: int, action_noise: float, action_labels: str, seed: int, max_attempts: int | None
) -> None:
    if isinstance(episodes_per_task, bool) or not isinstance(episodes_per_task, int) or episodes_per_task < 1:
        raise ValueError(f"episodes_per_task: expected a positive int, got {episodes_per_task!r}")
    if not np.isfinite(action_noise) or action_noise < 0:
        raise ValueError(f"action_noise: expected a finite std >= 0, got {action_noise!r}")
    if action_labels not in ACTION_LABELS:
        raise ValueError(f"action_labels: expected one of {ACTION_LABELS}, got {action_labels!r}")
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise ValueError(f"seed: expected an int >= 0, got {seed!r}")
    if max_attempts is not None and max_attempts < episodes_per_task:
        raise ValueError(
            f"max_attempts: must be >= episodes_per_task ({episodes_per_task}), got {max_attempts}"
        )


def record(
    suite: Suite,
    tasks: Sequence[str],
    episodes_per_task: int,
    root: str | Path,
    repo_id: str,
    *,
    seed: int = 0,
    action_noise: float = 0.0,
    action_labels: str = "executed",
    max_attempts: int | None = None,
    use_videos: bool = False,
    image_writer_threads: int = 2,
    env_kwargs: dict | None = None,
) -> RecordingSummary:
    """Record `episodes_per_task` successful expert episodes of each task into a new dataset at `root`.

    `max_attempts` (default 3x episodes_per_task) bounds the tries per task; a task that falls short is
    reported, not fatal. `env_kwargs` go to `suite.make_env` (render_size, cameras, episode_length, ...).
    """
    _check_args(episodes_per_task, action_noise, action_labels, seed, max_attempts)
    root = Path(root)
    if root.exists():
        raise FileExistsError(
            f"root: {root} already exists; recordings never overwrite, choose a new directory"
        )
    if not tasks:
        raise ValueError("tasks: nothing to record")
    max_attempts = max_attempts or 3 * episodes_per_task
    env_kwargs = {**(env_kwargs or {}), "seed_split": "train", "instruction_split": "train"}
    summary = RecordingSummary(
        suite.name, list(tasks), episodes_per_task, seed, action_noise, action_labels, dict(env_kwargs)
    )

    root.parent.mkdir(parents=True, exist_ok=True)
    tmp = root.parent / f".{root.name}.partial-{uuid.uuid4().hex[:8]}"
    dataset = None
    datasets.disable_progress_bars()  # one bar per saved episode would drown ours
    bar = tqdm(total=episodes_per_task * len(tasks), desc="recording", unit="ep")
    try:
        for task in tasks:
            env = suite.make_env(task, **env_kwargs)
            try:
                expert = suite.make_expert(env)
                if dataset is None:
                    features = dataset_features(env.observation_space, env.action_space, use_videos)
                    dataset = LeRobotDataset.create(
                        repo_id=repo_id,
                        fps=suite.fps,
                        features=features,
                        root=tmp,
                        robot_type=getattr(suite, "robot_type", None),
                        use_videos=use_videos,
                        image_writer_threads=image_writer_threads,
                    )
                count = summary.counts.setdefault(task, TaskCount())
                for attempt in range(max_attempts):
                    if count.kept == episodes_per_task:
                        break
                    frames, success = run_episode(
                        env,
                        expert,
                        seed + attempt,
                        action_noise,
                        _noise_rng(seed, task, attempt),
                        action_labels,
                    )
                    count.attempted += 1
                    if success:
                        for frame in frames:
                            dataset.add_frame(frame)
                        dataset.save_episode()
                        count.kept += 1
                        count.kept_frames += len(frames)
                        bar.update(1)
                    bar.set_postfix(task=task, kept=f"{count.kept}/{count.attempted}")
            finally:
                env.close()
        if dataset is None or dataset.num_episodes == 0:
            raise RuntimeError("recording: the expert succeeded in no episode; no dataset written")
        dataset.finalize()
        info = asdict(summary)
        (tmp / RECORDING_INFO).write_text(json.dumps(info, indent=2))
        tmp.rename(root)  # atomic on one filesystem: root appears complete or not at all
    except BaseException:
        if dataset is not None:
            # Flush and close LeRobot's writers now: their threads and __del__ safety nets would otherwise
            # write into tmp after it is removed, leaving a partial directory behind.
            with contextlib.suppress(Exception):
                dataset.finalize()
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    finally:
        bar.close()
        datasets.enable_progress_bars()
    for task, c in summary.counts.items():
        if c.kept < episodes_per_task:
            logging.warning(
                "%s: only %d of %d episodes succeeded in %d attempts",
                task,
                c.kept,
                episodes_per_task,
                c.attempted,
            )
    return summary


def main(argv: Sequence[str] | None = None) -> RecordingSummary:
    p = argparse.ArgumentParser(
        prog="python -m lerobot_awm.envs.recording", description=__doc__.split("\n")[0]
    )
    p.add_argument(
        "--suite", required=True, help="<suite>[:<tasks>], e.g. metaworld:easy3 or metaworld:push,reach"
    )
    p.add_argument("--episodes-per-task", type=int, required=True)
    p.add_argument("--root", required=True, help="new directory for the dataset (must not exist)")
    p.add_argument("--repo-id", required=True, help="e.g. local/mw_easy3 (nothing is pushed)")
    p.add_argument(
        "--action-noise", type=float, default=0.0, help="std of Gaussian noise added to expert actions"
    )
    p.add_argument(
        "--action-labels",
        choices=ACTION_LABELS,
        default="executed",
        help="each frame's action: the one executed (noise included) or the expert's own before the noise "
        "(DART: recoveries from the states the noise leads to)",
    )
    p.add_argument("--seed", type=int, default=0, help="first train seed; attempt i uses seed + i")
    p.add_argument("--max-attempts", type=int, default=None, help="tries per task (default 3x episodes)")
    p.add_argument("--render-size", type=int, default=None)
    p.add_argument("--cameras", default=None, help="comma-separated camera names of the suite")
    p.add_argument("--episode-length", type=int, default=None)
    p.add_argument("--use-videos", action="store_true", help="store MP4 videos instead of PNG frames")
    args = p.parse_args(argv)
    env_kwargs = {
        k: v
        for k, v in (
            ("render_size", args.render_size),
            ("cameras", args.cameras),
            ("episode_length", args.episode_length),
        )
        if v is not None
    }
    suite, tasks = parse_suite_spec(args.suite)
    summary = record(
        suite,
        tasks,
        args.episodes_per_task,
        args.root,
        args.repo_id,
        seed=args.seed,
        action_noise=args.action_noise,
        action_labels=args.action_labels,
        max_attempts=args.max_attempts,
        use_videos=args.use_videos,
        env_kwargs=env_kwargs,
    )
    print(summary.report())
    print(f"dataset: {args.root} (repo_id {args.repo_id})")
    return summary


if __name__ == "__main__":
    main()
