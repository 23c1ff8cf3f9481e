"""Small configs and synthetic batches shared by the policy tests."""

from __future__ import annotations

import torch
from lerobot.configs.types import FeatureType, PolicyFeature

from lerobot_awm import AWMVLAConfig, AWMVLAPolicy

IMAGE = "observation.image"
STATE_DIM = 3
ACTION_DIM = 2
IMAGE_SIZE = 32


def features(image_size: int = IMAGE_SIZE, cameras: tuple[str, ...] = (IMAGE,)):
    inputs = {cam: PolicyFeature(FeatureType.VISUAL, (3, image_size, image_size)) for cam in cameras}
    inputs["observation.state"] = PolicyFeature(FeatureType.STATE, (STATE_DIM,))
    return inputs, {"action": PolicyFeature(FeatureType.ACTION, (ACTION_DIM,))}


def tiny_config(**overrides) -> AWMVLAConfig:
    inputs, outputs = features(overrides.pop("image_size", IMAGE_SIZE))
    params = dict(
        device="cpu", input_features=inputs, output_features=outputs, hidden_dim=32, num_heads=2,
        cnn_channels=(8, 16), num_vl_queries=8, num_future_tokens=8, dit_layers=4, alignment_layer=3,
        chunk_size=4, n_action_steps=2, future_offset=3, mlp_ratio=2.0,
    )
    params.update(overrides)
    return AWMVLAConfig(**params)


def tiny_policy(seed: int = 0, **overrides) -> AWMVLAPolicy:
    torch.manual_seed(seed)
    return AWMVLAPolicy(tiny_config(**overrides))


def training_batch(
    config: AWMVLAConfig, batch_size: int = 4, seed: int = 0, with_future: bool = True
) -> dict:
    g = torch.Generator().manual_seed(seed)
    h = config.image_features[IMAGE].shape[1]
    frames = 2 if with_future else 1
    batch = {
        IMAGE: torch.rand(batch_size, frames, 3, h, h, generator=g),
        "observation.state": torch.randn(batch_size, frames, STATE_DIM, generator=g),
        f"{IMAGE}_is_pad": torch.zeros(batch_size, frames, dtype=torch.bool),
        "action": torch.randn(batch_size, config.chunk_size, ACTION_DIM, generator=g),
        "action_is_pad": torch.zeros(batch_size, config.chunk_size, dtype=torch.bool),
        "task": [f"push the block {i % 2}" for i in range(batch_size)],
    }
    if not with_future:
        batch[IMAGE] = batch[IMAGE][:, 0]
        batch["observation.state"] = batch["observation.state"][:, 0]
        del batch[f"{IMAGE}_is_pad"]
    return batch


def inference_batch(config: AWMVLAConfig, batch_size: int = 2, seed: int = 1) -> dict:
    batch = training_batch(config, batch_size, seed, with_future=False)
    del batch["action"], batch["action_is_pad"]
    return batch


NUM_OBJECTS = 3
BOX_KEY = "observation.objects.box.image"
OBJECT_KEYS = (
    "observation.objects.present",
    "observation.objects.class_id",
    "observation.objects.pose",
    BOX_KEY,
)


def object_features(num_objects: int = NUM_OBJECTS) -> dict:
    return {
        "observation.objects.present": PolicyFeature(FeatureType.STATE, (num_objects,)),
        "observation.objects.class_id": PolicyFeature(FeatureType.STATE, (num_objects,)),
        "observation.objects.pose": PolicyFeature(FeatureType.STATE, (num_objects, 7)),
        BOX_KEY: PolicyFeature(FeatureType.STATE, (num_objects, 4)),
    }


def tiny_object_policy(seed: int = 0, **overrides) -> AWMVLAPolicy:
    torch.manual_seed(seed)
    config = tiny_config(**overrides)
    config.input_features.update(object_features())
    return AWMVLAPolicy(config)


def add_objects(batch: dict, seed: int = 0) -> dict:
    """Objects: a gripper, a puck and a goal, with boxes in the camera image, for the current and future
    frame."""
    g = torch.Generator().manual_seed(seed)
    b = batch["observation.state"].shape[0]
    pose = torch.zeros(b, 2, NUM_OBJECTS, 7)
    pose[..., :3] = torch.rand(b, 2, NUM_OBJECTS, 3, generator=g) * 0.4
    pose[..., 3] = 1.0
    corner = torch.rand(b, 2, NUM_OBJECTS, 2, generator=g) * 0.6
    batch = dict(batch)
    batch["observation.objects.present"] = torch.ones(b, 2, NUM_OBJECTS)
    batch["observation.objects.class_id"] = torch.tensor([0.0, 1.0, 2.0]).expand(b, 2, NUM_OBJECTS).clone()
    batch["observation.objects.pose"] = pose
    batch[BOX_KEY] = torch.cat([corner, corner + 0.35], dim=-1)
    return batch
