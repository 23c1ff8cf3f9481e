"""Object instances: the puck of Meta-World's reach, push and pick-place scenes in several shapes, sizes and
colours, two of which (20%) never appear in training data (the paper's "novel objects" column).

Every scene draws its instance from a generator of the scene seed alone: training and test scenes draw among
the training instances, and `novel_objects=True` draws among the held-out ones instead. An instance is applied
to the compiled model at reset (MuJoCo reads geom type, size and colour at run time; the bounding radius and
box that its collision broad phase uses are set with them), and the object is placed resting on the table
at its own half-height, so the scripted experts, which aim at the object's centre, grasp and push it without
change. The object's mass and inertia stay Meta-World's: a policy sees the instance, not its weight.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

OBJECT_GEOM = "objGeom"  # the puck's one geom in every scene that takes instances
INSTANCE_ENVS = ("reach-v3", "push-v3", "pick-place-v3")  # Meta-World envs whose puck takes instances
METAWORLD_REST_HEIGHT = 0.02  # where Meta-World's scenes place the puck's centre (its half-height)
_INSTANCE_STREAM = 11  # second word of the instance generator's seed: never shared with other draws


@dataclass(frozen=True)
class ObjectInstance:
    name: str
    shape: str  # "cylinder" or "box"
    size: tuple[float, float, float]  # half-extents (box) or (radius, half-height, unused) in metres
    rgb: tuple[float, float, float] | None  # None: the scene's own textured material
    heldout: bool  # never drawn into training data

    @property
    def half_height(self) -> float:
        return self.size[2] if self.shape == "box" else self.size[1]

    @property
    def bounding_box(self) -> np.ndarray:
        """(3,) half-extents of the geom's axis-aligned box in its own frame."""
        if self.shape == "box":
            return np.array(self.size)
        return np.array([self.size[0], self.size[0], self.size[1]])


PUCKS: tuple[ObjectInstance, ...] = (
    ObjectInstance("wooden puck", "cylinder", (0.020, 0.020, 0.0), None, heldout=False),  # Meta-World's own
    ObjectInstance("orange puck", "cylinder", (0.017, 0.020, 0.0), (0.95, 0.55, 0.10), heldout=False),
    ObjectInstance("flat yellow puck", "cylinder", (0.023, 0.016, 0.0), (0.95, 0.85, 0.20), heldout=False),
    ObjectInstance("tall white puck", "cylinder", (0.020, 0.025, 0.0), (0.90, 0.90, 0.90), heldout=False),
    ObjectInstance("wide pink puck", "cylinder", (0.025, 0.014, 0.0), (0.95, 0.50, 0.70), heldout=False),
    ObjectInstance("red cube", "box", (0.018, 0.018, 0.018), (0.80, 0.10, 0.10), heldout=False),
    ObjectInstance("brown block", "box", (0.020, 0.016, 0.020), (0.50, 0.30, 0.15), heldout=False),
    ObjectInstance("tall black block", "box", (0.016, 0.016, 0.022), (0.15, 0.15, 0.15), heldout=False),
    ObjectInstance("thin teal puck", "cylinder", (0.015, 0.024, 0.0), (0.10, 0.70, 0.70), heldout=True),
    ObjectInstance("flat purple block", "box", (0.023, 0.023, 0.015), (0.50, 0.25, 0.80), heldout=True),
)


def choose(scene_seed: int, novel: bool) -> ObjectInstance:
    """The instance of scene `scene_seed`: a held-out one when `novel`, else a training one."""
    pool = [instance for instance in PUCKS if instance.heldout == novel]
    return pool[np.random.default_rng([scene_seed, _INSTANCE_STREAM]).integers(len(pool))]


class InstanceSetter:
    """Applies instances to one compiled model's object geom, restoring the scene's material for those
    that keep it."""

    def __init__(self, model: mujoco.MjModel) -> None:
        self._model = model
        self._geom = model.geom(OBJECT_GEOM).id
        self._material = int(model.geom_matid[self._geom])
        self._rgba = model.geom_rgba[self._geom].copy()

    def apply(self, instance: ObjectInstance) -> None:
        model, geom = self._model, self._geom
        shape = mujoco.mjtGeom.mjGEOM_BOX if instance.shape == "box" else mujoco.mjtGeom.mjGEOM_CYLINDER
        model.geom_type[geom] = shape
        model.geom_size[geom] = instance.size
        half = instance.bounding_box
        model.geom_aabb[geom] = np.concatenate([np.zeros(3), half])
        model.geom_rbound[geom] = (
            float(np.linalg.norm(half)) if instance.shape == "box" else float(np.hypot(*instance.size[:2]))
        )
        if instance.rgb is None:
            model.geom_matid[geom] = self._material
            model.geom_rgba[geom] = self._rgba
        else:
            model.geom_matid[geom] = -1
            model.geom_rgba[geom] = (*instance.rgb, 1.0)


def settle_before_reset(sim) -> None:
    """Put the object back at Meta-World's resting height before `sim.reset()`, which reads the object's
    current height into the new scene (e.g. push's goal height): scenes then never depend on the instance of
    the episode before."""
    position = np.array(sim._get_pos_objects(), dtype=np.float64)
    position[2] = METAWORLD_REST_HEIGHT
    sim._set_obj_xyz(position)


def place_on_table(sim, instance: ObjectInstance, raw: np.ndarray) -> None:
    """Rest the object on the table at its half-height (Meta-World places every puck at 0.02 m) and write its
    new position into the (39,) observation `raw` just returned by reset, as Meta-World's next one will."""
    position = np.array(sim._get_pos_objects(), dtype=np.float64)
    position[2] = instance.half_height
    sim._set_obj_xyz(position)
    sim.obj_init_pos = position.copy()
    current = sim._get_curr_obs_combined_no_goal()  # (18,) hand, gripper, object pose, padding
    sim._prev_obs = current.copy()
    raw[:18] = current
    raw[18:36] = current
