"""Meta-World language suite: tasks, named suites, phrasings, seed ranges and observation layout.

Pure Python on purpose: the `awm_metaworld` EnvConfig validates its arguments and declares its features from
this module when the package is imported, and that must not import Meta-World or MuJoCo.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from lerobot_awm.envs import suites
from lerobot_awm.envs.suites import (  # noqa: F401  (re-exported: this suite's modules import them from here)
    MAX_EPISODE_LENGTH,
    RENDER_SIZE_RANGE,
    SEED_OFFSETS,
    SEEDS_PER_SPLIT,
    check_episode_length,
    check_render_size,
    sim_seed,
)
from lerobot_awm.objects import (
    OBJECT_VOCABULARY,
)

FPS = 80  # Meta-World's control rate (frame_skip 5 x 2.5 ms)
STATE_DIM = 4  # hand xyz (m) + gripper opening (Meta-World's normalized finger distance)
ACTION_DIM = 4  # hand xyz delta + gripper effort, each in [-1, 1]
SLOTS: tuple[str, ...] = ("gripper", "object", "second object", "goal")
NUM_SLOTS = len(SLOTS)
CAMERAS: tuple[str, ...] = (
    "front",
    "top",
)  # "front" is upright and close; "top" looks down from the far side
DEFAULT_CAMERAS = "front"
DEFAULT_RENDER_SIZE = 128
DEFAULT_EPISODE_LENGTH = 200  # experts need 35-130 steps (peg-insert-side up to ~260)
INSTRUCTION_SPLITS = ("train", "heldout")


_SPEC_PATH = Path(__file__).with_name("metaworld_tasks.json")


@dataclass(frozen=True)
class MetaWorldTask:
    name: str
    env_name: str  # Meta-World v3 env name
    expert: str  # class name in metaworld.policies
    objects: tuple[tuple[str, str] | None, tuple[str, str] | None]  # (class, root body) of object slots 1, 2
    second_object_site: str | None  # site giving the second object's position (its body origin is off-centre)
    goal_site: str | None  # site drawn as the goal marker; None: no marker is drawn
    train_instructions: tuple[str, ...]
    heldout_instructions: tuple[str, ...]

    def instructions(self, split: str) -> tuple[str, ...]:
        if split not in INSTRUCTION_SPLITS:
            raise ValueError(f"instruction_split: expected one of {INSTRUCTION_SPLITS}, got {split!r}")
        return self.train_instructions if split == "train" else self.heldout_instructions

    def slot_classes(self) -> np.ndarray:
        """(K,) float class ids, -1 where the slot is empty (constant over a task's episodes)."""
        names = ["gripper", *(o[0] if o else None for o in self.objects), "goal"]
        return np.array([OBJECT_VOCABULARY.index(n) if n else -1 for n in names], dtype=np.float32)


def _load() -> tuple[dict[str, MetaWorldTask], dict[str, tuple[str, ...]]]:
    raw = json.loads(_SPEC_PATH.read_text())
    tasks = {
        name: MetaWorldTask(
            name=name,
            env_name=t["env"],
            expert=t["expert"],
            objects=tuple(tuple(o) if o else None for o in t["objects"]),
            second_object_site=t.get("second_object_site"),
            goal_site=t["goal_site"],
            train_instructions=tuple(t["train"]),
            heldout_instructions=tuple(t["heldout"]),
        )
        for name, t in raw["tasks"].items()
    }
    suites = {name: tuple(members) for name, members in raw["suites"].items()}
    return tasks, suites


TASKS, SUITES = _load()


def canonical_task(name: str) -> str:
    """Accept `push`, `push-v3` and `metaworld-push-v3` (LeRobot's spelling) for the same task."""
    name = name.strip().removeprefix("metaworld-")
    return name.removesuffix("-v3")


def resolve_tasks(spec: str | None) -> list[str]:
    """`mt10`, `easy3,faucet-open`, `push` -> task names in order, without repeats."""
    if spec is None or not str(spec).strip():
        raise ValueError(f"task: give a Meta-World task, a suite or a comma-separated list; got {spec!r}")
    out: list[str] = []
    for item in (s for s in str(spec).split(",") if s.strip()):
        key = item.strip()
        if key in SUITES:
            names = list(SUITES[key])
        elif canonical_task(key) in TASKS:
            names = [canonical_task(key)]
        else:
            raise ValueError(
                f"task: unknown Meta-World task or suite {key!r} in {spec!r}; "
                f"suites: {sorted(SUITES)}; tasks: {sorted(TASKS)}"
            )
        out += [n for n in names if n not in out]
    return out


def parse_cameras(cameras: str | tuple[str, ...] | list[str]) -> tuple[str, ...]:
    return suites.parse_cameras(cameras, CAMERAS)


def observation_layout(cameras: tuple[str, ...], render_size: int) -> dict[str, tuple[str, tuple[int, ...]]]:
    return suites.observation_layout(cameras, render_size, STATE_DIM, NUM_SLOTS)
