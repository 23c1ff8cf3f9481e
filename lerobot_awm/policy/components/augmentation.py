"""Random-shift augmentation of camera frames during training (DrQ; Diffusion Policy's random crop).

With 30 demonstrations a visuomotor policy sees each scene a few hundred times; shifting every frame by a few
pixels (pad with the border, crop back at a random offset) keeps it from memorising exact pixel positions
while leaving the object layout intact. Only the online encoder's input is shifted: alignment targets come
from the EMA encoder's view of unshifted frames, and inference never shifts.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F  # noqa: N812
from torch import Tensor, nn


class RandomShift(nn.Module):
    """Shifts each image of a batch by its own random offset of up to `pad` pixels in each direction."""

    def __init__(self, pad: int):
        super().__init__()
        if pad < 0:
            raise ValueError(f"RandomShift: `pad` = {pad}; expected a non-negative number of pixels.")
        self.pad = pad

    def forward(self, images: Tensor) -> Tensor:  # (N, C, H, W) -> (N, C, H, W)
        if self.pad == 0 or not self.training:
            return images
        n, _, height, width = images.shape
        padded = F.pad(images, (self.pad,) * 4, mode="replicate")  # (N, C, H + 2p, W + 2p)
        offsets = torch.randint(0, 2 * self.pad + 1, (n, 2), device=images.device)  # (N, 2): (dy, dx)
        rows = torch.arange(height, device=images.device).view(1, height, 1) + offsets[:, 0].view(n, 1, 1)
        cols = torch.arange(width, device=images.device).view(1, 1, width) + offsets[:, 1].view(n, 1, 1)
        flat_index = (rows * padded.shape[-1] + cols).flatten(1)  # (N, H*W) into the padded grid
        gathered = padded.flatten(2).gather(2, flat_index.unsqueeze(1).expand(-1, padded.shape[1], -1))
        return gathered.view_as(images)

    def shift_cameras(self, images: dict[str, Tensor]) -> dict[str, Tensor]:
        """camera key -> (B, 3, H, W): every camera of every sample shifted independently."""
        return {key: self(frames) for key, frames in images.items()}
