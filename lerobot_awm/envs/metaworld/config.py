"""`--env.type=awm_metaworld`: the Meta-World language suite as a LeRobot env type."""

from __future__ import annotations

from dataclasses import dataclass

from lerobot.envs.configs import EnvConfig

from lerobot_awm.envs.config import AwmSuiteConfig
from lerobot_awm.envs.metaworld.tasks import SUITE


@EnvConfig.register_subclass("awm_metaworld")
@dataclass
class AwmMetaWorldEnv(AwmSuiteConfig):
    """`task`: a task (`push`), a suite (`mt10`, `mt12`/`all`, `easy3`, `contrast6`) or a comma-separated mix.

    Evaluation always draws scenes from the eval seed range, disjoint from the recorder's.
    """

    suite = SUITE

    task: str = "easy3"  # a task, a suite (mt10, mt12/all, easy3, contrast6) or a comma-separated mix
    fps: int = SUITE.fps  # Meta-World's control rate; fixed
    episode_length: int = SUITE.default_episode_length  # steps before an episode is truncated, at most 5000
    cameras: str = SUITE.cameras[0]  # comma-separated: "front" and/or "top"
    novel_appearance: bool = False  # flat object and table colours never used in training
    novel_objects: bool = False  # pucks of shapes, sizes and colours never used in training

    @property
    def gym_kwargs(self) -> dict:
        return {**super().gym_kwargs, "novel_objects": self.novel_objects}
