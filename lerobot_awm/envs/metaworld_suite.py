"""Meta-World language suite (the RoboCasa stand-in): Meta-World v3 tasks with instructions and objects.

Differences from LeRobot's own `metaworld` env, and why:
- renders small (default 128 px) from a close upright camera with shadows, reflections and multisampling off:
  LeRobot's 480 px corner2 frame runs at a few steps per second on a CPU, with objects a few pixels wide;
- the instruction is drawn per episode from the task's phrasings of one split (train or held-out), so that
  language generalisation can be measured on phrasings never seen in training;
- every observation carries the per-object slots of `lerobot_awm.objects` (gripper, object, second object,
  goal): class ids, poses, and boxes from a segmentation render;
- seeds are mapped into disjoint simulator-seed ranges for recording ("train") and evaluation ("eval");
- an optional novel appearance recolours the objects and the table with flat colours never used in training.
"""

from __future__ import annotations

import functools
import warnings
from collections.abc import Callable, Sequence
from typing import Any

import gymnasium as gym
import metaworld.policies
import mujoco
import numpy as np
from gymnasium import spaces
from lerobot.envs.utils import _LazyAsyncVectorEnv, freeze_after_episode_end
from metaworld.env_dict import ALL_V3_ENVIRONMENTS, ML1_args_kwargs

from lerobot_awm.envs.fast_render import FreeCamera, SlotRenderer
from lerobot_awm.envs.metaworld_tasks import (
    ACTION_DIM,
    DEFAULT_CAMERAS,
    DEFAULT_EPISODE_LENGTH,
    DEFAULT_RENDER_SIZE,
    FPS,
    NUM_SLOTS,
    SEEDS_PER_SPLIT,
    STATE_DIM,
    TASKS,
    canonical_task,
    check_episode_length,
    check_render_size,
    observation_layout,
    parse_cameras,
    resolve_tasks,
    sim_seed,
)
from lerobot_awm.envs.suites import observation_space
from lerobot_awm.objects import POSE_DIM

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


def _subtree(model: mujoco.MjModel, root: str) -> set[int]:
    """Ids of body `root` and all its descendants."""
    root_id = model.body(root).id
    out = set()
    for b in range(model.nbody):
        a = b
        while a != 0 and a != root_id:
            a = model.body_parentid[a]
        if a == root_id:
            out.add(b)
    return out


class MetaWorldLangEnv(gym.Env):
    """One Meta-World task with per-episode instructions, small fast renders and object annotations."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": FPS}

    def __init__(
        self,
        task: str,
        *,
        seed_split: str = "eval",
        instruction_split: str = "train",
        render_size: int = DEFAULT_RENDER_SIZE,
        cameras: str | Sequence[str] = DEFAULT_CAMERAS,
        episode_length: int = DEFAULT_EPISODE_LENGTH,
        novel_appearance: bool = False,
        render_mode: str = "rgb_array",
    ):
        super().__init__()
        if canonical_task(task) not in TASKS:
            resolve_tasks(task)  # raises the error naming the known tasks and suites
            raise ValueError(f"task: {task!r} is a suite; MetaWorldLangEnv runs one task (see create_envs)")
        self.spec_task = TASKS[canonical_task(task)]
        self.task = self.spec_task.name
        sim_seed(0, seed_split)  # validates seed_split
        self.seed_split = seed_split
        self._instructions = self.spec_task.instructions(instruction_split)
        self.instruction_split = instruction_split
        self.render_size = check_render_size(render_size)
        self.cameras = parse_cameras(cameras)
        self._max_episode_steps = check_episode_length(episode_length)
        self.novel_appearance = bool(novel_appearance)
        if render_mode != "rgb_array":
            raise ValueError(f"render_mode: only 'rgb_array' is supported, got {render_mode!r}")
        self.render_mode = render_mode
        self.task_description = self._instructions[0]  # redrawn at every reset

        self._layout = observation_layout(self.cameras, self.render_size)
        self.observation_space = observation_space(self._layout)
        self.action_space = spaces.Box(-1.0, 1.0, shape=(ACTION_DIM,), dtype=np.float32)

        # Built on first reset, so that vector-env workers each create their own GL context.
        self._sim = None
        self._renderer: SlotRenderer | None = None
        self._raw: np.ndarray | None = None  # (39,) Meta-World state: hand, gripper, objects, previous, goal
        self._steps = 0
        self._last_obs: dict[str, Any] | None = None


    # ---- simulator ---------------------------------------------------------------------------------------

    def _ensure_sim(self) -> None:
        if self._sim is not None:
            return
        spec = self.spec_task
        sim = ALL_V3_ENVIRONMENTS[spec.env_name]()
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

        slot_bodies = [_subtree(model, "hand")]
        slot_bodies += [_subtree(model, obj[1]) if obj else set() for obj in spec.objects]
        geom_slot = np.full(model.ngeom, -1)
        for g in range(model.ngeom):
            for k, bodies in enumerate(slot_bodies):
                if model.geom_bodyid[g] in bodies:
                    geom_slot[g] = k
        site_slot = np.full(model.nsite, -1)
        for s in range(model.nsite):
            if model.site(s).name == spec.goal_site:
                site_slot[s] = NUM_SLOTS - 1
            else:
                model.site_group[s] = _HIDDEN_GROUP  # helper markers (handle starts, peg ends, ...)
        hidden = [model.body(name).id for name in OUT_OF_VIEW_BODIES]
        model.geom_group[np.isin(model.geom_bodyid, hidden) & (model.geom_group < 3)] = _HIDDEN_GROUP
        self._object_bodies = [model.body(obj[1]).id if obj else None for obj in spec.objects]
        # Geoms recoloured by the novel-appearance setting: the visible geoms of the objects and of the table.
        visible = model.geom_group < 3
        self._novel_object_geoms = [np.flatnonzero(visible & (geom_slot == k)) for k in (1, 2)]
        table = _subtree(model, "tablelink")
        self._novel_table_geoms = np.flatnonzero(visible & np.isin(model.geom_bodyid, list(table)))

        self._renderer = SlotRenderer(
            model,
            self.render_size,
            {cam: CAMERA_VIEWS[cam] for cam in self.cameras},
            geom_slot,
            site_slot,
            NUM_SLOTS,
        )
        self._sim = sim

    def _apply_novel_appearance(self, rng: np.random.Generator) -> None:
        model = self._sim.model
        first, second = NOVEL_OBJECT_COLOURS[rng.choice(len(NOVEL_OBJECT_COLOURS), size=2, replace=False)]
        table = NOVEL_TABLE_COLOURS[rng.integers(len(NOVEL_TABLE_COLOURS))]
        pairs = ((self._novel_object_geoms[0], first), (self._novel_object_geoms[1], second))
        for geoms, rgb in (*pairs, (self._novel_table_geoms, table)):
            model.geom_matid[geoms] = -1  # a material (and its texture) would override the colour
            model.geom_rgba[geoms, :3] = rgb
            model.geom_rgba[geoms, 3] = 1.0

    @property
    def privileged_state(self) -> np.ndarray:
        """(39,) Meta-World state of the current step, goal included: what the scripted experts read."""
        if self._raw is None:
            raise RuntimeError("privileged_state: call reset() first")
        return self._raw

    # ---- gymnasium API -----------------------------------------------------------------------------------

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        self._ensure_sim()
        user_seed = int(self.np_random.integers(SEEDS_PER_SPLIT)) if seed is None else seed
        world_seed = sim_seed(user_seed, self.seed_split)
        rng = np.random.default_rng(world_seed)  # instruction and appearance: fixed by the scene seed
        self.task_description = self._instructions[rng.integers(len(self._instructions))]
        if self.novel_appearance:
            self._apply_novel_appearance(rng)
        self._sim.seed(world_seed)
        self._raw, _ = self._sim.reset()
        self._steps = 0
        obs = self._observation()
        return obs, {"is_success": False, "task": self.task, "sim_seed": world_seed}

    def step(self, action: np.ndarray):
        if self._raw is None:
            raise RuntimeError("step: call reset() first")
        if self._steps >= self._max_episode_steps:
            raise RuntimeError(f"step: the episode ended after {self._steps} steps; call reset()")
        action = np.asarray(action, dtype=np.float32)
        if action.shape != (ACTION_DIM,):
            raise ValueError(f"action: expected shape ({ACTION_DIM},), got {action.shape}")
        raw, reward, _, _, mw_info = self._sim.step(np.clip(action, -1.0, 1.0))
        self._raw = raw
        self._steps += 1
        is_success = bool(mw_info["success"])
        terminated = is_success
        truncated = not terminated and self._steps >= self._max_episode_steps
        info = {"is_success": is_success, "task": self.task}
        if terminated or truncated:
            info["final_info"] = {"task": self.task, "is_success": is_success}
        return self._observation(), float(reward), terminated, truncated, info

    def render(self) -> np.ndarray:
        """The first camera's frame of the current step, (H, W, 3) uint8."""
        if self._last_obs is None:
            raise RuntimeError("render: call reset() first")
        return self._last_obs["pixels"][self.cameras[0]].copy()

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None
        if self._sim is not None:
            self._sim.close()
            self._sim = None

    # ---- observation -------------------------------------------------------------------------------------

    def _poses(self) -> np.ndarray:
        """(K, 7) slot poses: position xyz and quaternion wxyz; zeros for an empty slot."""
        sim, spec, data, raw = self._sim, self.spec_task, self._sim.data, self._raw
        poses = np.zeros((NUM_SLOTS, POSE_DIM))
        poses[0, :3] = sim.tcp_center
        poses[0, 3:] = data.body("hand").xquat
        if self._object_bodies[0] is not None:
            poses[1, :3] = raw[4:7]  # Meta-World's task point of the object (e.g. the handle of a drawer)
            poses[1, 3:] = data.xquat[self._object_bodies[0]]
        if self._object_bodies[1] is not None:
            site = spec.second_object_site
            poses[2, :3] = data.site(site).xpos if site else data.xpos[self._object_bodies[1]]
            poses[2, 3:] = data.xquat[self._object_bodies[1]]
        poses[3, :3] = raw[36:39]
        poses[3, 3:] = _IDENTITY_QUAT
        return poses

    def _observation(self) -> dict[str, Any]:
        frames = self._renderer.render(self._sim.data)
        class_id = self.spec_task.slot_classes()
        obs: dict[str, Any] = {
            "pixels": {cam: frames[cam][0] for cam in self.cameras},
            "agent_pos": self._raw[:STATE_DIM].astype(np.float32),
            "objects.present": (class_id >= 0).astype(np.float32),
            "objects.class_id": class_id,
            "objects.pose": self._poses().astype(np.float32),
        }
        for cam in self.cameras:
            obs[f"objects.box.{cam}"] = frames[cam][1]
        self._last_obs = obs
        return obs


class MetaWorldExpert:
    """Meta-World's scripted policy for the env's task, reading the env's privileged state."""

    def __init__(self, env: gym.Env):
        self._env = env.unwrapped
        if not isinstance(self._env, MetaWorldLangEnv):
            raise TypeError(f"env: expected a MetaWorldLangEnv, got {type(self._env).__name__}")
        self._policy = getattr(metaworld.policies, self._env.spec_task.expert)()

    def reset(self) -> None:
        """Nothing to plan: Meta-World's experts are stateless."""

    def act(self) -> np.ndarray:
        with warnings.catch_warnings():
            # Meta-World's experts warn whenever their gain saturates the action; it is clipped here anyway.
            warnings.filterwarnings("ignore", message=r"Constant\(s\) may be too high")
            action = self._policy.get_action(self._env.privileged_state)
        return np.clip(action, -1.0, 1.0).astype(np.float32)  # (4,)


class MetaWorldSuite:
    """The recorder's view of this suite (see lerobot_awm.envs.suites)."""

    name = "metaworld"
    fps = FPS
    robot_type = "sawyer"

    @staticmethod
    def resolve_tasks(spec: str) -> list[str]:
        return resolve_tasks(spec)

    @staticmethod
    def make_env(task: str, **kwargs: Any) -> MetaWorldLangEnv:
        return MetaWorldLangEnv(task, **kwargs)

    @staticmethod
    def make_expert(env: gym.Env) -> MetaWorldExpert:
        return MetaWorldExpert(env)


SUITE = MetaWorldSuite()


def create_metaworld_lang_envs(
    task: str,
    n_envs: int,
    gym_kwargs: dict[str, Any],
    env_cls: Callable[[Sequence[Callable[[], gym.Env]]], Any],
) -> dict[str, dict[int, Any]]:
    """{task name: {0: vector env of n_envs}}: one group per task, so lerobot-eval reports each task's success
    under its name in `per_group` and `per_task`, and the overall success across tasks in `overall`."""
    if not isinstance(n_envs, int) or n_envs <= 0:
        raise ValueError(f"n_envs: expected a positive int, got {n_envs!r}")
    out: dict[str, dict[int, Any]] = {}
    cached = None
    for name in resolve_tasks(task):
        factory = freeze_after_episode_end(functools.partial(MetaWorldLangEnv, name, **gym_kwargs))
        fns = [factory for _ in range(n_envs)]
        if env_cls is gym.vector.AsyncVectorEnv:
            # _LazyAsyncVectorEnv wraps its factories in freeze_after_episode_end itself.
            raw_fns = [functools.partial(MetaWorldLangEnv, name, **gym_kwargs) for _ in range(n_envs)]
            lazy = _LazyAsyncVectorEnv(raw_fns, *(cached or (None, None, None)))
            cached = cached or (lazy.observation_space, lazy.action_space, lazy.metadata)
            out[name] = {0: lazy}
        else:
            out[name] = {0: env_cls(fns)}
    return out
