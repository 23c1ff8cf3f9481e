"""The DiT's conditioning: every block's norms read the observation, and `action_context="future_tokens"`
makes the future tokens the actions' only view of the scene (faithful rationales)."""

import pytest
import torch
from policy_helpers import inference_batch, tiny_config, tiny_policy, training_batch


def _random_modulation(head) -> None:
    """The zero-initialised modulation would hide every path through the norms at initialisation."""
    for block in head.blocks:
        torch.nn.init.normal_(block.modulation[1].weight, std=0.1)


def test_observation_conditioning_makes_every_block_depend_on_the_image():
    torch.manual_seed(0)
    policy = tiny_policy()
    head = policy.model.action_head
    _random_modulation(head)
    state, noisy = torch.randn(1, 3), torch.randn(1, 4, 2)
    time, context = torch.full((1,), 0.5), torch.randn(1, 8, 32)
    for block in head.blocks:  # cut cross-attention: the context reaches the blocks only through the norms
        if block.cross:
            block.attn.out_proj.weight.data.zero_()
            block.attn.out_proj.bias.data.zero_()
    outputs = [head(state, noisy, time, c).velocity for c in (context, torch.randn(1, 8, 32))]
    assert not torch.allclose(outputs[0], outputs[1])


def test_future_token_context_reads_the_scene_only_through_the_future_tokens():
    torch.manual_seed(0)
    head = tiny_policy(action_context="future_tokens", alignment_layer=2).model.action_head
    _random_modulation(head)
    state, noisy, time = torch.randn(1, 3), torch.randn(1, 4, 2), torch.full((1,), 0.5)
    first, second = torch.randn(1, 8, 32), torch.randn(1, 8, 32)
    seen, unseen = head(state, noisy, time, first), head(state, noisy, time, second)
    assert not torch.allclose(seen.velocity, unseen.velocity)  # the scene gets through
    # Move the second scene's future tokens onto the first's: its actions become the first's.
    offset = seen.future_activations - unseen.future_activations
    moved = head(state, noisy, time, second, future_token_offset=offset)
    torch.testing.assert_close(moved.future_activations, seen.future_activations)
    torch.testing.assert_close(moved.velocity, seen.velocity)

    # With the default context the actions read the scene directly, so the same move leaves them different.
    plain = tiny_policy().model.action_head
    _random_modulation(plain)
    seen, unseen = plain(state, noisy, time, first), plain(state, noisy, time, second)
    offset = seen.future_activations - unseen.future_activations
    moved = plain(state, noisy, time, second, future_token_offset=offset)
    torch.testing.assert_close(moved.future_activations, seen.future_activations)
    assert not torch.allclose(moved.velocity, seen.velocity)


def test_future_token_context_world_blocks_ignore_the_noise_and_time():
    torch.manual_seed(0)
    head = tiny_policy(action_context="future_tokens", alignment_layer=2).model.action_head
    _random_modulation(head)
    state, context = torch.randn(2, 3), torch.randn(2, 8, 32)
    outputs = [head(state, torch.randn(2, 4, 2), torch.rand(2), context) for _ in range(2)]
    torch.testing.assert_close(outputs[0].future_activations, outputs[1].future_activations)
    assert not torch.allclose(outputs[0].velocity, outputs[1].velocity)
    shared = {id(p) for p in head.shared_parameters()}
    assert id(head.action_position) not in shared and id(head.future_tokens) in shared
    assert all(id(p) not in shared for p in head.blocks[-1].parameters())


def test_future_token_context_trains_with_mgda_and_round_trips(tmp_path):
    policy = tiny_policy(action_context="future_tokens", alignment_layer=2, loss_weighting="mgda_ub")
    policy.train()
    loss, info = policy.forward(training_batch(policy.config))
    loss.backward()
    assert torch.isfinite(loss) and info["weight_fm"] > 0
    assert policy.model.action_head.action_position.grad.abs().sum() > 0
    policy.eval()
    observation = inference_batch(policy.config)
    noise = torch.randn(2, policy.config.chunk_size, 2)
    policy.save_pretrained(tmp_path)
    loaded = type(policy).from_pretrained(tmp_path).eval()
    assert loaded.config.action_context == "future_tokens"
    torch.testing.assert_close(
        policy.predict_action_chunk(observation, noise=noise),
        loaded.predict_action_chunk(observation, noise=noise),
    )


def test_future_token_context_needs_future_tokens_and_blocks_after_the_alignment_layer():
    with pytest.raises(ValueError, match="action_context"):
        tiny_config(action_context="scene")
    with pytest.raises(ValueError, match="action_context"):
        tiny_config(action_context="future_tokens", alignment_layer=4)  # dit_layers=4: no action blocks
    with pytest.raises(ValueError, match="action_context"):
        tiny_config(action_context="future_tokens", alignment_layer=3)  # block 3 self-attends only
    with pytest.raises(ValueError, match="action_context"):
        tiny_config(
            action_context="future_tokens",
            alignment_layer=2,
            num_future_tokens=0,
            global_alignment=False,
            object_alignment=False,
        )
