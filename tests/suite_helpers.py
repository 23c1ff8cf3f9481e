"""Shared by the suite tests: one scripted-expert episode of a Meta-World env."""

from lerobot_awm.envs.metaworld.env import MetaWorldEnv
from lerobot_awm.envs.metaworld.expert import MetaWorldExpert


def expert_episode(env: MetaWorldEnv, seed: int) -> dict:
    """Run the task's expert from `env.reset(seed=seed)` to the episode's end; its `final_info`."""
    env.reset(seed=seed)
    expert = MetaWorldExpert(env)
    expert.reset()
    while True:
        _, _, terminated, truncated, info = env.step(expert.act())
        if terminated or truncated:
            return info["final_info"]
