"""Combining L_fm, L_align and L_obj inside `forward`: fixed weights, exact MGDA, or MGDA-UB.

lerobot-train calls backward on whatever `forward` returns, so the MGDA weights are computed here with
`torch.autograd.grad(..., retain_graph=True)` and the returned loss is sum_i (detached w_i) * L_i.
Weights are n * lambda_i / n_i renormalised (lambda from the exact min-norm solver over g_i / n_i, n_i the
optional gradient normaliser, n losses), so they average 1 like the unweighted sum. Guarantee (exact mode, normalize="none", plain gradient step): the step along -d,
d = sum_i lambda_i g_i over the shared parameters, increases no loss to first order. MGDA-UB (gradients
with respect to the shared representation), Adam's per-parameter scaling and gradient clipping void it.
"""

from __future__ import annotations

import torch
from torch import Tensor

from .mgda import gradient_normalizers, min_norm_weights

LOSS_WEIGHTINGS = ("fixed", "mgda", "mgda_ub")


def combine_losses(losses: dict[str, Tensor], mode: str, fixed_weights: dict[str, float], *,
                   shared_parameters: list[torch.nn.Parameter] | None = None, shared_representation: Tensor | None = None,
                   normalize: str = "none") -> tuple[Tensor, dict[str, float]]:
    """Returns the weighted total loss and the weights used (Python floats, for logging).

    Under `torch.no_grad` (evaluation) or with a single loss, MGDA has nothing to balance and the fixed
    weights are used.
    """
    names = list(losses)
    if mode == "fixed" or len(names) < 2 or not torch.is_grad_enabled():
        weights = {name: fixed_weights[name] for name in names}
    else:
        if mode == "mgda":
            wrt = [p for p in shared_parameters if p.requires_grad]
        elif mode == "mgda_ub":
            wrt = [shared_representation]
        else:
            raise ValueError(f"loss_weighting: unknown mode {mode!r}; expected one of {LOSS_WEIGHTINGS}.")
        grads = []
        for name in names:
            parts = torch.autograd.grad(losses[name], wrt, retain_graph=True, allow_unused=True)
            grads.append(torch.cat([(g if g is not None else torch.zeros_like(w)).flatten() for g, w in zip(parts, wrt, strict=True)]))
        values = [losses[n].detach() for n in names]
        lam = min_norm_weights(grads, normalize=normalize, losses=values)  # minimises |sum lam_i g_i / n_i|
        scaled = lam.double().cpu() / gradient_normalizers(grads, normalize=normalize, losses=values)
        scaled = scaled / scaled.sum().clamp(min=1e-12)  # a positive multiple of the normalised min-norm step
        weights = {name: len(names) * float(scaled[i]) for i, name in enumerate(names)}
    total = sum(weights[name] * losses[name] for name in names)
    return total, weights
