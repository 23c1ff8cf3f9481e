"""Object-centric decoupled alignment: target object embeddings, the decoder Psi, and the readout head.

Per-object annotations (lerobot_awm/policy/objects.py) are alignment targets only. The object embeddings o^k
are produced without gradient, so the alignment cannot collapse them:
  - `state` source: fixed random Fourier features of the object's pose plus a fixed identity vector of its
    class (FixedObjectEmbedding), built so that their cosine measures how close two poses are.
  - `pixels` source: the target g's camera tokens (the frozen trunk's features, or the EMA encoder's)
    averaged inside the object's box in each camera, centred with a running mean per slot
    (alignment.TargetCentering), plus the same identity vector.
Psi decodes the future-token activations into 2K per-object embeddings: K for the current frame and K for
the frame H steps ahead, so that a rationale can say how each object moves between the two; the readout reads
them as positions, classes, boxes and presence.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
import torch.nn.functional as F  # noqa: N812
from torch import Tensor, nn

from lerobot_awm.policy.objects import OBJECT_VOCABULARY, POSE_DIM
from lerobot_awm.utils.distributed import all_reduce_sum_

# Half the pose features per scale: the fine one tells close poses apart, the coarse one keeps the embedding
# smooth enough for the small readout head to decode a position from it.
POSITION_BANDWIDTHS = (0.05, 0.25)  # m
ROTATION_BANDWIDTHS = (0.5, 1.5)  # in rotation-matrix columns (0.5 is about 20 degrees about one axis)
IDENTITY_SHARE = 0.25  # part of the cosine between two embeddings that comes from the object's class
# The readout's running sums keep 0.99 of themselves per training step: about the last 100 steps count, so the
# fit follows Psi while it learns and still rests on thousands of slots.
READOUT_MEMORY = 0.99
READOUT_RIDGE = 1e-3  # ridge strength, as a fraction of the Gram matrix's mean diagonal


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


@dataclass
class ReadoutTargets:
    """What the readout is fit to, per frame (now, H steps ahead) and slot: the annotations of the slots it
    reads."""

    pose: Tensor  # (..., 2, K, 7)
    class_id: Tensor  # (..., 2, K)
    box_centers: Tensor  # (..., 2, K, C, 2)
    box_visible: Tensor  # (..., 2, K, C) bool
    valid: Tensor  # (..., 2, K) bool: present and unpadded (position, class and boxes are known)
    present: Tensor  # (..., 2, K) bool: the presence label
    unpadded: Tensor  # (..., 2, K) bool: presence is known on every slot of an unpadded frame


class ObjectReadout(nn.Module):
    """Reads Psi's embeddings of one object now and H steps ahead as interpretable quantities for both frames:
    world position, class, box centre per camera, and whether the slot holds an object at all (Psi decodes
    every slot; a rationale must not speak of empty ones).

    A linear map from the pair of unit embeddings (now, future) and a one-hot of the slot (which gives every
    slot its own offset), solved in closed form (ridge regression) from running sums of Psi's predictions in
    the training batches, next to their annotations. Both frames are read from the same pair, so that the
    motion between them is one linear read too, not the difference of two reads whose errors add up (one map
    shared by both frames' embeddings read the same positions but said "moves" no better than the majority).
    It takes no gradient: it changes nothing upstream, not even through lerobot-train's clipping of the
    total gradient norm, and it cannot lag behind the policy in a short run as a head trained by the
    policy's optimizer does. The sums decay by READOUT_MEMORY per training step, so that the fit follows Psi
    as it learns; under torch.distributed they are those of the global batch, identical on every process.
    Each output is fit on the slots where it is known: position and class on valid objects, a camera's box
    centre where that camera sees the object, presence on every slot of an unpadded frame.
    """

    def __init__(self, dim: int, num_objects: int, num_cameras: int):
        super().__init__()
        self.num_objects, self.num_cameras = num_objects, num_cameras
        self.per_frame = 3 + len(OBJECT_VOCABULARY) + 2 * num_cameras + 1  # outputs of one frame
        groups = []
        for frame in range(2):
            first = frame * (num_cameras + 2)
            groups += [first] * (3 + len(OBJECT_VOCABULARY))  # position and class: valid objects
            groups += [first + 1 + camera for camera in range(num_cameras) for _ in range(2)]  # seen there
            groups += [first + 1 + num_cameras]  # presence: every slot of an unpadded frame
        features = 2 * dim + num_objects
        self.register_buffer("output_group", torch.tensor(groups), persistent=False)  # (O,)
        self.register_buffer("gram", torch.zeros(2 * (num_cameras + 2), features, features))  # (G, F, F)
        self.register_buffer("moments", torch.zeros(features, len(groups)))  # (F, O)

    def _features(self, embeddings: Tensor) -> Tensor:  # (..., 2, K, D) -> (..., K, 2D + K)
        unit = F.normalize(embeddings, dim=-1)
        slots = torch.eye(self.num_objects, dtype=unit.dtype, device=unit.device)
        return torch.cat([unit[..., 0, :, :], unit[..., 1, :, :], slots.expand(*unit.shape[:-3], -1, -1)], -1)

    def weights(self) -> Tensor:
        """The ridge solution (F, O) of the current sums: zero before any training step."""
        gram, moments = self.gram.double(), self.moments.double()  # (G, F, F), (F, O)
        eye = torch.eye(gram.shape[-1], dtype=gram.dtype, device=gram.device)
        strength = READOUT_RIDGE * gram.diagonal(dim1=1, dim2=2).mean(-1).clamp(min=1e-12)  # (G,)
        factors = torch.linalg.cholesky(gram + strength[:, None, None] * eye)  # positive definite
        weights = torch.empty_like(moments)
        for group, factor in enumerate(factors):  # each output from its own group's sums
            columns = self.output_group == group
            weights[:, columns] = torch.cholesky_solve(moments[:, columns], factor)
        return weights.to(self.moments.dtype)

    def forward(self, embeddings: Tensor) -> dict[str, Tensor]:
        """Psi's current and future object embeddings (..., 2, K, D) -> readouts (..., 2, K, ...)."""
        out = (self._features(embeddings) @ self.weights()).unflatten(
            -1, (2, self.per_frame)
        )  # (..., K, 2, o)
        out = out.transpose(-3, -2)  # (..., 2, K, o)
        v = len(OBJECT_VOCABULARY)
        return {
            "position": out[..., :3],  # (..., 2, K, 3) metres
            "class_scores": out[..., 3 : 3 + v],  # (..., 2, K, V) about 1 for the class, 0 for the others
            # (..., 2, K, C, 2) image fractions
            "box_center": out[..., 3 + v : -1].unflatten(-1, (self.num_cameras, 2)),
            "presence": out[..., -1],  # (..., 2, K) about 1 where the slot holds an object, 0 where not
        }

    def reset(self) -> None:
        """Forget every slot seen: the readout reads zeros until it observes again."""
        self.gram.zero_()
        self.moments.zero_()

    @torch.no_grad()
    def observe(self, embeddings: Tensor, targets: ReadoutTargets) -> None:
        """One training step's sums: Psi's embeddings (..., 2, K, D) next to the annotations `targets` (...,
        2, K) of the same slots."""
        v = len(OBJECT_VOCABULARY)
        dtype = embeddings.dtype
        classes = F.one_hot(targets.class_id.long().clamp(0, v - 1), v).to(dtype)  # (..., 2, K, V)
        outputs = torch.cat(
            [
                targets.pose[..., :3],
                classes,
                targets.box_centers.flatten(-2),
                targets.present.to(dtype)[..., None],
            ],
            dim=-1,
        )  # (..., 2, K, o)
        known = torch.cat(
            [
                targets.valid[..., None],
                targets.box_visible & targets.valid[..., None],
                targets.unpadded[..., None],
            ],
            dim=-1,
        ).to(dtype)  # (..., 2, K, C + 2): which outputs each slot knows
        outputs = outputs.transpose(-3, -2).flatten(-2).flatten(0, -2)  # (N, O), N slots, both frames each
        known = known.transpose(-3, -2).flatten(-2).flatten(0, -2)  # (N, G)
        features = self._features(embeddings.detach()).flatten(0, -2)  # (N, F)
        gram = torch.einsum("ng,nf,nh->gfh", known, features, features)
        moments = features.T @ (outputs * known[:, self.output_group])
        all_reduce_sum_(gram, moments)
        self.gram.mul_(READOUT_MEMORY).add_(gram)
        self.moments.mul_(READOUT_MEMORY).add_(moments)


def masked_object_cosine(predicted: Tensor, target: Tensor, valid: Tensor) -> tuple[Tensor, Tensor]:
    """Mean over valid (present, unpadded) slots of 1 - cos; predicted, target: (B, K, D), valid: (B, K)."""
    cosine = F.cosine_similarity(predicted, target.detach(), dim=-1)  # (B, K)
    weight = valid.to(cosine.dtype)
    count = weight.sum().clamp(min=1.0)
    return ((1.0 - cosine) * weight).sum() / count, (cosine.detach() * weight).sum() / count
