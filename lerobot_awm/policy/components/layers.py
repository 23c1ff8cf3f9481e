"""Transformer building blocks shared by the fuser, the Q-former and the DiT."""

from __future__ import annotations

import math

import torch
from torch import Tensor, nn


def mlp(dim: int, ratio: float, dropout: float) -> nn.Sequential:
    hidden = int(dim * ratio)
    return nn.Sequential(
        nn.Linear(dim, hidden), nn.GELU(approximate="tanh"), nn.Dropout(dropout), nn.Linear(hidden, dim)
    )


class SelfAttentionBlock(nn.Module):
    """Pre-norm transformer encoder block; `key_padding_mask` marks padded tokens with True."""

    def __init__(self, dim: int, num_heads: int, mlp_ratio: float, dropout: float):
        super().__init__()
        self.norm1 = nn.LayerNorm(dim)
        self.attn = nn.MultiheadAttention(dim, num_heads, dropout=dropout, batch_first=True)
        self.norm2 = nn.LayerNorm(dim)
        self.mlp = mlp(dim, mlp_ratio, dropout)

    def forward(self, x: Tensor, key_padding_mask: Tensor | None = None) -> Tensor:  # (B, N, D)
        h = self.norm1(x)
        x = x + self.attn(h, h, h, key_padding_mask=key_padding_mask, need_weights=False)[0]
        return x + self.mlp(self.norm2(x))


class QFormerBlock(nn.Module):
    """Queries self-attend, then cross-attend to the context tokens, then pass an MLP."""

    def __init__(self, dim: int, num_heads: int, mlp_ratio: float, dropout: float):
        super().__init__()
        self.self_block_norm = nn.LayerNorm(dim)
        self.self_attn = nn.MultiheadAttention(dim, num_heads, dropout=dropout, batch_first=True)
        self.cross_norm = nn.LayerNorm(dim)
        self.context_norm = nn.LayerNorm(dim)
        self.cross_attn = nn.MultiheadAttention(dim, num_heads, dropout=dropout, batch_first=True)
        self.mlp_norm = nn.LayerNorm(dim)
        self.mlp = mlp(dim, mlp_ratio, dropout)

    def forward(self, queries: Tensor, context: Tensor, context_padding_mask: Tensor | None = None) -> Tensor:
        h = self.self_block_norm(queries)  # (B, Q, D)
        queries = queries + self.self_attn(h, h, h, need_weights=False)[0]
        h, ctx = self.cross_norm(queries), self.context_norm(context)  # (B, Q, D), (B, N, D)
        queries = queries + self.cross_attn(
            h, ctx, ctx, key_padding_mask=context_padding_mask, need_weights=False
        )[0]
        return queries + self.mlp(self.mlp_norm(queries))


class TimestepEmbedding(nn.Module):
    """Sinusoidal embedding of the flow-matching time in [0, 1], followed by an MLP."""

    def __init__(self, dim: int, frequency_dim: int = 128):
        super().__init__()
        self.frequency_dim = frequency_dim
        self.mlp = nn.Sequential(nn.Linear(frequency_dim, dim), nn.SiLU(), nn.Linear(dim, dim))

    def forward(self, time: Tensor) -> Tensor:  # (B,) -> (B, D)
        half = self.frequency_dim // 2
        freqs = torch.exp(
            -math.log(10_000.0) * torch.arange(half, device=time.device, dtype=torch.float32) / half
        )
        angles = 1000.0 * time.float()[:, None] * freqs[None]  # (B, half)
        return self.mlp(torch.cat([angles.cos(), angles.sin()], dim=-1))


class AdaLNDiTBlock(nn.Module):
    """DiT block with adaptive layer norm (shift, scale, gate from the conditioning: the timestep embedding,
    plus the observation's when the DiT is built with it).

    `cross=True` blocks attend from the sequence to the vision-language tokens; `cross=False` blocks
    self-attend over the sequence. The modulation is zero-initialised, so each block starts as identity.
    """

    def __init__(self, dim: int, num_heads: int, mlp_ratio: float, dropout: float, cross: bool):
        super().__init__()
        self.cross = cross
        self.norm1 = nn.LayerNorm(dim, elementwise_affine=False)
        self.attn = nn.MultiheadAttention(dim, num_heads, dropout=dropout, batch_first=True)
        self.context_norm = nn.LayerNorm(dim) if cross else None
        self.norm2 = nn.LayerNorm(dim, elementwise_affine=False)
        self.mlp = mlp(dim, mlp_ratio, dropout)
        self.modulation = nn.Sequential(nn.SiLU(), nn.Linear(dim, 6 * dim))
        nn.init.zeros_(self.modulation[1].weight)
        nn.init.zeros_(self.modulation[1].bias)

    def forward(self, x: Tensor, conditioning: Tensor, context: Tensor) -> Tensor:
        """x: (B, S, D) sequence; conditioning: (B, D); context: (B, Q, D) vision-language tokens."""
        shift1, scale1, gate1, shift2, scale2, gate2 = (
            self.modulation(conditioning).unsqueeze(1).chunk(6, dim=-1)
        )
        h = self.norm1(x) * (1 + scale1) + shift1  # (B, S, D)
        if self.cross:
            ctx = self.context_norm(context)
            h = self.attn(h, ctx, ctx, need_weights=False)[0]
        else:
            h = self.attn(h, h, h, need_weights=False)[0]
        x = x + gate1 * h
        h = self.norm2(x) * (1 + scale2) + shift2
        return x + gate2 * self.mlp(h)
