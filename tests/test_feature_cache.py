"""The frozen trunk's feature cache gives the features computing them fresh gives, and the frozen trunk is the
alignment target g."""

import torch
from policy_helpers import IMAGE, tiny_policy, training_batch

from lerobot_awm.policy.components.alignment import pool_targets
from lerobot_awm.policy.components.efficientnet import TRUNK_CHANNELS
from lerobot_awm.policy.components.feature_cache import FeatureCache


def counting(compute):
    calls = []

    def run(images):
        calls.append(images.shape[0])
        return compute(images)

    return run, calls


def test_cached_features_are_the_fresh_ones_and_each_image_is_computed_once():
    compute, calls = counting(lambda images: images.mean(dim=1, keepdim=True) * 3.0)
    cache = FeatureCache()
    images = torch.rand(5, 3, 8, 8)
    batch = torch.cat([images, images[:2]])  # two images repeated within the batch
    torch.testing.assert_close(cache(batch, compute), batch.mean(dim=1, keepdim=True) * 3.0)
    assert calls == [5] and len(cache) == 5
    shuffled = batch[torch.randperm(len(batch))]
    torch.testing.assert_close(cache(shuffled, compute), shuffled.mean(dim=1, keepdim=True) * 3.0)
    assert calls == [5] and cache.hits == 2 + 7


def test_an_image_that_differs_in_one_pixel_is_a_new_entry():
    compute, calls = counting(lambda images: images.sum(dim=(1, 2, 3)))
    cache = FeatureCache()
    images = torch.rand(2, 3, 8, 8)
    cache(images, compute)
    changed = images.clone()
    changed[1, 0, 3, 3] += 1e-6
    torch.testing.assert_close(cache(changed, compute), changed.sum(dim=(1, 2, 3)))
    assert calls == [2, 1] and len(cache) == 3


def test_a_full_cache_keeps_nothing_more_and_still_returns_the_features():
    compute, calls = counting(lambda images: images * 2.0)
    cache = FeatureCache(max_bytes=2 * 3 * 4 * 4 * 4)  # room for two images' features
    images = torch.rand(3, 3, 4, 4)
    torch.testing.assert_close(cache(images, compute), images * 2.0)
    assert len(cache) == 2
    torch.testing.assert_close(cache(images, compute), images * 2.0)
    assert calls == [3, 1]


def test_training_reads_the_cache_and_evaluation_computes_live():
    policy = tiny_policy(vision_backbone="efficientnet_lite0", image_size=64)
    tokenizer = policy.model.vl_encoder.cameras.tokenizer
    images = torch.rand(4, 3, 64, 64)
    fresh = tokenizer.trunk(images)
    policy.train()
    first, second = tokenizer.trunk_features(images), tokenizer.trunk_features(images)
    assert len(tokenizer.feature_cache) == 4 and tokenizer.feature_cache.hits == 4
    torch.testing.assert_close(first, fresh)
    torch.testing.assert_close(second, fresh)
    policy.eval()
    tokenizer.trunk_features(torch.rand(2, 3, 64, 64))
    assert len(tokenizer.feature_cache) == 4


def test_a_training_step_is_the_same_from_the_cache():
    policy = tiny_policy(vision_backbone="efficientnet_lite0", image_size=64).train()
    batch = training_batch(policy.config)
    losses = []
    for _ in range(2):  # the first step fills the cache, the second reads every frame from it
        torch.manual_seed(3)
        losses.append(policy.forward(batch)[1])
    assert policy.model.vl_encoder.cameras.tokenizer.feature_cache.hits == 8
    for name in ("loss_fm", "loss_align"):
        assert abs(losses[0][name] - losses[1][name]) < 1e-5, name


def test_the_frozen_trunk_is_the_global_target_of_the_future_frame():
    policy = tiny_policy(vision_backbone="efficientnet_lite0", image_size=64).eval()
    assert policy.model.target_encoder is None  # no EMA copy
    batch = training_batch(policy.config)
    probe = policy.model.probe(batch)
    trunk = policy.model.vl_encoder.cameras.tokenizer.trunk
    future = trunk(batch[IMAGE][:, 1]).flatten(2).transpose(1, 2)  # (B, 16, 80) at 64 px
    expected = pool_targets(future, policy.config.num_future_tokens)
    assert probe.global_target_raw.shape[-1] == TRUNK_CHANNELS
    torch.testing.assert_close(probe.global_target_raw, expected)
