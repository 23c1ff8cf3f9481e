"""AWM-VLA policy: flow-matching DiT with future tokens aligned to an EMA target's view of the future."""

from __future__ import annotations

import copy
from collections import deque

import torch
import torch.nn.functional as F  # noqa: N812
from torch import Tensor

from lerobot.policies.common.flow_matching import euler_integrate, sample_noise, sample_time_beta
from lerobot.policies.pretrained import PreTrainedPolicy
from lerobot.utils.constants import ACTION, OBS_STATE

from .alignment import FutureProjector, ema_update, masked_cosine_alignment, pool_targets
from .configuration_awm_vla import AWMVLAConfig
from .dit import FlowMatchingDiT
from .language import InstructionEmbedder
from .vision import MultiCameraEncoder
from .vl_encoder import VisionLanguageEncoder

TASK = "task"
ACTION_IS_PAD = f"{ACTION}_is_pad"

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
            # EMA target g: starts as a copy of the online encoder, never receives gradients.
            self.target_encoder = copy.deepcopy(self.vl_encoder).requires_grad_(False)
        self.reset()

    # --- LeRobot API ---------------------------------------------------------------------------------

    def get_optim_params(self) -> list[torch.nn.Parameter]:
        return [p for p in self.parameters() if p.requires_grad]

    def reset(self) -> None:
        self._action_queue: deque[Tensor] = deque(maxlen=self.config.n_action_steps)

    def update(self) -> None:
        """Called by lerobot-train after every optimizer step: move the EMA target towards the encoder."""
        if self.config.global_alignment:
            ema_update(self.target_encoder, self.vl_encoder, self.config.ema_decay)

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

        def velocity(x_t: Tensor, time: Tensor) -> Tensor:
            return self.action_head(state, x_t, time, context)[0]

        return euler_integrate(velocity, noise.to(state.device), self.config.num_inference_steps)

    def forward(self, batch: dict[str, Tensor]) -> tuple[Tensor, dict[str, float]]:
        """Training loss: flow matching on the action chunk plus the weighted global alignment loss."""
        cfg = self.config
        if ACTION not in batch:
            raise ValueError(f"awm_vla.forward: the batch has no `{ACTION}`; expected (B, {cfg.chunk_size}, action_dim).")
        images, state, future = self._current_and_future(batch, need_future=cfg.uses_future_frames)
        language, language_mask = self._instruction_tokens(batch, state.shape[0])
        context = self.vl_encoder(images, language, language_mask)  # (B, Q, D)

        actions = self._check_actions(batch[ACTION], state.shape[0])  # (B, chunk, A)
        noise = sample_noise(actions.shape, actions.device)
        time = sample_time_beta(
            actions.shape[0], actions.device, alpha=cfg.time_sampling_alpha, beta=cfg.time_sampling_beta,
            scale=cfg.time_sampling_scale, offset=cfg.time_sampling_offset,
        )  # (B,)
        t = time[:, None, None]
        noisy_actions = t * noise + (1.0 - t) * actions
        velocity, readout = self.action_head(state, noisy_actions, time, context)

        action_valid = ~batch[ACTION_IS_PAD] if ACTION_IS_PAD in batch else torch.ones(actions.shape[:2], dtype=torch.bool, device=actions.device)
        squared_error = F.mse_loss(velocity, noise - actions, reduction="none")  # (B, chunk, A)
        weight = action_valid.unsqueeze(-1).to(squared_error.dtype).expand_as(squared_error)
        loss_fm = (squared_error * weight).sum() / weight.sum().clamp(min=1.0)
        loss = loss_fm
        info = {"loss_fm": loss_fm.item()}

        if cfg.global_alignment:
            future_images, future_valid = future
            with torch.no_grad():
                target = self.target_encoder(future_images, language, language_mask)  # (B, Q, D)
            predicted = self.future_projector(readout[:, self.action_head.future_slice])  # (B, M, D)
            loss_align, mean_cosine = masked_cosine_alignment(predicted, pool_targets(target, cfg.num_future_tokens), future_valid)
            loss = loss + cfg.global_alignment_weight * loss_align
            info.update(loss_align=loss_align.item(), align_cosine=mean_cosine.item(),
                        align_valid_fraction=future_valid.float().mean().item())
        return loss, info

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
        return images, state, ((future_images, future_valid) if need_future else None)

    def _instruction_tokens(self, batch: dict, batch_size: int) -> tuple[Tensor, Tensor]:
        if TASK not in batch:
            raise ValueError(f"awm_vla: the batch has no `{TASK}` (the language instruction, one string per sample).")
        tasks = batch[TASK]
        tasks = [tasks] if isinstance(tasks, str) else list(tasks)
        if len(tasks) != batch_size or not all(isinstance(t, str) for t in tasks):
            raise ValueError(f"awm_vla: `{TASK}` must be {batch_size} strings (one per sample); got {tasks!r:.200}.")
        return self.instructions(tasks, self.action_head.action_position.device)

    def _check_actions(self, actions: Tensor, batch_size: int) -> Tensor:
        expected = (batch_size, self.config.chunk_size, self.config.action_feature.shape[0])
        if tuple(actions.shape) != expected:
            raise ValueError(f"awm_vla: `{ACTION}` has shape {tuple(actions.shape)}; expected {expected} (B, chunk_size, action_dim).")
        return actions
