"""The gymnasium env and expert bases of every suite: argument checks, seeds, episodes, actions, observations.

Subclasses (`metaworld/env.py`, `aloha/env.py`) only build and step their simulator; everything a policy,
lerobot-eval or the recorder relies on behaves the same in every suite.
"""

from __future__ import annotations

import abc
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any, ClassVar

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from lerobot_awm.envs.outcomes import append_outcome
from lerobot_awm.envs.suites import (
    DEFAULT_RENDER_SIZE,
    SEEDS_PER_SPLIT,
    Layout,
    Suite,
    check_episode_length,
    check_render_size,
    check_seed_split,
    sim_seed,
)
from lerobot_awm.policy.objects import OBJECT_VOCABULARY

if TYPE_CHECKING:
    import mujoco

    from lerobot_awm.envs.fast_render import SlotRenderer


def observation_space(layout: Layout) -> spaces.Dict:
    """The env's gymnasium observation space for an `observation_layout`."""
    pixels, rest = {}, {}
    for env_key, (_, shape) in layout.items():
        if env_key.startswith("pixels/"):
            pixels[env_key.removeprefix("pixels/")] = spaces.Box(0, 255, shape=shape, dtype=np.uint8)
        elif env_key == "objects.class_id":
            rest[env_key] = spaces.Box(-1, len(OBJECT_VOCABULARY) - 1, shape=shape, dtype=np.float32)
        elif env_key == "objects.present" or env_key.startswith("objects.box."):
            rest[env_key] = spaces.Box(0.0, 1.0, shape=shape, dtype=np.float32)
        else:
            rest[env_key] = spaces.Box(-np.inf, np.inf, shape=shape, dtype=np.float32)
    return spaces.Dict({"pixels": spaces.Dict(pixels), **rest})


class SuiteEnv(gym.Env, abc.ABC):
    """One task of a suite with per-episode instructions, small fast renders and object annotations.

    Observation (LeRobot's convention; `preprocess_observation` maps it to the keys on the right):
        pixels/<cam>      (S, S, 3) uint8    -> observation.images.<cam>
        agent_pos         (D,)      float32  -> observation.state
        objects.present   (K,)      float32  -> observation.objects.present    (policy/objects.py)
        objects.class_id  (K,)      float32  -> observation.objects.class_id
        objects.pose      (K, 7)    float32  -> observation.objects.pose
        objects.box.<cam> (K, 4)    float32  -> observation.objects.box.<cam>

    An episode ends at success (terminated) or after `episode_length` steps (truncated); its last step also
    carries `info["final_info"]`, where lerobot-eval reads success. Actions must be finite; values outside
    the action space are clipped to it, as the recorder does before it records an action.

    A subclass sets `suite` and `action_space` and implements the simulator hooks at the end of this class.
    """

    suite: ClassVar[Suite]

    def __init__(
        self,
        task: str,
        *,
        seed_split: str = "eval",
        instruction_split: str = "train",
        render_size: int = DEFAULT_RENDER_SIZE,
        cameras: str | Sequence[str] | None = None,  # None: the suite's first camera
        episode_length: int | None = None,  # None: the suite's default
        novel_appearance: bool = False,
        outcomes_file: str | None = None,  # append every finished episode's outcome here (envs/outcomes.py)
        evaluation_id: str | None = None,  # names the evaluation in those lines (one per create_envs)
        render_mode: str = "rgb_array",
    ) -> None:
        super().__init__()
        suite = self.suite
        self.spec_task = suite.get_task(task)
        self.task = self.spec_task.name
        self.seed_split = check_seed_split(seed_split)
        self._instructions = self.spec_task.instructions(instruction_split)
        self.instruction_split = instruction_split
        self.render_size = check_render_size(render_size)
        self.cameras = suite.parse_cameras(suite.cameras[0] if cameras is None else cameras)
        self._max_episode_steps = check_episode_length(
            suite.default_episode_length if episode_length is None else episode_length
        )
        self.novel_appearance = bool(novel_appearance)
        self.outcomes_file = outcomes_file
        self.evaluation_id = evaluation_id
        if render_mode != "rgb_array":
            raise ValueError(f"render_mode: only 'rgb_array' is supported, got {render_mode!r}")
        self.render_mode = render_mode
        self.metadata = {"render_modes": ["rgb_array"], "render_fps": suite.fps}
        self.observation_space = observation_space(suite.observation_layout(self.cameras, self.render_size))
        self.task_description = self._instructions[0]  # redrawn at every reset

        # Built on first use, so that each vector-env worker creates its own GL context.
        self._renderer: SlotRenderer | None = None
        self.scene_seed: int | None = None
        self._steps = 0
        self._done = True
        self._last_obs: dict[str, Any] | None = None

    # ---- gymnasium API ------------------------------------------------------------------------------------

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        user_seed = int(self.np_random.integers(SEEDS_PER_SPLIT)) if seed is None else seed
        self.scene_seed = sim_seed(user_seed, self.seed_split)
        rng = np.random.default_rng(self.scene_seed)  # instruction and appearance: fixed by the scene seed
        self.task_description = self._instructions[rng.integers(len(self._instructions))]
        self._reset_scene(rng)
        self._steps = 0
        self._done = False
        return self._observation(), {"is_success": False, "task": self.task, "sim_seed": self.scene_seed}

    def step(self, action: np.ndarray):
        if self._done:
            raise RuntimeError("step: the episode has ended (or never started); call reset()")
        reward, is_success = self._simulate(self._checked_action(action))
        self._steps += 1
        truncated = not is_success and self._steps >= self._max_episode_steps
        self._done = is_success or truncated
        info: dict[str, Any] = {"is_success": is_success, "task": self.task}
        if self._done:
            info["final_info"] = {"task": self.task, "is_success": is_success, **self._final_info(is_success)}
            if self.outcomes_file is not None:
                where = {
                    "sim_seed": self.scene_seed,
                    "evaluation": self.evaluation_id,
                    "instruction": self.task_description,
                }
                append_outcome(self.outcomes_file, {**info["final_info"], **where})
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

    # ---- shared mechanics ---------------------------------------------------------------------------------

    def _checked_action(self, action: np.ndarray) -> np.ndarray:
        """(A,) float64 action clipped to the action space; a wrong shape or a non-finite value is an error.

        Clipping (not an error) because policies overshoot the bounds by design: the recorder clips too."""
        action = np.asarray(action, dtype=np.float64)
        shape = self.action_space.shape
        expected = f"shape {shape} of finite values ({self.suite.action_doc})"
        if action.shape != shape:
            raise ValueError(f"action: expected {expected}, got shape {action.shape}")
        if not np.isfinite(action).all():
            raise ValueError(f"action: expected {expected}, got non-finite values {action.tolist()}")
        return np.clip(action, self.action_space.low, self.action_space.high)

    def _observation(self) -> dict[str, Any]:
        if self._renderer is None:
            self._renderer = self._make_renderer()
        frames = self._renderer.render(self._sim_data())  # camera -> (rgb (S, S, 3), boxes (K, 4))
        class_id = self.spec_task.slot_classes()  # (K,)
        obs: dict[str, Any] = {
            "pixels": {cam: frames[cam][0] for cam in self.cameras},
            "agent_pos": self._agent_pos().astype(np.float32),
            "objects.present": (class_id >= 0).astype(np.float32),
            "objects.class_id": class_id,
            "objects.pose": self._poses().astype(np.float32),
        }
        for cam in self.cameras:
            obs[f"objects.box.{cam}"] = frames[cam][1]
        self._last_obs = obs
        return obs

    # ---- simulator hooks ----------------------------------------------------------------------------------

    @abc.abstractmethod
    def _reset_scene(self, rng: np.random.Generator) -> None:
        """Reset the simulation to the scene of `self.scene_seed`; `rng` draws the novel appearance."""

    @abc.abstractmethod
    def _simulate(self, action: np.ndarray) -> tuple[float, bool]:
        """Apply one checked (A,) float64 action for one control step -> (reward, success)."""

    def _final_info(self, is_success: bool) -> dict[str, Any]:
        """Outcomes besides success that the episode's last step reports (none by default)."""
        return {}

    @abc.abstractmethod
    def _make_renderer(self) -> SlotRenderer:
        """The renderer of this env's cameras and object slots."""

    @abc.abstractmethod
    def _sim_data(self) -> mujoco.MjData:
        """The simulation state to render."""

    @abc.abstractmethod
    def _agent_pos(self) -> np.ndarray:
        """(D,) proprioceptive state."""

    @abc.abstractmethod
    def _poses(self) -> np.ndarray:
        """(K, 7) slot poses: position xyz and quaternion wxyz; zeros for an empty slot."""


class SuiteExpert(abc.ABC):
    """A scripted demonstrator bound to one env of its suite; it may read the env's privileged state.

    Call `reset()` right after every `env.reset()`, then `act()` once per step for the (A,) float32 action.
    """

    env_class: ClassVar[type[SuiteEnv]]

    def __init__(self, env: gym.Env) -> None:
        base = env.unwrapped
        if not isinstance(base, self.env_class):
            raise TypeError(
                f"env: expected a {self.env_class.__name__} or a wrapper of one, got {type(base).__name__}"
            )
        self.env = base

    @abc.abstractmethod
    def reset(self) -> None:
        """Plan for the episode that `env.reset()` just began."""

    @abc.abstractmethod
    def act(self) -> np.ndarray:
        """(A,) float32 action for the env's current state."""
