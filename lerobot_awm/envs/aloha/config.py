"""`--env.type=awm_aloha`: the ALOHA bimanual suite as a LeRobot env type."""

from __future__ import annotations

from dataclasses import dataclass

from lerobot.envs.configs import EnvConfig

from lerobot_awm.envs.aloha.tasks import SUITE
from lerobot_awm.envs.config import AwmSuiteConfig


@EnvConfig.register_subclass("awm_aloha")
@dataclass
class AwmAlohaEnv(AwmSuiteConfig):
    """`task` is `transfer_cube`, `insertion`, `all` or a comma-separated list; actions are LeRobot aloha's
    14-d joint positions. Evaluation always draws scenes from the eval seed range, disjoint from the
    recorder's."""

    suite = SUITE

    task: str = "transfer_cube"  # transfer_cube, insertion, all or a comma-separated list
    fps: int = SUITE.fps  # gym-aloha's control rate; fixed
    episode_length: int = SUITE.default_episode_length  # steps before an episode is truncated, at most 5000
    # comma-separated, from overhead, top, angle, front_close, left_wrist, right_wrist
    cameras: str = SUITE.cameras[0]
    novel_appearance: bool = False  # table and robot in flat colours never used in training
