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
from lerobot.utils.constants import ACTION, OBS_IMAGES, OBS_STATE, OBS_STR

# Suite name -> module exposing SUITE. Imported lazily: registering env types must not import simulators.
SUITE_MODULES: dict[str, str] = {
    "metaworld": "lerobot_awm.envs.metaworld_suite",
    "aloha": "lerobot_awm.envs.aloha_suite",
}

SEED_SPLITS = ("train", "eval")
INSTRUCTION_SPLITS = ("train", "heldout")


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
