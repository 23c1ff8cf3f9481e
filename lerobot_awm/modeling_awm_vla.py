"""AWM-VLA policy: flow-matching DiT with future tokens aligned to an EMA target's view of the future."""

from __future__ import annotations

import copy
import logging
from collections import deque

import torch
import torch.distributed as dist
import torch.nn.functional as F  # noqa: N812
from torch import Tensor

from lerobot.policies.common.flow_matching import euler_integrate, sample_noise, sample_time_beta
from lerobot.policies.pretrained import PreTrainedPolicy
from lerobot.utils.constants import ACTION, OBS_STATE

from .alignment import FutureProjector, TargetCentering, ema_update, masked_cosine_alignment, pool_targets, target_spread
from .checkpoint_compat import add_digest, check_config_file, load_verified_state_dict
from .configuration_awm_vla import AWMVLAConfig, camera_name
from .dit import FlowMatchingDiT
from .distributed import world_size as _world_size
from .language import InstructionEmbedder
from .loss_weighting import combine_losses, loss_gradients
from .mgda import min_norm_weights
from .object_alignment import (
    FixedObjectEmbedding,
    ObjectDecoder,
    ObjectReadout,
    masked_object_cosine,
    pool_tokens_in_boxes,
    readout_loss,
)
from .objects import OBJECTS_CLASS_ID, OBJECTS_POSE, OBJECTS_PRESENT, box_key
from .rationale import RationaleLog, decode_rationales
from .vision import MultiCameraEncoder
from .vl_encoder import VisionLanguageEncoder

TASK = "task"
ACTION_IS_PAD = f"{ACTION}_is_pad"
MODEL_FILE = "model.safetensors"

logger = logging.getLogger(__name__)

INSTALL_NOTE = """
## Using this AWM-VLA checkpoint

This policy type (`awm_vla`) comes from a LeRobot plugin. Install it next to LeRobot 0.6.1, then load it
with LeRobot's own tools:

```bash
pip install lerobot_policy_awm_vla  # or: pip install git+<this plugin's repository>
lerobot-eval --policy.path=<this repo id> --env.type=<env> ...
```
"""


class AWMVLAPolicy(PreTrainedPolicy):
    config_class = AWMVLAConfig
    name = "awm_vla"
    # FSDP wrap units (accelerate's TRANSFORMER_BASED_WRAP reads `_no_split_modules`): each transformer block,
    # and each vision-language encoder as a whole, so the frozen EMA target never shares a flat parameter with
    # trainable weights (FSDP needs one requires_grad per unit unless use_orig_params=True).
    _no_split_modules = ["VisionLanguageEncoder", "SelfAttentionBlock", "QFormerBlock", "AdaLNDiTBlock"]

    def __init__(self, config: AWMVLAConfig, **kwargs):
        super().__init__(config)
        config.validate_features()
        self.config = config
        self.camera_keys = list(config.image_features)
        first_image = next(iter(config.image_features.values()))
        image_shape = tuple(config.image_resize_shape or first_image.shape[1:])
        state_dim = config.robot_state_feature.shape[0]
        action_dim = config.action_feature.shape[0]

        # Frozen and outside the state dict on purpose (see language.py).
        self.instructions = InstructionEmbedder(
            config.language_model_path, config.max_instruction_tokens, config.instruction_cache_size
        )
        camera_encoder = MultiCameraEncoder(
            self.camera_keys, image_shape, config.vision_backbone, config.pretrained_vision_model,
            config.cnn_channels, config.hidden_dim,
        )
        self.vl_encoder = VisionLanguageEncoder(
            camera_encoder, self.instructions.embed_dim, config.hidden_dim, config.num_heads, config.mlp_ratio,
            config.dropout, config.fuser_layers, config.qformer_layers, config.num_vl_queries,
        )
        self.action_head = FlowMatchingDiT(
            state_dim, action_dim, config.chunk_size, config.num_future_tokens, config.hidden_dim,
            config.num_heads, config.mlp_ratio, config.dropout, config.dit_layers, config.alignment_layer,
        )
        if config.global_alignment:
            self.future_projector = FutureProjector(config.hidden_dim, config.hidden_dim)
            self.target_centering = TargetCentering((config.num_future_tokens, config.hidden_dim))
        if config.global_alignment or (config.object_alignment and config.object_target_source == "pixels"):
            # EMA target g: starts as a copy of the online encoder, never receives gradients.
            self.target_encoder = copy.deepcopy(self.vl_encoder).requires_grad_(False)
        if config.object_alignment:
            self.box_cameras = config.box_camera_keys()
            self.object_embedding = FixedObjectEmbedding(config.hidden_dim)
            if config.object_target_source == "pixels":
                self.object_centering = TargetCentering((config.num_objects, config.hidden_dim))
            self.object_decoder = ObjectDecoder(config.num_future_tokens, config.num_objects, config.hidden_dim, config.hidden_dim)
            self.object_readout = ObjectReadout(config.hidden_dim, len(self.box_cameras))
        self._last_future_activations: Tensor | None = None
        self._last_rationale: list[dict] | None = None
        self._rationale_log = RationaleLog(config.rationale_dir) if config.rationale_dir else None
        self.reset()

    # --- LeRobot API ---------------------------------------------------------------------------------

    def get_optim_params(self) -> list[torch.nn.Parameter]:
        return [p for p in self.parameters() if p.requires_grad]

    def reset(self) -> None:
        self._action_queue: deque[Tensor] = deque(maxlen=self.config.n_action_steps)
        if getattr(self, "_rationale_log", None) is not None:
            self._rationale_log.new_episode()

    def update(self) -> None:
        """Called by lerobot-train after every optimizer step: move the EMA target towards the encoder."""
        if hasattr(self, "target_encoder"):
            ema_update(self.target_encoder, self.vl_encoder, self.config.ema_decay)

    @property
    def explains(self) -> bool:
        return bool(self.config.object_alignment and self.config.rationales)

    @property
    def last_future_activations(self) -> Tensor | None:
        """Future-token activations (B, M, D) at the alignment layer in the last Euler step of the last chunk."""
        return self._last_future_activations

    @property
    def last_rationale(self) -> list[dict] | None:
        """One rationale per batch element for the last predicted chunk (None before any, or when off).

        Decoded on first access (Psi, the readout head, then words), so that `select_action` only keeps the
        future-token activations of its last Euler step: rationales nobody reads cost nothing.
        """
        if self._last_rationale is None and self.explains and self._last_future_activations is not None:
            now, future = self.decode_objects(self._last_future_activations)
            self._last_rationale = decode_rationales(
                now, future, [camera_name(key) for key in self.box_cameras], self.config.rationale_move_threshold
            )
        return self._last_rationale

    @torch.no_grad()
    def decode_objects(self, future_activations: Tensor) -> tuple[dict[str, Tensor], dict[str, Tensor]]:
        """Psi and the readout head: (B, M, D) -> readouts of the current and of the future frame's K objects."""
        now, future = self.object_decoder(future_activations)  # (B, K, D) each
        readouts = self.object_readout(torch.cat([now, future], dim=1))  # one pass over the 2K slots
        k = now.shape[1]
        return ({name: value[:, :k].cpu() for name, value in readouts.items()},
                {name: value[:, k:].cpu() for name, value in readouts.items()})

    @torch.no_grad()
    def select_action(self, batch: dict[str, Tensor], **kwargs) -> Tensor:
        self.eval()
        if len(self._action_queue) == 0:
            chunk = self.predict_action_chunk(batch, **kwargs)[:, : self.config.n_action_steps]  # (B, n, A)
            self._action_queue.extend(chunk.transpose(0, 1))
        return self._action_queue.popleft()

    @torch.no_grad()
    def predict_action_chunk(self, batch: dict[str, Tensor], noise: Tensor | None = None, **kwargs) -> Tensor:
        """Sample an action chunk (B, chunk_size, action_dim) with `num_inference_steps` Euler steps.

        Reads only the current frame: a time axis, if present, is cut to its first entry, and the target
        encoder never runs.
        """
        self.eval()
        images, state, _ = self._current_and_future(batch, need_future=False)
        context = self.vl_encoder(images, *self._instruction_tokens(batch, state.shape[0]))  # (B, Q, D)
        shape = (state.shape[0], self.config.chunk_size, self.config.action_feature.shape[0])
        if noise is None:
            noise = sample_noise(shape, state.device)
        elif tuple(noise.shape) != shape:
            raise ValueError(f"awm_vla: `noise` has shape {tuple(noise.shape)}; expected {shape}.")

        readouts: list[Tensor] = []

        def velocity(x_t: Tensor, time: Tensor) -> Tensor:
            v, readout = self.action_head(state, x_t, time, context)
            readouts.append(readout)
            return v

        actions = euler_integrate(velocity, noise.to(state.device), self.config.num_inference_steps)
        # The last Euler step's future-token activations (B, M, D); last_rationale decodes them when read.
        self._last_future_activations = readouts[-1][:, self.action_head.future_slice]
        self._last_rationale = None
        if self.explains and self._rationale_log is not None:
            self._rationale_log.append(self.last_rationale)
        return actions

    def forward(self, batch: dict[str, Tensor]) -> tuple[Tensor, dict[str, float]]:
        """Training loss: flow matching plus the alignment losses, combined by `loss_weighting`.

        A batch without `action` (video only, e.g. human demonstrations) trains the alignment losses alone:
        the DiT then runs on pure noise at time 1 to produce the future-token activations.
        """
        cfg = self.config
        action_free = ACTION not in batch
        if action_free and not cfg.uses_future_frames:
            raise ValueError(f"awm_vla.forward: the batch has no `{ACTION}`; expected (B, {cfg.chunk_size}, action_dim).")
        images, state, future = self._current_and_future(batch, need_future=cfg.uses_future_frames)
        language, language_mask = self._instruction_tokens(batch, state.shape[0])
        context = self.vl_encoder(images, language, language_mask)  # (B, Q, D)

        batch_size, action_dim = state.shape[0], cfg.action_feature.shape[0]
        if action_free:
            noisy_actions = sample_noise((batch_size, cfg.chunk_size, action_dim), state.device)
            time = torch.ones(batch_size, device=state.device)
        else:
            action_valid = self._action_valid(batch, batch_size)  # (B, chunk) bool
            actions = self._check_actions(batch[ACTION], batch_size, action_valid)  # (B, chunk, A)
            noise = sample_noise(actions.shape, actions.device)
            time = sample_time_beta(
                batch_size, actions.device, alpha=cfg.time_sampling_alpha, beta=cfg.time_sampling_beta,
                scale=cfg.time_sampling_scale, offset=cfg.time_sampling_offset,
            )  # (B,)
            t = time[:, None, None]
            noisy_actions = t * noise + (1.0 - t) * actions
        velocity, readout = self.action_head(state, noisy_actions, time, context)
        future_activations = readout[:, self.action_head.future_slice]  # (B, M, D)

        losses: dict[str, Tensor] = {}
        info: dict[str, float] = {}
        has_targets: dict[str, bool] = {}
        if not action_free:
            has_targets["fm"] = bool(action_valid.any())
            squared_error = F.mse_loss(velocity, noise - actions, reduction="none")  # (B, chunk, A)
            weight = action_valid.unsqueeze(-1).to(squared_error.dtype).expand_as(squared_error)
            losses["fm"] = (squared_error * weight).sum() / weight.sum().clamp(min=1.0)

        target_tokens = None
        if hasattr(self, "target_encoder"):
            future_images, future_valid = future
            with torch.no_grad():
                target, target_tokens = self.target_encoder(future_images, language, language_mask, return_camera_tokens=True)
        if cfg.global_alignment:
            predicted = self.future_projector(future_activations)  # (B, M, D)
            target = pool_targets(target, cfg.num_future_tokens)  # (B, M, D)
            losses["align"], mean_cosine = masked_cosine_alignment(predicted, self.target_centering(target, future[1]), future[1])
            info.update(align_cosine=mean_cosine.item(), align_valid_fraction=future[1].float().mean().item())
            has_targets["align"] = bool(future[1].any())
            if has_targets["align"]:  # logged only when defined, so LeRobot's running averages stay finite
                info["align_target_spread"] = target_spread(target, future[1][:, None].expand(target.shape[:2]))

        extra = torch.zeros((), device=state.device)
        if cfg.object_alignment:
            losses["obj"], extra, object_info = self._object_losses(batch, images, future, future_activations, target_tokens, language, language_mask)
            info.update(object_info)
            has_targets["obj"] = object_info["obj_valid_fraction"] > 0

        loss, weights = self._combine(losses, has_targets, readout)
        loss = loss + extra  # the readout head's own loss: no parameter in common with the others
        info.update({f"loss_{name}": value.item() for name, value in losses.items()})
        info.update({f"weight_{name}": value for name, value in weights.items()})
        return loss, info

    def _combine(self, losses: dict[str, Tensor], has_targets: dict[str, bool], readout: Tensor) -> tuple[Tensor, dict[str, float]]:
        """Weighted sum of the losses that have at least one valid target in the (global) batch.

        A loss with no valid target (every future frame padding, every object absent, every action padded) is a
        constant 0 with a zero gradient: it is left out and gets weight 0. Kept in, MGDA would put all the weight
        on it (a zero gradient is the min-norm point) and the step would learn nothing from the other losses.
        Under torch.distributed (world size > 1, as with accelerate/DDP) the MGDA weights are computed from the
        gradients of the whole global batch (gathered from every process), so all processes use the same weights,
        equal to single-process MGDA on that batch; every process must then call forward in step, as DDP does.
        """
        cfg = self.config
        fixed = {"fm": 1.0, "align": cfg.global_alignment_weight, "obj": cfg.object_alignment_weight}
        mgda = cfg.loss_weighting != "fixed" and torch.is_grad_enabled()
        distributed = mgda and _world_size() > 1
        names = list(losses)
        flags = torch.tensor([float(has_targets[name]) for name in names], device=readout.device)
        if distributed:
            dist.all_reduce(flags, op=dist.ReduceOp.MAX)  # a target anywhere in the global batch counts
        active = {name: losses[name] for name, flag in zip(names, flags.tolist(), strict=True) if flag > 0}
        if not active:  # nothing to learn from this batch: a zero loss that keeps the graph for backward
            return sum(0.0 * value for value in losses.values()), dict.fromkeys(names, 0.0)
        if distributed and len(active) >= 2:
            total, weights = combine_losses(active, "fixed", self._synchronised_mgda_weights(active, readout))
        else:
            total, weights = combine_losses(
                active, cfg.loss_weighting, fixed,
                shared_parameters=self._shared_parameters() if cfg.loss_weighting == "mgda" else None,
                shared_representation=readout, normalize=cfg.mgda_normalization,
            )
        return total, {name: weights.get(name, 0.0) for name in names}

    def _synchronised_mgda_weights(self, losses: dict[str, Tensor], readout: Tensor) -> dict[str, float]:
        """MGDA weights from the gradients of the global batch, identical on every process.

        The DDP objective is the mean over processes of each process's loss. Its gradient w.r.t. the shared
        parameters ("mgda") is the mean of the per-process gradients (all-reduce); w.r.t. the shared
        representation ("mgda_ub") it is the per-process gradients of each process's samples, concatenated and
        divided by the world size (all-gather). The loss values used by the loss-based normalisations are
        averaged the same way. The solve then runs on identical inputs everywhere.
        """
        cfg = self.config
        names = list(losses)
        wrt = [p for p in self._shared_parameters() if p.requires_grad] if cfg.loss_weighting == "mgda" else [readout]
        local_grads = torch.stack(loss_gradients(losses, wrt))  # (n_losses, N)
        world = dist.get_world_size()
        if cfg.loss_weighting == "mgda":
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
        lam = min_norm_weights(list(grads), normalize=cfg.mgda_normalization, losses=list(loss_values / world))
        return {name: len(names) * float(lam[i]) for i, name in enumerate(names)}

    def _shared_parameters(self) -> list[torch.nn.Parameter]:
        """Parameters every loss depends on: the encoder and the DiT up to the readout layer (exact MGDA)."""
        head = self.action_head
        shared = [*self.vl_encoder.parameters(), *head.state_proj.parameters(), *head.action_in.parameters(),
                  head.action_position, *head.time_embed.parameters()]
        if head.future_tokens is not None:
            shared.append(head.future_tokens)
        for block in head.blocks[: head.readout_layer]:
            shared.extend(block.parameters())
        return shared

    def _object_losses(self, batch, images, future, future_activations, future_camera_tokens, language, language_mask):
        """L_obj over the current and future frames' objects, and the readout head's supervised loss."""
        cfg = self.config
        future_images, future_valid = future
        for key in (OBJECTS_PRESENT, OBJECTS_CLASS_ID, OBJECTS_POSE, *[box_key(camera_name(k)) for k in self.box_cameras]):
            if key not in batch or batch[key].ndim < 3 or batch[key].shape[1] < 2:
                raise ValueError(
                    f"awm_vla: object_alignment needs `{key}` for the current and the future frame, shape (B, 2, K, ...); "
                    f"got {tuple(batch[key].shape) if key in batch else 'nothing'}."
                )
        present = batch[OBJECTS_PRESENT] > 0.5  # (B, 2, K)
        # Annotations of absent slots are never read (zeroed: they may hold anything, NaN included).
        slot = present[..., None]
        class_id = torch.where(present, batch[OBJECTS_CLASS_ID], 0)  # (B, 2, K)
        pose = torch.where(slot, batch[OBJECTS_POSE], 0)  # (B, 2, K, 7)
        boxes = [torch.where(slot, batch[box_key(camera_name(k))], 0) for k in self.box_cameras]  # each (B, 2, K, 4)
        for key, values in ((OBJECTS_POSE, pose), *zip([box_key(camera_name(k)) for k in self.box_cameras], boxes, strict=True)):
            _require_finite(key, values, " (present objects)")
        valid = present.clone()
        valid[:, 1] &= future_valid[:, None]

        if cfg.object_target_source == "state":
            targets = self.object_embedding(pose, class_id)  # (B, 2, K, D)
        else:
            with torch.no_grad():
                _, current_camera_tokens = self.target_encoder(images, language, language_mask, return_camera_tokens=True)
            pooled_frames = []
            for frame, tokens in enumerate((current_camera_tokens, future_camera_tokens)):
                pooled, seen = self._pool_objects(tokens, [b[:, frame] for b in boxes])  # (B, K, D), (B, K)
                pooled_frames.append(pooled)
                valid[:, frame] &= seen
            pooled = self.object_centering(torch.stack(pooled_frames, dim=1).flatten(0, 1), valid.flatten(0, 1))  # (2B, K, D)
            # Unit pooled part plus identity vector, weighted as in the state embedding.
            targets = self.object_embedding.with_identity(F.normalize(pooled.unflatten(0, (-1, 2)), dim=-1), class_id)  # (B, 2, K, D)

        predicted_now, predicted_future = self.object_decoder(future_activations)  # (B, K, D) each
        predicted = torch.stack([predicted_now, predicted_future], dim=1)  # (B, 2, K, D)
        loss_obj, mean_cosine = masked_object_cosine(predicted.flatten(1, 2), targets.flatten(1, 2), valid.flatten(1, 2))

        if boxes:
            stacked = torch.stack(boxes, dim=3)  # (B, 2, K, C, 4)
            centers = torch.stack([(stacked[..., 0] + stacked[..., 2]) / 2, (stacked[..., 1] + stacked[..., 3]) / 2], dim=-1)
            visible = (stacked[..., 2] > stacked[..., 0]) & (stacked[..., 3] > stacked[..., 1])  # (B, 2, K, C)
        else:
            centers = pose.new_zeros((*pose.shape[:3], 0, 2))
            visible = torch.zeros(centers.shape[:-1], dtype=torch.bool, device=pose.device)
        # The readout learns to read both the targets and Psi's (detached) predictions of them, so that it is
        # calibrated on what it reads at inference; no gradient reaches Psi or the policy through it.
        unpadded = torch.stack([torch.ones_like(future_valid), future_valid], dim=1)[..., None].expand_as(present)  # (B, 2, K)
        loss_readout = sum(
            readout_loss(self.object_readout, embeddings.flatten(1, 2), pose.flatten(1, 2), class_id.flatten(1, 2),
                         centers.flatten(1, 2), visible.flatten(1, 2), valid.flatten(1, 2), present.flatten(1, 2),
                         unpadded.flatten(1, 2))
            for embeddings in (targets, predicted)
        ) / 2
        info = {"obj_cosine": mean_cosine.item(), "loss_readout": loss_readout.item(),
                "obj_valid_fraction": valid.float().mean().item()}
        if bool(valid.any()):
            info["obj_target_spread"] = target_spread(targets.flatten(0, 1), valid.flatten(0, 1))
        return loss_obj, loss_readout, info

    def _pool_objects(self, camera_tokens: Tensor, boxes: list[Tensor]) -> tuple[Tensor, Tensor]:
        """Average each object's tokens over the cameras whose box covers it. Returns (B, K, D), (B, K)."""
        encoder = self.target_encoder.cameras
        per_camera = camera_tokens.view(camera_tokens.shape[0], len(encoder.camera_keys), encoder.tokens_per_camera, -1)
        grid = encoder.grid_shape
        total, seen_count = 0.0, 0.0
        for key, box in zip(self.box_cameras, boxes, strict=True):
            pooled, seen = pool_tokens_in_boxes(per_camera[:, encoder.camera_keys.index(key)], grid, box)
            total = total + pooled * seen.unsqueeze(-1)
            seen_count = seen_count + seen.float()
        return total / torch.as_tensor(seen_count).clamp(min=1.0).unsqueeze(-1), torch.as_tensor(seen_count) > 0

    @classmethod
    def from_pretrained(cls, pretrained_name_or_path, *, config=None, **kwargs):
        """LeRobot's from_pretrained, after checking the checkpoint's config.json against this plugin version
        (unknown fields, fields of older versions); the weights then load strictly. See checkpoint_compat.py."""
        config_file = _checkpoint_config_file(pretrained_name_or_path, kwargs)
        if config_file is not None:
            check_config_file(config_file, cls.config_class)
        return super().from_pretrained(pretrained_name_or_path, config=config, **kwargs)

    def _save_pretrained(self, save_directory, state_dict=None) -> None:
        """LeRobot's save, plus a digest of the tensors in model.safetensors' metadata (checked on load)."""
        super()._save_pretrained(save_directory, state_dict=state_dict)
        model_file = save_directory / MODEL_FILE
        if model_file.is_file():  # a sharded save (huge FSDP state dicts) has no single file: no digest
            add_digest(model_file)

    @classmethod
    def _load_as_safetensor(cls, model, model_file: str, map_location: str, strict: bool):
        """Always strict: a truncated, corrupted, incomplete or mismatched file raises a CheckpointError
        (LeRobot's strict=False would leave the missing parts randomly initialised). See checkpoint_compat.py."""
        from lerobot.utils.device_utils import resolve_safetensors_device

        load_verified_state_dict(model, model_file, resolve_safetensors_device(map_location))
        return model

    def generate_model_card(self, *args, **kwargs):
        card = super().generate_model_card(*args, **kwargs)
        card.text = card.text + INSTALL_NOTE
        return card

    # --- batch handling ------------------------------------------------------------------------------

    def _current_and_future(self, batch: dict[str, Tensor], need_future: bool):
        """Split camera frames into the current one and the future one (alignment target only).

        Returns images {key: (B, 3, H, W)}, state (B, S) and, when `need_future`, ({key: future (B, 3, H, W)},
        valid (B,) bool) where valid is False for future frames past the episode end.
        """
        cfg = self.config
        for key in [*self.camera_keys, OBS_STATE]:
            if key not in batch:
                raise ValueError(f"awm_vla: the batch has no `{key}`; the policy was configured with inputs {sorted(cfg.input_features)}.")
        state = batch[OBS_STATE]
        expected_state = cfg.robot_state_feature.shape[0]
        if state.ndim == 3:
            state = state[:, 0]
        if state.ndim != 2 or state.shape[-1] != expected_state:
            raise ValueError(f"awm_vla: `{OBS_STATE}` has shape {tuple(batch[OBS_STATE].shape)}; expected (B, {expected_state}).")
        _require_finite(OBS_STATE, state)

        images, future_images = {}, {}
        future_valid = torch.ones(state.shape[0], dtype=torch.bool, device=state.device)
        for key in self.camera_keys:
            frames = batch[key]
            expected = tuple(cfg.image_features[key].shape)
            has_time = frames.ndim == 5
            if frames.ndim not in (4, 5) or tuple(frames.shape[-3:]) != expected or frames.shape[0] != state.shape[0]:
                raise ValueError(
                    f"awm_vla: camera `{key}` has shape {tuple(frames.shape)}; expected (B, {', '.join(map(str, expected))}) "
                    f"or, in training with alignment, (B, 2, {', '.join(map(str, expected))})."
                )
            images[key] = frames[:, 0] if has_time else frames
            _require_finite(key, images[key])
            if need_future:
                if not has_time or frames.shape[1] < 2:
                    raise ValueError(
                        f"awm_vla: global_alignment needs the frame future_offset={cfg.future_offset} steps ahead, but camera "
                        f"`{key}` has shape {tuple(frames.shape)} with no time axis. Train through lerobot-train (it requests "
                        f"observation_delta_indices={cfg.observation_delta_indices}) or set --policy.global_alignment=false."
                    )
                future_images[key] = frames[:, -1]
                pad_key = f"{key}_is_pad"
                if pad_key in batch:
                    future_valid = future_valid & ~batch[pad_key][:, -1].bool()
        if need_future:
            # A padded future frame is never read: zeroed, so whatever it holds (LeRobot repeats the episode's last
            # frame; other loaders may leave NaN) cannot reach the masked losses.
            keep = future_valid.view(-1, 1, 1, 1)
            for key, frames in future_images.items():
                future_images[key] = torch.where(keep, frames, torch.zeros((), dtype=frames.dtype, device=frames.device))
                _require_finite(key, future_images[key], " (future frame)")
        return images, state, ((future_images, future_valid) if need_future else None)

    def _instruction_tokens(self, batch: dict, batch_size: int) -> tuple[Tensor, Tensor]:
        if TASK not in batch:
            raise ValueError(f"awm_vla: the batch has no `{TASK}` (the language instruction, one string per sample).")
        tasks = batch[TASK]
        tasks = [tasks] if isinstance(tasks, str) else list(tasks)
        if len(tasks) != batch_size or not all(isinstance(t, str) for t in tasks):
            raise ValueError(f"awm_vla: `{TASK}` must be {batch_size} strings (one per sample); got {tasks!r:.200}.")
        if any(not t.strip() for t in tasks):
            # Allowed (e.g. video without instructions): the encoder's embedding of the empty text, one cache entry.
            if not getattr(self, "_warned_empty_instruction", False):
                logger.warning("awm_vla: empty `%s` (instruction); the policy is conditioned on the empty text.", TASK)
                self._warned_empty_instruction = True
            tasks = [t if t.strip() else "" for t in tasks]
        return self.instructions(tasks, self.action_head.action_position.device)

    def _action_valid(self, batch: dict, batch_size: int) -> Tensor:
        expected = (batch_size, self.config.chunk_size)
        device = self.action_head.action_position.device
        if ACTION_IS_PAD not in batch:
            return torch.ones(expected, dtype=torch.bool, device=device)
        pad = batch[ACTION_IS_PAD]
        if tuple(pad.shape) != expected:
            raise ValueError(f"awm_vla: `{ACTION_IS_PAD}` has shape {tuple(pad.shape)}; expected {expected} (B, chunk_size).")
        return ~pad.bool()

    def _check_actions(self, actions: Tensor, batch_size: int, valid: Tensor) -> Tensor:
        """Shape check; padded steps are zeroed (never read) and the others must be finite."""
        expected = (batch_size, self.config.chunk_size, self.config.action_feature.shape[0])
        if tuple(actions.shape) != expected:
            raise ValueError(f"awm_vla: `{ACTION}` has shape {tuple(actions.shape)}; expected {expected} (B, chunk_size, action_dim).")
        actions = torch.where(valid.unsqueeze(-1), actions, torch.zeros((), dtype=actions.dtype, device=actions.device))
        _require_finite(ACTION, actions, " (unpadded steps)")
        return actions


def _require_finite(key: str, values: Tensor, where: str = "") -> None:
    """NaN/inf inputs are refused: they would turn every loss (or the actions sent to a robot) into NaN."""
    if values.is_floating_point() and not bool(torch.isfinite(values).all()):
        samples = (~torch.isfinite(values)).flatten(1).any(dim=1).nonzero().flatten().tolist()
        raise ValueError(
            f"awm_vla: `{key}`{where} contains NaN or inf (batch samples {samples[:8]}); expected finite values. "
            "Check the sensor, the dataset or its normalisation statistics (a zero std gives inf)."
        )


def _checkpoint_config_file(name_or_path, kwargs: dict):
    """The checkpoint's config.json on disk (a local directory, or the hub's cached copy), or None if unavailable
    (LeRobot's loader then reports the missing file itself)."""
    import os

    if os.path.isdir(name_or_path):
        path = os.path.join(name_or_path, "config.json")
        return path if os.path.isfile(path) else None
    try:
        from huggingface_hub import hf_hub_download

        return hf_hub_download(
            repo_id=str(name_or_path), filename="config.json", revision=kwargs.get("revision"),
            cache_dir=kwargs.get("cache_dir"), token=kwargs.get("token"),
            local_files_only=kwargs.get("local_files_only", False),
        )
    except Exception:  # noqa: BLE001  (offline, unknown repo, ...: the regular loader raises the real error)
        return None

