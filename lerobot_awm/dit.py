"""Flow-matching DiT action head over the sequence [state | M future tokens | noised action chunk]."""

from __future__ import annotations

from typing import NamedTuple

import torch
from torch import Tensor, nn

from .layers import AdaLNDiTBlock, TimestepEmbedding


class DiTOutput(NamedTuple):
    velocity: Tensor  # (B, chunk, A)
    aligned_hidden: Tensor  # (B, 1 + M + chunk, D) the sequence after block `alignment_layer`
    future_activations: Tensor  # (B, M, D) its future-token part, which the alignment objectives read


class FlowMatchingDiT(nn.Module):
    """Predicts the flow-matching velocity of a noised action chunk.

    Also returns the hidden sequence after block `alignment_layer`, where the future-token activations
    are read for alignment (FLARE reads after block 6 of 8). With `observation_conditioning` every block's
    adaptive norm reads the pooled vision-language tokens and the state besides the time (Diffusion Policy's
    FiLM conditioning), so the observation shapes every block directly, not only through cross-attention.
    """

    def __init__(self, *, state_dim: int, action_dim: int, chunk_size: int, num_future_tokens: int, dim: int,
                 num_heads: int, mlp_ratio: float, dropout: float, num_layers: int, alignment_layer: int,
                 observation_conditioning: bool = False):
        super().__init__()
        self.num_future_tokens = num_future_tokens
        self.alignment_layer = alignment_layer
        self.state_proj = nn.Sequential(
            nn.Linear(state_dim, dim), nn.GELU(approximate="tanh"), nn.Linear(dim, dim)
        )
        self.action_in = nn.Linear(action_dim, dim)
        self.action_position = nn.Parameter(torch.randn(1, chunk_size, dim) * 0.02)
        self.future_tokens = (
            nn.Parameter(torch.randn(1, num_future_tokens, dim) * 0.02) if num_future_tokens else None
        )
        self.time_embed = TimestepEmbedding(dim)
        self.blocks = nn.ModuleList(
            AdaLNDiTBlock(dim, num_heads, mlp_ratio, dropout, cross=(i % 2 == 0)) for i in range(num_layers)
        )
        self.out_norm = nn.LayerNorm(dim, elementwise_affine=False)
        self.action_out = nn.Linear(dim, action_dim)
        self.observation_embed = (
            nn.Sequential(nn.LayerNorm(dim), nn.Linear(dim, dim)) if observation_conditioning else None
        )

    def shared_parameters(self) -> list[nn.Parameter]:
        """The parameters that every loss reaches: everything up to block `alignment_layer` (exact MGDA)."""
        shared = [*self.state_proj.parameters(), *self.action_in.parameters(), self.action_position,
                  *self.time_embed.parameters()]
        if self.observation_embed is not None:
            shared.extend(self.observation_embed.parameters())
        if self.future_tokens is not None:
            shared.append(self.future_tokens)
        for block in self.blocks[: self.alignment_layer]:
            shared.extend(block.parameters())
        return shared

    def forward(self, state: Tensor, noisy_actions: Tensor, time: Tensor, context: Tensor,
                future_token_offset: Tensor | None = None) -> DiTOutput:
        """state: (B, S); noisy_actions: (B, chunk, A); time: (B,); context: (B, Q, D).

        `future_token_offset` (1 or B, M, D) is added to the learned future tokens: a probe of what the
        actions and the rationale owe to them (lerobot_awm.explain), which leaves the parameters untouched.
        """
        batch = state.shape[0]
        state_token = self.state_proj(state)  # (B, D)
        parts = [state_token.unsqueeze(1)]  # (B, 1, D)
        if self.future_tokens is not None:
            tokens = (
                self.future_tokens
                if future_token_offset is None
                else self.future_tokens + future_token_offset
            )
            parts.append(tokens.expand(batch, -1, -1))  # (B, M, D)
        parts.append(self.action_in(noisy_actions) + self.action_position)  # (B, chunk, D)
        x = torch.cat(parts, dim=1)  # (B, 1 + M + chunk, D)
        conditioning = self.time_embed(time)  # (B, D)
        if self.observation_embed is not None:
            conditioning = conditioning + self.observation_embed(context.mean(dim=1)) + state_token
        aligned_hidden = x
        for depth, block in enumerate(self.blocks, start=1):
            x = block(x, conditioning, context)
            if depth == self.alignment_layer:
                aligned_hidden = x
        velocity = self.action_out(self.out_norm(x[:, -noisy_actions.shape[1]:]))  # (B, chunk, A)
        return DiTOutput(velocity, aligned_hidden, aligned_hidden[:, 1 : 1 + self.num_future_tokens])
