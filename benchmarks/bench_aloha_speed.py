"""Env step + render speed of the ALOHA suite vs LeRobot's own `aloha` env, and expert recording throughput.
All numbers come from this one run on this machine; ratios are printed, never asserted.

    MUJOCO_GL=egl python benchmarks/bench_aloha_speed.py [--task insertion] [--steps 150] [--lerobot-steps 25]

Both envs replay the same joint-target actions (one expert episode, so the arms move and touch things as in
real use). Rows:
- ours: `AlohaEnv`, one or two cameras, RGB + segmentation boxes + object poses every step;
- lerobot aloha (as shipped): gym-aloha's env built from LeRobot's `AlohaEnv` config, what
  `lerobot-eval --env.type=aloha` runs (it renders three 640x480 cameras per step and returns one).
"""

from __future__ import annotations

import argparse
import os
import shutil
import tempfile
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("HF_HUB_OFFLINE", "1")

import numpy as np

LEROBOT_TASK_IDS = {"transfer_cube": "AlohaTransferCube-v0", "insertion": "AlohaInsertion-v0"}


def expert_actions(task: str) -> list[np.ndarray]:
    """The joint targets of one successful expert episode (train seed 0)."""
    from lerobot_awm.envs.aloha.env import AlohaEnv
    from lerobot_awm.envs.aloha.expert import AlohaExpert

    env = AlohaEnv(task, seed_split="train", render_size=32)
    try:
        env.reset(seed=0)
        expert = AlohaExpert(env)
        expert.reset()
        actions = []
        while True:
            actions.append(expert.act())
            _, _, terminated, truncated, _ = env.step(actions[-1])
            if terminated or truncated:
                return actions
    finally:
        env.close()


def _time_steps(env, actions: list[np.ndarray], steps: int, frame_of) -> tuple[float, float]:
    """(steps per second, mean pixel value of the last frame: a black-frame sanity check)."""
    env.reset(seed=0)
    frame_of(env.step(actions[0]))  # warm-up: GL context creation
    t, frame = 1, None
    start = time.perf_counter()
    for _ in range(steps):
        out = env.step(actions[t])
        frame = frame_of(out)
        t += 1
        if out[2] or out[3] or t == len(actions):
            env.reset(seed=0)
            t = 0
    return steps / (time.perf_counter() - start), float(np.mean(frame))


def bench_ours(task: str, actions, steps: int, render_size: int, cameras: str) -> tuple[float, float]:
    from lerobot_awm.envs.aloha.env import AlohaEnv

    env = AlohaEnv(task, render_size=render_size, cameras=cameras, episode_length=5000)
    first = cameras.split(",")[0]
    try:
        return _time_steps(env, actions, steps, lambda out: out[0]["pixels"][first])
    finally:
        env.close()


def bench_lerobot(task: str, actions, steps: int) -> tuple[float, float]:
    import gym_aloha  # noqa: F401  (registers gym_aloha/*)
    import gymnasium as gym
    from lerobot.envs.configs import AlohaEnv

    cfg = AlohaEnv(task=LEROBOT_TASK_IDS[task], episode_length=5000)
    env = gym.make(cfg.gym_id, disable_env_checker=True, **cfg.gym_kwargs)  # what cfg.create_envs builds
    try:
        return _time_steps(env, actions, steps, lambda out: out[0]["pixels"]["top"])
    finally:
        env.close()


def bench_recording(tasks: list[str], episodes_per_task: int, render_size: int) -> tuple[float, int, int]:
    from lerobot_awm.envs.aloha.tasks import SUITE
    from lerobot_awm.envs.recording import record

    tmp = Path(tempfile.mkdtemp(prefix="bench_aloha_rec_"))
    try:
        start = time.perf_counter()
        summary = record(
            SUITE,
            tasks,
            episodes_per_task,
            tmp / "ds",
            "local/bench",
            env_kwargs={"render_size": render_size},
        )
        minutes = (time.perf_counter() - start) / 60
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    kept = sum(c.kept for c in summary.counts.values())
    tried = sum(c.attempted for c in summary.counts.values())
    return kept / minutes, kept, tried


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--task", default="transfer_cube", choices=sorted(LEROBOT_TASK_IDS))
    p.add_argument("--steps", type=int, default=150)
    p.add_argument("--lerobot-steps", type=int, default=25)
    p.add_argument("--record-episodes", type=int, default=2, help="per task, both tasks")
    args = p.parse_args()

    actions = expert_actions(args.task)
    rows = [
        ("ours, 128 px, overhead", bench_ours(args.task, actions, args.steps, 128, "overhead")),
        ("ours, 96 px, overhead", bench_ours(args.task, actions, args.steps, 96, "overhead")),
        (
            "ours, 128 px, overhead + right_wrist",
            bench_ours(args.task, actions, args.steps, 128, "overhead,right_wrist"),
        ),
    ]
    lerobot, lerobot_px = bench_lerobot(args.task, actions, args.lerobot_steps)
    print(f"\nenv step + render, task {args.task} (steps/s; mean pixel of last frame)")
    for name, (rate, px) in rows:
        print(f"  {name:40s} {rate:7.1f}   ({px:.0f})")
    print(f"  {'lerobot aloha as shipped (3x 640x480)':40s} {lerobot:7.2f}   ({lerobot_px:.0f})")
    print(f"  ratio ours 128 px / lerobot as shipped   {rows[0][1][0] / lerobot:7.1f}x")

    eps_per_min, kept, tried = bench_recording(list(LEROBOT_TASK_IDS), args.record_episodes, 128)
    print(
        f"\nexpert recording, transfer_cube + insertion at 128 px, PNG frames: "
        f"{eps_per_min:.1f} episodes/min ({kept}/{tried} kept)"
    )


if __name__ == "__main__":
    main()
