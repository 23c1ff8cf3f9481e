"""`encoder_init_path`: a new policy's encoder and EMA target start from another checkpoint's encoder."""

import json
import shutil

import pytest
import torch
from policy_helpers import tiny_policy

from lerobot_awm import AWMVLAPolicy


def encoder_state(module) -> dict[str, torch.Tensor]:
    return {k: v.clone() for k, v in module.state_dict().items()}


@pytest.fixture
def source(tmp_path):
    """A saved checkpoint whose weights differ from any freshly built policy's (another seed, one step)."""
    policy = tiny_policy(seed=7)
    with torch.no_grad():
        for parameter in policy.model.vl_encoder.parameters():
            parameter.add_(0.5)
    directory = tmp_path / "source"
    policy.save_pretrained(directory)
    return directory, encoder_state(policy.model.vl_encoder)


def test_the_encoder_and_target_start_from_the_checkpoint_and_nothing_else_does(source):
    directory, expected = source
    fresh = tiny_policy(seed=0)
    initialised = tiny_policy(seed=0, encoder_init_path=str(directory))
    for module in (initialised.model.vl_encoder, initialised.model.target_encoder):
        state = module.state_dict()
        assert state.keys() == expected.keys()
        assert all(torch.equal(state[k], expected[k]) for k in expected)
    # The rest is this policy's own initialisation.
    for name, value in fresh.model.action_head.state_dict().items():
        assert torch.equal(initialised.model.action_head.state_dict()[name], value), name


def test_a_saved_checkpoint_loads_without_the_source_and_keeps_its_trained_encoder(source, tmp_path):
    directory, _ = source
    policy = tiny_policy(seed=0, encoder_init_path=str(directory))
    with torch.no_grad():  # as if trained on from there
        for parameter in policy.model.vl_encoder.parameters():
            parameter.mul_(0.9)
    trained = encoder_state(policy.model.vl_encoder)
    policy.save_pretrained(tmp_path / "trained")
    shutil.rmtree(directory)  # e.g. pulled from the hub on another machine
    loaded = AWMVLAPolicy.from_pretrained(tmp_path / "trained")
    assert loaded.config.encoder_init_path == str(directory)  # kept as provenance
    state = loaded.model.vl_encoder.state_dict()
    assert all(torch.equal(state[k], trained[k]) for k in trained)


def test_a_missing_or_foreign_source_is_named(tmp_path):
    with pytest.raises(FileNotFoundError, match=r"`encoder_init_path` = .*nowhere.*no config.json"):
        tiny_policy(encoder_init_path=str(tmp_path / "nowhere"))
    other = tmp_path / "act"
    other.mkdir()
    (other / "config.json").write_text(json.dumps({"type": "act"}))
    with pytest.raises(ValueError, match=r"`encoder_init_path`.*type 'act'; expected 'awm_vla'"):
        tiny_policy(encoder_init_path=str(other))


def test_an_encoder_of_another_architecture_or_camera_is_refused(source, tmp_path):
    directory, _ = source
    with pytest.raises(ValueError, match=r"`encoder_init_path`.*hidden_dim=32 there, 64 here"):
        tiny_policy(encoder_init_path=str(directory), hidden_dim=64)
    with pytest.raises(ValueError, match=r"`encoder_init_path`.*cameras .*\[3, 32, 32\].*\[3, 48, 48\]"):
        tiny_policy(encoder_init_path=str(directory), image_size=48)


def test_a_corrupted_source_file_is_refused(source):
    directory, _ = source
    weights = directory / "model.safetensors"
    weights.write_bytes(weights.read_bytes()[:-64])
    with pytest.raises(ValueError, match=r"not a readable safetensors file|do not match the digest"):
        tiny_policy(encoder_init_path=str(directory))
