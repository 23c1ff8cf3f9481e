"""The AWM-VLA network: vision-language encoder, flow-matching DiT, EMA target encoder and the objectives.

`AWMVLAPolicy` (modeling_awm_vla.py) wraps it for LeRobot; this module computes the training loss, samples
action chunks, and exposes what the world model predicts (`probe`) for the tools (diagnose, explain).
"""

from __future__ import annotations

import copy
from dataclasses import dataclass, replace
from typing import NamedTuple

import torch
from lerobot.policies.common.flow_matching import euler_integrate, sample_noise
from lerobot.utils.constants import ACTION
from torch import Tensor, nn

from lerobot_awm.policy.components.alignment import ema_update
from lerobot_awm.policy.components.dit import FlowMatchingDiT
from lerobot_awm.policy.components.language import InstructionEmbedder
from lerobot_awm.policy.components.vision import MultiCameraEncoder
from lerobot_awm.policy.components.vl_encoder import VisionLanguageEncoder
from lerobot_awm.policy.configuration_awm_vla import AWMVLAConfig
from lerobot_awm.policy.inputs import Frames, Observation, read_actions, read_objects, read_observation
from lerobot_awm.policy.instruction_augmentation import InstructionAugmenter
from lerobot_awm.policy.loss_weighting import LossWeighting
from lerobot_awm.policy.objectives import (
    FlowMatchingObjective,
    GlobalAlignmentObjective,
    InstructionContrastObjective,
    ObjectAlignmentObjective,
    ObjectiveOutput,
    ObjectTargets,
    TargetView,
    TrainingPass,
)


class ActionSample(NamedTuple):
    actions: Tensor  # (B, chunk, A)
    future_activations: Tensor  # (B, M, D) at the alignment layer, last Euler step
    scene_tokens: Tensor  # (B, Q, D) the vision-language tokens the DiT read


@dataclass
class WorldModelProbe:
    """What the world model predicts for a batch at inference (current frame only, last Euler step), next
    to the alignment targets that training would give the same samples. Fields of an objective that is
    switched off are None.
    """

    future_activations: Tensor  # (B, M, D)
    future_valid: Tensor  # (B,) bool: the future frame exists (not episode padding)
    scene_tokens: Tensor  # (B, Q, D) the online encoder's tokens of the current frame (what the DiT reads)
    target_scene_tokens: Tensor | None = None  # (B, Q, D_g) the target g's tokens of the current frame
    global_predicted: Tensor | None = None  # (B, M, D_g) projected activations
    global_target: Tensor | None = None  # (B, M, D_g) centred target of the future frame
    global_target_current: Tensor | None = None  # (B, M, D_g) centred target of the current frame
    global_target_raw: Tensor | None = None  # (B, M, D_g) the future target before centring
    object_predicted: Tensor | None = None  # (B, 2, K, D) Psi's embeddings of the current and future objects
    object_target: Tensor | None = None  # (B, 2, K, D)
    object_valid: Tensor | None = None  # (B, 2, K) bool: the slots L_obj scores
    object_present: Tensor | None = None  # (B, 2, K) bool: present in an unpadded frame
    object_pose: Tensor | None = None  # (B, 2, K, 7)
    readout_now: dict[str, Tensor] | None = None  # ObjectReadout outputs for the current frame's slots
    readout_future: dict[str, Tensor] | None = None  # and for the future frame's


class AWMVLAModel(nn.Module):
    """Encoder, DiT, EMA target and objectives, built from the config in a fixed order (the order fixes the
    initial weights for a given seed)."""

    def __init__(self, config: AWMVLAConfig):
        super().__init__()
        self.config = config
        first_image = next(iter(config.image_features.values()))
        # Frozen and outside the state dict on purpose (see language.py).
        self.instructions = InstructionEmbedder(config.language_model_path)
        self.instruction_augmenter: InstructionAugmenter | None = None  # read when training starts
        cameras = MultiCameraEncoder(
            camera_keys=list(config.image_features),
            image_shape=tuple(config.image_resize_shape or first_image.shape[1:]),
            backbone=config.vision_backbone,
            pretrained_name=config.pretrained_vision_model,
            cnn_channels=config.cnn_channels,
            out_dim=config.hidden_dim,
        )
        width = dict(
            dim=config.hidden_dim,
            num_heads=config.num_heads,
            mlp_ratio=config.mlp_ratio,
            dropout=config.dropout,
        )
        self.vl_encoder = VisionLanguageEncoder(
            cameras,
            language_dim=self.instructions.embed_dim,
            fuser_layers=config.fuser_layers,
            qformer_layers=config.qformer_layers,
            num_queries=config.num_vl_queries,
            instruction_film=config.instruction_film,
            instruction_film_layers=config.instruction_film_layers,
            **width,
        )
        self.action_head = FlowMatchingDiT(
            state_dim=config.robot_state_feature.shape[0],
            action_dim=config.action_feature.shape[0],
            chunk_size=config.chunk_size,
            num_future_tokens=config.num_future_tokens,
            num_layers=config.dit_layers,
            alignment_layer=config.alignment_layer,
            action_context=config.action_context,
            **width,
        )
        self.flow_matching = FlowMatchingObjective(config)
        self.global_alignment = GlobalAlignmentObjective(config) if config.global_alignment else None
        # EMA target g (a CNN's): starts as a copy of the online encoder, never receives gradients. A frozen
        # pretrained trunk is its own target and needs no copy.
        self.target_encoder = (
            copy.deepcopy(self.vl_encoder).requires_grad_(False) if config.uses_ema_target else None
        )
        self.object_alignment = (
            ObjectAlignmentObjective(config, cameras.token_layout)
            if config.object_alignment
            else None
        )
        self.instruction_contrast = (
            InstructionContrastObjective()
            if config.instruction_contrast_weight > 0
            else None
        )
        self.loss_weighting = LossWeighting(
            config.loss_weighting,
            config.mgda_normalization,
            {"fm": 1.0, "align": config.global_alignment_weight, "obj": config.object_alignment_weight},
        )

    def shared_parameters(self) -> list[nn.Parameter]:
        """What every loss depends on: the encoder and the DiT up to the alignment layer (exact MGDA)."""
        return [*self.vl_encoder.parameters(), *self.action_head.shared_parameters()]

    @torch.no_grad()
    def update_averages(self) -> None:
        """After an optimizer step: one EMA step of the target encoder."""
        if self.target_encoder is not None:
            ema_update(self.target_encoder, self.vl_encoder, self.config.ema_decay)

    @torch.no_grad()
    def encode_target(self, frames: Frames, language: tuple[Tensor, Tensor]) -> TargetView:
        """The target g's view of some frames: the frozen trunk's features, or the EMA encoder's tokens."""
        if self.config.target_is_frozen_trunk:
            features = self.vl_encoder.cameras.frozen_features(frames.images)  # (B, Nv, 80)
            return TargetView(features, features)
        return TargetView(*self.target_encoder(frames.images, *language, return_camera_tokens=True))

    def _augmenter(self) -> InstructionAugmenter:
        """Read on first training use: evaluating a checkpoint needs no paraphrase file."""
        if self.instruction_augmenter is None:
            self.instruction_augmenter = InstructionAugmenter.from_file(self.config.instruction_paraphrases)
        return self.instruction_augmenter

    def _language(self, observation: Observation) -> tuple[Tensor, Tensor]:
        return self.instructions(observation.instructions, self.action_head.action_position.device)

    def sample_actions(
        self, observation: Observation, noise: Tensor | None = None, future_token_offset: Tensor | None = None
    ) -> ActionSample:
        """An action chunk by `num_inference_steps` Euler steps from `noise`, with what produced it. Reads the
        current frame only; the target encoder never runs."""
        cfg = self.config
        context = self.vl_encoder(observation.current.images, *self._language(observation))  # (B, Q, D)
        state = observation.state
        shape = (state.shape[0], cfg.chunk_size, cfg.action_feature.shape[0])
        if noise is None:
            noise = sample_noise(shape, state.device)
        elif tuple(noise.shape) != shape:
            raise ValueError(f"awm_vla: `noise` has shape {tuple(noise.shape)}; expected {shape}.")
        activations: list[Tensor] = []
        head = self.action_head
        # A separate world part depends on neither the noise nor the time: once for every step
        world = head.world(state, context, future_token_offset) if head.world_is_separate else None

        def velocity(x_t: Tensor, time: Tensor) -> Tensor:
            out = head(state, x_t, time, context, future_token_offset, world=world)
            activations.append(out.future_activations)
            return out.velocity

        actions = euler_integrate(velocity, noise.to(state.device), cfg.num_inference_steps)  # (B, T, A)
        return ActionSample(actions, activations[-1], context)

    def compute_loss(self, batch: dict) -> tuple[Tensor, dict[str, float]]:
        """Flow matching plus the alignment losses, combined by the loss weighting.

        A batch without `action` (video only, e.g. human demonstrations) trains the alignment losses alone.
        """
        cfg = self.config
        action_free = ACTION not in batch
        if action_free and not cfg.uses_future_frames:
            raise ValueError(
                f"awm_vla.forward: the batch has no `{ACTION}`; expected (B, {cfg.chunk_size}, action_dim)."
            )
        observation = read_observation(batch, cfg, need_future=cfg.uses_future_frames)
        # Goals are read from the dataset's own instructions, before augmentation replaces some of them.
        goal_ids = (
            self._augmenter().goal_ids(observation.instructions) if self.instruction_contrast else None
        )
        if self.training and cfg.instruction_paraphrases:
            observation = replace(observation, instructions=self._augmenter()(observation.instructions))
        language = self._language(observation)
        instruction = (
            self.vl_encoder.pool_instruction(*language) if self.instruction_contrast else None
        )  # (B, E), shared by FiLM and L_words
        context = self.vl_encoder(observation.current.images, *language, instruction=instruction)  # (B, Q, D)
        targets = None if action_free else read_actions(batch, cfg, observation.batch_size)
        shape = (observation.batch_size, cfg.chunk_size, cfg.action_feature.shape[0])
        noised = self.flow_matching.noise(targets, shape, observation.state.device)
        dit = self.action_head(observation.state, noised.noisy, noised.time, context)

        future_view = self.encode_target(observation.future, language) if cfg.uses_alignment_target else None
        step = TrainingPass(
            batch, observation, noised, language, instruction, goal_ids, dit,
            lambda frames: self.encode_target(frames, language), future_view,
        )
        objectives = [self.global_alignment, self.object_alignment]
        if not action_free:
            objectives.insert(0, self.flow_matching)
        outputs: dict[str, ObjectiveOutput] = {o.name: o(step) for o in objectives if o is not None}

        losses = {name: out.loss for name, out in outputs.items()}
        loss, weights, gradient_cosines = self.loss_weighting.combine(
            losses,
            {name: out.has_targets for name, out in outputs.items()},
            self.shared_parameters,
            dit.aligned_hidden,
        )
        if self.instruction_contrast is not None:
            # Outside the weighting: MGDA-UB balances gradients at the DiT's middle layer, which L_words,
            # computed from the words alone, never reaches.
            name = self.instruction_contrast.name
            outputs[name] = self.instruction_contrast(step)
            losses[name] = outputs[name].loss
            loss = loss + cfg.instruction_contrast_weight * losses[name]
        info: dict[str, float] = {}
        for out in outputs.values():
            info.update(out.info)
        info.update({f"loss_{name}": value.item() for name, value in losses.items()})
        info.update({f"weight_{name}": value for name, value in weights.items()})
        info.update({f"grad_cos_{pair}": value for pair, value in gradient_cosines.items()})
        return loss, info

    @torch.no_grad()
    def probe(self, batch: dict) -> WorldModelProbe:
        """The world model's predictions for a batch with future frames, next to their alignment targets.

        Predictions come from the inference path (current frame only, as `sample_actions`); targets are
        computed as in training, with the running centres read but not updated (call it in eval mode).
        """
        cfg = self.config
        observation = read_observation(batch, cfg, need_future=True)
        sample = self.sample_actions(observation)
        activations = sample.future_activations
        probe = WorldModelProbe(activations, observation.future.valid, sample.scene_tokens)
        language = self._language(observation)
        if cfg.uses_alignment_target:
            views = [self.encode_target(f, language) for f in (observation.current, observation.future)]
            probe.target_scene_tokens = views[0].embedding
        if self.global_alignment is not None:
            valid = observation.future.valid
            probe.global_predicted = self.global_alignment.predict(activations)
            probe.global_target_raw, probe.global_target = self.global_alignment.targets(views[1], valid)
            probe.global_target_current = self.global_alignment.targets(views[0], valid)[1]
        if self.object_alignment is not None:
            objects = read_objects(batch, self.object_alignment.box_cameras)
            pixels = cfg.object_target_source == "pixels"
            targets = self.object_alignment.targets(
                objects, observation.future.valid, views if pixels else None
            )
            probe.object_target, probe.object_valid = targets
            probe.object_predicted = self.object_alignment.predict(activations)
            unpadded = torch.stack([torch.ones_like(probe.future_valid), probe.future_valid], dim=1)[
                ..., None
            ]
            probe.object_present = objects.present & unpadded  # (B, 2, K)
            probe.object_pose = objects.pose
            probe.readout_now, probe.readout_future = self.object_alignment.read(probe.object_predicted)
        return probe

    @torch.no_grad()
    def fit_readout(self, batch: dict) -> None:
        """Add a batch to the object readout's sums with Psi's predictions from the inference path (what
        rationales read); training adds those of its own forward passes. Call it in eval mode."""
        probe = self.probe(batch)
        objects = read_objects(batch, self.object_alignment.box_cameras)
        self.object_alignment.observe_readout(
            objects, ObjectTargets(probe.object_target, probe.object_valid), probe.object_predicted,
            probe.future_valid,
        )
