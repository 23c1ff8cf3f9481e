"""Goal-choice scenes: a Meta-World scene with two goal markers of different colours, where only the
instruction says which one to use.

Every task of a pair (`push-blue`, `push-green`) builds the same scene from the same seed: Meta-World draws
its goal as usual, a second goal is drawn from a generator of the scene seed alone, and which of the two is
blue is drawn from it too. The instructed marker then becomes Meta-World's target (its success check and the
scripted expert use it unchanged); the other one is only drawn, and reaching it is counted as "did the other
task". So the first observation of an episode does not depend on the instruction, and a policy that ignores
the instruction succeeds about half of the time.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np
from gymnasium.spaces import Box

from lerobot_awm.envs.metaworld.tasks import GOAL_COLOURS

OTHER_GOAL_SITE = "goal_other"
_SCENE_STREAM = 7  # second word of the scene generator's seed, so it never shares a stream with other draws
# Where the two goals may lie (xy, metres): Meta-World's goal range widened along x, so that two goals
# `MIN_SEPARATION` apart fit in every scene; the hand reaches all of it.
GOAL_XY_LOW = np.array([-0.2, 0.78])
GOAL_XY_HIGH = np.array([0.2, 0.9])
MIN_SEPARATION = 0.15  # between the goals and from each goal to the object (xy), > twice every success radius


@dataclass(frozen=True)
class GoalChoiceScene:
    """What Meta-World's success check puts at the goal, within which radius, and the goal heights."""

    moved: str  # "hand" (Meta-World's tcp centre) or "object" (its task point, obs[4:7])
    radius: float  # Meta-World's own success radius for this env (m)
    goal_on_table: bool  # the goal's height is the object's (push); else drawn from the env's goal range
    # Both goals at this height (m) instead: one camera then tells a marker's 3D position from its pixels,
    # where a height drawn from the goal range leaves it anywhere along the camera's ray. None: drawn.
    goal_height: float | None = None
    marker_radius: float | None = None  # both markers' sphere radius (m); None: Meta-World's (0.02)


# Keyed by Meta-World env name (the scene of a task whose `goal_scene` is unset) or by a `goal_scene` name.
SCENES: dict[str, GoalChoiceScene] = {
    "reach-v3": GoalChoiceScene(moved="hand", radius=0.05, goal_on_table=False),
    "push-v3": GoalChoiceScene(moved="object", radius=0.05, goal_on_table=True),
    "pick-place-v3": GoalChoiceScene(moved="object", radius=0.07, goal_on_table=False),
    # Markers 4 px wide at 96 px and at any height were not found by any policy trained here
    # (README, "Language that decides the goal"): these lie on the table and are twice as wide.
    "reach-table": GoalChoiceScene(
        moved="hand", radius=0.05, goal_on_table=False, goal_height=0.04, marker_radius=0.04
    ),
}


def scene_for(name: str) -> GoalChoiceScene:
    if name not in SCENES:
        raise ValueError(f"goal_choice: {name!r} has no goal-choice scene ({sorted(SCENES)})")
    return SCENES[name]


def with_second_marker(env_class: type) -> type:
    """`env_class` (a Meta-World env) whose model has a second goal marker site, `OTHER_GOAL_SITE`."""

    def initialize_simulation(self) -> tuple[mujoco.MjModel, mujoco.MjData]:
        spec = mujoco.MjSpec.from_file(self.fullpath)
        goal = spec.site("goal")
        spec.worldbody.add_site(name=OTHER_GOAL_SITE, pos=goal.pos, size=goal.size, rgba=goal.rgba)
        model = spec.compile()
        # As gymnasium's MujocoEnv does: never shrink the offscreen buffer below the env's render size.
        model.vis.global_.offwidth = max(model.vis.global_.offwidth, self.width)
        model.vis.global_.offheight = max(model.vis.global_.offheight, self.height)
        return model, mujoco.MjData(model)

    return type(
        f"GoalChoice{env_class.__name__}", (env_class,), {"_initialize_simulation": initialize_simulation}
    )


def widen_goal_space(sim) -> None:
    """Let the goal range cover both goals: Meta-World clips the goal in its observation (what the expert
    reads) to `goal_space`. Call before the env caches its observation space."""
    low, high = sim.goal_space.low.copy(), sim.goal_space.high.copy()
    low[:2], high[:2] = np.minimum(low[:2], GOAL_XY_LOW), np.maximum(high[:2], GOAL_XY_HIGH)
    sim.goal_space = Box(low, high, dtype=np.float64)


def place_markers(sim, scene: GoalChoiceScene, scene_seed: int, instructed: str) -> np.ndarray:
    """Draw the scene's second goal and the colours, make the `instructed` marker Meta-World's target and
    return the other goal's position (3,). Call right after `sim.reset()`; nothing here depends on
    `instructed` except which marker is the target."""
    rng = np.random.default_rng([scene_seed, _SCENE_STREAM])
    first = np.array(sim._target_pos, dtype=np.float64)  # (3,) Meta-World's own goal for this seed
    object_xy = np.asarray(sim._get_pos_objects()[:2])
    while True:
        xy = rng.uniform(GOAL_XY_LOW, GOAL_XY_HIGH)
        if (
            np.linalg.norm(xy - first[:2]) >= MIN_SEPARATION
            and np.linalg.norm(xy - object_xy) >= MIN_SEPARATION
        ):
            break
    low, high = sim.goal_space.low[2], sim.goal_space.high[2]
    height = first[2] if scene.goal_on_table else rng.uniform(low, high)
    if scene.goal_height is not None:
        first[2] = height = scene.goal_height
    second = np.array([*xy, height])
    goals = (first, second) if rng.random() < 0.5 else (second, first)
    by_colour = dict(zip(GOAL_COLOURS, goals, strict=True))  # colour -> (3,)
    other_colour = next(c for c in GOAL_COLOURS if c != instructed)
    model = sim.model
    sim._target_pos = by_colour[instructed].copy()
    model.site("goal").pos = by_colour[instructed]
    model.site("goal").rgba = GOAL_COLOURS[instructed]
    model.site(OTHER_GOAL_SITE).pos = by_colour[other_colour]
    model.site(OTHER_GOAL_SITE).rgba = GOAL_COLOURS[other_colour]
    if scene.marker_radius is not None:
        for site in ("goal", OTHER_GOAL_SITE):
            model.site(site).size[0] = scene.marker_radius
    mujoco.mj_forward(model, sim.data)
    return by_colour[other_colour].copy()


def at_goal(sim, raw: np.ndarray, scene: GoalChoiceScene, goal: np.ndarray) -> bool:
    """Meta-World's success check of this scene, against `goal` (3,) instead of its target."""
    point = sim.tcp_center if scene.moved == "hand" else raw[4:7]
    return bool(np.linalg.norm(np.asarray(point) - goal) <= scene.radius)
