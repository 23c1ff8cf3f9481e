"""Flow-matching DiT action head over the sequence [state | M future tokens | noised action chunk]."""

from __future__ import annotations

import torch
from torch import Tensor, nn

from .layers import AdaLNDiTBlock, TimestepEmbedding


class FlowMatchingDiT(nn.Module):
    """Predicts the flow-matching velocity of a noised action chunk.

    Also returns the hidden sequence after block `readout_layer`, where the future-token activations
    are read for alignment (FLARE reads after block 6 of 8).
    """

    def __init__(self, state_dim: int, action_dim: int, chunk_size: int, num_future_tokens: int, dim: int,
                 num_heads: int, mlp_ratio: float, dropout: float, num_layers: int, readout_layer: int):
        super().__init__()
        self.num_future_tokens = num_future_tokens
        self.readout_layer = readout_layer
        self.state_proj = nn.Sequential(nn.Linear(state_dim, dim), nn.GELU(approximate="tanh"), nn.Linear(dim, dim))
        self.action_in = nn.Linear(action_dim, dim)
        self.action_position = nn.Parameter(torch.randn(1, chunk_size, dim) * 0.02)
        self.future_tokens = nn.Parameter(torch.randn(1, num_future_tokens, dim) * 0.02) if num_future_tokens else None
        self.time_embed = TimestepEmbedding(dim)
        self.blocks = nn.ModuleList(
            AdaLNDiTBlock(dim, num_heads, mlp_ratio, dropout, cross=(i % 2 == 0)) for i in range(num_layers)
        )
        self.out_norm = nn.LayerNorm(dim, elementwise_affine=False)
        self.action_out = nn.Linear(dim, action_dim)

    @property
    def future_slice(self) -> slice:
        return slice(1, 1 + self.num_future_tokens)

    def forward(self, state: Tensor, noisy_actions: Tensor, time: Tensor, context: Tensor) -> tuple[Tensor, Tensor]:
        """state: (B, S); noisy_actions: (B, chunk, A); time: (B,); context: (B, Q, D).

        Returns velocity (B, chunk, A) and the hidden sequence after `readout_layer` (B, 1 + M + chunk, D).
        """
        batch = state.shape[0]
        parts = [self.state_proj(state).unsqueeze(1)]  # (B, 1, D)
        if self.future_tokens is not None:
            parts.append(self.future_tokens.expand(batch, -1, -1))  # (B, M, D)
        parts.append(self.action_in(noisy_actions) + self.action_position)  # (B, chunk, D)
        x = torch.cat(parts, dim=1)  # (B, 1 + M + chunk, D)
        time_embedding = self.time_embed(time)  # (B, D)
        readout = x
        for depth, block in enumerate(self.blocks, start=1):
            x = block(x, time_embedding, context)
            if depth == self.readout_layer:
                readout = x
        velocity = self.action_out(self.out_norm(x[:, -noisy_actions.shape[1]:]))  # (B, chunk, A)
        return velocity, readout
