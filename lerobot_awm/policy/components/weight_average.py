"""An exponential moving average of the policy's weights for inference (Diffusion Policy's evaluation EMA).

Small-data flow-matching training ends on weights that move with every noisy batch; an average of the last
steps' weights is a smoother policy than the last step's. Only the encoder and the DiT are averaged, the
parts that sample actions and future tokens: the objectives' heads read the averaged activations as they
are.
"""

from __future__ import annotations

import copy

import torch
from torch import nn

from lerobot_awm.policy.components.alignment import ema_update

WARMUP_OFFSET = 10  # decay of update n is min(decay, (1 + n) / (10 + n)): early averages forget the start


class WeightAverage(nn.Module):
    """Averaged copies of an encoder and a DiT, updated after every optimizer step; never trained."""

    def __init__(self, vl_encoder: nn.Module, action_head: nn.Module, decay: float):
        super().__init__()
        self.decay = decay
        self.vl_encoder = copy.deepcopy(vl_encoder).requires_grad_(False)
        self.action_head = copy.deepcopy(action_head).requires_grad_(False)
        self.register_buffer("updates", torch.zeros((), dtype=torch.long))

    def current_decay(self) -> float:
        updates = int(self.updates)
        return min(self.decay, (1 + updates) / (WARMUP_OFFSET + updates))

    @torch.no_grad()
    def update(self, vl_encoder: nn.Module, action_head: nn.Module) -> None:
        decay = self.current_decay()
        ema_update(self.vl_encoder, vl_encoder, decay)
        ema_update(self.action_head, action_head, decay)
        self.updates += 1
