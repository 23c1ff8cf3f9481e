"""gym-aloha's bimanual scenes simulated with plain MuJoCo, rendered small and fast.

Same model files, 14-d joint-position action, reward stages, success (reward 4) and scene sampling per seed as
gym-aloha 0.1.5, so results compare with LeRobot's `aloha` env. What differs is the observation: gym-aloha
renders three 640x480 cameras at every step (about 4 steps/s on a CPU) and returns one; this env renders only
the requested cameras, small and with the costly visuals off, and adds the per-object annotations of
`lerobot_awm.policy.objects`, the instruction of the episode and split seeds.
"""

from __future__ import annotations

from typing import Any

import mujoco
import numpy as np
from gym_aloha.constants import (
    ASSETS_DIR,
    DT,
    START_ARM_POSE,
    normalize_puppet_gripper_position,
    unnormalize_puppet_gripper_position,
)
from gym_aloha.utils import sample_box_pose, sample_insertion_pose
from gymnasium import spaces

from lerobot_awm.envs.aloha.tasks import NUM_SLOTS, SUITE
from lerobot_awm.envs.env import SuiteEnv
from lerobot_awm.envs.fast_render import (
    FixedCamera,
    FreeCamera,
    SlotRenderer,
    geom_slots,
    paint,
    subtree_geoms,
)
from lerobot_awm.policy.objects import POSE_DIM

XML_FILES = {
    "transfer_cube": "bimanual_viperx_transfer_cube.xml",
    "insertion": "bimanual_viperx_insertion.xml",
}
SIDES = ("left", "right")
# Each arm's six joints in qpos (and in qvel: the arms come before the objects' free joints).
ARM_QPOS = {"left": slice(0, 6), "right": slice(8, 14)}
FINGER_QPOS = {"left": 6, "right": 14}  # the first finger's slide joint; the second mirrors it
# The point between the finger pads in the gripper_link frame (m): the prongs taper from x = 0.09 to their
# tips at x = 0.154. Object slot poses of the grippers and the expert's targets refer to it.
TCP_OFFSET = np.array([0.13, 0.0, 0.0])
OBJECT_BODIES = {"cube": "box", "peg": "peg", "socket": "socket"}
OVERHEAD = FreeCamera(lookat=(0.0, 0.5, 0.1), distance=0.95, azimuth=90.0, elevation=-50.0)
# Flat colours for the novel-appearance setting (training scenes: dark grey table, light grey robot). The
# objects keep their colours, which the instructions name.
NOVEL_TABLE_COLOURS = np.array([[0.75, 0.60, 0.40], [0.20, 0.35, 0.25], [0.80, 0.85, 0.95]])
NOVEL_ROBOT_COLOURS = np.array([[0.15, 0.15, 0.18], [0.85, 0.75, 0.20], [0.30, 0.45, 0.80]])


class AlohaEnv(SuiteEnv):
    """One ALOHA task; `agent_pos` is (14,): per arm 6 joint angles + gripper opening; a gripper's object slot
    pose is the point between its pads. See `SuiteEnv`."""

    suite = SUITE

    def __init__(self, task: str, **kwargs: Any) -> None:
        super().__init__(task, **kwargs)
        self.model = mujoco.MjModel.from_xml_path(str(ASSETS_DIR / XML_FILES[self.task]))
        self.data = mujoco.MjData(self.model)
        self._n_substeps = round(DT / self.model.opt.timestep)
        self._index_model()
        # gym-aloha declares [-1, 1] although its actions are joint angles in radians; the true bounds are the
        # arm actuators' control ranges (MuJoCo clamps to them) and [0, 1] for the grippers.
        arm = self.model.actuator_ctrlrange[[*range(0, 6), *range(8, 14)]]  # (12, 2)
        low = np.concatenate([arm[:6, 0], [0.0], arm[6:, 0], [0.0]]).astype(np.float32)  # (14,)
        high = np.concatenate([arm[:6, 1], [1.0], arm[6:, 1], [1.0]]).astype(np.float32)  # (14,)
        self.action_space = spaces.Box(low, high, dtype=np.float32)

    def _index_model(self) -> None:
        m = self.model
        self._gripper_body = {s: m.body(f"vx300s_{s}/gripper_link").id for s in SIDES}
        roots = [
            self._gripper_body[name.split()[0]]
            if name.endswith("gripper")
            else m.body(OBJECT_BODIES[name]).id
            for name in self.spec_task.objects
        ]
        self._geom_slot = geom_slots(m, roots)  # (ngeom,)
        visible = m.geom_group < 3  # (ngeom,)
        self._table_geoms = np.flatnonzero(visible & (m.geom_bodyid == m.body("table").id))
        robot = np.concatenate([subtree_geoms(m, m.body(f"vx300s_{s}").id) for s in SIDES])
        self._robot_geoms = robot[visible[robot]]
        joint = "red_box_joint" if self.task == "transfer_cube" else "red_peg_joint"
        self._object_qpos = m.jnt_qposadr[m.joint(joint).id]  # insertion: peg then socket, 7 each

        gid = lambda name: m.geom(name).id  # noqa: E731
        self._g_table = gid("table")
        # the one finger per arm that gym-aloha's reward checks
        self._g_left_finger = gid("vx300s_left/10_left_gripper_finger")
        self._g_right_finger = gid("vx300s_right/10_right_gripper_finger")
        if self.task == "transfer_cube":
            self._g_cube = gid("red_box")
        else:
            self._g_peg, self._g_pin = gid("red_peg"), gid("pin")
            self._g_socket = [gid(f"socket-{i}") for i in range(1, 5)]

    # ---- simulation ---------------------------------------------------------------------------------------

    def _reset_scene(self, rng: np.random.Generator) -> None:
        m, d = self.model, self.data
        if self.novel_appearance:
            paint(m, self._table_geoms, NOVEL_TABLE_COLOURS[rng.integers(len(NOVEL_TABLE_COLOURS))])
            paint(m, self._robot_geoms, NOVEL_ROBOT_COLOURS[rng.integers(len(NOVEL_ROBOT_COLOURS))])
        mujoco.mj_resetData(m, d)
        d.qpos[:16] = START_ARM_POSE
        d.ctrl[:] = START_ARM_POSE
        if self.task == "transfer_cube":
            poses = sample_box_pose(self.scene_seed)  # (7,): gym-aloha's draw for this seed
        else:
            poses = np.concatenate(sample_insertion_pose(self.scene_seed))  # (14,): peg, socket
        d.qpos[self._object_qpos : self._object_qpos + len(poses)] = poses
        mujoco.mj_forward(m, d)

    def _simulate(self, action: np.ndarray) -> tuple[float, bool]:
        ctrl = []
        for part in (action[:7], action[7:]):  # gym-aloha's BimanualViperXTask.before_step mapping
            finger = unnormalize_puppet_gripper_position(part[6])
            ctrl += [*part[:6], finger, -finger]
        self.data.ctrl[:] = ctrl
        mujoco.mj_step(self.model, self.data, nstep=self._n_substeps)
        reward = self._reward()
        return reward, reward == 4

    def _reward(self) -> int:
        """gym-aloha's reward stages from geom contacts (pairs taken unordered); 4 is success."""
        n = self.data.ncon
        pairs = {
            (min(a, b), max(a, b))
            for a, b in zip(self.data.contact.geom1[:n], self.data.contact.geom2[:n], strict=True)
        }

        def touch(a: int, bs: list[int] | int) -> bool:
            return any((min(a, b), max(a, b)) in pairs for b in (bs if isinstance(bs, list) else [bs]))

        if self.task == "transfer_cube":
            right, left = touch(self._g_cube, self._g_right_finger), touch(self._g_cube, self._g_left_finger)
            lifted = not touch(self._g_cube, self._g_table)
            stages = (right, right and lifted, left, left and lifted)
        else:
            right = touch(self._g_peg, self._g_right_finger)
            left = touch(self._g_left_finger, self._g_socket)
            lifted = not touch(self._g_peg, self._g_table) and not touch(self._g_table, self._g_socket)
            inserted = touch(self._g_peg, self._g_pin)
            stages = (
                left and right,
                left and right and lifted,
                touch(self._g_peg, self._g_socket) and lifted,
                inserted,
            )
        return max((i for i, reached in enumerate(stages, start=1) if reached), default=0)

    # ---- simulator state (also read by the scripted expert) -----------------------------------------------

    def joint_state(self) -> np.ndarray:
        """(14,) arm joint angles and normalized gripper openings: gym-aloha's `qpos` observation."""
        q = self.data.qpos
        out = []
        for side in SIDES:
            out += [*q[ARM_QPOS[side]], normalize_puppet_gripper_position(q[FINGER_QPOS[side]])]
        return np.asarray(out)

    def tcp_pose(self, side: str) -> tuple[np.ndarray, np.ndarray]:
        """World position (3,) of the point between a gripper's finger pads, and the gripper's quat (4,)."""
        body = self._gripper_body[side]
        pos = self.data.xpos[body] + self.data.xmat[body].reshape(3, 3) @ TCP_OFFSET
        return pos, self.data.xquat[body].copy()

    def object_pose(self, name: str) -> tuple[np.ndarray, np.ndarray]:
        """World position (3,) and quat wxyz (4,) of "cube", "peg" or "socket"."""
        body = self.model.body(OBJECT_BODIES[name]).id
        return self.data.xpos[body].copy(), self.data.xquat[body].copy()

    # ---- observation --------------------------------------------------------------------------------------

    def _make_renderer(self) -> SlotRenderer:
        cams = {
            c: OVERHEAD if c == "overhead" else FixedCamera(self.model.camera(c).id) for c in self.cameras
        }
        option = mujoco.MjvOption()
        # Draw meshes as their convex hulls, the shapes MuJoCo collides: the robot's 60k-triangle meshes make
        # a frame ~9x slower on the CPU and their detail is sub-pixel at these sizes.
        option.flags[mujoco.mjtVisFlag.mjVIS_CONVEXHULL] = 1
        return SlotRenderer(
            self.model,
            size=self.render_size,
            cameras=cams,
            geom_slot=self._geom_slot,
            site_slot=np.full(self.model.nsite, -1),  # (nsite,): no site is an object
            num_slots=NUM_SLOTS,
            scene_option=option,
        )

    def _sim_data(self) -> mujoco.MjData:
        return self.data

    def _agent_pos(self) -> np.ndarray:
        return self.joint_state()

    def _poses(self) -> np.ndarray:
        poses = np.zeros((NUM_SLOTS, POSE_DIM))  # (K, 7)
        for slot, name in enumerate(self.spec_task.objects):
            pos, quat = self.tcp_pose(name.split()[0]) if name.endswith("gripper") else self.object_pose(name)
            poses[slot] = [*pos, *quat]
        return poses
