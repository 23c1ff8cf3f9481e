"""Meta-World language suite: tasks, task sets (`mt10`, `easy3`, ...), phrasings, cameras and dimensions.

Pure Python on purpose: the `awm_metaworld` env type validates its arguments and declares its features from
this module when the package is imported, and that must not import Meta-World or MuJoCo. Tasks and phrasings
are data, in `tasks.json`.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from lerobot_awm.envs.suites import Suite, SuiteTask, load_tasks

NUM_SLOTS = 4  # gripper, object, second object, goal
# Goal-choice scenes draw two goal markers of these colours; the task names the one to use.
GOAL_COLOURS: dict[str, tuple[float, float, float, float]] = {
    "blue": (0.1, 0.3, 0.95, 1.0),
    "green": (0.1, 0.75, 0.15, 1.0),  # not red: the puck is
}


@dataclass(frozen=True, kw_only=True)
class MetaWorldTask(SuiteTask):
    env_name: str  # Meta-World v3 env name
    expert: str  # class name in lerobot_awm.envs.metaworld.expert or metaworld.policies
    objects: tuple[tuple[str, str] | None, tuple[str, str] | None]  # (class, root body) of object slots 1, 2
    second_object_site: str | None  # site giving the second object's position (its body origin is off-centre)
    goal_site: str | None  # site drawn as the goal marker; None: no marker is drawn
    # The instructed marker (a GOAL_COLOURS name) of a goal-choice scene; the other marker takes slot 2, of
    # class "goal" too (checkpoints size their class embeddings by the vocabulary, so it is not extended),
    # and slot 3 is always the instructed one. None: an ordinary Meta-World scene with one goal.
    goal_choice: str | None = None
    goal_scene: str | None = None  # a goal-choice scene of goal_choice.SCENES; None: the one of `env_name`

    def __post_init__(self) -> None:
        if self.goal_choice is not None:
            if self.goal_choice not in GOAL_COLOURS:
                raise ValueError(f"{self.name}: goal_choice must be one of {sorted(GOAL_COLOURS)}")
            if self.objects[1] is not None or self.goal_site is None:
                raise ValueError(f"{self.name}: a goal-choice task keeps slot 2 for the other goal marker")
        elif self.goal_scene is not None:
            raise ValueError(f"{self.name}: goal_scene is only for goal-choice tasks (set goal_choice)")

    def slot_names(self) -> tuple[str | None, ...]:
        if self.goal_choice is not None:
            return ("gripper", self.objects[0][0] if self.objects[0] else None, "goal", "goal")
        return ("gripper", *(o[0] if o else None for o in self.objects), "goal")


def _task_from_entry(entry: dict, **common) -> MetaWorldTask:
    return MetaWorldTask(
        **common,
        env_name=entry["env"],
        expert=entry["expert"],
        objects=tuple(tuple(o) if o else None for o in entry["objects"]),
        second_object_site=entry.get("second_object_site"),
        goal_site=entry["goal_site"],
        goal_choice=entry.get("goal_choice"),
        goal_scene=entry.get("goal_scene"),
    )


# SUITES: Meta-World's named task sets (`mt10`, `mt12` = `all`, `easy3`, ...)
TASKS, SUITES = load_tasks(Path(__file__).with_name("tasks.json"), _task_from_entry)


class MetaWorldSuite(Suite):
    name = "metaworld"
    label = "Meta-World"
    robot_type = "sawyer"
    fps = 80  # Meta-World's control rate (frame_skip 5 x 2.5 ms)
    action_dim = 4
    action_doc = "hand xyz delta and gripper effort, each in [-1, 1]"
    state_dim = 4  # hand xyz (m) + gripper opening (Meta-World's normalized finger distance)
    num_slots = NUM_SLOTS
    cameras = ("front", "top")  # "front" is upright and close; "top" looks down from the far side
    default_episode_length = 200  # experts need 35-130 steps (peg-insert-side up to ~260)
    tasks = TASKS
    task_sets = SUITES
    env_class_path = "lerobot_awm.envs.metaworld.env:MetaWorldEnv"
    expert_class_path = "lerobot_awm.envs.metaworld.expert:MetaWorldExpert"

    def canonical_task(self, name: str) -> str:
        """Accept `push`, `push-v3` and `metaworld-push-v3` (LeRobot's spelling) for the same task."""
        return name.strip().removeprefix("metaworld-").removesuffix("-v3")


SUITE = MetaWorldSuite()
