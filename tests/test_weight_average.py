"""The inference weights' average (`weight_average_decay`): an EMA of the encoder and the DiT, updated by
lerobot-train's `policy.update()`, read by inference only, saved with the checkpoint."""

import pytest
import torch
from policy_helpers import inference_batch, tiny_config, tiny_policy, training_batch

from lerobot_awm.policy.components.weight_average import WARMUP_OFFSET


def _train_steps(policy, steps: int) -> None:
    optimizer = torch.optim.AdamW(policy.get_optim_params(), lr=1e-2)
    policy.train()
    for step in range(steps):
        loss, _ = policy.forward(training_batch(policy.config, seed=step))
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
        policy.update()


def test_off_by_default_with_no_extra_weights():
    policy = tiny_policy()
    assert policy.model.weight_average is None
    assert not any(key.startswith("model.weight_average") for key in policy.state_dict())


def test_an_update_moves_the_average_by_the_warmed_up_decay():
    policy = tiny_policy(weight_average_decay=0.99)
    average = policy.model.weight_average
    before = average.action_head.action_out.weight.clone()
    with torch.no_grad():
        policy.model.action_head.action_out.weight.add_(1.0)
    live = policy.model.action_head.action_out.weight
    policy.update()
    decay = 1 / WARMUP_OFFSET  # the first update's
    torch.testing.assert_close(average.action_head.action_out.weight, decay * before + (1 - decay) * live)
    assert int(average.updates) == 1 and average.current_decay() == pytest.approx(2 / (WARMUP_OFFSET + 1))
    for _ in range(2000):
        average.updates += 1
    assert average.current_decay() == 0.99  # capped at the configured decay


def test_inference_reads_the_average_and_training_the_trained_weights(tmp_path):
    policy = tiny_policy(weight_average_decay=0.9)
    _train_steps(policy, 3)
    assert all(not p.requires_grad for p in policy.model.weight_average.parameters())
    assert {id(p) for p in policy.get_optim_params()}.isdisjoint(
        id(p) for p in policy.model.weight_average.parameters()
    )
    observation = inference_batch(policy.config)
    noise = torch.randn(2, policy.config.chunk_size, 2)
    averaged_actions = policy.predict_action_chunk(observation, noise=noise)

    # The same policy with the averaged weights copied into its trained ones, and no average: same actions.
    plain = tiny_policy()
    plain.load_state_dict(
        {k: v for k, v in policy.state_dict().items() if not k.startswith("model.weight_average")}
    )
    plain.model.vl_encoder.load_state_dict(policy.model.weight_average.vl_encoder.state_dict())
    plain.model.action_head.load_state_dict(policy.model.weight_average.action_head.state_dict())
    torch.testing.assert_close(plain.eval().predict_action_chunk(observation, noise=noise), averaged_actions)
    trained = tiny_policy()
    trained.load_state_dict(
        {k: v for k, v in policy.state_dict().items() if not k.startswith("model.weight_average")}
    )
    assert not torch.allclose(trained.eval().predict_action_chunk(observation, noise=noise), averaged_actions)

    policy.save_pretrained(tmp_path)
    loaded = type(policy).from_pretrained(tmp_path).eval()
    assert int(loaded.model.weight_average.updates) == 3
    torch.testing.assert_close(loaded.predict_action_chunk(observation, noise=noise), averaged_actions)


def test_a_decay_of_one_is_refused_by_name():
    with pytest.raises(ValueError, match="weight_average_decay"):
        tiny_config(weight_average_decay=1.0)
