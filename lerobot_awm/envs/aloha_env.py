"""gym-aloha's bimanual scenes simulated with plain MuJoCo, rendered small and fast.

Same model files, 14-d joint-position action, reward stages, success (reward 4) and scene sampling per seed as
gym-aloha 0.1.5, so results compare with LeRobot's `aloha` env. What differs is the observation: gym-aloha
renders three 640x480 cameras at every step (about 4 steps/s on a CPU) and returns one; this env renders only
the requested cameras, small and with the costly visuals off, and adds the per-object annotations of
`lerobot_awm.objects`, the instruction of the episode and split seeds.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import gymnasium as gym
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

from lerobot_awm.envs.aloha_suite import (
    ACTION_DIM,
    DEFAULT_CAMERAS,
    DEFAULT_EPISODE_LENGTH,
    DEFAULT_RENDER_SIZE,
    FPS,
    NUM_SLOTS,
    SEEDS_PER_SPLIT,
    check_episode_length,
    check_render_size,
    get_task,
    observation_layout,
    parse_cameras,
    sim_seed,
)
from lerobot_awm.envs.fast_render import FreeCamera, SlotRenderer
from lerobot_awm.envs.suites import observation_space
from lerobot_awm.objects import POSE_DIM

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


@dataclass(frozen=True)
class FixedCamera:
    """One of the model's own cameras, in the interface SlotRenderer expects of a camera."""

    camera_id: int

    def to_mjv(self) -> mujoco.MjvCamera:
        cam = mujoco.MjvCamera()
        cam.type = mujoco.mjtCamera.mjCAMERA_FIXED
        cam.fixedcamid = self.camera_id
        return cam


def _subtree_geoms(model: mujoco.MjModel, root: int) -> np.ndarray:
    """Ids of the geoms of body `root` and of all its descendants."""
    out = []
    for g in range(model.ngeom):
        body = model.geom_bodyid[g]
        while body not in (root, 0):
            body = model.body_parentid[body]
        if body == root:
            out.append(g)
    return np.array(out, dtype=np.int64)


class AlohaSuiteEnv(gym.Env):
    """One ALOHA task with per-episode instructions, small fast renders and object annotations.

    Observation (LeRobot's convention; `preprocess_observation` maps it to the keys on the right):
        pixels/<cam>      (S, S, 3) uint8    -> observation.images.<cam>
        agent_pos         (14,)     float32  -> observation.state: per arm 6 joint angles + gripper opening
        objects.present   (K,)      float32  -> observation.objects.present    (K = 4 slots, see objects.py)
        objects.class_id  (K,)      float32  -> observation.objects.class_id
        objects.pose      (K, 7)    float32  -> observation.objects.pose       (gripper: between its pads)
        objects.box.<cam> (K, 4)    float32  -> observation.objects.box.<cam>
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": FPS}

    def __init__(
        self,
        task: str = "transfer_cube",
        *,
        seed_split: str = "eval",
        instruction_split: str = "train",
        render_size: int = DEFAULT_RENDER_SIZE,
        cameras: str | tuple[str, ...] = DEFAULT_CAMERAS,
        episode_length: int | None = DEFAULT_EPISODE_LENGTH,
        novel_appearance: bool = False,
        render_mode: str = "rgb_array",
    ):
        super().__init__()
        self.spec_task = get_task(task)
        self.task = self.spec_task.name
        sim_seed(0, seed_split)  # validates seed_split
        self.seed_split = seed_split
        self._instructions = self.spec_task.instructions(instruction_split)
        self.instruction_split = instruction_split
        self.render_size = check_render_size(render_size)
        self.cameras = parse_cameras(cameras)
        self._max_episode_steps = check_episode_length(
            DEFAULT_EPISODE_LENGTH if episode_length is None else episode_length
        )
        self.novel_appearance = bool(novel_appearance)
        if render_mode != "rgb_array":
            raise ValueError(f"render_mode: only 'rgb_array' is supported, got {render_mode!r}")
        self.render_mode = render_mode
        self.task_description = self._instructions[0]  # redrawn at every reset

        self.model = mujoco.MjModel.from_xml_path(str(ASSETS_DIR / XML_FILES[self.task]))
        self.data = mujoco.MjData(self.model)
        self._n_substeps = round(DT / self.model.opt.timestep)
        self._index_model()
        self._layout = observation_layout(self.cameras, self.render_size)
        self.observation_space = observation_space(self._layout)
        # gym-aloha declares [-1, 1] although its actions are joint angles in radians; the true bounds are the
        # arm actuators' control ranges (MuJoCo clamps to them) and [0, 1] for the grippers.
        arm = self.model.actuator_ctrlrange[[*range(0, 6), *range(8, 14)]]  # (12, 2)
        low = np.concatenate([arm[:6, 0], [0.0], arm[6:, 0], [0.0]]).astype(np.float32)
        high = np.concatenate([arm[:6, 1], [1.0], arm[6:, 1], [1.0]]).astype(np.float32)
        self.action_space = spaces.Box(low, high, dtype=np.float32)

        # Built on first use, so that each vector-env worker creates its own GL context.
        self._renderer: SlotRenderer | None = None
        self.scene_seed: int | None = None
        self._steps = 0
        self._done = True
        self._last_obs: dict[str, Any] | None = None

    def _index_model(self) -> None:
        m = self.model
        self._gripper_body = {s: m.body(f"vx300s_{s}/gripper_link").id for s in SIDES}
        self._geom_slot = np.full(m.ngeom, -1, dtype=np.int64)
        for slot, name in enumerate(self.spec_task.objects):
            side = name.split()[0]
            root = self._gripper_body[side] if name.endswith("gripper") else m.body(OBJECT_BODIES[name]).id
            self._geom_slot[_subtree_geoms(m, root)] = slot
        visible = m.geom_group < 3
        self._table_geoms = np.flatnonzero(visible & (m.geom_bodyid == m.body("table").id))
        robot = np.concatenate([_subtree_geoms(m, m.body(f"vx300s_{s}").id) for s in SIDES])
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


    # ---- gymnasium API ------------------------------------------------------------------------------------

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        user_seed = int(self.np_random.integers(SEEDS_PER_SPLIT)) if seed is None else seed
        self.scene_seed = sim_seed(user_seed, self.seed_split)
        rng = np.random.default_rng(self.scene_seed)  # instruction and appearance: fixed by the scene seed
        self.task_description = self._instructions[rng.integers(len(self._instructions))]
        if self.novel_appearance:
            m = self.model
            for geoms, colours in (
                (self._table_geoms, NOVEL_TABLE_COLOURS),
                (self._robot_geoms, NOVEL_ROBOT_COLOURS),
            ):
                m.geom_matid[geoms] = -1  # a material would override the colour
                m.geom_rgba[geoms] = [*colours[rng.integers(len(colours))], 1.0]

        m, d = self.model, self.data
        mujoco.mj_resetData(m, d)
        d.qpos[:16] = START_ARM_POSE
        d.ctrl[:] = START_ARM_POSE
        if self.task == "transfer_cube":
            poses = sample_box_pose(self.scene_seed)  # (7,): gym-aloha's draw for this seed
        else:
            poses = np.concatenate(sample_insertion_pose(self.scene_seed))  # (14,): peg, socket
        d.qpos[self._object_qpos : self._object_qpos + len(poses)] = poses
        mujoco.mj_forward(m, d)
        self._steps = 0
        self._done = False
        self.max_reward = 0
        return self._observation(), {"is_success": False, "task": self.task, "sim_seed": self.scene_seed}

    def step(self, action: np.ndarray):
        if self._done:
            raise RuntimeError("step: the episode has ended (or never started); call reset()")
        action = np.asarray(action, dtype=np.float64)
        if action.shape != (ACTION_DIM,) or not np.all(np.isfinite(action)):
            raise ValueError(
                f"action: expected shape ({ACTION_DIM},) of finite joint targets, got {action.shape}"
            )
        ctrl = []
        for part in (action[:7], action[7:]):  # gym-aloha's BimanualViperXTask.before_step mapping
            finger = unnormalize_puppet_gripper_position(part[6])
            ctrl += [*part[:6], finger, -finger]
        self.data.ctrl[:] = ctrl
        mujoco.mj_step(self.model, self.data, nstep=self._n_substeps)
        self._steps += 1

        reward = self._reward()
        self.max_reward = max(self.max_reward, reward)
        is_success = reward == 4
        truncated = not is_success and self._steps >= self._max_episode_steps
        self._done = is_success or truncated
        info = {"is_success": is_success, "task": self.task}
        return self._observation(), float(reward), is_success, truncated, info

    def render(self) -> np.ndarray:
        """The first camera's frame of the current step, (S, S, 3) uint8."""
        if self._last_obs is None:
            raise RuntimeError("render: call reset() first")
        return self._last_obs["pixels"][self.cameras[0]].copy()

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None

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

    # ---- observation --------------------------------------------------------------------------------------

    def _poses(self) -> np.ndarray:
        """(K, 7) slot poses: position xyz and quaternion wxyz; zeros for an empty slot."""
        poses = np.zeros((NUM_SLOTS, POSE_DIM))
        for slot, name in enumerate(self.spec_task.objects):
            pos, quat = self.tcp_pose(name.split()[0]) if name.endswith("gripper") else self.object_pose(name)
            poses[slot] = [*pos, *quat]
        return poses

    def _observation(self) -> dict[str, Any]:
        if self._renderer is None:
            cams = {
                c: OVERHEAD if c == "overhead" else FixedCamera(self.model.camera(c).id) for c in self.cameras
            }
            no_sites = np.full(self.model.nsite, -1)
            option = mujoco.MjvOption()
            # Draw meshes as their convex hulls, the shapes MuJoCo collides: the robot's 60k-triangle meshes
            # make a frame ~9x slower on the CPU and their detail is sub-pixel at these sizes.
            option.flags[mujoco.mjtVisFlag.mjVIS_CONVEXHULL] = 1
            self._renderer = SlotRenderer(
                self.model, self.render_size, cams, self._geom_slot, no_sites, NUM_SLOTS, scene_option=option
            )
        frames = self._renderer.render(self.data)
        class_id = self.spec_task.slot_classes()
        obs: dict[str, Any] = {
            "pixels": {cam: frames[cam][0] for cam in self.cameras},
            "agent_pos": self.joint_state().astype(np.float32),
            "objects.present": (class_id >= 0).astype(np.float32),
            "objects.class_id": class_id,
            "objects.pose": self._poses().astype(np.float32),
        }
        for cam in self.cameras:
            obs[f"objects.box.{cam}"] = frames[cam][1]
        self._last_obs = obs
        return obs
