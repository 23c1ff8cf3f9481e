"""The action-aware vision-language encoder g: camera tokens + instruction tokens -> fuser -> Q-former.

The same module is used twice: online (its output is the DiT's context) and as the EMA target that
embeds the future frame for global alignment.
"""

from __future__ import annotations

import torch
from torch import Tensor, nn

from lerobot_awm.policy.components.layers import QFormerBlock, SelfAttentionBlock
from lerobot_awm.policy.components.vision import MultiCameraEncoder


class InstructionFiLM(nn.Module):
    """Scales and shifts every camera token by the instruction (FiLM), before any attention reads them.

    Why: on goal-choice scenes the goal is the marker of the named colour, and attention over vision and
    language tokens side by side left the policy at chance even on its training sentences: a multiplicative
    path lets one word turn up the channels that report its colour, so what the queries attend to depends on
    the instruction. The words are pooled by a learned query's attention over the frozen token embeddings
    (uniform, i.e. the mean, at initialisation), so the colour word can outweigh the phrasing around it. The
    output layer starts at zero: the module is the identity until training moves it.
    """

    def __init__(self, language_dim: int, dim: int, *, context_layers: int = 0, num_heads: int = 4,
                 mlp_ratio: float = 4.0, dropout: float = 0.0):
        super().__init__()
        if context_layers and language_dim % num_heads:
            raise ValueError(
                f"awm_vla config: `instruction_film_layers` = {context_layers} needs the language model's "
                f"width ({language_dim}) divisible by `num_heads` = {num_heads}"
            )
        # Why trainable layers over a frozen encoder's tokens: one query scores each token on its own, so in
        # "the blue marker, not the green one" both colours draw weight and the pooled vector lands between
        # the goals; a layer that sees the whole sentence can mark the negated colour as such.
        self.context = nn.ModuleList(
            SelfAttentionBlock(language_dim, num_heads, mlp_ratio, dropout) for _ in range(context_layers)
        )
        self.keys = nn.Linear(language_dim, language_dim, bias=False)
        self.query = nn.Parameter(torch.zeros(language_dim))
        self.to_scale_shift = nn.Linear(language_dim, 2 * dim)
        nn.init.zeros_(self.to_scale_shift.weight)
        nn.init.zeros_(self.to_scale_shift.bias)

    def _contextual(self, language: Tensor, language_mask: Tensor) -> Tensor:
        """(B, T, E) -> (B, T, E) through the context layers. Every instruction has tokens (the tokenizer's
        own markers at least), so no row attends to nothing."""
        for layer in self.context:
            language = layer(language, key_padding_mask=~language_mask)
        return language

    def _weights(self, contextual: Tensor, language_mask: Tensor) -> Tensor:
        scores = self.keys(contextual) @ self.query / contextual.shape[-1] ** 0.5  # (B, T)
        scores = scores.masked_fill(~language_mask, torch.finfo(scores.dtype).min)
        return scores.softmax(dim=-1)

    def weights(self, language: Tensor, language_mask: Tensor) -> Tensor:
        """language: (B, T, E) frozen token embeddings; language_mask: (B, T) valid. Returns the pooling's
        weight of each token (B, T), none on padding."""
        return self._weights(self._contextual(language, language_mask), language_mask)

    def pool(self, language: Tensor, language_mask: Tensor) -> Tensor:
        """(B, T, E), (B, T) -> (B, E): the (contextual) tokens weighted by `weights`."""
        contextual = self._contextual(language, language_mask)  # (B, T, E)
        return (self._weights(contextual, language_mask).unsqueeze(-1) * contextual).sum(dim=1)

    def forward(self, camera_tokens: Tensor, instruction: Tensor) -> Tensor:
        """camera_tokens: (B, Nv, D), instruction: (B, E) `pool`'s vector -> (B, Nv, D) modulated by it."""
        scale, shift = self.to_scale_shift(instruction).unsqueeze(1).chunk(2, dim=-1)
        return camera_tokens * (1.0 + scale) + shift  # scale, shift: (B, 1, D)


class VisionLanguageEncoder(nn.Module):
    def __init__(self, camera_encoder: MultiCameraEncoder, *, language_dim: int, dim: int, num_heads: int,
                 mlp_ratio: float, dropout: float, fuser_layers: int, qformer_layers: int, num_queries: int,
                 instruction_film: bool, instruction_film_layers: int):
        super().__init__()
        self.cameras = camera_encoder
        self.instruction_film = InstructionFiLM(
            language_dim, dim, context_layers=instruction_film_layers, num_heads=num_heads,
            mlp_ratio=mlp_ratio, dropout=dropout,
        ) if instruction_film else None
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

    def pool_instruction(self, language: Tensor, language_mask: Tensor) -> Tensor:
        """(B, T, E), (B, T) -> (B, E): the FiLM's pooling of each instruction (needs `instruction_film`)."""
        return self.instruction_film.pool(language, language_mask)

    def forward(self, images: dict[str, Tensor], language: Tensor, language_mask: Tensor,
                return_camera_tokens: bool = False, instruction: Tensor | None = None,
                ) -> Tensor | tuple[Tensor, Tensor]:
        """images: key -> (B, 3, H, W); language: (B, T, E) frozen token embeddings; language_mask: (B, T)
        valid; instruction: (B, E) `pool_instruction` of this encoder, when the caller computed it already
        (training shares it with L_words: one pass costs about a third of the DiT's forward).

        Returns (B, num_queries, D), and with `return_camera_tokens` also the camera tokens (B, Nv, D), before
        the instruction modulates them (they embed the frame alone).
        """
        camera_tokens = self.cameras(images)  # (B, Nv, D)
        vision_tokens = camera_tokens
        if self.instruction_film is not None:
            if instruction is None:
                instruction = self.pool_instruction(language, language_mask)
            vision_tokens = self.instruction_film(vision_tokens, instruction)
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
