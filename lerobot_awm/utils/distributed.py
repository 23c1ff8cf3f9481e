"""The global batch under torch.distributed (accelerate/DDP): what every process must agree on."""

from __future__ import annotations

import torch.distributed as dist
from torch import Tensor


def world_size() -> int:
    return dist.get_world_size() if dist.is_available() and dist.is_initialized() else 1


def all_reduce_sum_(*tensors: Tensor) -> None:
    """In place: each tensor becomes its sum over all processes (a no-op in a single process)."""
    if world_size() > 1:
        for tensor in tensors:
            dist.all_reduce(tensor)
