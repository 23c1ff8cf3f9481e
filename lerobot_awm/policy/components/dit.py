"""Flow-matching DiT action head over [state | M future tokens | noised action chunk], or over the first two
and then [state | noised action chunk] reading them (`action_context`)."""

from __future__ import annotations

from typing import NamedTuple

import torch
from torch import Tensor, nn

from lerobot_awm.policy.components.layers import AdaLNDiTBlock, TimestepEmbedding


class DiTOutput(NamedTuple):
    velocity: Tensor  # (B, chunk, A)
    aligned_hidden: Tensor  # (B, 1 + M [+ chunk], D) the sequence after block `alignment_layer`
    future_activations: Tensor  # (B, M, D) its future-token part, which the alignment objectives read


class FlowMatchingDiT(nn.Module):
    """Predicts the flow-matching velocity of a noised action chunk.

    Also returns the hidden sequence after block `alignment_layer`, where the future-token activations
    are read for alignment (FLARE reads after block 6 of 8). Every block's adaptive norm reads the pooled
    vision-language tokens and the state besides the time (Diffusion Policy's FiLM conditioning), so the
    observation shapes every block directly, not only through cross-attention.

    `action_context="future_tokens"` makes the world model the actions' only view of the scene: blocks up to
    `alignment_layer` run on [state | future tokens] alone (they read the vision-language tokens, not the
    noise or the time), and the blocks after it run on [state | noised action chunk], conditioned on the time
    and the state, with their cross-attention reading the future tokens at the alignment layer instead of the
    vision-language tokens. Whatever the actions know of the scene then passes through the activations
    that the alignment losses shape and the rationale reads.
    """

    def __init__(self, *, state_dim: int, action_dim: int, chunk_size: int, num_future_tokens: int, dim: int,
                 num_heads: int, mlp_ratio: float, dropout: float, num_layers: int, alignment_layer: int,
                 action_context: str = "observation"):
        super().__init__()
        self.num_future_tokens = num_future_tokens
        self.alignment_layer = alignment_layer
        self.action_context = action_context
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
        self.observation_embed = nn.Sequential(nn.LayerNorm(dim), nn.Linear(dim, dim))

    def shared_parameters(self) -> list[nn.Parameter]:
        """The parameters that every loss reaches: everything up to block `alignment_layer` (exact MGDA)."""
        shared = list(self.state_proj.parameters())
        if self.action_context == "observation":  # the actions and the time enter the blocks every loss reads
            shared += [*self.action_in.parameters(), self.action_position, *self.time_embed.parameters()]
        shared.extend(self.observation_embed.parameters())
        if self.future_tokens is not None:
            shared.append(self.future_tokens)
        for block in self.blocks[: self.alignment_layer]:
            shared.extend(block.parameters())
        return shared

    @property
    def world_is_separate(self) -> bool:
        """Whether the future tokens are computed apart from the actions (`action_context="future_tokens"`):
        then they depend on neither the noise nor the time, and sampling computes them once
        per chunk."""
        return self.action_context != "observation"

    def world(self, state: Tensor, context: Tensor, future_token_offset: Tensor | None = None) -> Tensor:
        """[state | future tokens] after block `alignment_layer` (B, 1 + M, D), for `world_is_separate`."""
        state_token = self.state_proj(state)  # (B, D)
        x = torch.cat([state_token.unsqueeze(1), self.future_tokens.expand(state.shape[0], -1, -1)], dim=1)
        no_time = torch.zeros_like(state_token)  # (B, D): world blocks read neither the noise nor the time
        conditioning = self._conditioning(no_time, state_token, context)
        return self._to_alignment_layer(x, conditioning, context, future_token_offset)

    def _conditioning(self, time_embedding: Tensor, state_token: Tensor, context: Tensor) -> Tensor:
        """What the adaptive norms read (B, D): the time embedding, the pooled observation and the state."""
        return time_embedding + self.observation_embed(context.mean(dim=1)) + state_token

    def _to_alignment_layer(
        self, x: Tensor, conditioning: Tensor, context: Tensor, future_token_offset: Tensor | None
    ) -> Tensor:
        """Blocks up to `alignment_layer`, then `future_token_offset` added to the future-token part."""
        for block in self.blocks[: self.alignment_layer]:
            x = block(x, conditioning, context)
        if future_token_offset is not None:
            future = x[:, 1 : 1 + self.num_future_tokens] + future_token_offset
            x = torch.cat([x[:, :1], future, x[:, 1 + self.num_future_tokens :]], dim=1)
        return x

    def forward(self, state: Tensor, noisy_actions: Tensor, time: Tensor, context: Tensor,
                future_token_offset: Tensor | None = None, world: Tensor | None = None) -> DiTOutput:
        """state: (B, S); noisy_actions: (B, chunk, A); time: (B,); context: (B, Q, D).

        `future_token_offset` (1 or B, M, D) is added to the future-token activations after block
        `alignment_layer`, where the rationale reads them and the later blocks read them from: an intervention
        on the world model's prediction (lerobot_awm.tools.explain) that leaves the parameters untouched.
        `world`: `self.world(...)` already computed for this observation (offset included), when
        `world_is_separate`.
        """
        state_token = self.state_proj(state)  # (B, D)
        actions = self.action_in(noisy_actions) + self.action_position  # (B, chunk, D)
        if self.world_is_separate:
            aligned_hidden = world if world is not None else self.world(state, context, future_token_offset)
            # (B, M, D): the action blocks' only view of the scene (not the state token's world-block output,
            # which would pass the scene around the future tokens)
            context = aligned_hidden[:, 1:]
            conditioning = self.time_embed(time) + state_token  # (B, D)
            x = torch.cat([state_token.unsqueeze(1), actions], dim=1)  # (B, 1 + chunk, D)
        else:
            parts = [state_token.unsqueeze(1)]  # (B, 1, D)
            if self.future_tokens is not None:
                parts.append(self.future_tokens.expand(state.shape[0], -1, -1))  # (B, M, D)
            x = torch.cat([*parts, actions], dim=1)  # (B, 1 + M + chunk, D)
            conditioning = self._conditioning(self.time_embed(time), state_token, context)
            x = self._to_alignment_layer(x, conditioning, context, future_token_offset)
            aligned_hidden = x
        for block in self.blocks[self.alignment_layer :]:
            x = block(x, conditioning, context)
        velocity = self.action_out(self.out_norm(x[:, -noisy_actions.shape[1]:]))  # (B, chunk, A)
        return DiTOutput(velocity, aligned_hidden, aligned_hidden[:, 1 : 1 + self.num_future_tokens])
