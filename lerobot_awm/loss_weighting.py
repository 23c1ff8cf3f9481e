"""Combining L_fm, L_align and L_obj inside `forward`: fixed weights, exact MGDA, or MGDA-UB.

lerobot-train calls backward on whatever `forward` returns, so the MGDA weights are computed here with
`torch.autograd.grad(..., retain_graph=True)` and the returned loss is sum_i (detached w_i) * L_i.
The weights are n * lambda (lambda from the exact min-norm solver over the gradients g_i / n_i, n_i the
optional normaliser, n losses), so they average 1 like an unweighted sum; this is Sener & Koltun's convention.

The guarantee holds as stated only for loss_weighting="mgda" with mgda_normalization="none" and a plain
gradient step: the step along -d, d = sum_i lambda_i g_i over the shared parameters, increases no loss to
first order (<g_i, d> >= |d|^2). It does not hold for "mgda_ub" (gradients of the shared representation),
for a normalisation (the step is then along sum_i lambda_i g_i, not the normalised min-norm direction), nor
under Adam's per-parameter scaling or gradient clipping. Without normalisation the min-norm point leans
towards the smallest gradient: on a CPU-sized model the flow-matching gradient is the largest by far and
got weight ~0.03 in a Meta-World run, hence the default "l2" normalisation, which weighs directions only.
"""

from __future__ import annotations

import torch
from torch import Tensor

from .mgda import min_norm_weights

LOSS_WEIGHTINGS = ("fixed", "mgda", "mgda_ub")


def loss_gradients(losses: dict[str, Tensor], wrt: list[Tensor]) -> list[Tensor]:
    """One flattened gradient of each loss with respect to `wrt` (zeros where a loss does not reach a tensor),
    keeping the graph for the weighted backward that follows."""
    grads = []
    for loss in losses.values():
        parts = torch.autograd.grad(loss, wrt, retain_graph=True, allow_unused=True)
        grads.append(torch.cat([(g if g is not None else torch.zeros_like(w)).flatten() for g, w in zip(parts, wrt, strict=True)]))
    return grads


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
        grads = loss_gradients(losses, wrt)
        lam = min_norm_weights(grads, normalize=normalize, losses=[losses[n].detach() for n in names])
        weights = {name: len(names) * float(lam[i]) for i, name in enumerate(names)}
    total = sum(weights[name] * losses[name] for name in names)
    return total, weights
