"""The action-aware vision-language encoder g: camera tokens + instruction tokens -> fuser -> Q-former.

The same module is used twice: online (its output is the DiT's context) and as the EMA target that
embeds the future frame for global alignment.
"""

from __future__ import annotations

import torch
from torch import Tensor, nn

from lerobot_awm.policy.components.layers import QFormerBlock, SelfAttentionBlock
from lerobot_awm.policy.components.vision import MultiCameraEncoder


class VisionLanguageEncoder(nn.Module):
    def __init__(self, camera_encoder: MultiCameraEncoder, *, language_dim: int, dim: int, num_heads: int,
                 mlp_ratio: float, dropout: float, fuser_layers: int, qformer_layers: int, num_queries: int):
        super().__init__()
        self.cameras = camera_encoder
        self.language_proj = nn.Sequential(
            nn.Linear(language_dim, dim), nn.GELU(approximate="tanh"), nn.Linear(dim, dim)
        )
        self.modality_embed = nn.Parameter(torch.zeros(2, dim))  # 0: vision, 1: language
        self.fuser = nn.ModuleList(
            SelfAttentionBlock(dim, num_heads, mlp_ratio, dropout) for _ in range(fuser_layers)
        )
        self.queries = nn.Parameter(torch.randn(1, num_queries, dim) * 0.02)
        self.qformer = nn.ModuleList(
            QFormerBlock(dim, num_heads, mlp_ratio, dropout) for _ in range(qformer_layers)
        )
        self.out_norm = nn.LayerNorm(dim)

    def forward(self, images: dict[str, Tensor], language: Tensor, language_mask: Tensor,
                return_camera_tokens: bool = False) -> Tensor | tuple[Tensor, Tensor]:
        """images: key -> (B, 3, H, W); language: (B, T, E) frozen token embeddings; language_mask: (B, T)
        valid.

        Returns (B, num_queries, D), and with `return_camera_tokens` also the camera tokens (B, Nv, D).
        """
        camera_tokens = self.cameras(images)  # (B, Nv, D)
        vision_tokens = camera_tokens + self.modality_embed[0]
        language_tokens = self.language_proj(language) + self.modality_embed[1]  # (B, T, D)
        tokens = torch.cat([vision_tokens, language_tokens], dim=1)  # (B, Nv + T, D)
        vision_padding = torch.zeros(vision_tokens.shape[:2], dtype=torch.bool, device=tokens.device)
        padding = torch.cat([vision_padding, ~language_mask], dim=1)  # (B, Nv + T)
        for block in self.fuser:
            tokens = block(tokens, key_padding_mask=padding)
        queries = self.queries.expand(tokens.shape[0], -1, -1)  # (B, Q, D)
        for block in self.qformer:
            queries = block(queries, tokens, context_padding_mask=padding)
        out = self.out_norm(queries)
        return (out, camera_tokens) if return_camera_tokens else out
