"""The training objectives of AWM-VLA (the paper's three and the optional L_words), each a small module with
the same face.

Every objective reads one `TrainingPass` (what the shared network computed for a batch) and returns an
`ObjectiveOutput`: its loss, whether the batch held any valid target for it (a loss without one is left out of
the weighting, see loss_weighting.py), and the Python floats it logs. The alignment objectives also expose
`targets` and `predict` separately, so that tools can score a trained policy exactly as training does
(`AWMVLAModel.probe`).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import NamedTuple

import torch
import torch.nn.functional as F  # noqa: N812
from lerobot.policies.common.flow_matching import sample_noise, sample_time_beta
from torch import Tensor, nn

from lerobot_awm.policy.components.alignment import (
    FutureProjector,
    TargetCentering,
    masked_cosine_alignment,
    pool_targets,
    target_spread,
)
from lerobot_awm.policy.components.dit import DiTOutput
from lerobot_awm.policy.components.object_alignment import (
    FixedObjectEmbedding,
    ObjectDecoder,
    ObjectReadout,
    ReadoutTargets,
    masked_object_cosine,
    pool_tokens_in_boxes,
)
from lerobot_awm.policy.components.vision import TokenLayout
from lerobot_awm.policy.configuration_awm_vla import AWMVLAConfig
from lerobot_awm.policy.inputs import ActionTargets, Frames, ObjectAnnotations, Observation, read_objects

# Flow-matching times are Beta(1.5, 1.0) * 0.999 + 0.001 (pi0's and GR00T's schedule): weighted towards the
# noisy end, and never exactly at the data.
TIME_SAMPLING_ALPHA = 1.5
TIME_SAMPLING_BETA = 1.0
TIME_SAMPLING_SCALE = 0.999
TIME_SAMPLING_OFFSET = 0.001
# SupCon's temperature for L_words (Khosla et al. use 0.1 for images).
CONTRAST_TEMPERATURE = 0.1


class TargetView(NamedTuple):
    """The target g's view of one frame (computed without gradient). For the frozen trunk both fields are its
    features: it has no vision-language tokens."""

    embedding: Tensor  # (B, Q, D_g) vision-language tokens
    camera_tokens: Tensor  # (B, Nv, D_g)


class NoisedActions(NamedTuple):
    noisy: Tensor  # (B, chunk, A) the DiT's action input
    time: Tensor  # (B,) flow-matching time, 1 = pure noise
    velocity: Tensor | None  # (B, chunk, A) the velocity to predict; None for action-free batches
    valid: Tensor | None  # (B, chunk) bool


@dataclass
class TrainingPass:
    """One forward pass of the shared network over a training batch, which every objective reads."""

    batch: dict
    observation: Observation
    noised: NoisedActions
    language: tuple[Tensor, Tensor]  # (B, T, E), (B, T): every sample's instruction tokens, before dropout
    instruction: Tensor | None  # (B, E) the online encoder's FiLM pooling of them, when L_words reads it
    goal_ids: Tensor | None  # (B,) equal where two instructions name the same goal (paraphrase table)
    dit: DiTOutput
    encode_target: Callable[[Frames], TargetView]  # the target g on any frames
    future_view: TargetView | None  # its view of the future frame, when an objective needs g


@dataclass
class ObjectiveOutput:
    loss: Tensor  # scalar, to be weighted by the loss weighting
    has_targets: bool  # False: nothing in this batch to learn from (every target padded or absent)
    info: dict[str, float] = field(default_factory=dict)


class FlowMatchingObjective(nn.Module):
    """L_fm: the velocity of the straight path from the demonstrated chunk (time 0) to noise (time 1)."""

    name = "fm"

    def __init__(self, config: AWMVLAConfig):
        super().__init__()
        self.config = config

    def noise(
        self, targets: ActionTargets | None, shape: tuple[int, ...], device: torch.device
    ) -> NoisedActions:
        """A noised chunk for the DiT; an action-free batch (video only) runs on pure noise at time 1."""
        if targets is None:
            return NoisedActions(sample_noise(shape, device), torch.ones(shape[0], device=device), None, None)
        noise = sample_noise(targets.actions.shape, targets.actions.device)
        time = sample_time_beta(
            shape[0],
            targets.actions.device,
            alpha=TIME_SAMPLING_ALPHA,
            beta=TIME_SAMPLING_BETA,
            scale=TIME_SAMPLING_SCALE,
            offset=TIME_SAMPLING_OFFSET,
        )  # (B,)
        t = time[:, None, None]
        return NoisedActions(
            t * noise + (1.0 - t) * targets.actions, time, noise - targets.actions, targets.valid
        )

    def forward(self, step: TrainingPass) -> ObjectiveOutput:
        squared_error = F.mse_loss(step.dit.velocity, step.noised.velocity, reduction="none")  # (B, chunk, A)
        weight = step.noised.valid.unsqueeze(-1).to(squared_error.dtype).expand_as(squared_error)
        loss = (squared_error * weight).sum() / weight.sum().clamp(min=1.0)
        return ObjectiveOutput(loss, bool(step.noised.valid.any()))


class GlobalAlignmentObjective(nn.Module):
    """L_align (FLARE): projected future-token activations vs the centred target g's camera tokens of the
    future frame: the scene alone, before the instruction (the same now and H steps ahead) is fused in."""

    name = "align"

    def __init__(self, config: AWMVLAConfig):
        super().__init__()
        self.num_future_tokens = config.num_future_tokens
        self.projector = FutureProjector(config.hidden_dim, config.alignment_target_dim)
        self.centering = TargetCentering((config.num_future_tokens, config.alignment_target_dim))

    def predict(self, future_activations: Tensor) -> Tensor:  # (B, M, D) -> (B, M, D_g)
        return self.projector(future_activations)

    def targets(self, view: TargetView, valid: Tensor) -> tuple[Tensor, Tensor]:
        """The raw target, pooled to one per future token (B, M, D_g), and the same centred (running mean
        updated in training mode only)."""
        raw = pool_targets(view.camera_tokens, self.num_future_tokens)  # (B, M, D)
        return raw, self.centering(raw, valid)

    def forward(self, step: TrainingPass) -> ObjectiveOutput:
        valid = step.observation.future.valid  # (B,)
        raw, centred = self.targets(step.future_view, valid)
        loss, mean_cosine = masked_cosine_alignment(self.predict(step.dit.future_activations), centred, valid)
        info = {"align_cosine": mean_cosine.item(), "align_valid_fraction": valid.float().mean().item()}
        has_targets = bool(valid.any())
        if has_targets:  # logged only when defined, so LeRobot's running averages stay finite
            info["align_target_spread"] = target_spread(raw, valid[:, None].expand(raw.shape[:2]))
        return ObjectiveOutput(loss, has_targets, info)


class ObjectTargets(NamedTuple):
    embeddings: Tensor  # (B, 2, K, D_o) object embeddings of the current and the future frame
    valid: Tensor  # (B, 2, K) bool: present, unpadded and (pixels source) seen by a camera


class ObjectAlignmentObjective(nn.Module):
    """L_obj: Psi's per-object embeddings of both frames vs object embeddings of those frames (see
    object_alignment.py for the two sources), plus the readout head that turns them into rationales."""

    name = "obj"

    def __init__(self, config: AWMVLAConfig, tokens: TokenLayout):
        super().__init__()
        self.source = config.object_target_source
        self.box_cameras = config.box_camera_keys()
        self.tokens = tokens  # how g lays out camera tokens, for pooling inside boxes
        # Object embeddings live in g's token space when pooled from its tokens, else in the model's width.
        object_dim = config.alignment_target_dim if self.source == "pixels" else config.hidden_dim
        self.embedding = FixedObjectEmbedding(object_dim)
        if self.source == "pixels":
            self.centering = TargetCentering((config.num_objects, object_dim))
        self.decoder = ObjectDecoder(
            num_future_tokens=config.num_future_tokens,
            num_objects=config.num_objects,
            dim=config.hidden_dim,
            out_dim=object_dim,
        )
        self.readout = ObjectReadout(object_dim, config.num_objects, len(self.box_cameras))

    def predict(self, future_activations: Tensor) -> Tensor:  # (B, M, D) -> (B, 2, K, D_o)
        return torch.stack(self.decoder(future_activations), dim=1)

    @torch.no_grad()
    def decode(self, future_activations: Tensor) -> tuple[dict[str, Tensor], dict[str, Tensor]]:
        """Psi, then the readout: (B, M, D) -> readouts of the current and of the future frame's K objects."""
        return self.read(self.predict(future_activations))

    def positions(self, future_activations: Tensor) -> Tensor:
        """Psi, then the readout's positions, with gradients: (B, M, D) -> (B, 2, K, 3), now and H ahead."""
        return self.readout(self.predict(future_activations))["position"]

    @torch.no_grad()
    def read(self, predicted: Tensor) -> tuple[dict[str, Tensor], dict[str, Tensor]]:
        """The readout of Psi's embeddings (B, 2, K, D): readouts of the current and the future frame."""
        readouts = self.readout(predicted)  # (B, 2, K, ...): both frames at once
        return (
            {name: value[:, 0].cpu() for name, value in readouts.items()},
            {name: value[:, 1].cpu() for name, value in readouts.items()},
        )

    def targets(
        self, objects: ObjectAnnotations, future_valid: Tensor, views: tuple[TargetView, TargetView] | None
    ) -> ObjectTargets:
        """Object embeddings of both frames; `views`: g's views of (current, future), pixels only."""
        valid = objects.present.clone()
        valid[:, 1] &= future_valid[:, None]
        if self.source == "state":
            return ObjectTargets(self.embedding(objects.pose, objects.class_id), valid)  # (B, 2, K, D)
        pooled_frames = []
        for frame, view in enumerate(views):
            pooled, seen = self._pool_objects(
                view.camera_tokens, [b[:, frame] for b in objects.boxes]
            )  # (B, K, D)
            pooled_frames.append(pooled)
            valid[:, frame] &= seen
        pooled = self.centering(
            torch.stack(pooled_frames, dim=1).flatten(0, 1), valid.flatten(0, 1)
        )  # (2B, K, D)
        unit = F.normalize(pooled.unflatten(0, (-1, 2)), dim=-1)  # (B, 2, K, D)
        return ObjectTargets(self.embedding.with_identity(unit, objects.class_id), valid)

    def forward(self, step: TrainingPass) -> ObjectiveOutput:
        objects = read_objects(step.batch, self.box_cameras)
        future_valid = step.observation.future.valid
        views = (
            (step.encode_target(step.observation.current), step.future_view)
            if self.source == "pixels"
            else None
        )
        targets = self.targets(objects, future_valid, views)
        predicted = self.predict(step.dit.future_activations)  # (B, 2, K, D)
        valid = targets.valid.flatten(1, 2)  # (B, 2K)
        loss, mean_cosine = masked_object_cosine(
            predicted.flatten(1, 2), targets.embeddings.flatten(1, 2), valid
        )
        info = {
            "obj_cosine": mean_cosine.item(),
            "obj_valid_fraction": valid.float().mean().item(),
        }
        if self.training:
            # Scored before this batch enters the readout's sums: an error on slots it has not been fit to.
            future_known = targets.valid[:, 1]  # (B, K)
            if bool(future_known.any()):
                read = self.readout(predicted.detach())["position"][:, 1]  # (B, K, 3)
                errors = (read - objects.pose[:, 1, :, :3]).norm(dim=-1)[future_known]
                info["readout_future_error_m"] = errors.mean().item()
            self.observe_readout(objects, targets, predicted, future_valid)
        has_targets = bool(valid.any())
        if has_targets:
            info["obj_target_spread"] = target_spread(
                targets.embeddings.flatten(0, 1), targets.valid.flatten(0, 1)
            )
        return ObjectiveOutput(loss, has_targets, info)

    @torch.no_grad()
    def observe_readout(
        self, objects: ObjectAnnotations, targets: ObjectTargets, predicted: Tensor, future_valid: Tensor
    ) -> None:
        """Add one batch to the readout's sums: Psi's predictions (B, 2, K, D), what it reads at inference,
        next to the annotations of the slots that L_obj scores (`targets.valid`)."""
        supervision = self._readout_targets(objects, targets.valid, future_valid)
        self.readout.observe(predicted, supervision)

    def _readout_targets(
        self, objects: ObjectAnnotations, valid: Tensor, future_valid: Tensor
    ) -> ReadoutTargets:
        pose = objects.pose
        if objects.boxes:
            stacked = torch.stack(objects.boxes, dim=3)  # (B, 2, K, C, 4)
            centers = torch.stack(
                [(stacked[..., 0] + stacked[..., 2]) / 2, (stacked[..., 1] + stacked[..., 3]) / 2], dim=-1
            )  # (B, 2, K, C, 2)
            visible = (stacked[..., 2] > stacked[..., 0]) & (
                stacked[..., 3] > stacked[..., 1]
            )  # (B, 2, K, C)
        else:
            centers = pose.new_zeros((*pose.shape[:3], 0, 2))
            visible = torch.zeros(centers.shape[:-1], dtype=torch.bool, device=pose.device)
        unpadded = torch.stack([torch.ones_like(future_valid), future_valid], dim=1)[..., None]  # (B, 2, 1)
        return ReadoutTargets(  # (B, 2, K, ...): the current and the future frame
            pose=pose,
            class_id=objects.class_id,
            box_centers=centers,
            box_visible=visible,
            valid=valid,
            present=objects.present,
            unpadded=unpadded.expand_as(objects.present),
        )

    def _pool_objects(self, camera_tokens: Tensor, boxes: list[Tensor]) -> tuple[Tensor, Tensor]:
        """Average each object's tokens over the cameras whose box covers it. Returns (B, K, D), (B, K)."""
        layout = self.tokens
        per_camera = camera_tokens.view(
            camera_tokens.shape[0], len(layout.camera_keys), layout.per_camera, -1
        )
        total, seen_count = 0.0, 0.0
        for key, box in zip(self.box_cameras, boxes, strict=True):
            pooled, seen = pool_tokens_in_boxes(
                per_camera[:, layout.camera_keys.index(key)], layout.grid, box
            )
            total = total + pooled * seen.unsqueeze(-1)
            seen_count = seen_count + seen.float()
        seen_count = torch.as_tensor(seen_count)  # (B, K)
        return total / seen_count.clamp(min=1.0).unsqueeze(-1), seen_count > 0


class InstructionContrastObjective(nn.Module):
    """L_words: supervised contrast between the instructions of a batch, as the FiLM pooling reads them.

    Why: a policy trained on one-word instructions fits the goal-choice binding on every training scene, one
    trained on sentences on about three quarters of them, and its learned pooling gives vectors that cluster
    by phrasing about as much as by goal (benchmarks/results/NOTEBOOK.md). This loss pulls the pooled
    phrasings of one goal together and pushes other goals' apart (Khosla et al.'s SupCon, over the batch),
    so that FiLM reads the words that name the goal as if they were the whole instruction. Goals come from
    the paraphrase table: task strings with the same paraphrases name the same goal.
    """

    name = "words"

    def forward(self, step: TrainingPass) -> ObjectiveOutput:
        pooled = F.normalize(step.instruction, dim=-1)  # (B, E)
        goals = step.goal_ids.to(pooled.device)  # (B,)
        others = ~torch.eye(len(goals), dtype=torch.bool, device=pooled.device)  # (B, B)
        positive = (goals[:, None] == goals[None, :]) & others  # (B, B)
        anchors = positive.any(dim=1) & (~positive & others).any(dim=1)  # a positive and a negative
        if not bool(anchors.any()):
            return ObjectiveOutput(pooled.sum() * 0.0, False)
        cosine = pooled @ pooled.T  # (B, B)
        similarity = (cosine / CONTRAST_TEMPERATURE).masked_fill(~others, float("-inf"))
        log_share = similarity.log_softmax(dim=1).masked_fill(~positive, 0.0)  # (B, B)
        per_anchor = -log_share.sum(dim=1) / positive.sum(dim=1).clamp(min=1)  # (B,)
        loss = per_anchor[anchors].mean()
        gap = cosine[positive].mean() - cosine[~positive & others].mean()
        return ObjectiveOutput(loss, True, {"words_cosine_gap": gap.item()})
