"""Global future-latent alignment (FLARE): projector, target centring, masked cosine loss, and the EMA
target rule.

The raw EMA targets are dominated by what every frame shares (the Q-former queries): a constant prediction
scores a cosine close to 1 against them, and the alignment would teach nothing. They are therefore centred
with a running mean before the cosine (as DINO centres its teacher), which leaves what tells one future from
another; `target_spread` monitors the collapse (logged in training, and by `lerobot_awm.tools.diagnose`).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F  # noqa: N812
from torch import Tensor, nn

from lerobot_awm.utils.distributed import all_reduce_sum_


class FutureProjector(nn.Module):
    """MLP from future-token activations to the target encoder's embedding space."""

    def __init__(self, dim: int, target_dim: int):
        super().__init__()
        self.net = nn.Sequential(nn.Linear(dim, dim), nn.GELU(approximate="tanh"), nn.Linear(dim, target_dim))

    def forward(self, future_activations: Tensor) -> Tensor:  # (B, M, D) -> (B, M, D_target)
        return self.net(future_activations)


CENTER_MOMENTUM = 0.9  # running-mean rate of TargetCentering (per training batch)


class TargetCentering(nn.Module):
    """Subtracts a running mean of the alignment targets, updated from each training batch's valid samples.

    The centre is a buffer (saved in checkpoints) set to the first batch's mean, so the very first targets are
    already centred. Under torch.distributed it is the mean of the global batch, identical on every process
    (each process must then call forward in training mode in step, as DDP does).
    """

    def __init__(self, shape: tuple[int, ...]):
        super().__init__()
        self.register_buffer("center", torch.zeros(shape))
        self.register_buffer("initialized", torch.zeros((), dtype=torch.bool))

    @torch.no_grad()
    def forward(self, targets: Tensor, valid: Tensor) -> Tensor:
        """targets: (B, *shape); valid: (B, ...) bool over the leading dims of `targets` not in `shape`."""
        if self.training:
            weight = valid.to(targets.dtype).view(*valid.shape, *([1] * (targets.ndim - valid.ndim)))
            total, count = (targets * weight).sum(0), weight.sum(0)  # (*shape), (*shape[:k], 1...)
            all_reduce_sum_(total, count)  # the global batch's mean: the same centre on every process
            if bool((count > 0).any()):
                batch_mean = total / count.clamp(min=1.0)
                seen = (count > 0).expand_as(batch_mean)
                rate = torch.where(self.initialized, 1.0 - CENTER_MOMENTUM, 1.0)
                self.center.copy_(torch.where(seen, torch.lerp(self.center, batch_mean, rate), self.center))
                self.initialized.fill_(True)
        return targets - self.center


def target_spread(targets: Tensor, valid: Tensor) -> float:
    """Collapse monitor: mean cosine of each valid target to the mean of its token (or slot) over the batch.

    targets: (N, T, D); valid: (N, T) bool with at least one True. 1.0 means every sample has the same target.
    """
    weight = valid.to(targets.dtype).unsqueeze(-1)  # (N, T, 1)
    mean = (targets * weight).sum(0, keepdim=True) / weight.sum(0, keepdim=True).clamp(min=1.0)  # (1, T, D)
    cosine = F.cosine_similarity(targets, mean.expand_as(targets), dim=-1)  # (N, T)
    return cosine[valid].mean().item()


def pool_targets(targets: Tensor, num_tokens: int) -> Tensor:
    """Average consecutive target tokens so that there is one per future token: (B, Q, D) -> (B, M, D).

    Contiguous groups of nearly equal size (camera tokens are row-major per camera)."""
    return F.adaptive_avg_pool1d(targets.transpose(1, 2), num_tokens).transpose(1, 2)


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
    """target <- decay * target + (1 - decay) * online, parameter by parameter (buffers are copied). Frozen
    parameters (a pretrained trunk) are equal in both and skipped: no work in the training step for them."""
    both = zip(target.parameters(), online.parameters(), strict=True)
    pairs = [(t, o.detach()) for t, o in both if o.requires_grad]
    if pairs:
        target_params, online_params = map(list, zip(*pairs, strict=True))
        torch._foreach_lerp_(target_params, online_params, 1.0 - decay)
    for target_buffer, online_buffer in zip(target.buffers(), online.buffers(), strict=True):
        target_buffer.copy_(online_buffer)
