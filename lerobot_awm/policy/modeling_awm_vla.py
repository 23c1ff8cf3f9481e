"""AWM-VLA policy: flow-matching DiT with future tokens aligned to an EMA target's view of the future.

The LeRobot side (action queue, save/load, rationales) over `AWMVLAModel` (model.py), which computes the loss
and samples actions.
"""

from __future__ import annotations

from collections import deque

import torch
from lerobot.policies.pretrained import PreTrainedPolicy
from torch import Tensor

from lerobot_awm.policy.checkpoints import add_digest, checkpoint_config_file, load_verified_state_dict
from lerobot_awm.policy.components.rationale import RationaleLog, decode_rationales
from lerobot_awm.policy.config_schema import check_config_file
from lerobot_awm.policy.configuration_awm_vla import AWMVLAConfig, camera_name
from lerobot_awm.policy.inputs import read_observation
from lerobot_awm.policy.model import AWMVLAModel, WorldModelProbe
from lerobot_awm.policy.model_card import INSTALL_NOTE, training_evaluation_section

MODEL_FILE = "model.safetensors"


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
        self.model = AWMVLAModel(config)
        if config.vision_backbone == "efficientnet_lite0":  # frozen weights: a wrap unit of their own
            self._no_split_modules = [*type(self)._no_split_modules, "FrozenEfficientNetTrunk"]
        self._last_future_activations: Tensor | None = None
        self._last_rationale: list[dict] | None = None
        self._rationale_log = RationaleLog(config.rationale_dir) if config.rationale_dir else None
        self.reset()

    # --- training ------------------------------------------------------------------------------------

    def get_optim_params(self) -> list[torch.nn.Parameter]:
        return [p for p in self.parameters() if p.requires_grad]

    def forward(self, batch: dict[str, Tensor]) -> tuple[Tensor, dict[str, float]]:
        """Training loss: flow matching plus the alignment losses, combined by `loss_weighting`."""
        return self.model.compute_loss(batch)

    def update(self) -> None:
        """Called by lerobot-train after every optimizer step: move the EMA target towards the encoder."""
        self.model.update_averages()

    # --- inference -----------------------------------------------------------------------------------

    def reset(self) -> None:
        self._action_queue: deque[Tensor] = deque(maxlen=self.config.n_action_steps)
        if self._rationale_log is not None:
            self._rationale_log.new_episode()

    @property
    def needs_new_chunk(self) -> bool:
        """True when the next `select_action` predicts a new chunk (and so a new rationale)."""
        return len(self._action_queue) == 0

    @torch.no_grad()
    def select_action(self, batch: dict[str, Tensor], **kwargs) -> Tensor:
        self.eval()
        if self.needs_new_chunk:
            chunk = self.predict_action_chunk(batch, **kwargs)  # (B, T, A)
            self._action_queue.extend(chunk[:, : self.config.n_action_steps].transpose(0, 1))
        return self._action_queue.popleft()

    @torch.no_grad()
    def predict_action_chunk(
        self,
        batch: dict[str, Tensor],
        noise: Tensor | None = None,
        future_token_offset: Tensor | None = None,
        **kwargs,
    ) -> Tensor:
        """Sample an action chunk (B, chunk_size, action_dim) with `num_inference_steps` Euler steps.

        Reads only the current frame: a time axis, if present, is cut to its first entry, and the target
        encoder never runs. `future_token_offset` (1 or B, M, D) is added to the future-token activations
        at the alignment layer (an intervention on the world model's prediction: what the actions owe to it).
        """
        self.eval()
        observation = read_observation(batch, self.config, need_future=False)
        sample = self.model.sample_actions(observation, noise, future_token_offset)
        self._last_future_activations = sample.future_activations
        self._last_rationale = None
        if self.explains and self._rationale_log is not None:
            self._rationale_log.append(self.last_rationale)
        return sample.actions

    @torch.no_grad()
    def probe_world_model(self, batch: dict[str, Tensor]) -> WorldModelProbe:
        """Predictions of the world model for a batch with future frames, next to their alignment targets."""
        self.eval()
        return self.model.probe(batch)

    @torch.no_grad()
    def refit_readout(self, batches) -> int:
        """Fit the object readout afresh to `batches` (preprocessed, with future frames and object
        annotations), on Psi's predictions as at inference; nothing else changes. For checkpoints whose
        readout is empty (saved before the readout was fit in training) or to refit one on other data.
        Returns the number of batches read."""
        if not self.config.object_alignment:
            raise ValueError("refit_readout: this policy has no object alignment, hence no object readout.")
        self.eval()
        self.model.object_alignment.readout.reset()
        count = 0
        for batch in batches:
            self.model.fit_readout(batch)
            count += 1
        return count

    # --- rationales ----------------------------------------------------------------------------------

    @property
    def explains(self) -> bool:
        """Rationales need the object decoder, which object alignment trains."""
        return bool(self.config.object_alignment)

    @property
    def last_future_activations(self) -> Tensor | None:
        """Future-token activations (B, M, D) at the alignment layer, last Euler step of the last chunk."""
        return self._last_future_activations

    @property
    def last_rationale(self) -> list[dict] | None:
        """One rationale per batch element for the last predicted chunk (None before any, or when off).

        Decoded on first access (Psi, the readout head, then words), so that `select_action` only keeps the
        future-token activations of its last Euler step: rationales nobody reads cost nothing.
        """
        if self._last_rationale is None and self.explains and self._last_future_activations is not None:
            now, future = self.decode_objects(self._last_future_activations)
            cameras = [camera_name(key) for key in self.config.box_camera_keys()]
            self._last_rationale = decode_rationales(now, future, cameras)
        return self._last_rationale

    def decode_objects(self, future_activations: Tensor) -> tuple[dict[str, Tensor], dict[str, Tensor]]:
        """Psi and the readout head: (B, M, D) -> readouts of the current and the future frame's K objects."""
        return self.model.object_alignment.decode(future_activations)

    def predicted_motion(self, future_activations: Tensor) -> Tensor:
        """Each object's displacement from now to H ahead as the rationale reads it (B, K, 3), from the
        future-token activations (B, M, D) of any chunk: what the swap test of faithfulness.py compares."""
        positions = self.model.object_alignment.positions(future_activations)  # (B, 2, K, 3)
        return positions[:, 1] - positions[:, 0]

    # --- checkpoints ---------------------------------------------------------------------------------

    @classmethod
    def from_pretrained(cls, pretrained_name_or_path, *, config=None, **kwargs):
        """LeRobot's from_pretrained, after checking that the checkpoint's config.json has this plugin's
        schema (config_schema.py); the weights then load strictly (checkpoints.py)."""
        config_file = checkpoint_config_file(pretrained_name_or_path, kwargs)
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
        (LeRobot's strict=False would leave the missing parts randomly initialised). See
        checkpoints.py."""
        from lerobot.utils.device_utils import resolve_safetensors_device

        load_verified_state_dict(model, model_file, resolve_safetensors_device(map_location))
        return model

    def generate_model_card(self, *args, cfg=None, **kwargs):
        card = super().generate_model_card(*args, cfg=cfg, **kwargs)
        card.text = card.text + INSTALL_NOTE + training_evaluation_section(cfg)
        return card
