"""`instruction_film`: the instruction scales and shifts the camera tokens before the fuser."""

from __future__ import annotations

import torch
from policy_helpers import tiny_policy, training_batch

from lerobot_awm.policy.components.vl_encoder import InstructionFiLM


def test_film_is_the_identity_at_initialisation_and_pools_the_mean_of_the_valid_words():
    torch.manual_seed(0)
    film = InstructionFiLM(language_dim=6, dim=4)
    camera_tokens = torch.randn(2, 5, 4)  # (B, Nv, D)
    language = torch.randn(2, 3, 6)  # (B, T, E)
    mask = torch.tensor([[True, True, False], [True, True, True]])
    assert torch.equal(film(camera_tokens, language, mask), camera_tokens)
    expected = torch.stack([language[0, :2].mean(0), language[1].mean(0)])
    torch.testing.assert_close(film.pool(language, mask), expected)


def test_a_trained_film_makes_the_camera_tokens_depend_on_the_words_and_never_on_padding():
    torch.manual_seed(0)
    film = InstructionFiLM(language_dim=6, dim=4)
    with torch.no_grad():
        film.to_scale_shift.weight.normal_()
        film.query.normal_()
    camera_tokens = torch.randn(1, 5, 4)
    blue, green = torch.randn(1, 3, 6), torch.randn(1, 3, 6)
    mask = torch.tensor([[True, True, False]])
    told_blue = film(camera_tokens, blue, mask)
    assert not torch.allclose(told_blue, film(camera_tokens, green, mask))
    padded_differently = blue.clone()
    padded_differently[0, 2] = 100.0  # a padding position: masked out
    torch.testing.assert_close(film(camera_tokens, padded_differently, mask), told_blue)


def test_the_policy_trains_the_film_from_the_action_loss():
    policy = tiny_policy(instruction_film=True, global_alignment=False, object_alignment=False)
    policy.train()
    # adaLN-Zero blocks start as identity (zero gates), so the context gets gradients from the second step on.
    optimizer = torch.optim.SGD(policy.get_optim_params(), lr=0.1)
    policy.forward(training_batch(policy.config))[0].backward()
    optimizer.step()
    optimizer.zero_grad(set_to_none=True)
    policy.forward(training_batch(policy.config, seed=1))[0].backward()
    film = policy.model.vl_encoder.instruction_film
    assert film.to_scale_shift.weight.grad.abs().sum() > 0


def test_without_the_option_the_encoder_has_no_film():
    assert tiny_policy().model.vl_encoder.instruction_film is None
