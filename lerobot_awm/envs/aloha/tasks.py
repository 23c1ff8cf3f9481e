"""ALOHA bimanual suite: gym-aloha's transfer-cube and insertion tasks, phrasings, cameras and dimensions.

Pure Python on purpose: the `awm_aloha` env type validates its arguments and declares its features from this
module when the package is imported, and that must not import MuJoCo or gym-aloha.
"""

from __future__ import annotations

from dataclasses import dataclass

from lerobot_awm.envs.suites import Suite, SuiteTask


@dataclass(frozen=True, kw_only=True)
class AlohaTask(SuiteTask):
    objects: tuple[str, ...]  # object slot names in slot order, each in OBJECT_VOCABULARY

    def slot_names(self) -> tuple[str | None, ...]:
        return (*self.objects, *[None] * (NUM_SLOTS - len(self.objects)))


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
    task_sets = {"all": tuple(TASKS)}
    env_class_path = "lerobot_awm.envs.aloha.env:AlohaEnv"
    expert_class_path = "lerobot_awm.envs.aloha.expert:AlohaExpert"

    def canonical_task(self, name: str) -> str:
        """Accept `insertion` and `aloha_insertion` for the same task."""
        return name.strip().removeprefix("aloha_")


SUITE = AlohaSuite()
