"""Bad input gets an error that names the field and what was expected."""

import pytest
import torch
from lerobot.configs.types import FeatureType, PolicyFeature
from policy_helpers import IMAGE, inference_batch, tiny_config, tiny_policy, training_batch

from lerobot_awm import AWMVLAConfig, AWMVLAPolicy


@pytest.fixture(scope="module")
def policy():
    return tiny_policy()


@pytest.mark.parametrize("missing", [IMAGE, "observation.state", "task"])
def test_missing_input_names_the_key(policy, missing):
    batch = inference_batch(policy.config)
    del batch[missing]
    with pytest.raises(ValueError, match=f"`{missing}`"):
        policy.predict_action_chunk(batch)


def test_wrong_image_size_names_camera_and_expected_shape(policy):
    batch = inference_batch(policy.config)
    batch[IMAGE] = torch.rand(2, 3, 48, 48)
    with pytest.raises(
        ValueError, match=r"camera `observation.image` has shape \(2, 3, 48, 48\); expected \(B, 3, 32, 32\)"
    ):
        policy.predict_action_chunk(batch)


def test_wrong_state_dim_is_reported(policy):
    batch = inference_batch(policy.config)
    batch["observation.state"] = torch.randn(2, 5)
    with pytest.raises(ValueError, match=r"`observation.state` has shape \(2, 5\); expected \(B, 3\)"):
        policy.predict_action_chunk(batch)


def test_task_count_must_match_batch(policy):
    batch = inference_batch(policy.config)
    batch["task"] = ["only one"]
    with pytest.raises(ValueError, match="`task` must be 2 strings"):
        policy.predict_action_chunk(batch)


def test_alignment_without_future_frames_explains_the_fix(policy):
    batch = training_batch(policy.config, with_future=False)
    with pytest.raises(ValueError, match="global_alignment needs the frame future_offset=3 steps ahead"):
        policy.forward(batch)


def test_wrong_action_chunk_is_reported(policy):
    batch = training_batch(policy.config)
    batch["action"] = batch["action"][:, :2]
    with pytest.raises(ValueError, match=r"`action` has shape \(4, 2, 2\); expected \(4, 4, 2\)"):
        policy.forward(batch)


def test_wrong_noise_shape_is_reported(policy):
    with pytest.raises(ValueError, match="`noise` has shape"):
        policy.predict_action_chunk(inference_batch(policy.config), noise=torch.randn(1, 1, 1))


@pytest.mark.parametrize(
    ("overrides", "field"),
    [
        ({"hidden_dim": 30, "num_heads": 4}, "num_heads"),
        ({"alignment_layer": 9, "dit_layers": 8}, "alignment_layer"),
        ({"n_action_steps": 20, "chunk_size": 16}, "n_action_steps"),
        ({"loss_weighting": "magic"}, "loss_weighting"),
        ({"ema_decay": 1.5}, "ema_decay"),
        ({"num_future_tokens": 0}, "num_future_tokens"),
        ({"vision_backbone": "resnet"}, "vision_backbone"),
        ({"vision_backbone": "pretrained"}, "pretrained_vision_model"),
        ({"n_obs_steps": 2}, "n_obs_steps"),
        ({"future_offset": 0}, "future_offset"),
        ({"image_resize_shape": (8, 8)}, "image_resize_shape"),
        ({"schema_version": 1}, "schema_version"),
        ({"action_context": "future_sequence"}, "action_context"),
    ],
)
def test_invalid_config_values_name_the_field(overrides, field):
    with pytest.raises(ValueError, match=f"`{field}`"):
        AWMVLAConfig(device="cpu", **overrides)


def test_dataset_without_camera_or_state_is_rejected():
    state = {"observation.state": PolicyFeature(FeatureType.STATE, (3,))}
    action = {"action": PolicyFeature(FeatureType.ACTION, (2,))}
    with pytest.raises(ValueError, match="at least one camera"):
        AWMVLAPolicy(AWMVLAConfig(device="cpu", input_features=state, output_features=action))
    camera = {IMAGE: PolicyFeature(FeatureType.VISUAL, (3, 32, 32))}
    with pytest.raises(ValueError, match="`observation.state` is missing"):
        AWMVLAPolicy(AWMVLAConfig(device="cpu", input_features=camera, output_features=action))


def test_training_batch_without_action_is_reported():
    config = tiny_config(global_alignment=False)
    batch = training_batch(config, with_future=False)
    del batch["action"]
    with pytest.raises(ValueError, match="no `action`"):
        AWMVLAPolicy(config).forward(batch)
