"""The policy learns: on a tiny deterministic task the flow-matching loss falls and sampled chunks reach the
expert."""

import torch
from policy_helpers import IMAGE, tiny_policy


def expert_chunk(state: torch.Tensor, chunk: int) -> torch.Tensor:
    """Deterministic expert: a chunk that ramps from a linear function of the state."""
    base = torch.stack([0.8 * state[:, 0] - 0.5 * state[:, 1], 0.6 * state[:, 2]], dim=-1)  # (B, 2)
    steps = torch.linspace(0.0, 1.0, chunk)[None, :, None]  # (1, chunk, 1)
    return base[:, None, :] * (1.0 - 0.5 * steps)  # (B, chunk, 2)


def test_flow_matching_learns_a_deterministic_expert():
    torch.manual_seed(0)
    policy = tiny_policy(global_alignment=False, dit_layers=4, alignment_layer=2)
    optimizer = torch.optim.AdamW(policy.get_optim_params(), lr=3e-3)
    chunk = policy.config.chunk_size
    image = torch.rand(1, 3, 32, 32)
    losses = []
    for _ in range(250):
        state = torch.rand(64, 3) * 2 - 1
        batch = {IMAGE: image.expand(64, -1, -1, -1), "observation.state": state, "task": ["reach"] * 64,
                 "action": expert_chunk(state, chunk)}
        loss, info = policy.forward(batch)
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
        losses.append(info["loss_fm"])
    start, end = sum(losses[:10]) / 10, sum(losses[-10:]) / 10
    assert end < 0.1 * start, (start, end)

    state = torch.rand(32, 3) * 2 - 1
    torch.manual_seed(1)
    sampled = policy.predict_action_chunk(
        {IMAGE: image.expand(32, -1, -1, -1), "observation.state": state, "task": ["reach"] * 32}
    )
    error = (sampled - expert_chunk(state, chunk)).abs().mean().item()
    assert error < 0.1, error


def test_object_alignment_learns_each_samples_future_poses_beyond_the_slot_mean():
    """Psi learns poses that differ per sample, beyond the slot mean (the collapse solution) that a broken
    path would stay at. Learning is slow here (random images, noisy flow-matching inputs): the margins are
    modest."""
    from policy_helpers import add_objects, tiny_object_policy, training_batch

    from lerobot_awm.policy.components.alignment import target_spread

    policy = tiny_object_policy(global_alignment=False, loss_weighting="fixed", object_alignment_weight=1.0)
    batch = add_objects(training_batch(policy.config, batch_size=16, seed=3), seed=3)
    optimizer = torch.optim.AdamW(policy.get_optim_params(), lr=3e-3)
    for _ in range(300):
        loss, info = policy.forward(batch)
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
    targets = policy.model.object_alignment.embedding(
        batch["observation.objects.pose"], batch["observation.objects.class_id"]
    )
    spread = target_spread(
        targets.flatten(0, 1), torch.ones(targets.shape[:-1], dtype=torch.bool).flatten(0, 1)
    )
    assert info["obj_cosine"] > spread + 0.05, (info["obj_cosine"], spread)
    # The readout, trained alongside, reads the predictions back as positions better than the slot mean does.
    policy.predict_action_chunk(batch)  # as at inference: the current frame only
    _, future = policy.decode_objects(policy.last_future_activations)
    real = batch["observation.objects.pose"][:, 1, :, :3]
    error = (future["position"] - real).norm(dim=-1).mean()
    slot_mean_error = (real - real.mean(0)).norm(dim=-1).mean()
    assert error < 0.9 * slot_mean_error, (error, slot_mean_error)
