"""What the policy reads from a LeRobot batch, checked once: errors name the key and the expected shape.

lerobot-train's batches carry two frames per camera (now and `future_offset` steps ahead, see
`AWMVLAConfig.observation_delta_indices`); lerobot-eval's carry the current frame only. Everything downstream
works on the small named types below instead of raw batch keys.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from lerobot.utils.constants import ACTION, OBS_STATE
from torch import Tensor

from lerobot_awm.policy.configuration_awm_vla import AWMVLAConfig, camera_name
from lerobot_awm.policy.objects import OBJECTS_CLASS_ID, OBJECTS_POSE, OBJECTS_PRESENT, box_key

TASK = "task"
ACTION_IS_PAD = f"{ACTION}_is_pad"


@dataclass
class Frames:
    """Camera frames of one time step, and which samples have one (False: past the end of the episode)."""

    images: dict[str, Tensor]  # camera key -> (B, 3, H, W)
    valid: Tensor  # (B,) bool


@dataclass
class Observation:
    """Current frame, robot state and the instruction; the future frame when training needs it."""

    current: Frames
    state: Tensor  # (B, S)
    instructions: list[str]  # B strings
    future: Frames | None

    @property
    def batch_size(self) -> int:
        return self.state.shape[0]


@dataclass
class ActionTargets:
    """The demonstrated chunk; padded steps (past the episode end) are zeroed and never scored."""

    actions: Tensor  # (B, chunk, A)
    valid: Tensor  # (B, chunk) bool


@dataclass
class ObjectAnnotations:
    """Per-object annotations of the current and the future frame (see objects.py); absent slots zeroed."""

    present: Tensor  # (B, 2, K) bool
    class_id: Tensor  # (B, 2, K)
    pose: Tensor  # (B, 2, K, 7)
    boxes: list[Tensor]  # per box camera, (B, 2, K, 4)


def require_finite(key: str, values: Tensor, where: str = "") -> None:
    """NaN/inf inputs are refused: they would turn every loss (or the actions sent to a robot) into NaN."""
    if values.is_floating_point() and not bool(torch.isfinite(values).all()):
        samples = (~torch.isfinite(values)).flatten(1).any(dim=1).nonzero().flatten().tolist()
        raise ValueError(
            f"awm_vla: `{key}`{where} contains NaN or inf (batch samples {samples[:8]}); "
            "expected finite values. "
            "Check the sensor, the dataset or its normalisation statistics (a zero std gives inf)."
        )


def read_observation(batch: dict, config: AWMVLAConfig, need_future: bool) -> Observation:
    """The current frame, state and instruction of every sample; with `need_future`, the future frame as well.

    A time axis (training batches) is cut to its first entry for the current frame, its last for the future.
    """
    camera_keys = list(config.image_features)
    for key in [*camera_keys, OBS_STATE]:
        if key not in batch:
            raise ValueError(
                f"awm_vla: the batch has no `{key}`; the policy was configured with inputs "
                f"{sorted(config.input_features)}."
            )
    state = batch[OBS_STATE]
    expected_state = config.robot_state_feature.shape[0]
    if state.ndim == 3:
        state = state[:, 0]
    if state.ndim != 2 or state.shape[-1] != expected_state:
        raise ValueError(
            f"awm_vla: `{OBS_STATE}` has shape {tuple(batch[OBS_STATE].shape)}; "
            f"expected (B, {expected_state})."
        )
    require_finite(OBS_STATE, state)

    images, future_images = {}, {}
    future_valid = torch.ones(state.shape[0], dtype=torch.bool, device=state.device)
    for key in camera_keys:
        frames = batch[key]
        expected = tuple(config.image_features[key].shape)
        has_time = frames.ndim == 5
        if (
            frames.ndim not in (4, 5)
            or tuple(frames.shape[-3:]) != expected
            or frames.shape[0] != state.shape[0]
        ):
            dims = ", ".join(map(str, expected))
            raise ValueError(
                f"awm_vla: camera `{key}` has shape {tuple(frames.shape)}; expected (B, {dims}) "
                f"or, in training with alignment, (B, 2, {dims})."
            )
        images[key] = frames[:, 0] if has_time else frames
        require_finite(key, images[key])
        if need_future:
            if not has_time or frames.shape[1] < 2:
                raise ValueError(
                    "awm_vla: global_alignment needs the frame "
                    f"future_offset={config.future_offset} steps ahead, "
                    f"but camera `{key}` has shape {tuple(frames.shape)} with no time axis. Train through "
                    "lerobot-train (it requests "
                    f"observation_delta_indices={config.observation_delta_indices}) "
                    "or set --policy.global_alignment=false."
                )
            future_images[key] = frames[:, -1]
            pad_key = f"{key}_is_pad"
            if pad_key in batch:
                future_valid = future_valid & ~batch[pad_key][:, -1].bool()
    future = None
    if need_future:
        # A masked future frame is never read: zeroed, so whatever it holds (LeRobot repeats the episode's
        # last frame; other loaders may leave NaN) cannot reach the masked losses.
        keep = future_valid.view(-1, 1, 1, 1)
        for key, frames in future_images.items():
            future_images[key] = torch.where(
                keep, frames, torch.zeros((), dtype=frames.dtype, device=frames.device)
            )
            require_finite(key, future_images[key], " (future frame)")
        future = Frames(future_images, future_valid)
    current = Frames(images, torch.ones_like(future_valid))
    return Observation(current, state, read_instructions(batch, state.shape[0]), future)


def read_instructions(batch: dict, batch_size: int) -> list[str]:
    if TASK not in batch:
        raise ValueError(
            f"awm_vla: the batch has no `{TASK}` (the language instruction, one string per sample)."
        )
    tasks = batch[TASK]
    tasks = [tasks] if isinstance(tasks, str) else list(tasks)
    if len(tasks) != batch_size or not all(isinstance(t, str) for t in tasks):
        raise ValueError(
            f"awm_vla: `{TASK}` must be {batch_size} strings (one per sample); got {tasks!r:.200}."
        )
    # Whitespace-only instructions are the empty text: one cache entry, and one warning from the embedder.
    return [t if t.strip() else "" for t in tasks]


def read_actions(batch: dict, config: AWMVLAConfig, batch_size: int) -> ActionTargets:
    """Shape checks; padded steps are zeroed (never read) and the others must be finite."""
    chunk, action_dim = config.chunk_size, config.action_feature.shape[0]
    actions = batch[ACTION]
    if ACTION_IS_PAD in batch:
        pad = batch[ACTION_IS_PAD]
        if tuple(pad.shape) != (batch_size, chunk):
            raise ValueError(
                f"awm_vla: `{ACTION_IS_PAD}` has shape {tuple(pad.shape)}; expected {(batch_size, chunk)} "
                "(B, chunk_size)."
            )
        valid = ~pad.bool().to(actions.device)
    else:
        valid = torch.ones(batch_size, chunk, dtype=torch.bool, device=actions.device)
    if tuple(actions.shape) != (batch_size, chunk, action_dim):
        raise ValueError(
            f"awm_vla: `{ACTION}` has shape {tuple(actions.shape)}; "
            f"expected {(batch_size, chunk, action_dim)} "
            "(B, chunk_size, action_dim)."
        )
    actions = torch.where(
        valid.unsqueeze(-1), actions, torch.zeros((), dtype=actions.dtype, device=actions.device)
    )
    require_finite(ACTION, actions, " (unpadded steps)")
    return ActionTargets(actions, valid)


def read_objects(batch: dict, box_cameras: list[str]) -> ObjectAnnotations:
    """The annotations of both frames; absent slots are never read (zeroed: they may hold anything)."""
    box_keys = [box_key(camera_name(key)) for key in box_cameras]
    for key in (OBJECTS_PRESENT, OBJECTS_CLASS_ID, OBJECTS_POSE, *box_keys):
        if key not in batch or batch[key].ndim < 3 or batch[key].shape[1] < 2:
            got = tuple(batch[key].shape) if key in batch else "nothing"
            raise ValueError(
                f"awm_vla: object_alignment needs `{key}` for the current and the future frame, shape "
                f"(B, 2, K, ...); got {got}."
            )
    present = batch[OBJECTS_PRESENT] > 0.5  # (B, 2, K)
    slot = present[..., None]
    pose = torch.where(slot, batch[OBJECTS_POSE], 0)  # (B, 2, K, 7)
    boxes = [torch.where(slot, batch[key], 0) for key in box_keys]  # each (B, 2, K, 4)
    for key, values in ((OBJECTS_POSE, pose), *zip(box_keys, boxes, strict=True)):
        require_finite(key, values, " (present objects)")
    return ObjectAnnotations(present, torch.where(present, batch[OBJECTS_CLASS_ID], 0), pose, boxes)
