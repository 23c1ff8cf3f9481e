"""How the instruction reaches the actions: `instruction_film` (the words scale and shift the camera tokens)
and its context layers."""

from __future__ import annotations

import pytest
import torch
from policy_helpers import tiny_config, tiny_policy, training_batch

from lerobot_awm.policy.components.vl_encoder import InstructionFiLM


def test_film_is_the_identity_at_initialisation_and_pools_the_mean_of_the_valid_words():
    torch.manual_seed(0)
    film = InstructionFiLM(language_dim=6, dim=4)
    camera_tokens = torch.randn(2, 5, 4)  # (B, Nv, D)
    language = torch.randn(2, 3, 6)  # (B, T, E)
    mask = torch.tensor([[True, True, False], [True, True, True]])
    assert torch.equal(film(camera_tokens, film.pool(language, mask)), camera_tokens)
    expected = torch.stack([language[0, :2].mean(0), language[1].mean(0)])
    torch.testing.assert_close(film.pool(language, mask), expected)


@pytest.mark.parametrize("context_layers", [0, 1])
def test_a_trained_film_makes_the_camera_tokens_depend_on_the_words_and_never_on_padding(context_layers):
    torch.manual_seed(0)
    film = InstructionFiLM(language_dim=6, dim=4, context_layers=context_layers, num_heads=2)
    with torch.no_grad():
        film.to_scale_shift.weight.normal_()
        film.query.normal_()
    camera_tokens = torch.randn(1, 5, 4)
    blue, green = torch.randn(1, 3, 6), torch.randn(1, 3, 6)
    mask = torch.tensor([[True, True, False]])
    def told(words):
        return film(camera_tokens, film.pool(words, mask))

    told_blue = told(blue)
    assert not torch.allclose(told_blue, told(green))
    padded_differently = blue.clone()
    padded_differently[0, 2] = 100.0  # a padding position: masked out
    torch.testing.assert_close(told(padded_differently), told_blue)


def trained_one_step(**overrides):
    """A tiny policy-only model after one SGD step, gradients cleared: adaLN-Zero gates start at zero, so
    before it the context (and the words) change nothing."""
    policy = tiny_policy(global_alignment=False, object_alignment=False, **overrides)
    policy.train()
    optimizer = torch.optim.SGD(policy.get_optim_params(), lr=0.5)
    policy.forward(training_batch(policy.config))[0].backward()
    optimizer.step()
    optimizer.zero_grad(set_to_none=True)
    return policy.eval()


def test_the_policy_trains_the_film_from_the_action_loss():
    policy = trained_one_step(instruction_film=True).train()
    policy.forward(training_batch(policy.config, seed=1))[0].backward()
    film = policy.model.vl_encoder.instruction_film
    assert film.to_scale_shift.weight.grad.abs().sum() > 0


def test_the_policy_trains_through_film_context_layers():
    """Two steps: the first moves the adaLN gates, the second FiLM's zero output layer, and only then does
    the action loss reach the layers before the pooling."""
    policy = trained_one_step(instruction_film=True, instruction_film_layers=1).train()
    optimizer = torch.optim.SGD(policy.get_optim_params(), lr=0.5)
    policy.forward(training_batch(policy.config, seed=1))[0].backward()
    optimizer.step()
    optimizer.zero_grad(set_to_none=True)
    loss, _ = policy.forward(training_batch(policy.config, seed=2))
    loss.backward()
    gradients = [p.grad for p in policy.model.vl_encoder.instruction_film.context.parameters()]
    assert torch.isfinite(loss)
    assert all(g is not None and torch.isfinite(g).all() for g in gradients)
    assert any(g.abs().sum() > 0 for g in gradients)


def test_film_context_layers_without_film_are_refused_naming_the_field():
    with pytest.raises(ValueError, match="instruction_film_layers"):
        tiny_config(instruction_film_layers=1)


def test_without_the_option_the_encoder_has_no_film():
    assert tiny_policy().model.vl_encoder.instruction_film is None
