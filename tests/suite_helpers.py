"""Shared by the suite tests: one scripted-expert episode of a Meta-World env, bare or as lerobot-eval's
vector env."""

from lerobot.envs.factory import make_env
from lerobot.envs.utils import NEW_ROLLOUT_OPTION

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


def vector_expert_episode(cfg, task: str, max_steps: int = 150) -> tuple[bool, dict]:
    """One expert episode in the vector env lerobot-eval builds from `cfg` for `task`: (terminated, the last
    step's `final_info`, batched as lerobot-eval reads it)."""
    vec = make_env(cfg, n_envs=1, use_async_envs=False)[task][0]
    try:
        vec.reset(seed=[0], options={NEW_ROLLOUT_OPTION: True})
        expert = MetaWorldExpert(vec.envs[0])
        for _ in range(max_steps):
            _, _, terminated, truncated, info = vec.step(expert.act()[None])
            if terminated[0] or truncated[0]:
                break
        return bool(terminated[0]), info["final_info"]
    finally:
        vec.close()
