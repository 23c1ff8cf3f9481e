"""Combining L_fm, L_align and L_obj inside `forward`: fixed weights, exact MGDA, or MGDA-UB.

lerobot-train calls backward on whatever `forward` returns, so the MGDA weights are computed here with
`torch.autograd.grad(..., retain_graph=True)` and the returned loss is sum_i (detached w_i) * L_i.
The weights are n * lambda (lambda from the exact min-norm solver over the gradients g_i / n_i, n_i the
optional normaliser, n losses), so they average 1 like an unweighted sum; this is Sener & Koltun's convention.
The three losses' gradients are close to orthogonal (|cosine| <= 0.23 over the shared parameters, <= 0.2 on
the encoder's tokens, ~0.01 on the DiT's middle layer; benchmarks/mgda_gradients.py), so with "l2" the weights
stay near (1, 1, 1), a plain sum.

MGDA-UB differentiates the DiT's sequence after block `alignment_layer`, the output of the layers every loss
shares (Sener & Koltun's z): the action loss reads all of it through the blocks above, the alignment losses
only its future-token positions. An earlier representation (e.g. the encoder's tokens) would cost one
backward pass through the DiT per loss, for cosines as small.
"""

from __future__ import annotations

from collections.abc import Callable

import torch
import torch.distributed as dist
import torch.nn.functional as F  # noqa: N812
from torch import Tensor

from lerobot_awm.policy.components.mgda import min_norm_weights
from lerobot_awm.utils.distributed import world_size

LOSS_WEIGHTINGS = ("fixed", "mgda", "mgda_ub")


def loss_gradients(losses: dict[str, Tensor], wrt: list[Tensor]) -> list[Tensor]:
    """One flattened gradient of each loss with respect to `wrt` (zeros where a loss does not reach a tensor),
    keeping the graph for the weighted backward that follows."""
    grads = []
    for loss in losses.values():
        parts = torch.autograd.grad(loss, wrt, retain_graph=True, allow_unused=True)
        grads.append(
            torch.cat(
                [
                    (g if g is not None else torch.zeros_like(w)).flatten()
                    for g, w in zip(parts, wrt, strict=True)
                ]
            )
        )
    return grads


def gradient_cosines(names: list[str], grads: list[Tensor]) -> dict[str, float]:
    """Cosine between every two losses' gradients, e.g. {"fm_align": -0.1}: why the weights are what they are
    (with near-orthogonal gradients the min-norm point of their directions weighs them all alike)."""
    return {
        f"{names[i]}_{names[j]}": F.cosine_similarity(grads[i], grads[j], dim=0).item()
        for i in range(len(names))
        for j in range(i + 1, len(names))
    }


def mgda_weights(
    names: list[str], grads: list[Tensor], losses: list[Tensor], normalize: str
) -> dict[str, float]:
    """Loss weights averaging 1 from the min-norm point of the normalised gradients: n * lambda_i."""
    lam = min_norm_weights(grads, normalize=normalize, losses=losses).double().cpu()
    return {name: len(names) * float(lam[i]) for i, name in enumerate(names)}


def combine_losses(
    losses: dict[str, Tensor],
    mode: str,
    fixed_weights: dict[str, float],
    *,
    shared_parameters: list[torch.nn.Parameter] | None = None,
    shared_representation: Tensor | None = None,
    normalize: str = "none",
) -> tuple[Tensor, dict[str, float], dict[str, float]]:
    """Returns the weighted total loss, the weights used and (MGDA) the gradients' pairwise cosines, as
    Python floats for logging.

    Under `torch.no_grad` (evaluation) or with a single loss, MGDA has nothing to balance and the fixed
    weights are used.
    """
    names = list(losses)
    cosines: dict[str, float] = {}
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
        weights = mgda_weights(names, grads, [losses[n].detach() for n in names], normalize)
        cosines = gradient_cosines(names, grads)
    total = sum(weights[name] * losses[name] for name in names)
    return total, weights, cosines


class LossWeighting:
    """The configured weighting (`loss_weighting`, `mgda_normalization`, fixed weights) over the objectives'
    losses, in one process or under torch.distributed.

    A loss with no valid target in the (global) batch (every future frame padding, every object absent, every
    action padded) is a constant 0 with a zero gradient: it is left out and gets weight 0. Kept in, MGDA would
    put all the weight on it (a zero gradient is the min-norm point) and the step would learn nothing from the
    other losses. Under torch.distributed (world size > 1, as with accelerate/DDP) the MGDA weights are
    computed from the gradients of the whole global batch (gathered from every process), so all processes use
    the same weights, equal to single-process MGDA on that batch; every process must then call forward in
    step, as DDP does.
    """

    def __init__(self, mode: str, normalize: str, fixed_weights: dict[str, float]):
        if mode not in LOSS_WEIGHTINGS:
            raise ValueError(f"loss_weighting: unknown mode {mode!r}; expected one of {LOSS_WEIGHTINGS}.")
        self.mode, self.normalize, self.fixed_weights = mode, normalize, fixed_weights

    def combine(
        self,
        losses: dict[str, Tensor],
        has_targets: dict[str, bool],
        shared_parameters: Callable[[], list[torch.nn.Parameter]],
        shared_representation: Tensor,
    ) -> tuple[Tensor, dict[str, float], dict[str, float]]:
        """The weighted total, every loss's weight (0.0 for those left out) and, under MGDA, the cosines
        between the active losses' gradients, as Python floats for logging.

        `shared_parameters` is called for exact MGDA only; MGDA-UB differentiates `shared_representation`.
        """
        mgda = self.mode != "fixed" and torch.is_grad_enabled()
        distributed = mgda and world_size() > 1
        names = list(losses)
        flags = torch.tensor(
            [float(has_targets[name]) for name in names], device=shared_representation.device
        )
        if distributed:
            dist.all_reduce(flags, op=dist.ReduceOp.MAX)  # a target anywhere in the global batch counts
        active = {name: losses[name] for name, flag in zip(names, flags.tolist(), strict=True) if flag > 0}
        if not active:  # nothing to learn from this batch: a zero loss that keeps the graph for backward
            return sum(0.0 * value for value in losses.values()), dict.fromkeys(names, 0.0), {}
        if distributed and len(active) >= 2:
            wrt = (
                [p for p in shared_parameters() if p.requires_grad]
                if self.mode == "mgda"
                else [shared_representation]
            )
            synchronised, cosines = self._synchronised_weights(active, wrt)
            total, weights, _ = combine_losses(active, "fixed", synchronised)
        else:
            total, weights, cosines = combine_losses(
                active,
                self.mode,
                self.fixed_weights,
                shared_parameters=shared_parameters() if self.mode == "mgda" else None,
                shared_representation=shared_representation,
                normalize=self.normalize,
            )
        return total, {name: weights.get(name, 0.0) for name in names}, cosines

    def _synchronised_weights(
        self, losses: dict[str, Tensor], wrt: list[Tensor]
    ) -> tuple[dict[str, float], dict[str, float]]:
        """MGDA weights (and gradient cosines) from the gradients of the global batch, identical on every
        process.

        The DDP objective is the mean over processes of each process's loss. Its gradient w.r.t. the shared
        parameters ("mgda") is the mean of the per-process gradients (all-reduce); w.r.t. the shared
        representation ("mgda_ub") it is the per-process gradients of each process's samples, concatenated and
        divided by the world size (all-gather). The loss values used by the loss-based normalisations are
        averaged the same way. The solve then runs on identical inputs everywhere.
        """
        names = list(losses)
        local_grads = torch.stack(loss_gradients(losses, wrt))  # (n_losses, N)
        world = dist.get_world_size()
        if self.mode == "mgda":
            dist.all_reduce(local_grads)
            grads = local_grads / world
        else:
            sizes = [torch.zeros(1, dtype=torch.long, device=local_grads.device) for _ in range(world)]
            dist.all_gather(sizes, torch.tensor([local_grads.shape[1]], device=local_grads.device))
            sizes = [int(size) for size in sizes]
            padded = F.pad(local_grads, (0, max(sizes) - local_grads.shape[1]))
            gathered = [torch.empty_like(padded) for _ in range(world)]
            dist.all_gather(gathered, padded)
            grads = torch.cat([g[:, :size] for g, size in zip(gathered, sizes, strict=True)], dim=1) / world
        loss_values = torch.stack([losses[name].detach() for name in names])
        dist.all_reduce(loss_values)
        weights = mgda_weights(names, list(grads), list(loss_values / world), self.normalize)
        return weights, gradient_cosines(names, list(grads))
