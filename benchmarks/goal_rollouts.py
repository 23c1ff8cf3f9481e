"""Where a policy's tool centre ends up against the goal, in closed-loop reach episodes.

    python benchmarks/goal_rollouts.py --policy-path CKPT/pretrained_model --episodes 6 \
        [--task reach] [--seed-split validation] [--set num_inference_steps=8] [--out rollouts.json]

For each episode (scenes `seed`, `seed + 1`, ...: lerobot-eval's scenes of that split) it prints the goal
(from the simulator's privileged state, which the policy never sees), the tool centre's start and final
position (the point Meta-World's success check measures), its closest approach to the goal, split at that
step into the distance across the table (xy) and the height above the goal (dz), and the success flag. In a
goal-choice scene it also prints the other marker and the closest approach to it. A policy that reads the
goal from the image ends near it; one that does not ends near the demonstrations' average goal, whatever the
scene's. `--set FIELD=VALUE` changes a field of the checkpoint's config for these rollouts (an inference
setting such as awm_vla's `num_inference_steps`). Works with any LeRobot policy checkpoint trained on the
suite (`lerobot.policies.factory`), rendering the cameras it was trained on.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import torch

from lerobot_awm.envs.suites import parse_suite_spec
from lerobot_awm.policy.configuration_awm_vla import camera_name
from lerobot_awm.tools.explain import policy_batch
from lerobot_awm.tools.offline import config_settings, load_any_policy
from lerobot_awm.utils.files import write_json_atomically

POSES = "objects.pose"  # the env's (K, 7) object poses; slot 0 is Meta-World's tool centre
TOOL_SLOT, OTHER_MARKER_SLOT = 0, 2


def rounded(position: np.ndarray) -> list[float]:
    return [round(float(value), 3) for value in position]


def rollouts(
    policy_path: str, task: str, episodes: int, seed_split: str, seed: int, settings: dict
) -> list[dict]:
    policy, preprocessor, postprocessor = load_any_policy(policy_path, settings)
    config = policy.config
    cameras = [camera_name(key) for key in config.image_features]
    image_size = next(iter(config.image_features.values())).shape[-1]
    suite, _ = parse_suite_spec(f"metaworld:{task}")
    torch.manual_seed(seed)
    records = []
    for episode in range(episodes):
        env = suite.make_env(
            task, seed_split=seed_split, instruction_split="heldout", render_size=image_size, cameras=cameras
        )
        obs, _ = env.reset(seed=seed + episode)
        policy.reset()
        goal = env.privileged_state[-3:].copy()  # (3,) Meta-World's goal, the last entries of its state
        # The other marker takes object slot 2 in a goal-choice scene (MetaWorldTask.goal_choice).
        other_goal = obs[POSES][OTHER_MARKER_SLOT, :3].copy() if env.spec_task.goal_choice else None
        start, tool_path, success, done = obs[POSES][TOOL_SLOT, :3].copy(), [], False, False
        while not done:
            batch = policy_batch(obs, env.task_description, preprocessor)
            with torch.inference_mode():
                action = postprocessor(policy.select_action(batch))[0].numpy()
            obs, _, terminated, truncated, info = env.step(action)
            success |= bool(info.get("is_success", False))
            done = terminated or truncated
            tool_path.append(obs[POSES][TOOL_SLOT, :3].copy())
        env.close()
        path = np.stack(tool_path)  # (T, 3)
        offsets = path - goal  # (T, 3) tool centre minus goal
        distances = np.linalg.norm(offsets, axis=1)  # (T,)
        closest = int(distances.argmin())
        record = {
            "scene_seed": seed + episode,
            "goal": rounded(goal),
            "tool_start": rounded(start),
            "tool_final": rounded(path[-1]),
            "closest_m": round(float(distances[closest]), 3),
            "closest_xy_m": round(float(np.linalg.norm(offsets[closest, :2])), 3),
            "closest_dz_m": round(float(offsets[closest, 2]), 3),
            "final_m": round(float(distances[-1]), 3),
            "steps": len(path),
            "success": success,
        }
        if other_goal is not None:
            record["other_goal"] = rounded(other_goal)
            record["closest_other_m"] = round(float(np.linalg.norm(path - other_goal, axis=1).min()), 3)
        records.append(record)
        print(json.dumps(records[-1]))
    return records


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--policy-path", required=True, help="checkpoint directory (pretrained_model)")
    parser.add_argument("--task", default="reach", help="a Meta-World task of the suite with a goal")
    parser.add_argument("--episodes", type=int, default=6)
    parser.add_argument("--seed-split", default="validation", choices=["validation", "eval"])
    parser.add_argument("--seed", type=int, default=1000, help="first scene (lerobot-eval's default 1000)")
    parser.add_argument(
        "--set", action="append", default=[], metavar="FIELD=VALUE", help="change a config field (repeatable)"
    )
    parser.add_argument("--out", type=Path, default=None, help="also write the records here (JSON)")
    args = parser.parse_args()
    try:
        settings = config_settings(args.set)
    except ValueError as error:
        parser.error(str(error))
    records = rollouts(args.policy_path, args.task, args.episodes, args.seed_split, args.seed, settings)
    if args.out:
        write_json_atomically(
            args.out,
            {"policy": args.policy_path, "task": args.task, "settings": args.set, "episodes": records},
        )


if __name__ == "__main__":
    main()
