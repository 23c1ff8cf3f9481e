"""Behaviour of the awm_vla policy: gradients, EMA target, masks, inference isolation, save/load."""

import copy

import pytest
import torch
from policy_helpers import IMAGE, inference_batch, tiny_config, tiny_policy, training_batch

from lerobot_awm import AWMVLAPolicy
from lerobot_awm.policy.components import language


def seeded_forward(policy, batch, seed=0):
    torch.manual_seed(seed)
    return policy.forward(batch)


def test_forward_backward_reaches_world_model_and_encoder_but_not_target():
    policy = tiny_policy()
    policy.train()
    # adaLN-Zero blocks start as identity (zero gates), so the context gets gradients from the second step on.
    optimizer = torch.optim.SGD(policy.get_optim_params(), lr=0.1)
    policy.forward(training_batch(policy.config))[0].backward()
    optimizer.step()
    optimizer.zero_grad(set_to_none=True)
    loss, info = policy.forward(training_batch(policy.config, seed=1))
    assert torch.isfinite(loss)
    assert set(info) >= {"loss_fm", "loss_align", "align_cosine"}
    assert all(isinstance(v, float) for v in info.values())
    loss.backward()

    def grad_norm(module_or_param):
        if isinstance(module_or_param, torch.nn.Parameter):
            params = [module_or_param]
        else:
            params = list(module_or_param.parameters())
        return sum(p.grad.abs().sum().item() for p in params if p.grad is not None)

    assert grad_norm(policy.model.action_head.future_tokens) > 0
    assert grad_norm(policy.model.global_alignment.projector) > 0
    assert grad_norm(policy.model.vl_encoder.cameras.tokenizer) > 0
    assert grad_norm(policy.model.vl_encoder.language_proj) > 0
    assert all(p.grad is None and not p.requires_grad for p in policy.model.target_encoder.parameters())
    assert not any(
        p is q for p in policy.get_optim_params() for q in policy.model.target_encoder.parameters()
    )


def test_update_moves_target_by_exactly_the_ema_rule():
    policy = tiny_policy(ema_decay=0.9)
    with torch.no_grad():
        for p in policy.model.vl_encoder.parameters():
            p.add_(torch.randn_like(p))
    target_before = copy.deepcopy(policy.model.target_encoder.state_dict())
    policy.update()
    online = policy.model.vl_encoder.state_dict()
    moved = 0
    for name, after in policy.model.target_encoder.state_dict().items():
        expected = 0.9 * target_before[name] + 0.1 * online[name]
        torch.testing.assert_close(after, expected, rtol=1e-6, atol=1e-7)
        moved += int(not torch.equal(after, target_before[name]))
    assert moved > 0


def test_frozen_target_never_moves():
    policy = tiny_policy(ema_decay=1.0)
    before = copy.deepcopy(policy.model.target_encoder.state_dict())
    with torch.no_grad():
        for p in policy.model.vl_encoder.parameters():
            p.add_(1.0)
    policy.update()
    for name, value in policy.model.target_encoder.state_dict().items():
        assert torch.equal(value, before[name])


def test_padded_future_frame_contributes_nothing_to_alignment():
    policy = tiny_policy()
    batch = training_batch(policy.config)
    batch[f"{IMAGE}_is_pad"][0, 1] = True  # sample 0's future frame lies past the episode end
    _, info = seeded_forward(policy, batch)
    poisoned = {**batch, IMAGE: batch[IMAGE].clone()}
    poisoned[IMAGE][0, 1] = torch.rand_like(poisoned[IMAGE][0, 1])
    _, info_poisoned = seeded_forward(policy, poisoned)
    assert info_poisoned["loss_align"] == pytest.approx(info["loss_align"], abs=1e-6)
    # The same change on an unpadded sample does move the alignment loss.
    moved = {**batch, IMAGE: batch[IMAGE].clone()}
    moved[IMAGE][1, 1] = torch.rand_like(moved[IMAGE][1, 1])
    _, info_moved = seeded_forward(policy, moved)
    assert info_moved["loss_align"] != pytest.approx(info["loss_align"], abs=1e-6)


def test_all_future_frames_padded_gives_zero_alignment_loss():
    policy = tiny_policy()
    batch = training_batch(policy.config)
    batch[f"{IMAGE}_is_pad"][:, 1] = True
    loss, info = policy.forward(batch)
    assert info["loss_align"] == 0.0 and info["align_valid_fraction"] == 0.0
    assert torch.isfinite(loss)


def test_padded_actions_contribute_nothing_to_flow_matching():
    policy = tiny_policy()
    batch = training_batch(policy.config)
    batch["action_is_pad"][:, -2:] = True
    _, info = seeded_forward(policy, batch)
    changed = {**batch, "action": batch["action"].clone()}
    changed["action"][:, -2:] += 100.0
    _, info_changed = seeded_forward(policy, changed)
    assert info_changed["loss_fm"] == pytest.approx(info["loss_fm"], rel=1e-6)
    changed["action"][:, 0] += 1.0
    _, info_unpadded = seeded_forward(policy, changed)
    assert info_unpadded["loss_fm"] != pytest.approx(info["loss_fm"], rel=1e-6)


def test_inference_reads_no_future_frame_and_runs_no_target_encoder(monkeypatch):
    policy = tiny_policy()
    batch = inference_batch(policy.config)
    noise = torch.randn(2, policy.config.chunk_size, 2)
    calls = []
    monkeypatch.setattr(policy.model.target_encoder, "forward", lambda *a, **k: calls.append(1))
    plain = policy.predict_action_chunk(batch, noise=noise)
    with_future = {
        **batch, IMAGE: torch.stack([batch[IMAGE], torch.full_like(batch[IMAGE], float("nan"))], dim=1)
    }
    poisoned = policy.predict_action_chunk(with_future, noise=noise)
    assert plain.shape == (2, policy.config.chunk_size, 2)
    assert torch.isfinite(plain).all()
    torch.testing.assert_close(plain, poisoned, rtol=0, atol=0)
    assert calls == []


def test_policy_only_requests_no_future_frames_and_has_no_alignment_parts():
    config = tiny_config(global_alignment=False, object_alignment=False)
    assert config.observation_delta_indices is None
    assert tiny_config().observation_delta_indices == [0, 3]
    policy = AWMVLAPolicy(config)
    assert policy.model.target_encoder is None and policy.model.global_alignment is None
    loss, info = policy.forward(training_batch(config, with_future=False))
    assert torch.isfinite(loss) and "loss_align" not in info


def test_select_action_uses_the_action_queue():
    policy = tiny_policy()
    batch = inference_batch(policy.config)
    torch.manual_seed(0)
    chunk = policy.predict_action_chunk(batch)
    policy.reset()
    torch.manual_seed(0)
    first = policy.select_action(batch)
    second = policy.select_action(batch)
    torch.testing.assert_close(first, chunk[:, 0])
    torch.testing.assert_close(second, chunk[:, 1])
    assert policy.needs_new_chunk  # n_action_steps = 2 consumed, the next call predicts again


def test_save_and_load_give_identical_actions(tmp_path):
    policy = tiny_policy()
    optimizer = torch.optim.AdamW(policy.get_optim_params(), lr=1e-2)
    for _ in range(2):
        loss, _ = policy.forward(training_batch(policy.config))
        loss.backward()
        optimizer.step()
        optimizer.zero_grad()
        policy.update()
    policy.save_pretrained(tmp_path)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["config.json", "model.safetensors"]
    loaded = AWMVLAPolicy.from_pretrained(tmp_path)
    batch = inference_batch(policy.config)
    noise = torch.randn(2, policy.config.chunk_size, 2)
    torch.testing.assert_close(policy.predict_action_chunk(batch, noise=noise),
                               loaded.predict_action_chunk(batch, noise=noise), rtol=0, atol=0)
    for name, value in policy.model.target_encoder.state_dict().items():
        assert torch.equal(value, loaded.model.target_encoder.state_dict()[name])


def test_instruction_embeddings_are_cached_and_bounded(monkeypatch):
    monkeypatch.setattr(language, "CACHE_SIZE", 3)
    policy = tiny_policy()
    embedder = policy.model.instructions
    calls = []
    original = embedder._encode
    embedder._encode = lambda texts: calls.append(list(texts)) or original(texts)
    embedder(["a", "b", "a"], torch.device("cpu"))
    embedder(["a", "b"], torch.device("cpu"))
    assert calls == [["a", "b"]]
    embedder(["c", "d", "e"], torch.device("cpu"))
    assert len(embedder) == 3
    emb_open, _ = embedder(["open the door"], torch.device("cpu"))
    emb_close, _ = embedder(["close the door"], torch.device("cpu"))
    assert not torch.allclose(emb_open, emb_close)


def test_pretrained_vision_backbone_loads_a_local_model(tmp_path):
    from transformers import ViTConfig, ViTModel

    ViTModel(ViTConfig(hidden_size=16, num_hidden_layers=1, num_attention_heads=2, intermediate_size=32,
                       image_size=32, patch_size=8)).save_pretrained(tmp_path)
    policy = tiny_policy(vision_backbone="pretrained", pretrained_vision_model=str(tmp_path))
    loss, _ = policy.forward(training_batch(policy.config))
    loss.backward()
    embeddings = policy.model.vl_encoder.cameras.tokenizer.model.embeddings
    assert embeddings.patch_embeddings.projection.weight.grad is not None
    assert policy.predict_action_chunk(inference_batch(policy.config)).shape == (2, 4, 2)


def test_model_card_says_how_to_install_the_plugin(monkeypatch):
    from huggingface_hub import ModelCard

    monkeypatch.setattr(ModelCard, "validate", lambda self, *a, **k: None)  # validation asks the hub
    card = tiny_policy().generate_model_card("local/data", "awm_vla", None, None)
    assert "pip install lerobot_policy_awm_vla" in str(card)
