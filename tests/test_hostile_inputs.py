"""Hostile batches have defined behaviour: a clear error naming the key, or masking that provably ignores
the bad part."""

import functools
import logging

import pytest
import torch
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from policy_helpers import (
    BOX_KEY,
    IMAGE,
    NUM_OBJECTS,
    add_objects,
    inference_batch,
    tiny_object_policy,
    tiny_policy,
    training_batch,
)

from lerobot_awm.policy.components import language

STATE, ACTION, PAD = "observation.state", "action", f"{IMAGE}_is_pad"
PRESENT, POSE = "observation.objects.present", "observation.objects.pose"


@functools.cache
def policy():
    return tiny_policy()


@functools.cache
def object_policy():
    return tiny_object_policy()


def seeded(fn, *args, seed=0, **kwargs):
    torch.manual_seed(seed)
    return fn(*args, **kwargs)


# --- NaN / inf ----------------------------------------------------------------------------------------------


@pytest.mark.parametrize("bad", [float("nan"), float("inf"), -float("inf")])
@pytest.mark.parametrize("key", [IMAGE, STATE])
def test_non_finite_observation_is_refused_in_training_and_inference(key, bad):
    batch = training_batch(policy().config)
    batch[key] = batch[key].clone()
    batch[key][2, 0].view(-1)[0] = bad  # sample 2, current frame
    with pytest.raises(ValueError, match=rf"`{key}` contains NaN or inf \(batch samples \[2\]\)"):
        policy().forward(batch)
    inference = inference_batch(policy().config)
    inference[key] = inference[key].clone()
    inference[key][1].view(-1)[0] = bad
    with pytest.raises(ValueError, match=rf"`{key}` contains NaN or inf \(batch samples \[1\]\)"):
        policy().predict_action_chunk(inference)


def test_non_finite_unpadded_action_is_refused():
    batch = training_batch(policy().config)
    batch[ACTION][3, 1, 0] = float("nan")
    with pytest.raises(
        ValueError, match=r"`action` \(unpadded steps\) contains NaN or inf \(batch samples \[3\]\)"
    ):
        policy().forward(batch)


def test_non_finite_padded_action_steps_are_never_read():
    batch = training_batch(policy().config)
    batch["action_is_pad"][:, -1] = True
    clean = {**batch, ACTION: batch[ACTION].clone()}
    clean[ACTION][:, -1] = 0.0
    poisoned = {**batch, ACTION: batch[ACTION].clone()}
    poisoned[ACTION][:, -1] = float("nan")
    loss, info = seeded(policy().forward, poisoned)
    reference, reference_info = seeded(policy().forward, clean)
    assert torch.isfinite(loss) and loss.item() == reference.item()
    assert info["loss_fm"] == reference_info["loss_fm"]


def test_non_finite_future_frame_is_refused_unless_it_is_padding():
    batch = training_batch(policy().config)
    batch[IMAGE] = batch[IMAGE].clone()
    batch[IMAGE][1, 1] = float("nan")  # sample 1's future frame
    with pytest.raises(
        ValueError, match=r"`observation.image` \(future frame\) contains NaN or inf \(batch samples \[1\]\)"
    ):
        policy().forward(batch)
    batch[PAD] = batch[PAD].clone()
    batch[PAD][1, 1] = True  # the same frame marked as padding past the episode end: never read
    loss, info = seeded(policy().forward, batch)
    clean = {**batch, IMAGE: batch[IMAGE].clone()}
    clean[IMAGE][1, 1] = 0.5
    reference, _ = seeded(policy().forward, clean)
    assert torch.isfinite(loss) and loss.item() == reference.item()


# --- instructions -------------------------------------------------------------------------------------------


def test_empty_instructions_are_the_empty_text_with_one_warning(caplog):
    fresh = tiny_policy()
    batch = inference_batch(fresh.config)
    noise = torch.randn(2, fresh.config.chunk_size, 2)
    with caplog.at_level(logging.WARNING, logger="lerobot_awm.policy.modeling_awm_vla"):
        empty = fresh.predict_action_chunk({**batch, "task": ["", ""]}, noise=noise)
        blank = fresh.predict_action_chunk({**batch, "task": ["   ", "\t"]}, noise=noise)
        loss, _ = fresh.forward({**training_batch(fresh.config), "task": ["", " ", "push", ""]})
    assert torch.isfinite(empty).all() and torch.isfinite(loss)
    torch.testing.assert_close(empty, blank, rtol=0, atol=0)  # whitespace-only is the empty text
    assert caplog.text.count("empty `task`") == 1
    assert "" in fresh.model.instructions._cache and "   " not in fresh.model.instructions._cache


def test_overlong_instruction_is_truncated_with_a_warning(caplog, monkeypatch):
    monkeypatch.setattr(language, "MAX_INSTRUCTION_TOKENS", 8)
    fresh = tiny_policy()
    head = "pick up the red block"
    with caplog.at_level(logging.WARNING, logger="lerobot_awm.policy.components.language"):
        tokens, mask = fresh.model.instructions(
            [head + " and then place it on the blue plate near the window"], torch.device("cpu")
        )
    assert "truncated" in caplog.text and tokens.shape[1] == 8 and mask.all()
    other, _ = fresh.model.instructions([head + " and then throw it out of the window"], torch.device("cpu"))
    torch.testing.assert_close(tokens, other, rtol=0, atol=0)  # the same 8 word pieces: what follows is cut
    batch = inference_batch(fresh.config)
    batch["task"] = ["word " * 600] * 2  # beyond even the encoder's own 512-token limit
    assert torch.isfinite(fresh.predict_action_chunk(batch)).all()


# --- masks that empty a whole loss --------------------------------------------------------------------------


@pytest.mark.parametrize("weighting", ["mgda_ub", "mgda", "fixed"])
def test_future_padding_for_the_whole_batch_leaves_flow_matching_in_charge(weighting):
    model = tiny_policy(loss_weighting=weighting)
    batch = training_batch(model.config)
    batch[PAD][:, 1] = True
    loss, info = seeded(model.forward, batch)
    assert info["align_valid_fraction"] == 0.0 and info["loss_align"] == 0.0
    assert info["weight_align"] == 0.0 and info["weight_fm"] == 1.0  # MGDA would otherwise give fm weight 0
    assert loss.item() == pytest.approx(info["loss_fm"], rel=1e-6)
    loss.backward()
    assert model.model.action_head.action_out.weight.grad.abs().sum() > 0


def test_objects_all_absent_drop_the_object_loss_only():
    model = object_policy()
    batch = add_objects(training_batch(model.config))
    batch[PRESENT] = torch.zeros_like(batch[PRESENT])
    batch[POSE] = torch.full_like(batch[POSE], float("nan"))  # absent slots are never read
    batch[BOX_KEY] = torch.full_like(batch[BOX_KEY], float("inf"))
    loss, info = seeded(model.forward, batch)
    # it used to be exactly 0: MGDA put all weight on the empty loss
    assert torch.isfinite(loss) and loss.item() > 0
    assert info["obj_valid_fraction"] == 0.0 and info["weight_obj"] == 0.0
    assert info["weight_fm"] > 0 and info["weight_align"] > 0


def test_non_finite_pose_of_a_present_object_is_refused():
    model = object_policy()
    batch = add_objects(training_batch(model.config))
    batch[POSE] = batch[POSE].clone()
    batch[POSE][0, 1, 2, 0] = float("nan")
    with pytest.raises(
        ValueError,
        match=r"`observation.objects.pose` \(present objects\) contains NaN or inf \(batch samples \[0\]\)",
    ):
        model.forward(batch)


def test_every_action_padded_gives_a_zero_loss_that_still_backpropagates():
    model = tiny_policy(global_alignment=False, object_alignment=False)
    batch = training_batch(model.config, with_future=False)
    batch["action_is_pad"][:] = True
    loss, info = model.forward(batch)
    assert loss.item() == 0.0 and info["weight_fm"] == 0.0
    loss.backward()  # no error: the graph is kept


def test_wrong_action_padding_shape_names_the_key():
    batch = training_batch(policy().config)
    batch["action_is_pad"] = batch["action_is_pad"][:, :2]
    with pytest.raises(ValueError, match=r"`action_is_pad` has shape \(4, 2\); expected \(4, 4\)"):
        policy().forward(batch)


# --- property-based: any batch size and masks ---------------------------------------------------------------

TASKS = st.sampled_from(["push the block", "", "  ", "open the drawer " * 10])


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    batch_size=st.integers(1, 5),
    data=st.data(),
)
def test_any_shapes_and_masks_give_finite_losses_that_ignore_masked_content(batch_size, data):
    model = object_policy()
    chunk = model.config.chunk_size
    future_pad = data.draw(st.lists(st.booleans(), min_size=batch_size, max_size=batch_size),
                           label="future_pad")
    action_pad = data.draw(st.lists(st.lists(st.booleans(), min_size=chunk, max_size=chunk),
                                    min_size=batch_size, max_size=batch_size), label="action_pad")
    present = data.draw(st.lists(st.lists(st.lists(st.booleans(), min_size=NUM_OBJECTS, max_size=NUM_OBJECTS),
                                          min_size=2, max_size=2),
                                 min_size=batch_size, max_size=batch_size), label="present")
    tasks = data.draw(st.lists(TASKS, min_size=batch_size, max_size=batch_size), label="tasks")

    batch = add_objects(training_batch(model.config, batch_size=batch_size, seed=batch_size), seed=batch_size)
    batch[PAD] = torch.tensor([[False, p] for p in future_pad])
    batch["action_is_pad"] = torch.tensor(action_pad)
    batch[PRESENT] = torch.tensor(present, dtype=torch.float32)
    batch["task"] = tasks
    # the running target centres move in forward
    before = {k: v.clone() for k, v in model.state_dict().items()}
    loss, info = seeded(model.forward, batch)
    after = {k: v.clone() for k, v in model.state_dict().items()}
    assert torch.isfinite(loss)
    assert info["align_valid_fraction"] == pytest.approx(1 - sum(future_pad) / batch_size)
    any_object = any(any(p[0]) or (any(p[1]) and not f) for p, f in zip(present, future_pad, strict=True))
    for name, has_targets in (("fm", not all(all(row) for row in action_pad)), ("align", not all(future_pad)),
                              ("obj", any_object)):
        weight = info[f"weight_{name}"]
        assert weight >= 0 and (weight > 0) <= has_targets  # a loss without a valid target never gets weight

    # Whatever the masked entries hold, NaN included, the loss is the same.
    poisoned = {k: (v.clone() if torch.is_tensor(v) else v) for k, v in batch.items()}
    pad_future = torch.tensor(future_pad)
    poisoned[IMAGE][pad_future, 1] = float("nan")
    poisoned[ACTION][torch.tensor(action_pad)] = float("inf")
    absent = ~torch.tensor(present)
    poisoned[POSE][absent] = float("nan")
    poisoned[BOX_KEY][absent] = -float("inf")
    model.load_state_dict(before)
    poisoned_loss, _ = seeded(model.forward, poisoned)
    assert poisoned_loss.item() == loss.item()
    for key, value in model.state_dict().items():  # masked content does not reach the running centres either
        assert torch.equal(value, after[key]), key

    actions = model.predict_action_chunk({k: (v[:, 0] if k in (IMAGE, STATE) else v) for k, v in batch.items()
                                          if k in (IMAGE, STATE, "task")})
    assert actions.shape == (batch_size, chunk, 2) and torch.isfinite(actions).all()
    model.train()
