"""Alignment targets that a constant prediction cannot match: centring, the state embedding, the collapse
monitor."""

import math

import pytest
import torch
import torch.nn.functional as F  # noqa: N812
from policy_helpers import IMAGE, add_objects, tiny_object_policy, tiny_policy, training_batch

from lerobot_awm.policy.components.alignment import (
    TargetCentering,
    masked_cosine_alignment,
    pool_targets,
    target_spread,
)
from lerobot_awm.policy.components.object_alignment import (
    IDENTITY_SHARE,
    POSITION_BANDWIDTHS,
    FixedObjectEmbedding,
)


def test_centering_starts_at_the_first_batch_mean_then_follows_valid_samples_only():
    centering = TargetCentering((3, 4)).train()
    first = torch.randn(5, 3, 4)
    valid = torch.tensor([True, True, True, False, False])
    centered = centering(first, valid)
    torch.testing.assert_close(centering.center, first[:3].mean(0))
    torch.testing.assert_close(centered, first - first[:3].mean(0))
    second = torch.randn(5, 3, 4)
    second_valid = torch.tensor([False, True, False, True, False])
    centering(second, second_valid)
    torch.testing.assert_close(
        centering.center, torch.lerp(first[:3].mean(0), second[second_valid].mean(0), 0.1)
    )
    before = centering.center.clone()
    centering(torch.randn(5, 3, 4), torch.zeros(5, dtype=torch.bool))  # nothing valid: no update
    torch.testing.assert_close(centering.center, before)


def test_centering_is_frozen_in_eval_mode_and_masks_per_slot():
    centering = TargetCentering((2, 3)).eval()
    targets = torch.randn(4, 2, 3)
    torch.testing.assert_close(centering(targets, torch.ones(4, 2, dtype=torch.bool)), targets)
    assert not bool(centering.initialized)
    centering.train()
    valid = torch.tensor([[True, False], [True, False], [False, False], [False, True]])
    centering(targets, valid)
    torch.testing.assert_close(centering.center, torch.stack([targets[:2, 0].mean(0), targets[3, 1]]))


def test_a_constant_prediction_earns_nothing_once_targets_are_centred():
    torch.manual_seed(0)
    # what every sample's target has in common (e.g. the Q-former queries)
    shared = torch.randn(1, 4, 32) * 10
    targets = shared + torch.randn(64, 4, 32)  # (B, M, D)
    constant = shared.expand_as(targets)
    valid = torch.ones(64, dtype=torch.bool)
    raw_loss, _ = masked_cosine_alignment(constant, targets, valid)
    assert raw_loss < 0.01  # the raw cosine rewards predicting the common part
    centered = TargetCentering((4, 32)).train()(targets, valid)
    centered_loss, _ = masked_cosine_alignment(constant, centered, valid)
    assert centered_loss > 0.9
    assert target_spread(targets, valid[:, None].expand(64, 4)) > 0.99  # the monitor flags it
    assert target_spread(torch.randn(64, 4, 32), torch.ones(64, 4, dtype=torch.bool)) < 0.3


def pose_at(positions):
    pose = torch.zeros(len(positions), 1, 7)
    pose[:, 0, :3] = torch.tensor(positions)
    pose[:, 0, 3] = 1.0
    return pose


def expected_cosine(distance: float, same_class: bool = True) -> float:
    kernel = (
        sum(math.exp(-(distance**2) / (2 * b**2)) for b in POSITION_BANDWIDTHS) / len(POSITION_BANDWIDTHS)
    )
    return IDENTITY_SHARE * same_class + (1 - IDENTITY_SHARE) * kernel


def test_state_embedding_cosine_is_a_kernel_of_the_distance_plus_the_class():
    embedding = FixedObjectEmbedding(1024)
    one = torch.zeros(1, 1, dtype=torch.long)
    here = embedding(pose_at([[0.1, 0.6, 0.1]]), one)
    assert here.norm(dim=-1).item() == pytest.approx(1.0, abs=0.1)
    for offset, other in [
        ([0.05, 0, 0], one),
        ([0, 0.2, 0], one),
        ([0.3, -0.3, 0.2], one),
        ([0.3, -0.3, 0.2], one + 1),
    ]:
        there = embedding(pose_at([[0.1 + offset[0], 0.6 + offset[1], 0.1 + offset[2]]]), other)
        expected = expected_cosine(math.dist(offset, [0, 0, 0]), same_class=bool(other == one))
        assert F.cosine_similarity(here, there, dim=-1).item() == pytest.approx(expected, abs=0.08), offset


def test_state_embedding_reads_orientation_and_ignores_the_quaternion_sign():
    embedding = FixedObjectEmbedding(256)
    pose = pose_at([[0.0, 0.5, 0.0]])
    pose[..., 3:7] = F.normalize(torch.tensor([0.9, 0.1, -0.3, 0.2]), dim=0)
    flipped = pose.clone()
    flipped[..., 3:7] *= -1
    class_id = torch.zeros(1, 1, dtype=torch.long)
    torch.testing.assert_close(embedding(pose, class_id), embedding(flipped, class_id), atol=1e-5, rtol=0)
    turned = pose.clone()
    # 90 degrees about z
    turned[..., 3:7] = torch.tensor([math.cos(math.pi / 4), 0.0, 0.0, math.sin(math.pi / 4)])
    assert F.cosine_similarity(embedding(pose, class_id), embedding(turned, class_id), dim=-1).item() < 0.6


def test_mean_state_embedding_matches_spread_out_objects_poorly():
    torch.manual_seed(0)
    embedding = FixedObjectEmbedding(128)
    positions = torch.rand(500, 3) * torch.tensor([0.4, 0.4, 0.3])
    targets = embedding(pose_at(positions.tolist()), torch.zeros(500, 1, dtype=torch.long))  # (N, 1, D)
    assert target_spread(targets, torch.ones(500, 1, dtype=torch.bool)) < 0.8  # 0.95 with the earlier design


@pytest.mark.parametrize("source", ["state", "pixels"])
def test_forward_logs_the_collapse_monitors(source):
    policy = tiny_object_policy(object_target_source=source, loss_weighting="fixed")
    _, info = policy.forward(add_objects(training_batch(policy.config)))
    for key in ("align_target_spread", "obj_target_spread"):
        assert -1.0 <= info[key] <= 1.0 + 1e-6 and isinstance(info[key], float)
    assert bool(policy.model.global_alignment.centering.initialized)
    if source == "pixels":
        assert bool(policy.model.object_alignment.centering.initialized)


def test_readout_report_scores_perfect_static_and_mean_predictions():
    import numpy as np

    from lerobot_awm.tools.metrics import readout_report

    rng = np.random.default_rng(0)
    now = rng.uniform(-0.3, 0.3, size=(50, 2, 3))
    future = now.copy()
    # slot 0 moves; slot 1 stays
    future[:, 0] += rng.uniform(-0.1, 0.1, size=(50, 3)) + np.array([0.1, 0.0, 0.0])
    present = np.ones((50, 2, 2), dtype=bool)
    perfect = readout_report(now, future, now, future, present, threshold=0.02)
    assert perfect["position_error_now_m"] == perfect["position_error_future_m"] == 0.0
    assert perfect["moving_object_accuracy"] == 1.0 and perfect["direction_cosine"] == pytest.approx(1.0)
    assert perfect["position_error_future_if_static_m"] > 0.05  # predicting no motion misses slot 0's move
    assert perfect["moving_object_majority_baseline"] == pytest.approx(0.5, abs=0.05)
    static = readout_report(now, future, now, now, present, threshold=0.02)
    assert static["moving_object_accuracy"] == pytest.approx(0.5, abs=0.05)  # right on the still slot only
    assert static["direction_cosine"] == 0.0
    present[:, 1, 0] = False  # slot 0's future is padding: slot 0 no longer scored in the future
    masked = readout_report(now, future, now, now, present, threshold=0.02)
    assert masked["objects_scored"] == 50 and masked["moving_objects_scored"] == 0


def test_position_probe_reads_positions_that_the_features_hold_and_not_others():
    import numpy as np

    from lerobot_awm.tools.metrics import position_probe

    rng = np.random.default_rng(0)
    episodes = np.repeat(np.arange(20), 10)  # 20 episodes of 10 frames
    positions = rng.uniform(-0.3, 0.3, size=(200, 2, 3))
    present = np.ones((200, 2), dtype=bool)
    present[:, 1] = episodes % 2 == 0  # slot 1 exists in half of the episodes
    mixing = rng.normal(size=(6, 40))
    holding = positions.reshape(200, 6) @ mixing + 0.01 * rng.normal(size=(200, 40))  # positions, linearly
    blind = rng.normal(size=(200, 40))  # nothing about them
    good = position_probe(holding, positions, present, episodes)
    bad = position_probe(blind, positions, present, episodes)
    assert good["position_error_m"] < 0.02 < 0.1 < good["slot_mean_error_m"]
    assert bad["position_error_m"] > 0.9 * bad["slot_mean_error_m"]
    assert good["episodes"] == 20 and good["per_slot_error_m"][1] is not None

    # Fit on the first 15 episodes, scored on the last 5: the held-out frames only score.
    fit, scored = episodes < 15, episodes >= 15
    transferred = position_probe(
        holding[scored], positions[scored], present[scored], episodes[scored],
        fit=(holding[fit], positions[fit], present[fit], episodes[fit]),
    )
    blind_transferred = position_probe(
        blind[scored], positions[scored], present[scored], episodes[scored],
        fit=(blind[fit], positions[fit], present[fit], episodes[fit]),
    )
    assert transferred["position_error_m"] < 0.02 < 0.1 < transferred["slot_mean_error_m"]
    assert blind_transferred["position_error_m"] > 0.9 * blind_transferred["slot_mean_error_m"]
    assert transferred["fit_episodes"] == 15 and transferred["episodes"] == 5


def test_token_probe_reads_motion_from_features_that_hold_it_and_not_from_features_that_see_the_present():
    import numpy as np

    from lerobot_awm.tools.metrics import token_probe

    rng = np.random.default_rng(1)
    episodes = np.repeat(np.arange(20), 10)
    now = rng.uniform(-0.3, 0.3, size=(200, 2, 3))
    future = now.copy()
    step = rng.uniform(0.05, 0.15, size=(200, 3)) * rng.choice([-1, 1], size=(200, 3))
    future[:, 0] += step  # slot 0 moves; slot 1 stays
    present = np.ones((200, 2, 2), dtype=bool)
    mixing = rng.normal(size=(12, 60))
    both_frames = np.concatenate([now, future], axis=1).reshape(200, 12) @ mixing  # the future, linearly
    present_only = np.concatenate([now, now], axis=1).reshape(200, 12) @ mixing  # the present twice
    sees = token_probe(both_frames + 0.001 * rng.normal(size=(200, 60)), now, future, present, episodes, 0.02)
    static = token_probe(present_only, now, future, present, episodes, 0.02)
    assert sees["direction_cosine"] > 0.9 and sees["moving_object_accuracy"] > 0.9
    assert sees["position_error_future_m"] < 0.2 * sees["position_error_future_slot_mean_m"]
    assert abs(static["direction_cosine"]) < 0.3 and static["position_error_future_m"] > 0.03
    assert sees["features"] == 60 and sees["frames"] == 200


def test_pooling_gives_one_target_per_future_token_in_contiguous_groups():
    tokens = torch.arange(12.0).view(1, 12, 1)  # (B, Q, D)
    torch.testing.assert_close(pool_targets(tokens, 4).flatten(), torch.tensor([1.0, 4.0, 7.0, 10.0]))
    odd = pool_targets(torch.arange(10.0).view(1, 10, 1), 4).flatten()  # groups of 3, 3, 3, 3 overlapping
    assert odd.shape == (4,) and odd[0] < odd[1] < odd[2] < odd[3] and odd[0] == 1.0 and odd[-1] == 8.0


def test_camera_token_targets_follow_the_future_frame_and_ignore_the_instruction():
    policy = tiny_policy()
    policy.eval()
    batch = training_batch(policy.config)
    target = policy.probe_world_model(batch).global_target_raw  # (B, M, D)
    assert target.shape == (4, policy.config.num_future_tokens, policy.config.hidden_dim)
    reworded = policy.probe_world_model({**batch, "task": ["open the drawer"] * 4}).global_target_raw
    moved = {**batch, IMAGE: batch[IMAGE].clone()}
    moved[IMAGE][:, 1] = torch.rand_like(moved[IMAGE][:, 1])
    assert not torch.allclose(policy.probe_world_model(moved).global_target_raw, target)
    # The camera tokens are the scene before the instruction is fused in.
    torch.testing.assert_close(reworded, target)
