"""Small offscreen MuJoCo renders with the costly visuals off, plus per-object boxes from segmentation.

On the CPU (Mesa llvmpipe) MuJoCo's default visuals, a 4096 px shadow map, reflections and 4x multisampling,
make a frame about ten times slower; at 96-128 px they add nothing a policy needs. Each camera renders RGB and
then a segmentation pass of the same scene, from which the pixel box of every object slot is read. The
segmentation pass runs at half size (not below 64 px): it costs as much as the RGB frame at full size, and
boxes given as image fractions only lose 1/64 of precision.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

_GEOM = int(mujoco.mjtObj.mjOBJ_GEOM)
_SITE = int(mujoco.mjtObj.mjOBJ_SITE)


@dataclass(frozen=True)
class FreeCamera:
    """A camera defined by what it looks at, so that it is upright by construction (no XML camera needed)."""

    lookat: tuple[float, float, float]
    distance: float
    azimuth: float  # degrees
    elevation: float  # degrees, negative looks down

    def to_mjv(self) -> mujoco.MjvCamera:
        cam = mujoco.MjvCamera()
        cam.type = mujoco.mjtCamera.mjCAMERA_FREE
        cam.lookat[:] = self.lookat
        cam.distance = self.distance
        cam.azimuth = self.azimuth
        cam.elevation = self.elevation
        return cam


@dataclass(frozen=True)
class FixedCamera:
    """One of the model's own cameras, in the interface SlotRenderer expects of a camera."""

    camera_id: int

    def to_mjv(self) -> mujoco.MjvCamera:
        cam = mujoco.MjvCamera()
        cam.type = mujoco.mjtCamera.mjCAMERA_FIXED
        cam.fixedcamid = self.camera_id
        return cam


def subtree_geoms(model: mujoco.MjModel, root: int) -> np.ndarray:
    """(n,) ids of the geoms of body `root` and of all its descendants."""
    inside = np.zeros(model.nbody, dtype=bool)  # (nbody,)
    inside[root] = True
    for body in range(root + 1, model.nbody):  # MuJoCo numbers every body after its parent
        inside[body] = inside[model.body_parentid[body]]
    return np.flatnonzero(inside[model.geom_bodyid])


def geom_slots(model: mujoco.MjModel, roots: list[int | None]) -> np.ndarray:
    """(ngeom,) object slot of every geom: k where it belongs to the subtree of body `roots[k]`, else -1."""
    slots = np.full(model.ngeom, -1, dtype=np.int64)
    for k, root in enumerate(roots):
        if root is not None:
            slots[subtree_geoms(model, root)] = k
    return slots


def paint(model: mujoco.MjModel, geoms: np.ndarray, rgb: np.ndarray) -> None:
    """Give `geoms` one flat opaque colour (3,); a material (and its texture) would override it."""
    model.geom_matid[geoms] = -1
    model.geom_rgba[geoms, :3] = rgb
    model.geom_rgba[geoms, 3] = 1.0


def make_model_fast(model: mujoco.MjModel, size: int) -> None:
    """Turn off shadows and multisampling; must run before a renderer is created for `model`."""
    model.vis.quality.shadowsize = 0
    model.vis.quality.offsamples = 0
    model.vis.global_.offwidth = max(model.vis.global_.offwidth, size)
    model.vis.global_.offheight = max(model.vis.global_.offheight, size)


def _fast_renderer(model: mujoco.MjModel, size: int) -> mujoco.Renderer:
    renderer = mujoco.Renderer(model, size, size)
    for flag in (
        mujoco.mjtRndFlag.mjRND_SHADOW,
        mujoco.mjtRndFlag.mjRND_REFLECTION,
        mujoco.mjtRndFlag.mjRND_SKYBOX,
    ):
        renderer.scene.flags[flag] = 0
    return renderer


def boxes_from_labels(labels: np.ndarray, num_slots: int) -> np.ndarray:
    """(H, W) slot labels (-1: background) -> (K, 4) [x0, y0, x1, y1] image fractions; zeros if unseen."""
    h, w = labels.shape
    boxes = np.zeros((num_slots, 4), dtype=np.float32)
    for k in range(num_slots):
        mask = labels == k  # (H, W)
        rows, cols = mask.any(axis=1), mask.any(axis=0)
        if not rows.any():
            continue
        y0, y1 = np.argmax(rows), h - np.argmax(rows[::-1])
        x0, x1 = np.argmax(cols), w - np.argmax(cols[::-1])
        boxes[k] = (x0 / w, y0 / h, x1 / w, y1 / h)
    return boxes


class SlotRenderer:
    """Renders square RGB frames and per-slot boxes from named cameras of one model.

    `geom_slot` (ngeom,) and `site_slot` (nsite,) give the object slot of every geom and site, -1 for none.
    """

    def __init__(
        self,
        model: mujoco.MjModel,
        *,
        size: int,
        cameras: dict[str, FreeCamera | FixedCamera],
        geom_slot: np.ndarray,
        site_slot: np.ndarray,
        num_slots: int,
        scene_option: mujoco.MjvOption | None = None,
    ):
        make_model_fast(model, size)
        self._renderer = _fast_renderer(model, size)
        seg_size = min(size, max(64, size // 2))
        self._seg_renderer = _fast_renderer(model, seg_size) if seg_size != size else self._renderer
        self._cameras = {name: cam.to_mjv() for name, cam in cameras.items()}
        self._geom_slot = np.asarray(geom_slot, dtype=np.int64)
        self._site_slot = np.asarray(site_slot, dtype=np.int64)
        self._num_slots = num_slots
        self._option = scene_option

    def render(self, data: mujoco.MjData) -> dict[str, tuple[np.ndarray, np.ndarray]]:
        """camera -> (rgb (H, W, 3) uint8, boxes (K, 4) float32)."""
        out = {}
        for name, cam in self._cameras.items():
            self._renderer.update_scene(data, camera=cam, scene_option=self._option)
            rgb = self._renderer.render()
            if self._seg_renderer is not self._renderer:
                self._seg_renderer.update_scene(data, camera=cam, scene_option=self._option)
            self._seg_renderer.enable_segmentation_rendering()
            seg = self._seg_renderer.render()  # (h, w, 2): object id, object type; -1 background
            self._seg_renderer.disable_segmentation_rendering()
            out[name] = (rgb, boxes_from_labels(self._labels(seg), self._num_slots))
        return out

    def _labels(self, seg: np.ndarray) -> np.ndarray:
        ids, types = seg[..., 0], seg[..., 1]
        labels = np.full(ids.shape, -1, dtype=np.int64)  # (H, W)
        geoms = types == _GEOM  # compare with a plain int: numpy against the enum object runs in Python
        labels[geoms] = self._geom_slot[ids[geoms]]
        sites = types == _SITE
        labels[sites] = self._site_slot[ids[sites]]
        return labels

    def close(self) -> None:
        if self._renderer is not None:
            if self._seg_renderer is not self._renderer:
                self._seg_renderer.close()
            self._renderer.close()
            self._renderer = self._seg_renderer = None
