"""The goal-choice scenes (`metaworld:goal-choice6` and the reach-table pair) and held-out objects
(`novel_objects`): the scripted experts on test scenes, and env speed against the ordinary Meta-World task of
the same scene. All numbers come from this one run on this machine.

    MUJOCO_GL=egl python benchmarks/bench_goal_choice_objects.py [--episodes 50] [--steps 1000] [--tasks a,b]

Rows: per task, the expert's success and "did the other task" over `--episodes` test scenes (lerobot-eval's
seeds 0..N-1 of `seed_split=eval`), with the training instances and with the held-out ones, and Meta-World's
own peg policy beside the adapted one (`PegInsertionSidePolicy`); per scene
family, steps per second of the goal-choice env and of the ordinary one (128 px, one camera, annotations
on), and their ratio.
"""

from __future__ import annotations

import argparse
import os
import time

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np

from lerobot_awm.envs.metaworld.env import MetaWorldEnv
from lerobot_awm.envs.metaworld.expert import MetaWorldExpert
from lerobot_awm.envs.metaworld.tasks import TASKS


def expert_outcomes(
    task: str, episodes: int, novel_objects: bool, policy: str | None = None
) -> tuple[float, float, float]:
    """(success, did the other task, mean episode length) of the expert (the task's, or the scripted policy
    named `policy`) over test scenes 0..episodes-1."""
    env = MetaWorldEnv(task, render_size=64, novel_objects=novel_objects)
    expert = MetaWorldExpert(env, policy)
    successes, others, lengths = 0, 0, []
    try:
        for seed in range(episodes):
            env.reset(seed=seed)
            expert.reset()
            steps = 0
            while True:
                _, _, terminated, truncated, info = env.step(expert.act())
                steps += 1
                if terminated or truncated:
                    break
            successes += info["final_info"]["is_success"]
            others += info["final_info"].get("did_other_task", False)
            lengths.append(steps)
    finally:
        env.close()
    return successes / episodes, others / episodes, float(np.mean(lengths))


def steps_per_second(task: str, steps: int) -> float:
    env = MetaWorldEnv(task, render_size=128)
    rng = np.random.default_rng(0)
    try:
        env.reset(seed=0)
        env.step(rng.uniform(-1, 1, 4).astype(np.float32))  # warm-up: GL context creation
        start = time.perf_counter()
        for _ in range(steps):
            _, _, terminated, truncated, _ = env.step(rng.uniform(-1, 1, 4).astype(np.float32))
            if terminated or truncated:
                env.reset(seed=1)
        return steps / (time.perf_counter() - start)
    finally:
        env.close()


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--episodes", type=int, default=50, help="test scenes per task for the experts")
    parser.add_argument("--steps", type=int, default=1000, help="random-action steps per speed measurement")
    parser.add_argument(
        "--tasks", default=None, help="comma-separated tasks for the expert rows (default: all of them)"
    )
    args = parser.parse_args()

    tasks = [name for name, task in TASKS.items() if task.goal_choice is not None]
    expert_tasks = args.tasks.split(",") if args.tasks else ["push", "pick-place", "peg-insert-side", *tasks]
    print(f"expert on {args.episodes} test scenes per task")
    print(f"{'task':<18} {'objects':<9} {'success':>8} {'other':>8} {'steps':>6}")
    rows = [
        (task, task, novel, None)
        for task in expert_tasks
        for novel in (False, True)
    ]
    if "peg-insert-side" in expert_tasks:
        rows.append(("peg, Meta-World's", "peg-insert-side", False, "SawyerPegInsertionSideV3Policy"))
    for label, task, novel, policy in rows:
        success, other, length = expert_outcomes(task, args.episodes, novel, policy)
        objects = "held-out" if novel else "training"
        print(f"{label:<18} {objects:<9} {100 * success:>7.0f}% {100 * other:>7.0f}% {length:>6.0f}")

    print(f"\nenv speed, 128 px, {args.steps} steps (steps/s)")
    print(f"{'family':<12} {'goal-choice':>12} {'ordinary':>9} {'ratio':>6}")
    # The ordinary task of a family is the one of the same Meta-World env without a goal choice.
    ordinary_of = {t.env_name: name for name, t in TASKS.items() if t.goal_choice is None}
    for family in sorted({task.rsplit("-", 1)[0] for task in tasks}):
        choice = steps_per_second(f"{family}-blue", args.steps)
        ordinary = steps_per_second(ordinary_of[TASKS[f"{family}-blue"].env_name], args.steps)
        print(f"{family:<12} {choice:>12.1f} {ordinary:>9.1f} {choice / ordinary:>6.2f}")


if __name__ == "__main__":
    main()
