"""The swap test of faithfulness.py on policies whose actions do or do not follow their world model."""

from types import SimpleNamespace

import pytest
import torch

from lerobot_awm.tools.faithfulness import swap_faithfulness

READOUT = torch.randn(4, 3, generator=torch.Generator().manual_seed(0))  # activations (D = 4) -> motion


class ReadoutPolicy:
    """A stand-in with the policy's public face: future tokens are the frame's features, the readout a fixed
    linear map of their mean; `gain` scales how much the actions follow that prediction."""

    def __init__(self, gain: float):
        self.config = SimpleNamespace(n_action_steps=2)
        self.gain = gain
        self.last_future_activations = None

    def predict_action_chunk(self, batch, noise, future_token_offset=None):
        offset = 0 if future_token_offset is None else future_token_offset
        activations = batch["features"] + offset
        self.last_future_activations = activations  # (B, M, D)
        motion = self.predicted_motion(activations)[:, 0]  # (B, 3)
        chunk = noise.clone()  # (B, T, 3)
        chunk[:, :2] += self.gain * motion[:, None] / 2
        return chunk

    def predicted_motion(self, activations):
        return (activations.mean(1) @ READOUT)[:, None]  # (B, K = 1, 3)


def _swap(policy):
    features = torch.randn(5, 3, 4, generator=torch.Generator().manual_seed(1))
    noise = torch.randn(5, 8, 3, generator=torch.Generator().manual_seed(2))
    return swap_faithfulness(policy, {"features": features}, noise, lambda own: own.roll(1, dims=0))


def test_actions_that_follow_the_prediction_score_one():
    assert _swap(ReadoutPolicy(gain=1.0)) == pytest.approx([1.0] * 5)


def test_actions_that_go_against_the_prediction_score_minus_one():
    assert _swap(ReadoutPolicy(gain=-0.5)) == pytest.approx([-1.0] * 5)


def test_actions_that_ignore_the_prediction_are_left_out():
    assert _swap(ReadoutPolicy(gain=0.0)) == []
