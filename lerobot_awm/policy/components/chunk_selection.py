"""Choosing one of several sampled action chunks: the one that continues the chunk being executed.

A flow-matching head samples from a multimodal action distribution: in drawer-close and button-press the
expert's approach and a corner-cutting one are both in it. Fresh noise at every re-plan draws the mode anew,
so consecutive chunks may switch approaches halfway. Bidirectional decoding's backward coherence (Liu et al.,
2024) samples several chunks and keeps the one whose first actions lie closest to what the previous chunk
planned for the same steps, so that the policy stays with the approach it started.
"""

from __future__ import annotations

import torch
from torch import Tensor


def most_coherent(candidates: Tensor, planned: Tensor) -> Tensor:
    """Index (B,) of the candidate chunk whose first L actions are closest, in mean squared distance, to
    `planned`.

    candidates: (B, N, T, A) sampled chunks; planned: (B, L, A), L <= T, the previous chunk's actions for
    the steps the new chunk starts with (planned but not executed).
    """
    steps = planned.shape[1]
    if candidates.ndim != 4 or planned.ndim != 3 or steps > candidates.shape[2]:
        raise ValueError(
            f"most_coherent: candidates {tuple(candidates.shape)} and planned {tuple(planned.shape)}; "
            "expected (B, N, T, A) and (B, L, A) with L <= T"
        )
    distance = (candidates[:, :, :steps] - planned[:, None]).pow(2).mean(dim=(2, 3))  # (B, N)
    return distance.argmin(dim=1)


def take(per_candidate: Tensor, index: Tensor) -> Tensor:
    """(B, N, ...) -> (B, ...): each batch element's chosen candidate."""
    return per_candidate[torch.arange(per_candidate.shape[0], device=index.device), index]
