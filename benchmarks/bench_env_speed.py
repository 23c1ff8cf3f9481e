"""Env step + render speed of the Meta-World language suite vs LeRobot's own `metaworld` env, and expert
recording throughput. All numbers come from this one run on this machine; ratios are printed, never asserted.

    MUJOCO_GL=egl python benchmarks/bench_env_speed.py [--task push] [--steps 150] [--lerobot-steps 25]

Rows:
- ours: `MetaWorldEnv` at 128 px, one camera, RGB + segmentation boxes and object poses every step;
- lerobot metaworld (as shipped): `lerobot.envs.metaworld.MetaworldEnv`, what `lerobot-eval
  --env.type=metaworld` runs (480x480 corner2 frame, MuJoCo's default shadows, reflections, multisampling);
- meta-world 128 px, default visuals: Meta-World's own renderer at our size, to show how much of the gap is
  image size and how much is the visual settings.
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


def _time_steps(env, steps: int, render) -> tuple[float, float]:
    """(steps per second, mean pixel value of the last frame: a black-frame sanity check)."""
    rng = np.random.default_rng(0)
    env.reset(seed=0)
    render(env.step(rng.uniform(-1, 1, 4).astype(np.float32)))  # warm-up: GL context creation
    start = time.perf_counter()
    frame = None
    for _ in range(steps):
        out = env.step(rng.uniform(-1, 1, 4).astype(np.float32))
        frame = render(out)
        if out[2] or out[3]:
            env.reset()
    return steps / (time.perf_counter() - start), float(np.mean(frame))


def bench_ours(task: str, steps: int) -> tuple[float, float]:
    from lerobot_awm.envs.metaworld.env import MetaWorldEnv

    env = MetaWorldEnv(task, render_size=128, cameras="front")
    try:
        return _time_steps(env, steps, lambda out: out[0]["pixels"]["front"])
    finally:
        env.close()


def bench_lerobot(task: str, steps: int) -> tuple[float, float]:
    from lerobot.envs.metaworld import MetaworldEnv

    env = MetaworldEnv(task=f"{task}-v3", obs_type="pixels_agent_pos")
    try:
        return _time_steps(env, steps, lambda out: out[0]["pixels"])
    finally:
        env.close()


def bench_metaworld_128(task: str, steps: int) -> tuple[float, float]:
    import metaworld

    mt1 = metaworld.MT1(f"{task}-v3", seed=0)
    env = mt1.train_classes[f"{task}-v3"](
        render_mode="rgb_array", camera_name="corner2", width=128, height=128
    )
    env.set_task(mt1.train_tasks[0])

    class Seeded:  # Meta-World's reset ignores `seed`
        def reset(self, seed=None):
            return env.reset()

        def step(self, action):
            return env.step(action)

    try:
        return _time_steps(Seeded(), steps, lambda out: env.render())
    finally:
        env.close()


def bench_recording(suite_spec: str, episodes_per_task: int) -> tuple[float, int]:
    from lerobot_awm.envs.recording import record
    from lerobot_awm.envs.suites import parse_suite_spec

    suite, tasks = parse_suite_spec(suite_spec)
    tmp = Path(tempfile.mkdtemp(prefix="bench_rec_"))
    try:
        start = time.perf_counter()
        summary = record(
            suite, tasks, episodes_per_task, tmp / "ds", "local/bench", env_kwargs={"render_size": 128}
        )
        minutes = (time.perf_counter() - start) / 60
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    kept = sum(c.kept for c in summary.counts.values())
    return kept / minutes, kept


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--task", default="push")
    p.add_argument("--steps", type=int, default=150)
    p.add_argument("--lerobot-steps", type=int, default=25)
    p.add_argument("--record-suite", default="metaworld:easy3")
    p.add_argument("--record-episodes", type=int, default=2, help="per task")
    args = p.parse_args()

    ours, ours_px = bench_ours(args.task, args.steps)
    lerobot, lerobot_px = bench_lerobot(args.task, args.lerobot_steps)
    mw128, mw128_px = bench_metaworld_128(args.task, args.lerobot_steps)
    print(f"\nenv step + render, task {args.task} (steps/s; mean pixel of last frame)")
    print(f"  ours, 128 px, RGB + segmentation      {ours:7.1f}   ({ours_px:.0f})")
    print(f"  lerobot metaworld as shipped (480 px)  {lerobot:7.2f}   ({lerobot_px:.0f})")
    print(f"  meta-world 128 px, default visuals     {mw128:7.2f}   ({mw128_px:.0f})")
    print(f"  ratio ours / lerobot as shipped        {ours / lerobot:7.1f}x  (goal >= 15x)")
    print(f"  ratio ours / meta-world 128 px         {ours / mw128:7.1f}x")

    eps_per_min, kept = bench_recording(args.record_suite, args.record_episodes)
    print(
        f"\nexpert recording, {args.record_suite} at 128 px, PNG frames: "
        f"{eps_per_min:.1f} episodes/min ({kept} kept)"
    )


if __name__ == "__main__":
    main()
