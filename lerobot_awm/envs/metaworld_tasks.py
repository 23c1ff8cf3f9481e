"""Meta-World language suite: tasks, named suites, phrasings, seed ranges and observation layout.

Pure Python on purpose: the `awm_metaworld` EnvConfig validates its arguments and declares its features from
this module when the package is imported, and that must not import Meta-World or MuJoCo.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from lerobot_awm.objects import (
    OBJECT_VOCABULARY,
    OBJECTS_CLASS_ID,
    OBJECTS_POSE,
    OBJECTS_PRESENT,
    POSE_DIM,
    box_key,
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
MAX_EPISODE_LENGTH = 5000
RENDER_SIZE_RANGE = (32, 512)
INSTRUCTION_SPLITS = ("train", "heldout")

# A user seed s of split x runs the simulator with seed SEED_OFFSETS[x] + s, s in [0, SEEDS_PER_SPLIT): the
# recorder (train) and lerobot-eval (eval) can never draw the same scene.
SEEDS_PER_SPLIT = 1_000_000
SEED_OFFSETS = {"train": 0, "eval": SEEDS_PER_SPLIT}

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


def sim_seed(seed: int, seed_split: str) -> int:
    """The simulator seed of user seed `seed` in `seed_split` (disjoint ranges per split)."""
    if seed_split not in SEED_OFFSETS:
        raise ValueError(f"seed_split: expected one of {tuple(SEED_OFFSETS)}, got {seed_split!r}")
    if isinstance(seed, bool) or not isinstance(seed, int | np.integer):
        raise TypeError(f"seed: expected an int, got {type(seed).__name__}")
    if not 0 <= seed < SEEDS_PER_SPLIT:
        raise ValueError(
            f"seed: must be in [0, {SEEDS_PER_SPLIT}) so that seed splits never overlap, got {seed}"
        )
    return SEED_OFFSETS[seed_split] + int(seed)


def parse_cameras(cameras: str | tuple[str, ...] | list[str]) -> tuple[str, ...]:
    cams = (
        tuple(c.strip() for c in cameras.split(",") if c.strip())
        if isinstance(cameras, str)
        else tuple(cameras)
    )
    if not cams or len(set(cams)) != len(cams) or any(c not in CAMERAS for c in cams):
        raise ValueError(
            f"cameras: expected distinct names from {CAMERAS} (comma-separated), got {cameras!r}"
        )
    return cams


def check_render_size(render_size: int) -> int:
    lo, hi = RENDER_SIZE_RANGE
    if (
        isinstance(render_size, bool)
        or not isinstance(render_size, int | np.integer)
        or not lo <= render_size <= hi
    ):
        raise ValueError(f"render_size: expected an int in [{lo}, {hi}] (pixels), got {render_size!r}")
    return int(render_size)


def check_episode_length(episode_length: int) -> int:
    if (
        isinstance(episode_length, bool)
        or not isinstance(episode_length, int | np.integer)
        or not 1 <= episode_length <= MAX_EPISODE_LENGTH
    ):
        raise ValueError(
            f"episode_length: expected an int in [1, {MAX_EPISODE_LENGTH}], got {episode_length!r}"
        )
    return int(episode_length)


def observation_layout(cameras: tuple[str, ...], render_size: int) -> dict[str, tuple[str, tuple[int, ...]]]:
    """Env observation key (`pixels/<cam>` for images) -> (policy key, shape); used by env and EnvConfig."""
    layout: dict[str, tuple[str, tuple[int, ...]]] = {
        f"pixels/{cam}": (f"observation.images.{cam}", (render_size, render_size, 3)) for cam in cameras
    }
    layout["agent_pos"] = ("observation.state", (STATE_DIM,))
    layout["objects.present"] = (OBJECTS_PRESENT, (NUM_SLOTS,))
    layout["objects.class_id"] = (OBJECTS_CLASS_ID, (NUM_SLOTS,))
    layout["objects.pose"] = (OBJECTS_POSE, (NUM_SLOTS, POSE_DIM))
    for cam in cameras:
        layout[f"objects.box.{cam}"] = (box_key(cam), (NUM_SLOTS, 4))
    return layout
