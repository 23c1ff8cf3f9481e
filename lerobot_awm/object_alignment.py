"""Object-centric decoupled alignment: target object embeddings, the decoder Psi, and the readout head.

Per-object annotations (lerobot_awm/objects.py) are alignment targets only. The object embeddings o^k
are produced without gradient, so the alignment cannot collapse them:
  - `state` source: fixed random Fourier features of the object's pose plus a fixed identity vector of its
    class (FixedObjectEmbedding), built so that their cosine measures how close two poses are.
  - `pixels` source: the EMA target's camera tokens averaged inside the object's box in each camera,
    centred with a running mean per slot (alignment.TargetCentering), plus the same identity vector.
Psi decodes the future-token activations into 2K per-object embeddings: K for the current frame and K for
the frame H steps ahead, so that a rationale can say how each object moves between the two.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
import torch.nn.functional as F  # noqa: N812
from torch import Tensor, nn

from .objects import OBJECT_VOCABULARY, POSE_DIM

# Half the pose features per scale: the fine one tells close poses apart, the coarse one keeps the embedding
# smooth enough for the small readout head to decode a position from it.
POSITION_BANDWIDTHS = (0.05, 0.25)  # m
ROTATION_BANDWIDTHS = (0.5, 1.5)  # in rotation-matrix columns (0.5 is about 20 degrees about one axis)
IDENTITY_SHARE = 0.25  # part of the cosine between two embeddings that comes from the object's class


def quaternion_to_rotation_columns(quaternion: Tensor) -> Tensor:
    """First two columns of the rotation matrix of a (..., 4) wxyz quaternion, (..., 6): q and -q agree."""
    w, x, y, z = F.normalize(quaternion, dim=-1).unbind(-1)
    first = torch.stack([1 - 2 * (y * y + z * z), 2 * (x * y + w * z), 2 * (x * z - w * y)], dim=-1)
    second = torch.stack([2 * (x * y - w * z), 1 - 2 * (x * x + z * z), 2 * (y * z + w * x)], dim=-1)
    return torch.cat([first, second], dim=-1)


class FixedObjectEmbedding(nn.Module):
    """Deterministic, untrained map from (pose, class) to a unit embedding; its weights are buffers.

    Random Fourier features of the pose, so that the cosine between two embeddings of one object is a Gaussian
    kernel of their distance (the mean of one kernel per scale in POSITION_BANDWIDTHS /
    ROTATION_BANDWIDTHS), plus a unit identity vector per class:
    cos = IDENTITY_SHARE * [same class] + (1 - IDENTITY_SHARE) * kernel.
    Predicting one mean embedding for every sample therefore scores low, and a high cosine means the pose was
    predicted to within about a bandwidth.
    """

    def __init__(self, dim: int, seed: int = 0):
        super().__init__()
        g = torch.Generator().manual_seed(seed)
        scales = [
            torch.tensor([1 / p] * 3 + [1 / r] * 6)
            for p, r in zip(POSITION_BANDWIDTHS, ROTATION_BANDWIDTHS, strict=True)
        ]
        per_feature = torch.stack([scales[i * len(scales) // dim] for i in range(dim)], dim=1)  # (9, D)
        self.register_buffer("frequencies", torch.randn(9, dim, generator=g) * per_feature)  # (9, D)
        self.register_buffer("phases", torch.rand(dim, generator=g) * 2 * math.pi)  # (D,)
        self.register_buffer(
            "identity", F.normalize(torch.randn(len(OBJECT_VOCABULARY), dim, generator=g), dim=-1)
        )

    def identity_embedding(self, class_id: Tensor) -> Tensor:  # (..., K) -> (..., K, D)
        return self.identity[class_id.long().clamp(0, len(OBJECT_VOCABULARY) - 1)]

    def with_identity(self, unit_features: Tensor, class_id: Tensor) -> Tensor:
        """Weights unit per-object features (..., K, D) and the class vector so that IDENTITY_SHARE of the
        cosine is the class."""
        return (
            math.sqrt(1 - IDENTITY_SHARE) * unit_features
            + math.sqrt(IDENTITY_SHARE) * self.identity_embedding(class_id)
        )

    def forward(self, pose: Tensor, class_id: Tensor) -> Tensor:
        """pose: (..., K, 7) position xyz and wxyz quaternion; class_id: (..., K). Returns (..., K, D)."""
        features = torch.cat(
            [pose[..., :3], quaternion_to_rotation_columns(pose[..., 3:POSE_DIM])], dim=-1
        )  # (..., K, 9)
        fourier = torch.cos(features @ self.frequencies + self.phases) * math.sqrt(2.0 / self.phases.numel())
        return self.with_identity(fourier, class_id)


def pool_tokens_in_boxes(tokens: Tensor, grid: tuple[int, int], boxes: Tensor) -> tuple[Tensor, Tensor]:
    """Average camera tokens whose cell centre lies inside each box.

    tokens: (B, h*w, D) one camera's token grid; boxes: (B, K, 4) [x0, y0, x1, y1] as image fractions.
    Returns pooled (B, K, D) and visible (B, K) bool (False where the box covers no cell centre).
    """
    h, w = grid
    ys = (torch.arange(h, device=tokens.device) + 0.5) / h
    xs = (torch.arange(w, device=tokens.device) + 0.5) / w
    cy, cx = torch.meshgrid(ys, xs, indexing="ij")
    cx, cy = cx.flatten(), cy.flatten()  # (h*w,)
    x0, y0, x1, y1 = (boxes[..., i, None] for i in range(4))  # (B, K, 1)
    inside = ((cx >= x0) & (cx <= x1) & (cy >= y0) & (cy <= y1)).to(tokens.dtype)  # (B, K, h*w)
    count = inside.sum(-1, keepdim=True)
    pooled = inside @ tokens / count.clamp(min=1.0)  # (B, K, D)
    return pooled, count.squeeze(-1) > 0


class ObjectDecoder(nn.Module):
    """Psi: a token-mixing linear map (M future tokens -> 2K slots) followed by a 2-layer MLP per slot.

    The MLP's hidden layer is half as wide as the model, keeping all world-model heads under 2% of the policy.
    """

    def __init__(self, num_future_tokens: int, num_objects: int, dim: int, out_dim: int):
        super().__init__()
        self.num_objects = num_objects
        self.mix = nn.Linear(num_future_tokens, 2 * num_objects)
        self.mlp = nn.Sequential(
            nn.Linear(dim, dim // 2), nn.GELU(approximate="tanh"), nn.Linear(dim // 2, out_dim)
        )

    def forward(self, future_activations: Tensor) -> tuple[Tensor, Tensor]:
        """(B, M, D) -> per-object embeddings of the current frame (B, K, D_o) and of the future frame
        (B, K, D_o)."""
        slots = self.mix(future_activations.transpose(1, 2)).transpose(1, 2)  # (B, 2K, D)
        decoded = self.mlp(slots)
        return decoded[:, : self.num_objects], decoded[:, self.num_objects :]


class ObjectReadout(nn.Module):
    """Maps an object embedding to interpretable quantities: world position, class, box centre per camera,
    and whether the slot holds an object at all (Psi decodes every slot; a rationale must not speak of empty
    ones).

    Trained on target-side embeddings and on Psi's predictions of them (both detached: a probe, it changes
    nothing upstream), then applied to Psi's predictions at inference, so a rationale can be checked against
    the real future. Its input is L2-normalised because the alignment
    is a cosine: Psi matches the target's direction, not its norm.
    """

    def __init__(self, dim: int, num_cameras: int):
        super().__init__()
        self.num_cameras = num_cameras
        self.net = nn.Sequential(nn.Linear(dim, dim // 2), nn.GELU(approximate="tanh"),
                                 nn.Linear(dim // 2, 3 + len(OBJECT_VOCABULARY) + 2 * num_cameras + 1))

    def forward(self, embeddings: Tensor) -> dict[str, Tensor]:  # (..., K, D)
        out = self.net(F.normalize(embeddings, dim=-1))
        v = len(OBJECT_VOCABULARY)
        return {
            "position": out[..., :3],  # (..., K, 3) metres
            "class_logits": out[..., 3 : 3 + v],  # (..., K, V)
            # (..., K, C, 2) image fractions
            "box_center": out[..., 3 + v : -1].unflatten(-1, (self.num_cameras, 2)),
            "presence_logit": out[..., -1],  # (..., K)
        }


def masked_object_cosine(predicted: Tensor, target: Tensor, valid: Tensor) -> tuple[Tensor, Tensor]:
    """Mean over valid (present, unpadded) slots of 1 - cos; predicted, target: (B, K, D), valid: (B, K)."""
    cosine = F.cosine_similarity(predicted, target.detach(), dim=-1)  # (B, K)
    weight = valid.to(cosine.dtype)
    count = weight.sum().clamp(min=1.0)
    return ((1.0 - cosine) * weight).sum() / count, (cosine.detach() * weight).sum() / count


@dataclass
class ReadoutTargets:
    """What the readout head is supervised with, per slot (B, K): the annotations of one frame, flattened."""

    pose: Tensor  # (B, K, 7)
    class_id: Tensor  # (B, K)
    box_centers: Tensor  # (B, K, C, 2)
    box_visible: Tensor  # (B, K, C) bool
    valid: Tensor  # (B, K) bool: present and unpadded (position, class and boxes are scored)
    present: Tensor  # (B, K) bool: the presence label
    unpadded: Tensor  # (B, K) bool: presence is scored on every slot of an unpadded frame


def readout_loss(readout: ObjectReadout, embeddings: Tensor, targets: ReadoutTargets) -> Tensor:
    """Supervise the readout on detached object embeddings (B, K, D) (targets, or Psi's predictions):
    position, class and boxes of valid objects, and presence over every slot of an unpadded frame."""
    out = readout(embeddings.detach())
    weight = targets.valid.to(embeddings.dtype)
    count = weight.sum().clamp(min=1.0)
    position = ((out["position"] - targets.pose[..., :3]) ** 2).sum(-1)  # (B, K)
    classes = F.cross_entropy(
        out["class_logits"].flatten(0, 1), targets.class_id.long().clamp(min=0).flatten(), reduction="none"
    )
    visible = targets.box_visible.to(embeddings.dtype) * weight.unsqueeze(-1)  # (B, K, C)
    center_errors = ((out["box_center"] - targets.box_centers) ** 2).sum(-1)  # (B, K, C)
    centers = (center_errors * visible).sum() / visible.sum().clamp(min=1.0)
    presence = F.binary_cross_entropy_with_logits(out["presence_logit"], targets.present.to(embeddings.dtype),
                                                  reduction="none")
    scored = targets.unpadded.to(embeddings.dtype)
    presence = (presence * scored).sum() / scored.sum().clamp(min=1.0)
    return ((position + classes.view_as(position)) * weight).sum() / count + centers + presence
