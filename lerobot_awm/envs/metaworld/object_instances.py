"""Object instances: the puck of Meta-World's reach, push and pick-place scenes and the peg of peg-insert-side
in several shapes, sizes and colours, of which 20% never appear in training data (the paper's "novel objects"
column).

Every scene draws its instance from a generator of the scene seed alone: training and test scenes draw among
the training instances, and `novel_objects=True` draws among the held-out ones instead. An instance is applied
to the compiled model at reset (MuJoCo reads geom type, size and colour, and site positions, at run time; the
bounding radius and box that its collision broad phase uses are set with them), and the object is placed
resting on the table at its own half-height. The scripted experts aim at the object's centre (pucks) or at the
peg's grasp site, which follows the instance's top, so they grasp, push and insert every instance without
change. The object's mass and inertia stay Meta-World's: a policy sees the instance, not its weight.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import mujoco
import numpy as np

METAWORLD_REST_HEIGHT = 0.02  # where Meta-World's scenes place an object's body before it settles
_INSTANCE_STREAM = 11  # second word of the instance generator's seed: never shared with other draws


@dataclass(frozen=True)
class ObjectInstance:
    name: str
    shape: str  # "cylinder" (its axis vertical) or "box"
    half_extents: tuple[float, float, float]  # (x, y, z) in the object's body frame, metres; z is up
    rgb: tuple[float, float, float] | None  # None: the scene's own colour or material
    heldout: bool  # never drawn into training data

    @property
    def half_height(self) -> float:
        return self.half_extents[2]


@dataclass(frozen=True)
class InstanceSet:
    """The instances one scene's object takes, and where that object lives in the scene's model."""

    body: str  # the object's body, whose free joint places it
    geom: str  # its one geom
    instances: tuple[ObjectInstance, ...]
    # Site positions (body frame) that follow the instance, from its half-extents: what the experts and the
    # success checks read.
    sites: Callable[[np.ndarray], dict[str, tuple[float, float, float]]] = field(default=lambda extents: {})

    def choose(self, scene_seed: int, novel: bool) -> ObjectInstance:
        """The instance of scene `scene_seed`: a held-out one when `novel`, else a training one."""
        pool = [instance for instance in self.instances if instance.heldout == novel]
        return pool[np.random.default_rng([scene_seed, _INSTANCE_STREAM]).integers(len(pool))]


PUCKS = InstanceSet(
    body="obj",
    geom="objGeom",
    instances=(  # name, shape, half-extents, colour, held out
        ObjectInstance("wooden puck", "cylinder", (0.020, 0.020, 0.020), None, False),  # Meta-World's
        ObjectInstance("orange puck", "cylinder", (0.017, 0.017, 0.020), (0.95, 0.55, 0.10), False),
        ObjectInstance("flat yellow puck", "cylinder", (0.023, 0.023, 0.016), (0.95, 0.85, 0.20), False),
        ObjectInstance("tall white puck", "cylinder", (0.020, 0.020, 0.025), (0.90, 0.90, 0.90), False),
        ObjectInstance("wide pink puck", "cylinder", (0.025, 0.025, 0.014), (0.95, 0.50, 0.70), False),
        ObjectInstance("red cube", "box", (0.018, 0.018, 0.018), (0.80, 0.10, 0.10), False),
        ObjectInstance("brown block", "box", (0.020, 0.016, 0.020), (0.50, 0.30, 0.15), False),
        ObjectInstance("tall black block", "box", (0.016, 0.016, 0.022), (0.15, 0.15, 0.15), False),
        ObjectInstance("thin teal puck", "cylinder", (0.015, 0.015, 0.024), (0.10, 0.70, 0.70), True),
        ObjectInstance("flat purple block", "box", (0.023, 0.023, 0.015), (0.50, 0.25, 0.80), True),
    ),
)


def _peg_sites(extents: np.ndarray) -> dict[str, tuple[float, float, float]]:
    """Meta-World's peg sites for a peg of half-extents (length, width, height): the head and the end 2 cm
    inside the peg's ends (success reads the head), the grasp point 5 mm under its top. The green peg's own
    instance gives Meta-World's positions."""
    length, _, height = extents
    return {
        "pegHead": (-(length - 0.02), 0.0, 0.0),
        "pegEnd": (length - 0.02, 0.0, 0.0),
        "pegGrasp": (0.03, 0.0, height - 0.005),
    }


# Long along x (towards the hole). None is lower than Meta-World's peg: the hand cannot reach below its grasp
# height, and the fingers would close above a flatter peg.
PEGS = InstanceSet(
    body="peg",
    geom="peg",
    sites=_peg_sites,
    instances=(  # name, shape, half-extents, colour, held out
        ObjectInstance("green peg", "box", (0.120, 0.015, 0.015), None, False),  # Meta-World's
        ObjectInstance("blue peg", "box", (0.120, 0.015, 0.015), (0.15, 0.35, 0.90), False),
        ObjectInstance("short orange peg", "box", (0.100, 0.015, 0.015), (0.95, 0.55, 0.10), False),
        ObjectInstance("long yellow peg", "box", (0.130, 0.015, 0.015), (0.95, 0.85, 0.20), False),
        ObjectInstance("narrow white bar", "box", (0.120, 0.012, 0.015), (0.90, 0.90, 0.90), False),
        ObjectInstance("thick red peg", "box", (0.120, 0.018, 0.018), (0.80, 0.10, 0.10), False),
        ObjectInstance("wide brown bar", "box", (0.120, 0.018, 0.015), (0.50, 0.30, 0.15), False),
        ObjectInstance("tall black bar", "box", (0.120, 0.012, 0.018), (0.15, 0.15, 0.15), False),
        ObjectInstance("long narrow teal bar", "box", (0.130, 0.012, 0.016), (0.10, 0.70, 0.70), True),
        ObjectInstance("short thick purple peg", "box", (0.105, 0.017, 0.017), (0.50, 0.25, 0.80), True),
    ),
)

# The Meta-World envs whose object takes instances (goal-choice scenes share their env's).
INSTANCE_SETS: dict[str, InstanceSet] = {
    "reach-v3": PUCKS,
    "push-v3": PUCKS,
    "pick-place-v3": PUCKS,
    "peg-insert-side-v3": PEGS,
}


class InstanceSetter:
    """Applies one set's instances to a compiled model's object geom, restoring the scene's colour or
    material for those that keep it."""

    def __init__(self, model: mujoco.MjModel, instance_set: InstanceSet) -> None:
        self._model = model
        self.instance_set = instance_set
        self._geom = model.geom(instance_set.geom).id
        self._material = int(model.geom_matid[self._geom])
        self._rgba = model.geom_rgba[self._geom].copy()
        rotation = np.zeros(9)
        mujoco.mju_quat2Mat(rotation, model.geom_quat[self._geom])
        # (3, 3): [j, i] = 1 where the geom's axis i lies along the body's axis j (geoms are axis-aligned).
        self._geom_axes = np.abs(rotation.reshape(3, 3)).round()

    def apply(self, instance: ObjectInstance) -> None:
        model, geom = self._model, self._geom
        half = self._geom_axes.T @ np.array(instance.half_extents)  # (3,) in the geom's own frame
        if instance.shape == "box":
            model.geom_type[geom] = mujoco.mjtGeom.mjGEOM_BOX
            model.geom_size[geom] = half
            model.geom_rbound[geom] = float(np.linalg.norm(half))
        else:
            model.geom_type[geom] = mujoco.mjtGeom.mjGEOM_CYLINDER
            model.geom_size[geom] = (half[0], half[2], 0.0)
            model.geom_rbound[geom] = float(np.hypot(half[0], half[2]))
        model.geom_aabb[geom] = np.concatenate([np.zeros(3), half])
        if instance.rgb is None:
            model.geom_matid[geom] = self._material
            model.geom_rgba[geom] = self._rgba
        else:
            model.geom_matid[geom] = -1
            model.geom_rgba[geom] = (*instance.rgb, 1.0)
        for name, position in self.instance_set.sites(np.array(instance.half_extents)).items():
            model.site(name).pos = position

    def settle_before_reset(self, sim) -> None:
        """Put the object back at Meta-World's resting height before `sim.reset()`, which reads the object's
        current height into the new scene (e.g. push's goal height): scenes then never depend on the instance
        of the episode before."""
        position = np.array(sim.get_body_com(self.instance_set.body), dtype=np.float64)
        position[2] = METAWORLD_REST_HEIGHT
        sim._set_obj_xyz(position)

    def place_on_table(self, sim, instance: ObjectInstance, raw: np.ndarray) -> None:
        """Rest the object on the table at its half-height and write its new position into the (39,)
        observation `raw` just returned by reset, as Meta-World's next one will."""
        position = np.array(sim.get_body_com(self.instance_set.body), dtype=np.float64)
        position[2] = instance.half_height
        sim._set_obj_xyz(position)
        sim.obj_init_pos = position.copy()
        current = sim._get_curr_obs_combined_no_goal()  # (18,) hand, gripper, object pose, padding
        sim._prev_obs = current.copy()
        raw[:18] = current
        raw[18:36] = current
