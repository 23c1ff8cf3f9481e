"""The small interface a simulator suite implements so the recorder (and benchmarks) can drive it.

A suite lives in its own module (`metaworld_suite.py`, `aloha_suite.py`) and is listed in `SUITE_MODULES`
below, so that naming a suite imports its simulator only when it is used. The module exposes one object,
`SUITE`, an instance of `Suite` (any object with these attributes works):

    SUITE.name                 str, e.g. "metaworld"; the recorder's `--suite` is `<name>` or `<name>:<tasks>`
    SUITE.fps                  int, control frequency written into the dataset
    SUITE.resolve_tasks(spec)  -> list[str]: task names for a suite/task spec ("mt10", "reach,push", "easy3");
                               raises ValueError naming the spec and the known names when it is unknown
    SUITE.make_env(task, *, seed_split="train"|"eval", instruction_split="train"|"heldout",
                   render_size=int, episode_length=int|None, novel_appearance=bool) -> gymnasium.Env
    SUITE.make_expert(env)     -> Expert bound to that env (it may read the env's privileged simulator state)
    SUITE.robot_type           optional str stored in the dataset's metadata

The env returned by `make_env` follows LeRobot's observation convention, which is also what
`lerobot.envs.utils.preprocess_observation` maps to policy keys:

    obs["pixels"][cam]   (H, W, 3) uint8   -> observation.images.<cam>
    obs["agent_pos"]     (D,) float32      -> observation.state
    obs[key]             float32 array     -> observation.<key>  ("objects.pose" -> observation.objects.pose,
                                              see lerobot_awm/objects.py for the per-object keys)

It also provides `env.task` (task name), `env.task_description` (the instruction phrasing drawn for the
current episode), `env._max_episode_steps`, `info["is_success"]` on every step, truncation at
`episode_length`, and `reset(seed=s)` that is deterministic in `s`. `seed_split` must map seeds into
disjoint simulator seed ranges (train for recording, eval for lerobot-eval), enforced by the env.

An Expert has two methods: `reset()` is called right after every `env.reset()`, `act()` returns the
(action_dim,) float32 action for the env's current state. The recorder adds optional Gaussian noise, clips to
the action space and records the action actually executed.

`dataset_features(env)` below derives the LeRobotDataset features from the env's observation space, and
`obs_to_frame` converts one observation into a dataset frame, so env and dataset agree key for key.
"""

from __future__ import annotations

import importlib
from typing import Any, Protocol

import numpy as np
from gymnasium import spaces
from lerobot.configs import FeatureType, PolicyFeature
from lerobot.utils.constants import ACTION, OBS_IMAGES, OBS_STATE, OBS_STR

from lerobot_awm.objects import (
    OBJECT_VOCABULARY,
    OBJECTS_CLASS_ID,
    OBJECTS_POSE,
    OBJECTS_PRESENT,
    POSE_DIM,
    box_key,
)

# Suite name -> module exposing SUITE. Imported lazily: registering env types must not import simulators.
SUITE_MODULES: dict[str, str] = {
    "metaworld": "lerobot_awm.envs.metaworld_suite",
    "aloha": "lerobot_awm.envs.aloha_suite",
}

SEED_SPLITS = ("train", "eval")
INSTRUCTION_SPLITS = ("train", "heldout")

# Limits shared by every suite. A user seed s of split x draws the scene with seed SEED_OFFSETS[x] + s,
# s in [0, SEEDS_PER_SPLIT): the recorder (train) and lerobot-eval (eval) can never see the same scene.
MAX_EPISODE_LENGTH = 5000
RENDER_SIZE_RANGE = (32, 512)
SEEDS_PER_SPLIT = 1_000_000
SEED_OFFSETS = {"train": 0, "eval": SEEDS_PER_SPLIT}


def _is_int(value: Any) -> bool:
    return not isinstance(value, bool) and isinstance(value, int | np.integer)


def sim_seed(seed: int, seed_split: str) -> int:
    """The scene seed of user seed `seed` in `seed_split` (disjoint ranges per split)."""
    if seed_split not in SEED_OFFSETS:
        raise ValueError(f"seed_split: expected one of {tuple(SEED_OFFSETS)}, got {seed_split!r}")
    if not _is_int(seed):
        raise TypeError(f"seed: expected an int, got {type(seed).__name__}")
    if not 0 <= seed < SEEDS_PER_SPLIT:
        raise ValueError(
            f"seed: must be in [0, {SEEDS_PER_SPLIT}) so that seed splits never overlap, got {seed}"
        )
    return SEED_OFFSETS[seed_split] + int(seed)


def parse_cameras(cameras: str | tuple[str, ...] | list[str], known: tuple[str, ...]) -> tuple[str, ...]:
    """Comma-separated (or listed) camera names, distinct and among the suite's `known` cameras."""
    cams = (
        tuple(c.strip() for c in cameras.split(",") if c.strip())
        if isinstance(cameras, str)
        else tuple(cameras)
    )
    if not cams or len(set(cams)) != len(cams) or any(c not in known for c in cams):
        raise ValueError(f"cameras: expected distinct names from {known} (comma-separated), got {cameras!r}")
    return cams


def check_render_size(render_size: int) -> int:
    lo, hi = RENDER_SIZE_RANGE
    if not _is_int(render_size) or not lo <= render_size <= hi:
        raise ValueError(f"render_size: expected an int in [{lo}, {hi}] (pixels), got {render_size!r}")
    return int(render_size)


def check_episode_length(episode_length: int) -> int:
    if not _is_int(episode_length) or not 1 <= episode_length <= MAX_EPISODE_LENGTH:
        raise ValueError(
            f"episode_length: expected an int in [1, {MAX_EPISODE_LENGTH}], got {episode_length!r}"
        )
    return int(episode_length)


def observation_layout(
    cameras: tuple[str, ...], render_size: int, state_dim: int, num_slots: int
) -> dict[str, tuple[str, tuple[int, ...]]]:
    """Env observation key (`pixels/<cam>` for images) -> (policy key, shape); env and EnvConfig use it."""
    layout: dict[str, tuple[str, tuple[int, ...]]] = {
        f"pixels/{cam}": (f"observation.images.{cam}", (render_size, render_size, 3)) for cam in cameras
    }
    layout["agent_pos"] = ("observation.state", (state_dim,))
    layout["objects.present"] = (OBJECTS_PRESENT, (num_slots,))
    layout["objects.class_id"] = (OBJECTS_CLASS_ID, (num_slots,))
    layout["objects.pose"] = (OBJECTS_POSE, (num_slots, POSE_DIM))
    for cam in cameras:
        layout[f"objects.box.{cam}"] = (box_key(cam), (num_slots, 4))
    return layout


def observation_space(layout: dict[str, tuple[str, tuple[int, ...]]]) -> spaces.Dict:
    """The env's gymnasium observation space for an `observation_layout`."""
    pixels, rest = {}, {}
    for env_key, (_, shape) in layout.items():
        if env_key.startswith("pixels/"):
            pixels[env_key.removeprefix("pixels/")] = spaces.Box(0, 255, shape=shape, dtype=np.uint8)
        elif env_key == "objects.class_id":
            rest[env_key] = spaces.Box(-1, len(OBJECT_VOCABULARY) - 1, shape=shape, dtype=np.float32)
        elif env_key == "objects.present" or env_key.startswith("objects.box."):
            rest[env_key] = spaces.Box(0.0, 1.0, shape=shape, dtype=np.float32)
        else:
            rest[env_key] = spaces.Box(-np.inf, np.inf, shape=shape, dtype=np.float32)
    return spaces.Dict({"pixels": spaces.Dict(pixels), **rest})


def add_layout_features(
    features: dict[str, PolicyFeature],
    features_map: dict[str, str],
    layout: dict[str, tuple[str, tuple[int, ...]]],
) -> None:
    """Fill an EnvConfig's `features` / `features_map` from an `observation_layout`, in place."""
    for env_key, (policy_key, shape) in layout.items():
        kind = FeatureType.VISUAL if env_key.startswith("pixels/") else FeatureType.STATE
        features[env_key] = PolicyFeature(type=kind, shape=shape)
        features_map[env_key] = policy_key


class Expert(Protocol):
    def reset(self) -> None: ...

    def act(self) -> np.ndarray: ...


class Suite(Protocol):
    name: str
    fps: int

    def resolve_tasks(self, spec: str) -> list[str]: ...

    def make_env(self, task: str, **kwargs: Any) -> Any: ...

    def make_expert(self, env: Any) -> Expert: ...


def get_suite(name: str) -> Suite:
    """The SUITE object of a registered suite, importing its simulator now."""
    if name not in SUITE_MODULES:
        raise ValueError(f"Unknown suite {name!r}; known suites: {sorted(SUITE_MODULES)}")
    return importlib.import_module(SUITE_MODULES[name]).SUITE


def parse_suite_spec(spec: str) -> tuple[Suite, list[str]]:
    """`metaworld:easy3` -> (metaworld SUITE, its tasks); a bare `metaworld` means its default suite."""
    name, _, tasks = spec.partition(":")
    suite = get_suite(name.strip())
    return suite, suite.resolve_tasks(tasks.strip() or "all")


def policy_key(env_key: str) -> str:
    """Policy/dataset key of a top-level env observation key (LeRobot's preprocess_observation mapping)."""
    if env_key == "agent_pos":
        return OBS_STATE
    return f"{OBS_STR}.{env_key}"


def dataset_features(observation_space: Any, action_space: Any, use_videos: bool = False) -> dict[str, dict]:
    """LeRobotDataset features for an env, derived from its gymnasium spaces so both always agree."""
    features: dict[str, dict] = {}
    for key, space in observation_space.spaces.items():
        if key == "pixels":
            for cam, cam_space in space.spaces.items():
                features[f"{OBS_IMAGES}.{cam}"] = {
                    "dtype": "video" if use_videos else "image",
                    "shape": tuple(cam_space.shape),
                    "names": ["height", "width", "channels"],
                }
        else:
            features[policy_key(key)] = {"dtype": "float32", "shape": tuple(space.shape), "names": None}
    features[ACTION] = {"dtype": "float32", "shape": tuple(action_space.shape), "names": None}
    return features


def obs_to_frame(obs: dict[str, Any]) -> dict[str, np.ndarray]:
    """One env observation -> the observation part of a dataset frame (keys as in `dataset_features`)."""
    frame: dict[str, np.ndarray] = {}
    for key, value in obs.items():
        if key == "pixels":
            for cam, img in value.items():
                frame[f"{OBS_IMAGES}.{cam}"] = img
        else:
            frame[policy_key(key)] = np.asarray(value, dtype=np.float32)
    return frame
