"""Object-centric alignment, MGDA weighting inside forward, action-free batches and rationales."""

import json

import numpy as np
import pytest
import torch
from policy_helpers import (
    IMAGE,
    OBJECT_KEYS,
    add_objects,
    inference_batch,
    tiny_config,
    tiny_object_policy,
    training_batch,
)

from lerobot_awm.policy.components.mgda import min_norm_weights
from lerobot_awm.policy.components.object_alignment import ObjectReadout, ReadoutTargets
from lerobot_awm.policy.components.rationale import decode_rationales, draw_rationale
from lerobot_awm.policy.loss_weighting import combine_losses


def object_batch(policy, seed=0):
    return add_objects(training_batch(policy.config, seed=seed), seed=seed)


def seeded_forward(policy, batch, seed=0):
    torch.manual_seed(seed)
    return policy.forward(batch)


def test_object_alignment_turns_on_with_annotations_and_off_without():
    assert tiny_object_policy().config.object_alignment is True
    from lerobot_awm import AWMVLAPolicy

    assert AWMVLAPolicy(tiny_config()).config.object_alignment is False
    with pytest.raises(ValueError, match="object_alignment=True needs per-object annotations"):
        AWMVLAPolicy(tiny_config(object_alignment=True))


@pytest.mark.parametrize("source", ["state", "pixels"])
def test_object_losses_train_decoder_and_readout_without_touching_targets(source):
    policy = tiny_object_policy(object_target_source=source, loss_weighting="fixed")
    loss, info = policy.forward(object_batch(policy))
    assert torch.isfinite(loss)
    assert {"loss_obj", "obj_cosine", "readout_future_error_m", "weight_obj"} <= set(info)
    loss.backward()
    decoder = policy.model.object_alignment.decoder
    assert all(p.grad is not None and p.grad.abs().sum() > 0 for p in decoder.parameters())
    readout = policy.model.object_alignment.readout
    assert list(readout.parameters()) == [] and readout.gram.abs().sum() > 0  # fit by the pass, no gradient
    assert list(policy.model.object_alignment.embedding.parameters()) == []  # fixed map: buffers only
    assert all(p.grad is None for p in policy.model.target_encoder.parameters())


def test_absent_or_padded_objects_contribute_nothing():
    policy = tiny_object_policy(global_alignment=False, loss_weighting="fixed")
    batch = object_batch(policy)
    batch["observation.objects.present"][0, :, 1] = 0.0  # puck absent in sample 0
    batch[f"{IMAGE}_is_pad"][1, 1] = True  # sample 1's future frame is padding
    _, info = seeded_forward(policy, batch)
    moved = {k: v.clone() if torch.is_tensor(v) else v for k, v in batch.items()}
    moved["observation.objects.pose"][0, :, 1, :3] += 0.37
    moved["observation.objects.pose"][1, 1, :, :3] += 0.37
    _, info_moved = seeded_forward(policy, moved)
    assert info_moved["loss_obj"] == pytest.approx(info["loss_obj"], abs=1e-6)
    moved["observation.objects.pose"][2, 1, 2, :3] += 0.37  # a present, unpadded object does count
    _, info_counted = seeded_forward(policy, moved)
    assert info_counted["loss_obj"] != pytest.approx(info["loss_obj"], abs=1e-6)


def test_inference_is_identical_without_object_annotations():
    policy = tiny_object_policy()
    batch = inference_batch(policy.config)
    with_objects = add_objects(
        {**batch, "observation.state": batch["observation.state"][:, None].expand(-1, 2, -1)}
    )
    with_objects = {**batch, **{k: with_objects[k][:, 0] for k in OBJECT_KEYS}}
    noise = torch.randn(2, policy.config.chunk_size, 2)
    torch.testing.assert_close(policy.predict_action_chunk(batch, noise=noise),
                               policy.predict_action_chunk(with_objects, noise=noise), rtol=0, atol=0)


@pytest.mark.parametrize("mode", ["mgda", "mgda_ub"])
def test_mgda_weights_are_computed_in_forward_and_logged(mode):
    policy = tiny_object_policy(loss_weighting=mode)
    loss, info = policy.forward(object_batch(policy))
    weights = [info["weight_fm"], info["weight_align"], info["weight_obj"]]
    assert all(np.isfinite(weights)) and all(w >= 0 for w in weights)
    assert sum(weights) == pytest.approx(3.0, rel=1e-5)
    expected = sum(w * info[f"loss_{n}"] for w, n in zip(weights, ["fm", "align", "obj"], strict=True))
    assert loss.item() == pytest.approx(expected, rel=1e-5)
    loss.backward()  # the graph survives the per-loss autograd.grad calls
    with torch.no_grad():
        _, info_eval = policy.forward(object_batch(policy))
    assert info_eval["weight_align"] == pytest.approx(policy.config.global_alignment_weight)


def test_exact_mode_weights_give_a_common_descent_direction():
    torch.manual_seed(0)
    w = torch.nn.Parameter(torch.randn(5))
    losses = {"fm": (w[:3] ** 2).sum(), "align": ((w - 1) ** 2).sum(), "obj": (w[2:] + 2).abs().sum()}
    _, weights, cosines = combine_losses(losses, "mgda", {}, shared_parameters=[w])
    grads = [torch.autograd.grad(v, w, retain_graph=True)[0] for v in losses.values()]
    lam = torch.tensor([weights[n] for n in losses]) / 3
    torch.testing.assert_close(lam, min_norm_weights(grads).float(), atol=1e-5, rtol=1e-5)
    d = sum(weight * g for weight, g in zip(lam, grads, strict=True))
    for g in grads:
        assert float(g @ d) >= float(d @ d) - 1e-5
    assert set(cosines) == {"fm_align", "fm_obj", "align_obj"}
    expected = torch.nn.functional.cosine_similarity(grads[0], grads[1], dim=0).item()
    assert cosines["fm_align"] == pytest.approx(expected, abs=1e-6)


def test_mgda_ub_weights_come_from_the_shared_layers_output():
    """The logged cosines and weights are those of the losses' gradients w.r.t. the DiT's sequence after
    block `alignment_layer` (MGDA-UB's z), here unnormalised, where the weights differ from a plain sum."""
    torch.manual_seed(0)
    policy = tiny_object_policy(loss_weighting="mgda_ub", mgda_normalization="none")
    batch = object_batch(policy)
    policy.forward(batch)[0].backward()  # DiT blocks start as the identity (zero gates): open them
    torch.optim.Adam(policy.parameters(), lr=1e-2).step()
    seen = {}
    model = policy.model
    layer = model.action_head.blocks[policy.config.alignment_layer - 1]
    hooks = [layer.register_forward_hook(lambda m, i, out: seen.__setitem__("shared", out))]
    for objective in (model.flow_matching, model.global_alignment, model.object_alignment):
        hooks.append(objective.register_forward_hook(lambda m, i, out: seen.__setitem__(m.name, out.loss)))
    _, info = policy.forward(batch)
    for hook in hooks:
        hook.remove()
    names = ["fm", "align", "obj"]
    grads = [torch.autograd.grad(seen[n], seen["shared"], retain_graph=True)[0].flatten() for n in names]
    for i, j in [(0, 1), (0, 2), (1, 2)]:
        expected = torch.nn.functional.cosine_similarity(grads[i], grads[j], dim=0).item()
        assert info[f"grad_cos_{names[i]}_{names[j]}"] == pytest.approx(expected, abs=1e-5)
    expected_weights = (3 * min_norm_weights(grads, normalize="none").double()).tolist()
    assert [info[f"weight_{n}"] for n in names] == pytest.approx(expected_weights, rel=1e-4)
    assert max(expected_weights) - min(expected_weights) > 0.05  # not the plain sum that "l2" gives


def test_action_free_batch_trains_only_the_alignment_losses():
    policy = tiny_object_policy(loss_weighting="mgda_ub")
    batch = object_batch(policy)
    del batch["action"], batch["action_is_pad"]
    loss, info = policy.forward(batch)
    assert "loss_fm" not in info and {"loss_align", "loss_obj"} <= set(info)
    loss.backward()
    assert policy.model.action_head.future_tokens.grad is not None
    assert policy.model.action_head.action_out.weight.grad is None  # the velocity output is never used


def test_rationale_after_select_action_and_written_per_episode(tmp_path):
    policy = tiny_object_policy(rationale_dir=str(tmp_path / "rationales"))
    batch = inference_batch(policy.config)
    policy.reset()
    policy.select_action(batch)
    policy.select_action(batch)  # from the queue: no new rationale
    policy.select_action(batch)  # new chunk
    assert len(policy.last_rationale) == 2
    first = policy.last_rationale[0]
    assert isinstance(first["sentence"], str) and len(first["objects"]) == 3
    assert {"name", "confidence", "position_now", "position_future", "moves"} <= set(first["objects"][0])
    policy.reset()
    policy.select_action(batch)
    files = sorted(p.name for p in (tmp_path / "rationales").iterdir())
    assert files == [
        "episode_0000_env0.json", "episode_0000_env1.json", "episode_0001_env0.json", "episode_0001_env1.json"
    ]
    assert len(json.loads((tmp_path / "rationales" / "episode_0000_env0.json").read_text())["chunks"]) == 2


def test_a_policy_without_object_alignment_gives_no_rationale():
    policy = tiny_object_policy(object_alignment=False)
    policy.select_action(inference_batch(policy.config))
    assert not policy.explains and policy.last_rationale is None


def readouts(positions, classes, centers, present=None):
    scores = torch.zeros((1, len(classes), 14))
    for k, c in enumerate(classes):
        scores[0, k, c] = 1.0
    presence = torch.tensor([[1.0 if p else 0.0 for p in (present or [True] * len(classes))]])
    return {"position": torch.tensor([positions]), "class_scores": scores,
            "box_center": torch.tensor([centers]), "presence": presence}


def test_decoded_rationale_says_which_object_moves_where():
    now = readouts([[0.0, 0.0, 0.1], [0.1, 0.0, 0.0], [0.3, 0.2, 0.0]], [0, 1, 2],
                   [[[0.2, 0.2]], [[0.4, 0.4]], [[0.7, 0.6]]])
    future = readouts([[0.1, 0.0, 0.1], [0.29, 0.2, 0.0], [0.3, 0.2, 0.0]], [0, 1, 2],
                      [[[0.4, 0.4]], [[0.7, 0.6]], [[0.7, 0.6]]])
    (rationale,) = decode_rationales(now, future, ["image"], move_threshold=0.02)
    assert rationale["sentence"] == "the puck moves onto the goal"
    assert rationale["moving"] == ["puck", "gripper"] and rationale["named_slots"] == [1, 2]
    assert not rationale["objects"][2]["moves"]
    # A goal read as empty is neither an "other" to move onto nor named: the puck's direction is said instead.
    (no_goal,) = decode_rationales(
        readouts(now["position"][0].tolist(), [0, 1, 2], now["box_center"][0].tolist(), [True, True, False]),
        future, ["image"], move_threshold=0.02,
    )
    assert no_goal["sentence"] == "the puck moves forward" and no_goal["named_slots"] == [1]
    frame = np.zeros((64, 64, 3), dtype=np.uint8)
    drawn = draw_rationale(frame, rationale, "image")
    assert drawn.shape[1] == 256 and drawn.shape[0] > 256 and drawn[:256].any()  # upscaled, caption below
    same_class = readouts([[0.0, 0.0, 0.1], [0.1, 0.0, 0.0], [0.3, 0.2, 0.0]], [1, 1, 2],
                          [[[0.2, 0.2]], [[0.4, 0.4]], [[0.7, 0.6]]])
    same_class_future = readouts([[0.0, 0.0, 0.1], [0.29, 0.2, 0.0], [0.3, 0.2, 0.0]], [1, 1, 2],
                                 [[[0.4, 0.4]], [[0.7, 0.6]], [[0.7, 0.6]]])
    (confused,) = decode_rationales(same_class, same_class_future, ["image"], move_threshold=0.02)
    assert confused["sentence"] == "the puck moves onto the goal"  # not "onto the puck": same class
    still = decode_rationales(now, now, ["image"], move_threshold=0.02)[0]
    assert still["sentence"] == "nothing moves" and not draw_rationale(frame, still, "image")[:256].any()
    assert still["named_slots"] == []


def test_rationale_picture_shows_prediction_real_future_whole_sentence_and_legend():
    now = readouts([[0.0, 0.0, 0.1], [0.1, 0.0, 0.0]], [0, 1], [[[0.2, 0.2]], [[0.3, 0.3]]])
    future = readouts([[0.2, 0.1, 0.1], [0.1, 0.0, 0.0]], [0, 1], [[[0.7, 0.7]], [[0.3, 0.3]]])
    (rationale,) = decode_rationales(now, future, ["image"], move_threshold=0.02)
    rationale["sentence"] = "the puck moves onto the goal and then a long way further to the right of it"
    frame = np.zeros((96, 96, 3), dtype=np.uint8)
    real = np.array([[0.5, 0.1], [0.3, 0.3]])
    picture = draw_rationale(frame, rationale, "image", step=24, horizon=16, real_future_centers=real)
    assert picture.shape[1] == 288  # 96 px upscaled 3x: at least 256
    green = (picture[..., 1] > 200) & (picture[..., 0] < 100)
    red = (picture[..., 0] > 200) & (picture[..., 1] < 100)
    row, col = int(0.1 * 288), int(0.5 * 288)
    assert green[row - 2 : row + 3, col - 2 : col + 3].all()  # the real future position's dot
    assert red[int(0.45 * 288), int(0.45 * 288)]  # on the arrow from (0.2, 0.2) to (0.7, 0.7)
    without = draw_rationale(frame, rationale, "image", step=24, horizon=16)
    assert picture.shape[0] > without.shape[0]  # the legend gains a line for the real position
    empty = draw_rationale(frame, rationale, "image", real_future_centers=np.full((2, 2), np.nan))
    assert not ((empty[..., 1] > 200) & (empty[..., 0] < 100))[:288].any()  # no dot for an empty slot
    short = dict(rationale, sentence="nothing")
    assert draw_rationale(frame, short, "image").shape[0] < without.shape[0]  # the long sentence wraps


def test_rationales_never_speak_of_slots_read_as_empty():
    centers = [[[0.2, 0.2]], [[0.4, 0.4]], [[0.7, 0.6]], [[0.1, 0.9]]]
    positions_now = [[0.0, 0.0, 0.1], [0.1, 0.0, 0.0], [0.3, 0.2, 0.0], [0.0, 0.5, 0.0]]
    # slot 3 moves the most
    positions_future = [[0.0, 0.0, 0.1], [0.29, 0.2, 0.0], [0.3, 0.2, 0.0], [0.6, 0.9, 0.4]]
    present = [True, True, False, False]  # the goal (slot 2) and slot 3 are read as empty
    (rationale,) = decode_rationales(readouts(positions_now, [0, 1, 2, 5], centers, present),
                                     readouts(positions_future, [0, 1, 2, 5], centers, present), ["image"],
                                     move_threshold=0.02)
    assert rationale["moving"] == ["puck"]  # not the phantom button of slot 3
    assert rationale["sentence"] == "the puck moves forward"  # not "onto the goal": no goal is held
    assert [obj["present"] for obj in rationale["objects"]] == present
    assert not rationale["objects"][3]["moves"]


def test_readout_reads_back_what_it_was_fit_to_and_nothing_it_did_not_know():
    torch.manual_seed(0)
    readout = ObjectReadout(16, num_objects=3, num_cameras=1)
    assert list(readout.parameters()) == [] and not readout(torch.randn(2, 2, 3, 16))["position"].any()
    embeddings = torch.randn(128, 2, 3, 16)  # (B, now / future, K, D)
    unit = torch.nn.functional.normalize(embeddings, dim=-1)
    now = 0.2 * unit[:, 0, :, :3] + torch.tensor([0.0, 0.6, 0.1])  # linear in the embeddings, offset
    position = torch.stack([now, now + 0.05 * unit[:, 1, :, 3:6]], dim=1)  # (B, 2, K, 3): a motion
    present = torch.tensor([True, True, False]).expand(128, 2, 3)  # slot 2 is empty in this task
    pose = torch.cat([position, torch.zeros(128, 2, 3, 4)], dim=-1)
    pose[~present] = 1e3  # what an absent slot holds must not matter
    class_id = torch.tensor([1.0, 2.0, -1.0]).expand(128, 2, 3)

    def targets(present_label, unpadded):
        return ReadoutTargets(pose=pose, class_id=class_id, box_centers=unit[..., None, 6:8],
                              box_visible=present[..., None], valid=present, present=present_label,
                              unpadded=unpadded)

    readout.observe(embeddings, targets(present, torch.ones_like(present)))
    # padded frames add nothing to presence, whatever their labels
    readout.observe(embeddings, targets(~present, torch.zeros_like(present)))
    read = readout(embeddings)
    assert (read["position"][present] - position[present]).norm(dim=-1).max() < 1e-2
    motion = read["position"][:, 1] - read["position"][:, 0]
    real_motion = position[:, 1] - position[:, 0]
    assert (motion - real_motion)[present[:, 0]].norm(dim=-1).max() < 1e-2
    assert (read["box_center"][present][:, 0] - unit[present][:, 6:8]).abs().max() < 1e-2
    assert ((read["presence"] >= 0.5) == present).all()
    assert (read["class_scores"][present].argmax(-1) == class_id[present].long()).all()
    readout.reset()
    assert not readout(embeddings)["position"].any()


def test_rationales_are_decoded_only_when_read(monkeypatch):
    policy = tiny_object_policy()
    calls = []
    original = policy.model.object_alignment.decoder.forward
    monkeypatch.setattr(
        policy.model.object_alignment.decoder, "forward", lambda x: calls.append(x.shape) or original(x)
    )
    batch = inference_batch(policy.config)
    policy.predict_action_chunk(batch)
    assert calls == [] and policy.last_future_activations.shape == (2, policy.config.num_future_tokens, 32)
    first = policy.last_rationale
    assert policy.last_rationale is first and len(calls) == 1  # decoded once, then cached
    policy.predict_action_chunk(batch)
    assert policy.last_rationale is not first and len(calls) == 2
