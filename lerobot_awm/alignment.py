"""Global future-latent alignment (FLARE): projector, masked cosine loss, and the EMA target rule."""

from __future__ import annotations

import torch
import torch.nn.functional as F  # noqa: N812
from torch import Tensor, nn


class FutureProjector(nn.Module):
    """MLP from future-token activations to the target encoder's embedding space."""

    def __init__(self, dim: int, target_dim: int):
        super().__init__()
        self.net = nn.Sequential(nn.Linear(dim, dim), nn.GELU(approximate="tanh"), nn.Linear(dim, target_dim))

    def forward(self, future_activations: Tensor) -> Tensor:  # (B, M, D) -> (B, M, D_target)
        return self.net(future_activations)


def pool_targets(targets: Tensor, num_tokens: int) -> Tensor:
    """Average consecutive target tokens so that there is one per future token: (B, Q, D) -> (B, M, D)."""
    batch, q, dim = targets.shape
    return targets.view(batch, num_tokens, q // num_tokens, dim).mean(dim=2)


def masked_cosine_alignment(predicted: Tensor, target: Tensor, valid: Tensor) -> tuple[Tensor, Tensor]:
    """Loss = mean over valid samples and tokens of (1 - cos(predicted, target)).

    predicted, target: (B, M, D); valid: (B,) bool (False where the future frame is episode padding).
    Returns the loss (a differentiable 0 when no sample is valid) and the mean cosine over valid samples.
    """
    cosine = F.cosine_similarity(predicted, target.detach(), dim=-1).mean(dim=-1)  # (B,)
    weight = valid.to(cosine.dtype)
    count = weight.sum().clamp(min=1.0)
    loss = ((1.0 - cosine) * weight).sum() / count
    mean_cosine = (cosine.detach() * weight).sum() / count
    return loss, mean_cosine


@torch.no_grad()
def ema_update(target: nn.Module, online: nn.Module, decay: float) -> None:
    """target <- decay * target + (1 - decay) * online, parameter by parameter (buffers are copied)."""
    target_params = list(target.parameters())
    online_params = [p.detach() for p in online.parameters()]
    torch._foreach_lerp_(target_params, online_params, 1.0 - decay)
    for target_buffer, online_buffer in zip(target.buffers(), online.buffers(), strict=True):
        target_buffer.copy_(online_buffer)
