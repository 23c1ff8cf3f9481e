"""Meta-World's own scripted policies as the suite's experts."""

from __future__ import annotations

import warnings

import metaworld.policies
import numpy as np

from lerobot_awm.envs.env import SuiteExpert
from lerobot_awm.envs.metaworld.env import MetaWorldEnv


class MetaWorldExpert(SuiteExpert):
    """Meta-World's scripted policy for the env's task, reading the env's privileged state."""

    env_class = MetaWorldEnv

    def __init__(self, env) -> None:
        super().__init__(env)
        self._policy = getattr(metaworld.policies, self.env.spec_task.expert)()

    def reset(self) -> None:
        """Nothing to plan: Meta-World's experts are stateless."""

    def act(self) -> np.ndarray:
        with warnings.catch_warnings():
            # Meta-World's experts warn whenever their gain saturates the action; it is clipped here anyway.
            warnings.filterwarnings("ignore", message=r"Constant\(s\) may be too high")
            action = self._policy.get_action(self.env.privileged_state)
        return np.clip(action, -1.0, 1.0).astype(np.float32)  # (4,)
