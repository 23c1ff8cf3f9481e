"""The action-aware vision-language encoder g: camera tokens + instruction tokens -> fuser -> Q-former.

The same module is used twice: online (its output is the DiT's context) and as the EMA target that
embeds the future frame for global alignment.
"""

from __future__ import annotations

import torch
from torch import Tensor, nn

from lerobot_awm.policy.components.language import AttentionPooling, pool_instruction
from lerobot_awm.policy.components.layers import QFormerBlock, SelfAttentionBlock
from lerobot_awm.policy.components.vision import MultiCameraEncoder


class VisionLanguageEncoder(nn.Module):
    def __init__(self, camera_encoder: MultiCameraEncoder, *, language_dim: int, dim: int, num_heads: int,
                 mlp_ratio: float, dropout: float, fuser_layers: int, qformer_layers: int, num_queries: int,
                 instruction_pooling: str):
        super().__init__()
        self.cameras = camera_encoder
        self.language_proj = nn.Sequential(
            nn.Linear(language_dim, dim), nn.GELU(approximate="tanh"), nn.Linear(dim, dim)
        )
        self.modality_embed = nn.Parameter(torch.zeros(2, dim))  # 0: vision, 1: language
        # Where the CNN is instruction-conditioned (FiLM, as RT-1's image encoder): its stages read this
        # projection of the pooled instruction, so the words can pick out what to look at before any token
        # exists, which fusing words and finished tokens only later cannot.
        self.instruction_condition = (
            nn.Sequential(
                nn.LayerNorm(language_dim),
                nn.Linear(language_dim, camera_encoder.condition_dim),
                nn.GELU(approximate="tanh"),
            )
            if camera_encoder.condition_dim
            else None
        )
        # None: the FiLM reads the mean token embedding.
        self.instruction_pool = AttentionPooling(language_dim) if instruction_pooling == "attention" else None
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
        condition = None
        if self.instruction_condition is not None:
            pool = self.instruction_pool or pool_instruction
            condition = self.instruction_condition(pool(language, language_mask))  # (B, Dc)
        camera_tokens, keypoint_tokens = self.cameras(images, condition)  # (B, Nv, D), (B, Nk, D) | None
        if keypoint_tokens is not None:
            vision_tokens = torch.cat([camera_tokens, keypoint_tokens], dim=1)  # (B, Nv + Nk, D)
        else:
            vision_tokens = camera_tokens
        vision_tokens = vision_tokens + self.modality_embed[0]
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
