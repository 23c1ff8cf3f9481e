"""Meta-World v3 tasks with per-episode instructions, small fast renders and object annotations.

Differences from LeRobot's own `metaworld` env, and why:
- renders small (default 128 px) from a close upright camera with shadows, reflections and multisampling off:
  LeRobot's 480 px corner2 frame runs at a few steps per second on a CPU, with objects a few pixels wide;
- the instruction is drawn per episode from the task's phrasings of one split (train or held-out), so that
  language generalisation can be measured on phrasings never seen in training;
- every observation carries the per-object slots of `lerobot_awm.policy.objects` (gripper, object, second
  object, goal): class ids, poses, and boxes from a segmentation render;
- seeds are mapped into disjoint simulator-seed ranges for recording ("train") and evaluation ("eval");
- an optional novel appearance recolours the objects and the table with flat colours never used in training;
- the puck of reach, push and pick-place and the peg of peg-insert-side take one of several instances per
  scene, and `novel_objects` draws among instances never used in training (`object_instances.py`);
- goal-choice tasks (`push-blue`, ...) draw a second goal marker, so that only the instruction names the goal
  (`goal_choice.py`); their episodes report `did_other_task` in `final_info`.
"""

from __future__ import annotations

from typing import Any

import mujoco
import numpy as np
from gymnasium import spaces
from metaworld.env_dict import ALL_V3_ENVIRONMENTS, ML1_args_kwargs

from lerobot_awm.envs.env import SuiteEnv
from lerobot_awm.envs.fast_render import FreeCamera, SlotRenderer, geom_slots, paint, subtree_geoms
from lerobot_awm.envs.metaworld import goal_choice, object_instances
from lerobot_awm.envs.metaworld.tasks import NUM_SLOTS, SUITE
from lerobot_awm.policy.objects import POSE_DIM

CAMERA_VIEWS: dict[str, FreeCamera] = {
    # From the robot's front-right, above the table: every task's objects and goal markers are in view.
    "front": FreeCamera(lookat=(-0.05, 0.70, 0.08), distance=0.95, azimuth=145.0, elevation=-42.0),
    # From the far side of the table looking down at the robot: no arm occlusion of the objects.
    "top": FreeCamera(lookat=(0.0, 0.70, 0.05), distance=0.90, azimuth=-90.0, elevation=-60.0),
}
_HIDDEN_GROUP = 5  # MuJoCo draws geom and site groups 0-2 by default
# Sawyer parts that neither camera ever sees, at any hand position in Meta-World's mocap bounds (the pedestal,
# head and shoulder sit outside both views): 37k of the scene's 67k mesh triangles. Not drawing them leaves
# every frame identical and saves a third of the render time on a CPU (see tests/test_metaworld_suite.py).
OUT_OF_VIEW_BODIES = (
    "pedestal",
    "pedestal_feet",
    "controller_box",
    "torso",
    "right_arm_base_link",
    "right_l0",
    "right_l1",
    "right_l1_2",
    "head",
    "screen",
)
_IDENTITY_QUAT = np.array([1.0, 0.0, 0.0, 0.0])  # wxyz
# Flat colours for the novel-appearance setting: none is used by a training scene (which are textured).
NOVEL_OBJECT_COLOURS = np.array(
    [[0.55, 0.25, 0.85], [0.10, 0.80, 0.85], [0.95, 0.45, 0.05], [0.95, 0.35, 0.70], [0.15, 0.20, 0.60]]
)
NOVEL_TABLE_COLOURS = np.array([[0.80, 0.85, 0.95], [0.25, 0.30, 0.35], [0.90, 0.90, 0.80]])


class MetaWorldEnv(SuiteEnv):
    """One Meta-World task; `agent_pos` is (4,): hand xyz and gripper opening. See `SuiteEnv`."""

    suite = SUITE

    def __init__(self, task: str, *, novel_objects: bool = False, **kwargs: Any) -> None:
        super().__init__(task, **kwargs)
        self.novel_objects = bool(novel_objects)
        self.object_instance: object_instances.ObjectInstance | None = None  # the puck or peg, from reset
        self.action_space = spaces.Box(-1.0, 1.0, shape=(SUITE.action_dim,), dtype=np.float32)
        # Built on first reset: a vector env builds all its tasks' envs up front but runs one task at a time.
        self._sim = None
        self._raw: np.ndarray | None = None  # (39,) Meta-World state: hand, gripper, objects, previous, goal
        spec = self.spec_task
        self._choice = None
        if spec.goal_choice is not None:
            self._choice = goal_choice.scene_for(spec.goal_scene or spec.env_name)
        self._other_goal: np.ndarray | None = None  # (3,) the marker a goal-choice task must not use
        self._reached_other_goal = False

    @property
    def privileged_state(self) -> np.ndarray:
        """(39,) Meta-World state of the current step, goal included: what the scripted experts read."""
        if self._raw is None:
            raise RuntimeError("privileged_state: call reset() first")
        return self._raw

    def close(self) -> None:
        super().close()
        if self._sim is not None:
            self._sim.close()
            self._sim = None

    # ---- simulator ---------------------------------------------------------------------------------------

    def _ensure_sim(self) -> None:
        if self._sim is not None:
            return
        spec = self.spec_task
        env_class = ALL_V3_ENVIRONMENTS[spec.env_name]
        sim = (env_class if self._choice is None else goal_choice.with_second_marker(env_class))()
        if self._choice is not None:
            goal_choice.widen_goal_space(sim)
        # What MT1 + set_task do, minus sampling 50 goals up front: goal in the observation (the experts read
        # it), and a fresh layout from the env's seeded RNG at every reset.
        sim._partially_observable = False
        sim.__dict__.pop("sawyer_observation_space", None)  # cached with the goal bounds zeroed
        sim._set_task_called = True
        sim._freeze_rand_vec = False
        sim.seeded_rand_vec = True
        sim._set_task_inner(
            **{k: v for k, v in ML1_args_kwargs[spec.env_name]["kwargs"].items() if k != "task_id"}
        )
        sim.max_path_length = max(sim.max_path_length, self._max_episode_steps)
        model = sim.model

        self._object_bodies = [model.body(obj[1]).id if obj else None for obj in spec.objects]
        self._geom_slot = geom_slots(model, [model.body("hand").id, *self._object_bodies])  # (ngeom,)
        self._site_slot = np.full(model.nsite, -1)  # (nsite,)
        for s in range(model.nsite):
            if model.site(s).name == spec.goal_site:
                self._site_slot[s] = NUM_SLOTS - 1
            elif model.site(s).name == goal_choice.OTHER_GOAL_SITE:
                self._site_slot[s] = 2
            else:
                model.site_group[s] = _HIDDEN_GROUP  # helper markers (handle starts, peg ends, ...)
        hidden = [model.body(name).id for name in OUT_OF_VIEW_BODIES]
        model.geom_group[np.isin(model.geom_bodyid, hidden) & (model.geom_group < 3)] = _HIDDEN_GROUP
        # Geoms recoloured by the novel-appearance setting: the visible geoms of the objects and of the table.
        visible = model.geom_group < 3  # (ngeom,)
        self._novel_object_geoms = [np.flatnonzero(visible & (self._geom_slot == k)) for k in (1, 2)]
        table = subtree_geoms(model, model.body("tablelink").id)
        self._novel_table_geoms = table[visible[table]]
        instances = object_instances.INSTANCE_SETS.get(spec.env_name)
        self._instance_setter = None
        if instances is not None:
            self._instance_setter = object_instances.InstanceSetter(model, instances)
        self._sim = sim

    def _reset_scene(self, rng: np.random.Generator) -> None:
        self._ensure_sim()
        if self._instance_setter is not None:
            instances = self._instance_setter.instance_set
            self.object_instance = instances.choose(self.scene_seed, self.novel_objects)
            self._instance_setter.apply(self.object_instance)
            self._instance_setter.settle_before_reset(self._sim)
        if self.novel_appearance:
            model = self._sim.model
            first, second = NOVEL_OBJECT_COLOURS[rng.choice(len(NOVEL_OBJECT_COLOURS), size=2, replace=False)]
            paint(model, self._novel_object_geoms[0], first)
            paint(model, self._novel_object_geoms[1], second)
            paint(model, self._novel_table_geoms, NOVEL_TABLE_COLOURS[rng.integers(len(NOVEL_TABLE_COLOURS))])
        self._sim.seed(self.scene_seed)
        self._raw, _ = self._sim.reset()
        if self.object_instance is not None:
            self._instance_setter.place_on_table(self._sim, self.object_instance, self._raw)
        if self._choice is not None:
            self._other_goal = goal_choice.place_markers(
                self._sim, self._choice, self.scene_seed, self.spec_task.goal_choice
            )
            self._raw[36:39] = self._sim._target_pos  # the instructed goal, as the next steps will report it
            self._reached_other_goal = False

    def _simulate(self, action: np.ndarray) -> tuple[float, bool]:
        self._raw, reward, _, _, mw_info = self._sim.step(action.astype(np.float32))
        if self._choice is not None:
            at_other = goal_choice.at_goal(self._sim, self._raw, self._choice, self._other_goal)
            self._reached_other_goal |= at_other
        return reward, bool(mw_info["success"])

    def _final_info(self, is_success: bool) -> dict[str, Any]:
        if self._choice is None:
            return {}
        # Ever at the other goal and never at the instructed one: the instruction was not followed.
        return {"did_other_task": bool(self._reached_other_goal and not is_success)}

    # ---- observation -------------------------------------------------------------------------------------

    def _make_renderer(self) -> SlotRenderer:
        return SlotRenderer(
            self._sim.model,
            size=self.render_size,
            cameras={cam: CAMERA_VIEWS[cam] for cam in self.cameras},
            geom_slot=self._geom_slot,
            site_slot=self._site_slot,
            num_slots=NUM_SLOTS,
        )

    def _sim_data(self) -> mujoco.MjData:
        return self._sim.data

    def _agent_pos(self) -> np.ndarray:
        return self._raw[: SUITE.state_dim]

    def _poses(self) -> np.ndarray:
        sim, data, raw = self._sim, self._sim.data, self._raw
        poses = np.zeros((NUM_SLOTS, POSE_DIM))  # (K, 7)
        poses[0, :3] = sim.tcp_center
        poses[0, 3:] = data.body("hand").xquat
        if self._object_bodies[0] is not None:
            poses[1, :3] = raw[4:7]  # Meta-World's task point of the object (e.g. the handle of a drawer)
            poses[1, 3:] = data.xquat[self._object_bodies[0]]
        if self._other_goal is not None:
            poses[2, :3] = self._other_goal
            poses[2, 3:] = _IDENTITY_QUAT
        elif self._object_bodies[1] is not None:
            site = self.spec_task.second_object_site
            poses[2, :3] = data.site(site).xpos if site else data.xpos[self._object_bodies[1]]
            poses[2, 3:] = data.xquat[self._object_bodies[1]]
        poses[3, :3] = raw[36:39]
        poses[3, 3:] = _IDENTITY_QUAT
        return poses
