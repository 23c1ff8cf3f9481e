"""A frozen network's features, computed once per distinct input image and then looked up.

With a frozen pretrained trunk, a training step would otherwise spend most of its time recomputing the same
features: a 400-step run at batch 32 reads each of a 30-episode dataset's frames about three times, as the
current frame and again as another sample's future frame. The cache is keyed by the image's exact content
(a digest of its float32 bytes), so it needs no dataset index, stays correct under any sampler, and an
augmented image is simply a new entry. It lives with the model in the training process, so DataLoader workers
keep sending images and never run the trunk. It is used in training mode only: evaluation computes features
live, so a checkpoint behaves the same whether or not a cache was ever filled.
"""

from __future__ import annotations

import hashlib
import logging
from collections.abc import Callable

import torch
from torch import Tensor

MAX_CACHE_BYTES = 2 * 2**30  # past this, new images are computed fresh and not kept (logged once)

logger = logging.getLogger(__name__)


def image_digests(images: Tensor) -> list[bytes]:
    """One 16-byte digest per image of (N, ...): equal exactly when the float32 contents are equal."""
    flat = images.detach().to("cpu", torch.float32).contiguous().flatten(1).numpy()
    return [hashlib.blake2b(row.tobytes(), digest_size=16).digest() for row in flat]


class FeatureCache:
    """Digest of an input image -> the frozen network's features of it (kept on the features' device)."""

    def __init__(self, max_bytes: int = MAX_CACHE_BYTES):
        self.max_bytes = max_bytes
        self.entries: dict[bytes, Tensor] = {}
        self.nbytes = 0
        self.hits = 0  # images read from the cache (or computed earlier in the same batch)
        self._full_logged = False

    def __len__(self) -> int:
        return len(self.entries)

    def __call__(self, images: Tensor, compute: Callable[[Tensor], Tensor]) -> Tensor:
        """`compute(images)`, reading the features of images seen before from the cache and computing the
        rest in one batch. images: (N, ...) -> (N, ...features)."""
        digests = image_digests(images)
        unseen: dict[bytes, int] = {}  # digest -> its first row (an image repeated in the batch: once)
        for row, digest in enumerate(digests):
            if digest not in self.entries:
                unseen.setdefault(digest, row)
        fresh: dict[bytes, Tensor] = {}
        if unseen:
            for digest, features in zip(unseen, compute(images[list(unseen.values())]), strict=True):
                fresh[digest] = features
                self._keep(digest, features)
        self.hits += len(digests) - len(unseen)
        return torch.stack([fresh[d] if d in fresh else self.entries[d] for d in digests])

    def _keep(self, digest: bytes, features: Tensor) -> None:
        size = features.numel() * features.element_size()
        if self.nbytes + size > self.max_bytes:
            if not self._full_logged:
                logger.info("feature cache full at %d images (%.0f MiB)", len(self), self.nbytes / 2**20)
                self._full_logged = True
            return
        self.entries[digest] = features.clone()
        self.nbytes += size
