"""Where a policy's hand ends up against the goal, in closed-loop reach episodes.

    python benchmarks/goal_rollouts.py --policy-path CKPT/pretrained_model --episodes 6 \
        [--task reach] [--seed-split validation] [--out rollouts.json]

For each episode (scenes `seed`, `seed + 1`, ...: lerobot-eval's scenes of that split) it prints the goal
(from the simulator's privileged state, which the policy never sees), the hand's start and final position, its
closest approach to the goal and the success flag. A policy that reads the goal from the image ends near it;
one that does not ends near the demonstrations' average goal, whatever the scene's. Works with any LeRobot
policy checkpoint trained on the suite (`lerobot.policies.factory`), rendering the cameras it was trained on.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import torch
from lerobot.configs.policies import PreTrainedConfig
from lerobot.policies.factory import get_policy_class, make_pre_post_processors

from lerobot_awm.envs.suites import parse_suite_spec
from lerobot_awm.policy.configuration_awm_vla import camera_name
from lerobot_awm.tools.explain import policy_batch
from lerobot_awm.utils.files import write_json_atomically


def rounded(position: np.ndarray) -> list[float]:
    return [round(float(value), 3) for value in position]


def rollouts(policy_path: str, task: str, episodes: int, seed_split: str, seed: int) -> list[dict]:
    config = PreTrainedConfig.from_pretrained(policy_path)
    config.device = "cpu"
    policy = get_policy_class(config.type).from_pretrained(policy_path, config=config)
    preprocessor, postprocessor = make_pre_post_processors(config, pretrained_path=policy_path)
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
        start, distances, success, done = obs["agent_pos"][:3].copy(), [], False, False
        while not done:
            batch = policy_batch(obs, env.task_description, preprocessor)
            with torch.inference_mode():
                action = postprocessor(policy.select_action(batch))[0].numpy()
            obs, _, terminated, truncated, info = env.step(action)
            success |= bool(info.get("is_success", False))
            done = terminated or truncated
            distances.append(float(np.linalg.norm(obs["agent_pos"][:3] - goal)))
        env.close()
        records.append(
            {
                "scene_seed": seed + episode,
                "goal": rounded(goal),
                "hand_start": rounded(start),
                "hand_final": rounded(obs["agent_pos"][:3]),
                "closest_m": round(min(distances), 3),
                "final_m": round(distances[-1], 3),
                "steps": len(distances),
                "success": success,
            }
        )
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
    parser.add_argument("--out", type=Path, default=None, help="also write the records here (JSON)")
    args = parser.parse_args()
    records = rollouts(args.policy_path, args.task, args.episodes, args.seed_split, args.seed)
    if args.out:
        write_json_atomically(args.out, {"policy": args.policy_path, "task": args.task, "episodes": records})


if __name__ == "__main__":
    main()
