"""Random shift: a crop of the border-padded frame, its own offset per image, only in training."""

import pytest
import torch
from policy_helpers import inference_batch, tiny_policy, training_batch

from lerobot_awm.policy.components.augmentation import RandomShift


def padded_crops(image: torch.Tensor, pad: int) -> list[torch.Tensor]:
    padded = torch.nn.functional.pad(image[None], (pad,) * 4, mode="replicate")[0]
    h, w = image.shape[-2:]
    return [padded[:, dy : dy + h, dx : dx + w] for dy in range(2 * pad + 1) for dx in range(2 * pad + 1)]


def test_every_shifted_image_is_a_crop_of_its_padded_frame_with_its_own_offset():
    torch.manual_seed(0)
    images = torch.rand(16, 3, 10, 12)
    shift = RandomShift(3).train()
    out = shift(images)
    assert out.shape == images.shape
    offsets = set()
    for image, shifted in zip(images, out, strict=True):
        matches = [i for i, crop in enumerate(padded_crops(image, 3)) if torch.equal(crop, shifted)]
        assert matches, "not a crop of the padded frame"
        offsets.add(matches[0])
    assert len(offsets) > 4  # offsets differ between images


def test_no_shift_at_inference_or_with_pad_zero():
    images = torch.rand(4, 3, 8, 8)
    assert torch.equal(RandomShift(4).eval()(images), images)
    assert torch.equal(RandomShift(0).train()(images), images)


def test_cameras_are_shifted_independently_and_keep_their_keys():
    torch.manual_seed(1)
    frame = torch.rand(8, 3, 9, 9)
    out = RandomShift(2).train().shift_cameras({"front": frame, "top": frame.clone()})
    assert set(out) == {"front", "top"} and not torch.equal(out["front"], out["top"])


def test_negative_pad_is_refused():
    with pytest.raises(ValueError, match="`pad`"):
        RandomShift(-1)


def test_the_policy_shifts_training_frames_only():
    plain, shifted = tiny_policy(seed=0), tiny_policy(seed=0, image_shift=3)
    batch = training_batch(plain.config)
    losses = []
    for policy in (plain, shifted):
        policy.train()
        torch.manual_seed(5)
        losses.append(policy.forward(batch)[0].item())
    assert losses[0] != losses[1]  # without a shift both would draw the same noise and score the same
    for policy in (plain, shifted):
        policy.eval()
    observation = inference_batch(plain.config)
    noise = torch.randn(1, plain.config.chunk_size, plain.config.action_feature.shape[0])
    actions = [p.predict_action_chunk(observation, noise=noise.expand(2, -1, -1)) for p in (plain, shifted)]
    assert torch.equal(actions[0], actions[1])
