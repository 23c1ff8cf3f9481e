"""L_state: the robot state future_offset frames on, regressed from the vision-language tokens."""

from __future__ import annotations

import pytest
import torch
from policy_helpers import tiny_config, tiny_policy, training_batch

POLICY_ONLY = dict(global_alignment=False, object_alignment=False)


def loss_info(policy, batch, seed: int = 0) -> tuple[float, dict]:
    torch.manual_seed(seed)  # the same flow-matching noise and time for every call
    loss, info = policy.forward(batch)
    return loss.item(), info


def test_future_state_requests_the_future_observation_and_is_off_by_default():
    assert tiny_config(**POLICY_ONLY).observation_delta_indices is None
    config = tiny_config(future_state_weight=1.0, **POLICY_ONLY)
    assert config.observation_delta_indices == [0, config.future_offset]
    assert tiny_policy(**POLICY_ONLY).model.future_state is None


def test_a_negative_weight_is_refused_naming_the_field():
    with pytest.raises(ValueError, match="future_state_weight"):
        tiny_config(future_state_weight=-0.5)


def test_the_weighted_state_loss_is_added_to_the_total_and_logged():
    batch = training_batch(tiny_config())
    totals, state_losses = [], []
    for weight in (1.0, 3.0):
        policy = tiny_policy(future_state_weight=weight, **POLICY_ONLY).train()
        total, info = loss_info(policy, batch)
        totals.append(total)
        state_losses.append(info["loss_state"])
    assert state_losses[0] == pytest.approx(state_losses[1])
    assert totals[1] - totals[0] == pytest.approx(2.0 * state_losses[0], rel=1e-4)


def test_an_untrained_head_predicts_no_change_and_padded_futures_are_not_scored():
    policy = tiny_policy(future_state_weight=1.0, **POLICY_ONLY).train()
    batch = training_batch(policy.config)
    batch["observation.state_is_pad"] = torch.zeros(4, 2, dtype=torch.bool)
    batch["observation.state_is_pad"][0, 1] = True
    batch["observation.state"][0, 1] = 1e3  # past the episode's end: never read
    state = batch["observation.state"]
    change = (state[1:, 1] - state[1:, 0]).pow(2).mean()
    assert loss_info(policy, batch)[1]["loss_state"] == pytest.approx(change.item(), rel=1e-5)


def test_a_batch_without_the_future_state_is_refused_naming_the_field():
    policy = tiny_policy(future_state_weight=1.0, **POLICY_ONLY).train()
    batch = training_batch(policy.config)
    batch["observation.state"] = batch["observation.state"][:, 0]
    with pytest.raises(ValueError, match="future_state_weight"):
        policy.forward(batch)


def test_the_encoder_learns_from_the_state_loss_which_goal_the_words_name():
    """Two instructions on the same frames send the state to opposite goals: a prediction blind to the words
    scores at best the goals' spread (1.0 here), so a loss far below it means the tokens carry the words."""
    torch.manual_seed(0)
    policy = tiny_policy(future_state_weight=1.0, loss_weighting="fixed", **POLICY_ONLY).train()
    batch = training_batch(policy.config, batch_size=8)
    batch["observation.image"][1::2] = batch["observation.image"][0::2]
    batch["observation.state"][1::2] = batch["observation.state"][0::2]
    batch["task"] = ["reach the blue goal", "reach the green goal"] * 4
    goal = torch.tensor([1.0, -1.0]).repeat(4)[:, None]  # (B, 1): +1 for blue, -1 for green
    batch["observation.state"][:, 1] = batch["observation.state"][:, 0] + goal
    optimizer = torch.optim.AdamW(policy.get_optim_params(), lr=3e-3)
    for _ in range(150):
        loss, info = policy.forward(batch)
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
    assert info["loss_state"] < 0.2
