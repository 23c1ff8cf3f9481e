"""Scripted end-effector experts for the ALOHA suite, acting in the 14-d joint-position action space.

gym-aloha ships no scripted policy, and driving its mocap end-effector variant is unreliable under MuJoCo 3
(the mocap welds are soft). Here the plan is made in end-effector space (gripper tip poses and openings per
stage, computed from the scene when a stage starts) and turned into joint targets by damped least-squares IK
on a private copy of the model, so the actions are exactly what a policy outputs in LeRobot's `aloha` env.
The position actuators track joint targets to about 0.01 rad, which is what makes open-loop IK enough.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import mujoco
import numpy as np

from lerobot_awm.envs.aloha.env import ARM_QPOS, SIDES, TCP_OFFSET, AlohaEnv
from lerobot_awm.envs.env import SuiteExpert

GRIP_OPEN, GRIP_CLOSED = 1.0, 0.0  # normalized gripper commands


def frame_quat(x_axis, y_axis) -> np.ndarray:
    """Quat (wxyz) of the gripper frame whose pointing axis (local x) and finger axis (local y) are given."""
    x = np.asarray(x_axis, dtype=float)
    y = np.asarray(y_axis, dtype=float)
    x, y = x / np.linalg.norm(x), y / np.linalg.norm(y)
    quat = np.zeros(4)
    mujoco.mju_mat2Quat(quat, np.stack([x, y, np.cross(x, y)], axis=1).flatten())
    return quat


# Gripper orientations used by the plans (pointing axis, finger axis), in world coordinates.
RIGHT_DOWN = frame_quat((0, 0, -1), (0, -1, 0))  # top-down grasp, fingers close along world y
RIGHT_FORWARD = frame_quat((-1, 0, 0), (0, -1, 0))  # pointing at the left arm, fingers close along y
LEFT_DOWN = frame_quat((0, 0, -1), (0, 1, 0))
LEFT_FORWARD_ROLLED = frame_quat((1, 0, 0), (0, 0, 1))  # pointing at the right arm, fingers close along z


class ArmIK:
    """Damped least-squares IK for one arm's six joints, on its own MjData so the simulation is untouched.

    The forearm roll is made expensive: every pose the plans use is reachable with it at zero (the pointing
    axis stays in the arm's vertical plane), and leaving it free lets the solver flip roll and wrist rotate by
    pi when the wrist passes its straight (singular) configuration, which throws the held object.
    """

    # waist, shoulder, elbow, forearm roll, wrist angle, wrist rotate
    JOINT_COST = np.array([1.0, 1.0, 1.0, 100.0, 1.0, 1.0])
    MAX_STEP = 0.2  # rad, per iteration

    def __init__(self, model: mujoco.MjModel, side: str, damping: float = 0.02):
        self.model = model
        self.data = mujoco.MjData(model)
        self.body = model.body(f"vx300s_{side}/gripper_link").id
        # hinge joints only before the objects' free joints: qpos index = dof index
        self.dofs = np.arange(ARM_QPOS[side].start, ARM_QPOS[side].stop)
        joint_ids = [model.dof_jntid[i] for i in self.dofs]
        self.low, self.high = model.jnt_range[joint_ids].T
        self.damping = damping
        self._jacp = np.zeros((3, model.nv))
        self._jacr = np.zeros((3, model.nv))

    def solve(self, q_init: np.ndarray, pos: np.ndarray, quat: np.ndarray, iters: int = 20) -> np.ndarray:
        """Joint angles (6,) putting the tool point at pos (3,) with orientation quat (4,), warm-started."""
        m, d = self.model, self.data
        q = np.clip(np.asarray(q_init, dtype=float), self.low, self.high)
        cur_inv, dquat, rotvec = np.zeros(4), np.zeros(4), np.zeros(3)
        w_inv = 1.0 / self.JOINT_COST
        for _ in range(iters):
            d.qpos[self.dofs] = q
            mujoco.mj_kinematics(m, d)
            mujoco.mj_comPos(m, d)
            rot = d.xmat[self.body].reshape(3, 3)
            tip = d.xpos[self.body] + rot @ TCP_OFFSET
            mujoco.mju_negQuat(cur_inv, d.xquat[self.body])
            mujoco.mju_mulQuat(dquat, quat, cur_inv)  # world-frame rotation from current to target
            if dquat[0] < 0:
                dquat *= -1
            mujoco.mju_quat2Vel(rotvec, dquat, 1.0)
            err = np.concatenate([pos - tip, 0.3 * rotvec])  # (6,) orientation weighted as 0.3 m per rad
            if np.linalg.norm(err) < 1e-5:
                break
            mujoco.mj_jac(m, d, self._jacp, self._jacr, tip, self.body)
            jac = np.concatenate([self._jacp[:, self.dofs], 0.3 * self._jacr[:, self.dofs]])  # (6, 6)
            jw = jac * w_inv  # J W^-1
            step = w_inv * (jac.T @ np.linalg.solve(jw @ jac.T + self.damping**2 * np.eye(6), err))
            norm = np.linalg.norm(step)
            if norm > self.MAX_STEP:
                step *= self.MAX_STEP / norm
            q = np.clip(q + step, self.low, self.high)
        return q


@dataclass
class Target:
    """Where one gripper should be at the end of a stage: tool point (3,), orientation (4,), opening."""

    pos: np.ndarray
    quat: np.ndarray
    grip: float


@dataclass
class Stage:
    """`targets(env)` gives the (left, right) targets reached after `duration` steps, None = keep the last.

    Evaluated once when the stage starts, or at every step when `track` is set: stages that place one held
    part relative to another re-read the parts' poses so that slips in the grasp are corrected on the way.
    """

    duration: int
    targets: Callable[[AlohaEnv], tuple[Target | None, Target | None]]
    track: bool = False


def _smooth(t: float) -> float:
    """Minimum-jerk time scaling on [0, 1]: zero velocity and acceleration at both ends."""
    return t * t * t * (10 - 15 * t + 6 * t * t)


def _slerp(q0: np.ndarray, q1: np.ndarray, t: float) -> np.ndarray:
    q1 = q1 if np.dot(q0, q1) >= 0 else -q1
    dot = min(1.0, float(np.dot(q0, q1)))
    angle = np.arccos(dot)
    if angle < 1e-6:
        return q1.copy()
    return (np.sin((1 - t) * angle) * q0 + np.sin(t * angle) * q1) / np.sin(angle)


class AlohaExpert(SuiteExpert):
    """Follows the task's stages (see PLANS); each stage's targets are computed from the simulator when it
    starts. Reads privileged simulator state (object poses); the actions are plain 14-d joint targets."""

    env_class = AlohaEnv

    def __init__(self, env) -> None:
        super().__init__(env)
        if self.env.task not in PLANS:
            raise ValueError(
                f"task: no scripted expert for {self.env.task!r}; experts exist for {sorted(PLANS)}"
            )
        self.stages = PLANS[self.env.task]()
        self.ik = {side: ArmIK(self.env.model, side) for side in SIDES}

    def reset(self) -> None:
        env = self.env
        q = env.data.qpos
        self._q = {side: q[ARM_QPOS[side]].copy() for side in SIDES}
        grips = env.joint_state()[[6, 13]]
        self._start = {}
        for side, grip in zip(SIDES, grips, strict=True):
            pos, quat = env.tcp_pose(side)
            self._start[side] = Target(pos, quat, float(grip))
        self._goal = dict(self._start)
        self._stage, self._t = -1, 0
        self._duration = 0

    def _update_goal(self) -> None:
        for side, target in zip(SIDES, self.stages[self._stage].targets(self.env), strict=True):
            if target is not None:
                self._goal[side] = target

    def _next_stage(self) -> None:
        self._start = dict(self._goal)
        self._stage += 1
        self._t = 0
        if self._stage < len(self.stages):
            self._duration = self.stages[self._stage].duration
            self._update_goal()

    def act(self) -> np.ndarray:
        """(14,) joint-position action: per arm 6 joint targets then the normalized gripper command."""
        if self._t >= self._duration:
            self._next_stage()
        elif self._stage < len(self.stages) and self.stages[self._stage].track:
            self._update_goal()
        self._t += 1
        alpha = _smooth(min(1.0, self._t / max(1, self._duration)))
        action = []
        for side in SIDES:
            a, b = self._start[side], self._goal[side]
            pos = (1 - alpha) * a.pos + alpha * b.pos
            quat = _slerp(a.quat, b.quat, alpha)
            self._q[side] = self.ik[side].solve(self._q[side], pos, quat)
            action += [*self._q[side], (1 - alpha) * a.grip + alpha * b.grip]
        return np.asarray(action, dtype=np.float32)


# ----- plans ----------------------------------------------------------------------------------------------


def _hold(env: AlohaEnv) -> tuple[None, None]:
    """Both grippers keep their last targets: the end of every plan, for episodes that go on."""
    return None, None


# Tool-point height above the table top (z = 0) for every top-down grasp: the prong tips, 0.024 beyond the
# tool point, clear the table by 2 mm. Only the tapered tips reach the 2 cm peg, so every millimetre deeper
# makes the grasp hold better under jittery (noisy) commands: 6 mm higher, 0.01 rad noise drops most pegs.
GRASP_HEIGHT = 0.026
LIFT = 0.10  # how high above its grasp a part is approached and lifted
HANDOVER = np.array([0.0, 0.5, 0.22])  # where the cube is handed over


def transfer_cube_stages() -> list[Stage]:
    """Right arm picks the cube top-down and holds it out horizontally; the left arm, rolled 90 degrees so its
    fingers close on the cube's top and bottom faces (the right fingers hold the side faces), takes it; the
    right arm lets go and backs off. Episodes end at success, as soon as the left fingers touch the lifted
    cube (gym-aloha's criterion), so recordings stop there; the last stages complete the hand-over if an
    episode goes on."""
    state: dict[str, np.ndarray] = {}

    def above_cube(env):
        cube, _ = env.object_pose("cube")  # read at step 0, while the cube drops 3 cm onto the table
        state["grasp"] = np.array([cube[0], cube[1], GRASP_HEIGHT])
        return None, Target(state["grasp"] + [0, 0, LIFT], RIGHT_DOWN, GRIP_OPEN)

    def descend(env):
        return None, Target(state["grasp"], RIGHT_DOWN, GRIP_OPEN)

    def close_right(env):
        return None, Target(state["grasp"], RIGHT_DOWN, GRIP_CLOSED)

    def lift(env):
        return None, Target(state["grasp"] + [0, 0, LIFT], RIGHT_DOWN, GRIP_CLOSED)

    def to_handover(env):
        left = Target(HANDOVER - [0.14, 0, 0], LEFT_FORWARD_ROLLED, GRIP_OPEN)
        return left, Target(HANDOVER + [0.03, 0, 0], RIGHT_FORWARD, GRIP_CLOSED)

    def left_approach(env):
        state["held"], _ = env.object_pose("cube")
        return Target(state["held"] - [0.005, 0, 0], LEFT_FORWARD_ROLLED, GRIP_OPEN), None

    def close_left(env):
        return Target(state["held"] - [0.005, 0, 0], LEFT_FORWARD_ROLLED, GRIP_CLOSED), None

    def open_right(env):
        return None, Target(HANDOVER + [0.03, 0, 0], RIGHT_FORWARD, GRIP_OPEN)

    def retreat_right(env):
        return None, Target(HANDOVER + [0.15, 0, 0.05], RIGHT_FORWARD, GRIP_OPEN)

    return [
        Stage(30, above_cube),
        Stage(20, descend),
        Stage(12, close_right),
        Stage(20, lift),
        Stage(40, to_handover),
        Stage(25, left_approach, track=True),
        Stage(12, close_left),
        Stage(10, open_right),
        Stage(20, retreat_right),
        Stage(20, _hold),
    ]


PEG_HALF_LENGTH = 0.06  # the peg's half length along its axis (world x at rest)
SOCKET_HALF_LENGTH = 0.06  # the socket tube's half length along its axis (world x at rest)
GRIP_OFFSET = 0.015  # grasp each part this far from its centre, towards its outer end (less torque to slip)
SOCKET_MEET = np.array([-0.06, 0.5, 0.18])  # where the left arm holds the socket's centre for the insertion


def insertion_stages() -> list[Stage]:
    """Both arms pick their part top-down at its outer end and lift it; the left holds the socket still
    while the right lines the peg's tip up with the socket's mouth and pushes it in along the socket's axis
    until it meets the pin inside. Alignment uses the parts' measured poses, so grasp offsets and slips are
    corrected."""
    state: dict[str, np.ndarray] = {}

    def above_parts(env):
        peg, _ = env.object_pose("peg")
        socket, _ = env.object_pose("socket")
        state["peg"] = np.array([peg[0] + GRIP_OFFSET, peg[1], GRASP_HEIGHT])
        state["socket"] = np.array([socket[0] - GRIP_OFFSET, socket[1], GRASP_HEIGHT])
        return (
            Target(state["socket"] + [0, 0, LIFT], LEFT_DOWN, GRIP_OPEN),
            Target(state["peg"] + [0, 0, LIFT], RIGHT_DOWN, GRIP_OPEN),
        )

    def descend(env):
        return Target(state["socket"], LEFT_DOWN, GRIP_OPEN), Target(state["peg"], RIGHT_DOWN, GRIP_OPEN)

    def close(env):
        return Target(state["socket"], LEFT_DOWN, GRIP_CLOSED), Target(state["peg"], RIGHT_DOWN, GRIP_CLOSED)

    def lift(env):
        up = [0, 0, LIFT]
        return (
            Target(state["socket"] + up, LEFT_DOWN, GRIP_CLOSED),
            Target(state["peg"] + up, RIGHT_DOWN, GRIP_CLOSED),
        )

    def peg_at(env, depth: float):
        """Right tool-point target putting the peg's tip `depth` inside the socket's mouth (< 0: outside)."""
        peg, peg_quat = env.object_pose("peg")
        socket, socket_quat = env.object_pose("socket")
        axis = _rotate(socket_quat, [1.0, 0, 0])  # socket axis, out of the mouth that faces the peg
        mouth = socket + SOCKET_HALF_LENGTH * axis
        tip = peg + _rotate(peg_quat, [-PEG_HALF_LENGTH, 0, 0])
        tcp, _ = env.tcp_pose("right")
        return tcp + (mouth - depth * axis) - tip  # move the whole hand by the tip's error

    def present_socket(env):
        socket, _ = env.object_pose("socket")
        tcp, _ = env.tcp_pose("left")
        state["left"] = tcp + SOCKET_MEET - socket
        right = Target(SOCKET_MEET + [0.2, 0, 0.03], RIGHT_DOWN, GRIP_CLOSED)
        return Target(state["left"], LEFT_DOWN, GRIP_CLOSED), right

    def align(env):
        return None, Target(peg_at(env, -0.03), RIGHT_DOWN, GRIP_CLOSED)

    def insert(env):
        return None, Target(peg_at(env, 0.045), RIGHT_DOWN, GRIP_CLOSED)

    return [
        Stage(35, above_parts),
        Stage(20, descend),
        Stage(12, close),
        Stage(25, lift),
        Stage(40, present_socket),
        Stage(40, align, track=True),
        Stage(30, insert, track=True),
        Stage(20, _hold),
    ]


def _rotate(quat: np.ndarray, vec) -> np.ndarray:
    out = np.zeros(3)
    mujoco.mju_rotVecQuat(out, np.asarray(vec, dtype=float), quat)
    return out


PLANS: dict[str, Callable[[], list[Stage]]] = {
    "transfer_cube": transfer_cube_stages,
    "insertion": insertion_stages,
}
