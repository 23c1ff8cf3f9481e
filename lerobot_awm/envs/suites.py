"""What a simulator suite is, in pure Python: tasks, phrasings, cameras, limits, and the registry of suites.

Each suite (`metaworld/`, `aloha/`) has the same files: `tasks.json` (its tasks, phrasings and task sets,
as data), `tasks.py` (its `Suite` subclass, instance `SUITE`, and the task records it builds from
`tasks.json` with `load_tasks`), `config.py` (the registered `--env.type`), `env.py` and `expert.py`
(simulator code, imported only when an env or expert is built). Registering the env types imports this
module and the suites' `tasks.py` and `config.py`, never a simulator.

The recorder (and the benchmarks) drive a suite through `SUITE.resolve_tasks(spec)`, `SUITE.make_env(task,
**kwargs)` and `SUITE.make_expert(env)`; any object with those and `name`, `fps` works. Envs follow LeRobot's
observation convention, which `lerobot.envs.utils.preprocess_observation` maps to policy keys (see
`env.SuiteEnv`), give `env.task_description` (the phrasing drawn for the episode), `info["is_success"]` on
every step, and are deterministic in `reset(seed=s)`. A user seed `s` of split `x` draws the scene with seed
`SEED_OFFSETS[x] + s`: the recorder (train), the scenes settings are chosen on (validation) and the
scenes results are reported on (eval, lerobot-eval's default) never share a scene.
"""

from __future__ import annotations

import abc
import importlib
import json
import os
import sys
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from lerobot_awm.policy.objects import (
    OBJECT_VOCABULARY,
    OBJECTS_CLASS_ID,
    OBJECTS_POSE,
    OBJECTS_PRESENT,
    POSE_DIM,
    box_key,
)

INSTRUCTION_SPLITS = ("train", "heldout")
SEEDS_PER_SPLIT = 1_000_000
SEED_OFFSETS = {"train": 0, "eval": SEEDS_PER_SPLIT, "validation": 2 * SEEDS_PER_SPLIT}
EVALUATION_SEED_SPLITS = ("eval", "validation")  # test scenes (reported) and validation scenes (tuning)
MAX_EPISODE_LENGTH = 5000
RENDER_SIZE_RANGE = (32, 512)
DEFAULT_RENDER_SIZE = 128

# Suite name -> module exposing its SUITE.
SUITE_MODULES: dict[str, str] = {
    "metaworld": "lerobot_awm.envs.metaworld.tasks",
    "aloha": "lerobot_awm.envs.aloha.tasks",
}

Layout = dict[str, tuple[str, tuple[int, ...]]]  # env observation key -> (policy key, shape)


def _is_int(value: Any) -> bool:
    return not isinstance(value, bool) and isinstance(value, int | np.integer)


def check_seed_split(seed_split: str) -> str:
    if seed_split not in SEED_OFFSETS:
        raise ValueError(f"seed_split: expected one of {tuple(SEED_OFFSETS)}, got {seed_split!r}")
    return seed_split


def sim_seed(seed: int, seed_split: str) -> int:
    """The scene seed of user seed `seed` in `seed_split` (disjoint ranges per split)."""
    check_seed_split(seed_split)
    if not _is_int(seed):
        raise TypeError(f"seed: expected an int, got {type(seed).__name__}")
    if not 0 <= seed < SEEDS_PER_SPLIT:
        raise ValueError(
            f"seed: must be in [0, {SEEDS_PER_SPLIT}) so that seed splits never overlap, got {seed}"
        )
    return SEED_OFFSETS[seed_split] + int(seed)


def check_instruction_split(split: str) -> str:
    if split not in INSTRUCTION_SPLITS:
        raise ValueError(f"instruction_split: expected one of {INSTRUCTION_SPLITS}, got {split!r}")
    return split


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


def use_headless_gl_by_default() -> None:
    """MuJoCo picks its GL backend when first imported, and with no display its default (GLFW) fails inside
    lerobot-eval ("gladLoadGL error"): headless Linux gets EGL unless the user chose a backend. Run before a
    simulator module is imported, not on package import, so that importing the policy changes nothing."""
    if sys.platform.startswith("linux") and not os.environ.get("DISPLAY"):
        os.environ.setdefault("MUJOCO_GL", "egl")


def _import(path: str) -> Any:
    """The object `module:name` names, importing its (simulator) module now."""
    use_headless_gl_by_default()
    module, _, name = path.partition(":")
    return getattr(importlib.import_module(module), name)


@dataclass(frozen=True, kw_only=True)
class SuiteTask(abc.ABC):
    """A task of any suite: its name and instruction phrasings in two disjoint splits."""

    name: str
    train_instructions: tuple[str, ...]
    heldout_instructions: tuple[str, ...]  # never written into training data

    def instructions(self, split: str) -> tuple[str, ...]:
        check_instruction_split(split)
        return self.train_instructions if split == "train" else self.heldout_instructions

    @abc.abstractmethod
    def slot_names(self) -> tuple[str | None, ...]:
        """(K,) OBJECT_VOCABULARY name of every object slot, None for the slots this task leaves empty."""

    def slot_classes(self) -> np.ndarray:
        """(K,) float32 class id of every slot, -1 where empty (constant over a task's episodes)."""
        names = self.slot_names()
        return np.array([OBJECT_VOCABULARY.index(n) if n else -1 for n in names], dtype=np.float32)


def load_tasks[Task: SuiteTask](
    path: Path, make_task: Callable[..., Task]
) -> tuple[dict[str, Task], dict[str, tuple[str, ...]]]:
    """A suite's `tasks.json` -> (tasks by name, task sets by name).

    The file holds `{"tasks": {name: {<the suite's fields>, "train": [...], "heldout": [...]}}, "suites":
    {task set: [task, ...]}}`; `make_task(entry, name=, train_instructions=, heldout_instructions=)` builds
    one task from its entry. Checked here, on import: a phrasing in both splits would put held-out text into
    training data, and a misspelt task in a task set would otherwise fail only when someone runs that set.
    """
    raw = json.loads(path.read_text())
    tasks: dict[str, Task] = {}
    for name, entry in raw["tasks"].items():
        train, heldout = tuple(entry["train"]), tuple(entry["heldout"])
        if shared := sorted(set(train) & set(heldout)):
            raise ValueError(f"{path}: task {name!r} has phrasings in both splits: {shared}")
        tasks[name] = make_task(entry, name=name, train_instructions=train, heldout_instructions=heldout)
    task_sets = {name: tuple(members) for name, members in raw["suites"].items()}
    for name, members in task_sets.items():
        if unknown := [m for m in members if m not in tasks]:
            raise ValueError(f"{path}: task set {name!r} names unknown tasks {unknown}")
    return tasks, task_sets


class Suite:
    """One simulator suite as its env type, its envs and the recorder see it. A subclass sets the attributes;
    `env_class_path` and `expert_class_path` ("module:Class") are imported only when one is built."""

    name: str  # the recorder's `--suite <name>[:<tasks>]`
    label: str  # the simulator's name in messages
    fps: int  # control rate, written into recorded datasets
    robot_type: str  # stored in recorded datasets' metadata
    action_dim: int
    action_doc: str  # what the action's values mean, for error messages
    state_dim: int
    num_slots: int  # object slots K, the same for every task so that datasets of all tasks share shapes
    cameras: tuple[str, ...]  # the first is the default
    default_episode_length: int
    tasks: Mapping[str, SuiteTask]
    task_sets: Mapping[str, tuple[str, ...]]  # named lists of tasks, e.g. "all"
    env_class_path: str
    expert_class_path: str

    def canonical_task(self, name: str) -> str:
        """The task name that `name` spells."""
        return name.strip()

    def resolve_tasks(self, spec: str | None) -> list[str]:
        """`a`, `a,b` or a task set, mixed freely -> task names in order, without repeats."""
        if spec is None or not str(spec).strip():
            raise ValueError(
                f"task: give a {self.label} task, a task set or a comma-separated list; got {spec!r}"
            )
        out: list[str] = []
        for item in (s.strip() for s in str(spec).split(",") if s.strip()):
            if item in self.task_sets:
                names: Sequence[str] = self.task_sets[item]
            elif self.canonical_task(item) in self.tasks:
                names = [self.canonical_task(item)]
            else:
                raise ValueError(
                    f"task: unknown {self.label} task or task set {item!r} in {spec!r}; "
                    f"task sets: {sorted(self.task_sets)}; tasks: {sorted(self.tasks)}"
                )
            out += [n for n in names if n not in out]
        return out

    def get_task(self, name: str) -> SuiteTask:
        """The one task an env runs; a task set is an error (the env type builds one env group per task)."""
        key = self.canonical_task(name)
        if key in self.tasks:
            return self.tasks[key]
        self.resolve_tasks(name)  # raises the error naming the known tasks
        raise ValueError(
            f"task: {name!r} names several {self.label} tasks; an env runs one of {sorted(self.tasks)}"
        )

    def parse_cameras(self, cameras: str | Sequence[str]) -> tuple[str, ...]:
        """Comma-separated (or listed) camera names, distinct and among the suite's cameras."""
        if isinstance(cameras, str):
            names = tuple(c.strip() for c in cameras.split(",") if c.strip())
        else:
            names = tuple(cameras)
        if not names or len(set(names)) != len(names) or any(c not in self.cameras for c in names):
            raise ValueError(
                f"cameras: expected distinct names from {self.cameras} (comma-separated), got {cameras!r}"
            )
        return names

    def observation_layout(self, cameras: tuple[str, ...], render_size: int) -> Layout:
        """Env observation key (`pixels/<cam>` for images) -> (policy key, shape), for env and EnvConfig."""
        layout: Layout = {
            f"pixels/{cam}": (f"observation.images.{cam}", (render_size, render_size, 3)) for cam in cameras
        }
        layout["agent_pos"] = ("observation.state", (self.state_dim,))
        layout["objects.present"] = (OBJECTS_PRESENT, (self.num_slots,))
        layout["objects.class_id"] = (OBJECTS_CLASS_ID, (self.num_slots,))
        layout["objects.pose"] = (OBJECTS_POSE, (self.num_slots, POSE_DIM))
        for cam in cameras:
            layout[f"objects.box.{cam}"] = (box_key(cam), (self.num_slots, 4))
        return layout

    def env_class(self) -> type:
        return _import(self.env_class_path)

    def make_env(self, task: str, **kwargs: Any) -> Any:
        """An env of one task; kwargs as `env.SuiteEnv` takes them (seed_split, render_size, cameras, ...)."""
        return self.env_class()(task, **kwargs)

    def make_expert(self, env: Any) -> Any:
        """The scripted expert bound to `env` (it may read the env's privileged simulator state)."""
        return _import(self.expert_class_path)(env)


def get_suite(name: str) -> Suite:
    """The SUITE object of a registered suite."""
    if name not in SUITE_MODULES:
        raise ValueError(f"Unknown suite {name!r}; known suites: {sorted(SUITE_MODULES)}")
    return importlib.import_module(SUITE_MODULES[name]).SUITE


def parse_suite_spec(spec: str) -> tuple[Suite, list[str]]:
    """`metaworld:easy3` -> (metaworld SUITE, its tasks); a bare `metaworld` means all its tasks."""
    name, _, tasks = spec.partition(":")
    suite = get_suite(name.strip())
    return suite, suite.resolve_tasks(tasks.strip() or "all")
