"""`--env.type=awm_metaworld`: the Meta-World language suite as a LeRobot env type.

Registered when the package is imported; Meta-World and MuJoCo are imported only in `create_envs`.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from lerobot.configs import FeatureType, PolicyFeature
from lerobot.envs.configs import EnvConfig, _make_vec_env_cls
from lerobot.utils.constants import ACTION

from lerobot_awm.envs.metaworld_tasks import (
    ACTION_DIM,
    DEFAULT_CAMERAS,
    DEFAULT_EPISODE_LENGTH,
    DEFAULT_RENDER_SIZE,
    FPS,
    INSTRUCTION_SPLITS,
    check_episode_length,
    check_render_size,
    observation_layout,
    parse_cameras,
    resolve_tasks,
)
from lerobot_awm.envs.suites import add_layout_features


@EnvConfig.register_subclass("awm_metaworld")
@dataclass
class AwmMetaWorldEnv(EnvConfig):
    """`task`: a task (`push`), a suite (`mt10`, `mt12`/`all`, `easy3`, `contrast6`) or a comma-separated mix.

    Evaluation always draws scenes from the eval seed range, disjoint from the recorder's.
    """

    task: str = "easy3"
    fps: int = FPS
    episode_length: int = DEFAULT_EPISODE_LENGTH
    render_size: int = DEFAULT_RENDER_SIZE
    cameras: str = DEFAULT_CAMERAS  # comma-separated: "front" and/or "top"
    instruction_split: str = "train"  # "heldout": phrasings never recorded into training data
    novel_appearance: bool = False  # flat object and table colours never used in training
    features: dict[str, PolicyFeature] = field(
        default_factory=lambda: {ACTION: PolicyFeature(type=FeatureType.ACTION, shape=(ACTION_DIM,))}
    )
    features_map: dict[str, str] = field(default_factory=lambda: {ACTION: ACTION})

    def __post_init__(self):
        resolve_tasks(self.task)
        if self.fps != FPS:
            raise ValueError(f"fps: Meta-World runs at {FPS} Hz, got {self.fps}")
        check_episode_length(self.episode_length)
        check_render_size(self.render_size)
        if self.instruction_split not in INSTRUCTION_SPLITS:
            raise ValueError(
                f"instruction_split: expected one of {INSTRUCTION_SPLITS}, got {self.instruction_split!r}"
            )
        add_layout_features(
            self.features,
            self.features_map,
            observation_layout(parse_cameras(self.cameras), self.render_size),
        )

    @property
    def gym_kwargs(self) -> dict:
        return {
            "seed_split": "eval",
            "instruction_split": self.instruction_split,
            "render_size": self.render_size,
            "cameras": self.cameras,
            "episode_length": self.episode_length,
            "novel_appearance": self.novel_appearance,
        }

    def create_envs(self, n_envs: int, use_async_envs: bool = False):
        from lerobot_awm.envs.metaworld_suite import create_metaworld_lang_envs

        env_cls = _make_vec_env_cls(use_async_envs, n_envs)
        return create_metaworld_lang_envs(self.task, n_envs, self.gym_kwargs, env_cls)
