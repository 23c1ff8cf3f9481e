"""The policy learns: on a tiny deterministic task the flow-matching loss falls and sampled chunks reach the expert."""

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
    for step in range(250):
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
    sampled = policy.predict_action_chunk({IMAGE: image.expand(32, -1, -1, -1), "observation.state": state, "task": ["reach"] * 32})
    error = (sampled - expert_chunk(state, chunk)).abs().mean().item()
    assert error < 0.1, error
