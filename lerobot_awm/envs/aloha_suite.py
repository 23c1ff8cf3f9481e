"""ALOHA bimanual suite (the humanoid stand-in): gym-aloha's transfer-cube and insertion scenes.

Pure Python on purpose: this module is imported with the package, to register `--env.type=awm_aloha` and to
expose `SUITE` to the recorder (see `suites.py`), and that must not import MuJoCo or gym-aloha. The simulation
is in `aloha_env.py`, the scripted expert in `aloha_expert.py`; both load only when an env is built.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field
from typing import Any

import gymnasium as gym
import numpy as np
from lerobot.configs import FeatureType, PolicyFeature
from lerobot.envs.configs import EnvConfig, _make_vec_env_cls
from lerobot.utils.constants import ACTION

from lerobot_awm.envs import suites
from lerobot_awm.envs.suites import (  # noqa: F401  (re-exported: this suite's modules import them from here)
    MAX_EPISODE_LENGTH,
    RENDER_SIZE_RANGE,
    SEED_OFFSETS,
    SEEDS_PER_SPLIT,
    add_layout_features,
    check_episode_length,
    check_render_size,
    sim_seed,
)
from lerobot_awm.objects import (
    OBJECT_VOCABULARY,
)

FPS = 50  # gym-aloha's control rate (DT = 0.02 s)
ACTION_DIM = 14  # per arm (left, then right): 6 absolute joint angles + gripper opening (0 closed, 1 open)
STATE_DIM = 14  # the same layout, measured: LeRobot's aloha `agent_pos`
JOINT_NAMES: tuple[str, ...] = tuple(
    f"{side}_{joint}"
    for side in ("left", "right")
    for joint in ("waist", "shoulder", "elbow", "forearm_roll", "wrist_angle", "wrist_rotate", "gripper")
)
# "overhead" is this suite's camera (both grippers, the objects and the hand-over point in view); the others
# are gym-aloha's own. Its "top" sees the whole table from 0.8 m: the cube is 3 px wide at 96 px there.
CAMERAS: tuple[str, ...] = ("overhead", "top", "angle", "front_close", "left_wrist", "right_wrist")
DEFAULT_CAMERAS = "overhead"
DEFAULT_RENDER_SIZE = 128
DEFAULT_EPISODE_LENGTH = 400  # LeRobot's aloha default; the experts finish within about 160 (cube) steps
INSTRUCTION_SPLITS = ("train", "heldout")


@dataclass(frozen=True)
class AlohaTask:
    name: str
    objects: tuple[str, ...]  # object slot names in slot order, each in OBJECT_VOCABULARY
    train_instructions: tuple[str, ...]
    heldout_instructions: tuple[str, ...]  # never written into training data

    def instructions(self, split: str) -> tuple[str, ...]:
        if split not in INSTRUCTION_SPLITS:
            raise ValueError(f"instruction_split: expected one of {INSTRUCTION_SPLITS}, got {split!r}")
        return self.train_instructions if split == "train" else self.heldout_instructions

    def slot_classes(self) -> np.ndarray:
        """(K,) class id of every slot, -1 for the slots this task leaves empty."""
        ids = [OBJECT_VOCABULARY.index(name) for name in self.objects]
        return np.array(ids + [-1] * (NUM_SLOTS - len(ids)), dtype=np.float32)


TASKS: dict[str, AlohaTask] = {
    "transfer_cube": AlohaTask(
        name="transfer_cube",
        objects=("left gripper", "right gripper", "cube"),
        train_instructions=(
            "transfer the red cube from the right gripper to the left gripper",
            "pick up the cube with the right arm and hand it to the left arm",
            "use the right hand to grab the red block and pass it to the left hand",
            "hand the red cube over from the right arm to the left arm",
            "lift the cube with the right gripper and give it to the left gripper",
            "grasp the red cube on the right and transfer it into the left hand",
        ),
        heldout_instructions=(
            "have the right arm pick up the red box and pass it across to the left arm",
            "move the little red cube from the right hand into the left hand",
            "the right gripper should fetch the cube and hand it off to the left gripper",
            "pass the red block between the arms, from right to left",
        ),
    ),
    "insertion": AlohaTask(
        name="insertion",
        objects=("left gripper", "right gripper", "peg", "socket"),
        train_instructions=(
            "insert the red peg into the blue socket",
            "pick up the peg and the socket and put the peg inside the socket",
            "grab the socket with the left arm and the peg with the right arm, then insert the peg",
            "lift the blue socket and the red peg and slide the peg into the socket",
            "put the red peg into the blue socket using both arms",
            "push the peg into the socket while holding both in the air",
        ),
        heldout_instructions=(
            "holding the socket in the left hand, slide the peg into it with the right hand",
            "fit the red stick into the blue tube using both grippers",
            "raise both parts off the table and plug the peg into the socket",
            "bring the peg and the socket together so that the peg goes in",
        ),
    ),
}
# One slot count for the whole suite, so that datasets of both tasks have the same shapes.
NUM_SLOTS = max(len(t.objects) for t in TASKS.values())


def resolve_tasks(spec: str | None) -> list[str]:
    """`transfer_cube`, `insertion,transfer_cube` or `all` -> task names in order, without repeats."""
    if spec is None or not str(spec).strip():
        raise ValueError(f"task: give an ALOHA task, a comma-separated list or 'all'; got {spec!r}")
    out: list[str] = []
    for item in (s.strip() for s in str(spec).split(",") if s.strip()):
        names = list(TASKS) if item == "all" else [item.removeprefix("aloha_")]
        for name in names:
            if name not in TASKS:
                raise ValueError(
                    f"task: unknown ALOHA task {item!r} in {spec!r}; tasks: {sorted(TASKS)} or 'all'"
                )
            if name not in out:
                out.append(name)
    return out


def get_task(name: str) -> AlohaTask:
    if name not in TASKS:
        raise ValueError(f"task: unknown ALOHA task {name!r}; an env runs one of {sorted(TASKS)}")
    return TASKS[name]


def parse_cameras(cameras: str | tuple[str, ...] | list[str]) -> tuple[str, ...]:
    return suites.parse_cameras(cameras, CAMERAS)


def observation_layout(cameras: tuple[str, ...], render_size: int) -> dict[str, tuple[str, tuple[int, ...]]]:
    return suites.observation_layout(cameras, render_size, STATE_DIM, NUM_SLOTS)


@EnvConfig.register_subclass("awm_aloha")
@dataclass
class AwmAlohaEnv(EnvConfig):
    """`task` is `transfer_cube`, `insertion`, `all` or a comma-separated list; actions are LeRobot aloha's
    14-d joint positions. Evaluation always draws scenes from the eval seed range, disjoint from the
    recorder's."""

    task: str = "transfer_cube"
    fps: int = FPS
    episode_length: int = DEFAULT_EPISODE_LENGTH
    render_size: int = DEFAULT_RENDER_SIZE
    cameras: str = DEFAULT_CAMERAS  # comma-separated names from CAMERAS
    instruction_split: str = "train"  # "heldout": phrasings never recorded into training data
    novel_appearance: bool = False  # table and robot in flat colours never used in training
    features: dict[str, PolicyFeature] = field(
        default_factory=lambda: {ACTION: PolicyFeature(type=FeatureType.ACTION, shape=(ACTION_DIM,))}
    )
    features_map: dict[str, str] = field(default_factory=lambda: {ACTION: ACTION})

    def __post_init__(self):
        resolve_tasks(self.task)
        if self.fps != FPS:
            raise ValueError(f"fps: gym-aloha runs at {FPS} Hz, got {self.fps}")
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
        return create_aloha_envs(
            self.task, n_envs, self.gym_kwargs, _make_vec_env_cls(use_async_envs, n_envs)
        )


def create_aloha_envs(
    task: str, n_envs: int, gym_kwargs: dict[str, Any], env_cls
) -> dict[str, dict[int, Any]]:
    """{task name: {0: vector env of n_envs}}: lerobot-eval reports each task's success under its name."""
    from lerobot.envs.utils import _LazyAsyncVectorEnv, freeze_after_episode_end

    from lerobot_awm.envs.aloha_env import AlohaSuiteEnv

    if isinstance(n_envs, bool) or not isinstance(n_envs, int) or n_envs <= 0:
        raise ValueError(f"n_envs: expected a positive int, got {n_envs!r}")
    out: dict[str, dict[int, Any]] = {}
    cached = None
    for name in resolve_tasks(task):
        make_one = functools.partial(AlohaSuiteEnv, name, **gym_kwargs)
        if env_cls is gym.vector.AsyncVectorEnv:
            lazy = _LazyAsyncVectorEnv(
                [make_one] * n_envs, *(cached or (None, None, None))
            )  # wraps in freeze
            cached = cached or (lazy.observation_space, lazy.action_space, lazy.metadata)
            out[name] = {0: lazy}
        else:
            out[name] = {0: env_cls([freeze_after_episode_end(make_one)] * n_envs)}
    return out


class AlohaSuite:
    """The recorder's view of this suite (see lerobot_awm.envs.suites)."""

    name = "aloha"
    fps = FPS
    robot_type = "aloha"

    @staticmethod
    def resolve_tasks(spec: str) -> list[str]:
        return resolve_tasks(spec)

    @staticmethod
    def make_env(task: str, **kwargs: Any):
        from lerobot_awm.envs.aloha_env import AlohaSuiteEnv

        return AlohaSuiteEnv(task, **kwargs)

    @staticmethod
    def make_expert(env):
        from lerobot_awm.envs.aloha_expert import make_expert

        return make_expert(env)


SUITE = AlohaSuite()
