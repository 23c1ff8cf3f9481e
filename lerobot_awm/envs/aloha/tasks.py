"""ALOHA bimanual suite: gym-aloha's transfer-cube and insertion tasks, phrasings, cameras and dimensions.

Pure Python on purpose: the `awm_aloha` env type validates its arguments and declares its features from this
module when the package is imported, and that must not import MuJoCo or gym-aloha. Tasks and phrasings are
data, in `tasks.json`.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from lerobot_awm.envs.suites import Suite, SuiteTask, load_tasks


@dataclass(frozen=True, kw_only=True)
class AlohaTask(SuiteTask):
    objects: tuple[str, ...]  # object slot names in slot order, each in OBJECT_VOCABULARY

    def slot_names(self) -> tuple[str | None, ...]:
        return (*self.objects, *[None] * (NUM_SLOTS - len(self.objects)))


def _task_from_entry(entry: dict, **common) -> AlohaTask:
    return AlohaTask(**common, objects=tuple(entry["objects"]))


TASKS, TASK_SETS = load_tasks(Path(__file__).with_name("tasks.json"), _task_from_entry)
# One slot count for the whole suite, so that datasets of both tasks have the same shapes.
NUM_SLOTS = max(len(t.objects) for t in TASKS.values())


class AlohaSuite(Suite):
    name = "aloha"
    label = "ALOHA"
    robot_type = "aloha"
    fps = 50  # gym-aloha's control rate (DT = 0.02 s)
    # Per arm (left, then right): 6 absolute joint angles + gripper opening (0 closed, 1 open), as in
    # LeRobot's aloha env; `agent_pos` measures the same.
    action_dim = state_dim = 14
    action_doc = "per arm 6 joint targets in rad, then the gripper opening in [0, 1]"
    num_slots = NUM_SLOTS
    # "overhead" is this suite's camera (both grippers, the objects and the hand-over point in view); the
    # others are gym-aloha's own. Its "top" sees the whole table from 0.8 m: the cube is 3 px wide at 96 px.
    cameras = ("overhead", "top", "angle", "front_close", "left_wrist", "right_wrist")
    default_episode_length = 400  # LeRobot's aloha default; the experts finish within about 160 (cube) steps
    tasks = TASKS
    task_sets = TASK_SETS
    env_class_path = "lerobot_awm.envs.aloha.env:AlohaEnv"
    expert_class_path = "lerobot_awm.envs.aloha.expert:AlohaExpert"

    def canonical_task(self, name: str) -> str:
        """Accept `insertion` and `aloha_insertion` for the same task."""
        return name.strip().removeprefix("aloha_")


SUITE = AlohaSuite()
