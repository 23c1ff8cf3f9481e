"""The ImageNet EfficientNet-Lite0 backbone: loads from its wheel with every socket blocked, is the wheel's
ImageNet model up to block 7, stays frozen in training, and round-trips through a checkpoint."""

import socket

import pytest
import torch
from policy_helpers import inference_batch, tiny_policy, training_batch

from lerobot_awm.policy.components.efficientnet import (
    CUT_AFTER_BLOCK,
    EfficientNetTokenizer,
    load_pretrained_efficientnet_lite0,
)


def test_the_weights_load_from_the_wheel_with_no_network(monkeypatch):
    def refuse(*args, **kwargs):
        raise OSError("network access attempted")

    monkeypatch.setattr(socket.socket, "connect", refuse)
    monkeypatch.setattr(socket, "create_connection", refuse)
    tokenizer = EfficientNetTokenizer(out_dim=16)
    assert tokenizer(torch.rand(2, 3, 96, 96)).shape == (2, 36, 16)  # the 6 x 6 grid at 96 px


def test_the_trunk_is_the_imagenet_model_up_to_its_cut():
    torch.manual_seed(0)
    full = load_pretrained_efficientnet_lite0().eval()
    trunk = EfficientNetTokenizer(out_dim=16).trunk
    images = torch.rand(2, 3, 64, 64)
    with torch.no_grad():
        x = full._swish(full._bn0(full._conv_stem((images - trunk.pixel_mean) / trunk.pixel_std)))
        for block in full._blocks[: CUT_AFTER_BLOCK + 1]:
            x = block(x)
    torch.testing.assert_close(trunk(images), x)
    # ImageNet weights, not a fresh initialisation: a fresh stem's BatchNorm has unit scale everywhere
    assert not torch.allclose(trunk.stem[1].weight, torch.ones_like(trunk.stem[1].weight))


def test_the_trunk_stays_frozen_and_in_eval_mode_while_the_projection_trains():
    policy = tiny_policy(vision_backbone="efficientnet_lite0", image_size=64)
    tokenizer = policy.model.vl_encoder.cameras.tokenizer
    before = {name: value.clone() for name, value in tokenizer.trunk.state_dict().items()}
    policy.train()
    assert not tokenizer.trunk.training
    optimizer = torch.optim.AdamW(policy.get_optim_params(), lr=1e-2)
    for seed in range(2):  # the DiT's gates start at zero: the first step opens them to the encoder
        optimizer.zero_grad()
        policy.forward(training_batch(policy.config, seed=seed))[0].backward()
        optimizer.step()
        policy.update()
    assert tokenizer.proj.weight.grad.abs().sum() > 0
    assert all(p.grad is None and not p.requires_grad for p in tokenizer.trunk.parameters())
    for name, value in tokenizer.trunk.state_dict().items():  # BatchNorm statistics included
        assert torch.equal(value, before[name]), name
    assert "FrozenEfficientNetTrunk" in policy._no_split_modules


@pytest.mark.parametrize("source", ["state", "pixels"])
def test_the_backbone_trains_infers_and_round_trips(tmp_path, source):
    from policy_helpers import tiny_object_policy
    from test_object_alignment import object_batch

    policy = tiny_object_policy(vision_backbone="efficientnet_lite0", object_target_source=source)
    loss, info = policy.forward(object_batch(policy))
    assert torch.isfinite(loss) and info["loss_obj"] > 0
    policy.eval()
    observation = inference_batch(policy.config)
    noise = torch.randn(2, policy.config.chunk_size, 2)
    policy.save_pretrained(tmp_path)
    loaded = type(policy).from_pretrained(tmp_path).eval()
    expected = policy.predict_action_chunk(observation, noise=noise)
    torch.testing.assert_close(loaded.predict_action_chunk(observation, noise=noise), expected)
