"""The base of the `awm_*` env types: shared fields, checks, features and vector-env building.

Pure Python on purpose: the env types are registered when the package is imported, and that must not import
a simulator; `create_envs` imports the suite's env module when lerobot-eval builds its envs.

A bad `--env.*` value ends lerobot-eval (and lerobot-train) with our one-line message and exit code 1, as a
bad `--policy.*` value ends lerobot-train. LeRobot's parser prints a draccus DecodingError as `error: ...` and
exits 1, but lets any other error escape as a traceback, and draccus turns a ValueError raised while it
builds a config into a ParsingError ("Couldn't instantiate class ...") without the message. lerobot-train's
`policy` and `env` fields are Optional, and draccus's union decoder re-raises every error as a DecodingError;
lerobot-eval's `env` is not. So while draccus builds an env config, its checks raise the DecodingError
themselves (draccus passes it on untouched); built in Python, the config raises the ValueError as before.
(draccus forbids a custom decoder on a choice type such as an env config, which would be the usual hook.)
"""

from __future__ import annotations

import functools
import inspect
import uuid
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, ClassVar

from draccus.parsers.decoding import decode_dataclass
from draccus.utils import DecodingError
from lerobot.configs import FeatureType, PolicyFeature
from lerobot.envs.configs import EnvConfig, _make_vec_env_cls
from lerobot.utils.constants import ACTION

from lerobot_awm.envs.suites import (
    DEFAULT_RENDER_SIZE,
    EVALUATION_SEED_SPLITS,
    Suite,
    check_episode_length,
    check_instruction_split,
    check_render_size,
)


def _decoded_by_draccus() -> bool:
    """Whether draccus is building the config being checked (from CLI arguments or a config file): its
    `decode_dataclass` is on the call stack."""
    frame = inspect.currentframe()
    while frame is not None:
        if frame.f_code is decode_dataclass.__code__:
            return True
        frame = frame.f_back
    return False


# kw_only: `episode_length` and `cameras` have no default here, each suite's subclass gives its own. Not
# registered: draccus offers only the subclasses as `--env.type` choices.
@dataclass(kw_only=True)
class AwmSuiteConfig(EnvConfig):
    """Evaluation draws scenes from the test (`eval`) or `validation` seed range, both disjoint from the
    recorder's."""

    suite: ClassVar[Suite]

    episode_length: int  # steps before an episode is truncated, at most 5000
    render_size: int = DEFAULT_RENDER_SIZE  # image side in pixels, in [32, 512]
    cameras: str  # comma-separated camera names
    instruction_split: str = "train"  # "heldout": phrasings never recorded into training data
    novel_appearance: bool = False  # flat colours never used in training
    seed_split: str = "eval"  # scenes: "eval" (test, for reported results) or "validation" (for tuning)
    # Append one JSON line per finished episode (task, scene seed, success, did_other_task) to this file;
    # `python -m lerobot_awm.envs.outcomes FILE` summarises it per task
    outcomes_file: str | None = None

    def __post_init__(self) -> None:
        try:
            self._check_arguments()
        except ValueError as error:
            if _decoded_by_draccus():
                raise DecodingError((), f"{type(self).__name__}: {error}") from None
            raise
        suite = self.suite
        self.features.setdefault(ACTION, PolicyFeature(type=FeatureType.ACTION, shape=(suite.action_dim,)))
        self.features_map.setdefault(ACTION, ACTION)
        layout = suite.observation_layout(suite.parse_cameras(self.cameras), self.render_size)
        for env_key, (policy_key, shape) in layout.items():
            kind = FeatureType.VISUAL if env_key.startswith("pixels/") else FeatureType.STATE
            self.features[env_key] = PolicyFeature(type=kind, shape=shape)
            self.features_map[env_key] = policy_key

    def _check_arguments(self) -> None:
        suite = self.suite
        suite.resolve_tasks(self.task)
        if self.fps != suite.fps:
            raise ValueError(f"fps: {suite.label} runs at {suite.fps} Hz, got {self.fps}")
        check_episode_length(self.episode_length)
        check_render_size(self.render_size)
        check_instruction_split(self.instruction_split)
        if self.seed_split not in EVALUATION_SEED_SPLITS:
            raise ValueError(f"seed_split: expected one of {EVALUATION_SEED_SPLITS}, got {self.seed_split!r}")
        suite.parse_cameras(self.cameras)

    @property
    def gym_kwargs(self) -> dict:
        return {
            "seed_split": self.seed_split,
            "instruction_split": self.instruction_split,
            "render_size": self.render_size,
            "cameras": self.cameras,
            "episode_length": self.episode_length,
            "novel_appearance": self.novel_appearance,
            "outcomes_file": self.outcomes_file,
        }

    def create_envs(self, n_envs: int, use_async_envs: bool = False) -> dict[str, dict[int, Any]]:
        """Called once per evaluation (lerobot-eval, and each evaluation inside lerobot-train): its envs share
        one evaluation id in the outcomes file."""
        return make_vector_envs(
            env_class=self.suite.env_class(),
            tasks=self.suite.resolve_tasks(self.task),
            n_envs=n_envs,
            gym_kwargs={**self.gym_kwargs, "evaluation_id": uuid.uuid4().hex},
            use_async_envs=use_async_envs,
        )


def make_vector_envs(
    *,
    env_class: Callable[..., Any],
    tasks: list[str],
    n_envs: int,
    gym_kwargs: dict[str, Any],
    use_async_envs: bool,
) -> dict[str, dict[int, Any]]:
    """{task name: {0: vector env of n_envs}}: one group per task, so lerobot-eval reports each task's success
    under its name in `per_group` and `per_task`, and the overall success across tasks in `overall`."""
    import gymnasium as gym
    from lerobot.envs.utils import _LazyAsyncVectorEnv, freeze_after_episode_end

    if isinstance(n_envs, bool) or not isinstance(n_envs, int) or n_envs <= 0:
        raise ValueError(f"n_envs: expected a positive int, got {n_envs!r}")
    vector_env_cls = _make_vec_env_cls(use_async_envs, n_envs)
    out: dict[str, dict[int, Any]] = {}
    spaces = None  # (observation space, action space, metadata): the same for every task of a suite
    for task in tasks:
        make_one = functools.partial(env_class, task, **gym_kwargs)
        if vector_env_cls is gym.vector.AsyncVectorEnv:
            # Started on first use, one task's workers at a time; wraps each env in freeze_after_episode_end.
            vec = _LazyAsyncVectorEnv([make_one] * n_envs, *(spaces or (None, None, None)))
            spaces = spaces or (vec.observation_space, vec.action_space, vec.metadata)
        else:
            vec = vector_env_cls([freeze_after_episode_end(make_one)] * n_envs)
        out[task] = {0: vec}
    return out
