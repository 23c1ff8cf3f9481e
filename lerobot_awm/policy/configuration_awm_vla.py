"""Configuration of the AWM-VLA policy (`--policy.type=awm_vla`)."""

from __future__ import annotations

from dataclasses import dataclass, field

from lerobot.configs.policies import PreTrainedConfig
from lerobot.configs.types import FeatureType, NormalizationMode
from lerobot.optim.optimizers import AdamWConfig
from lerobot.optim.schedulers import CosineDecayWithWarmupSchedulerConfig
from lerobot.utils.constants import ACTION, OBS_STATE

from lerobot_awm.policy.components.efficientnet import TRUNK_CHANNELS
from lerobot_awm.policy.config_schema import SCHEMA_VERSION, check_schema
from lerobot_awm.policy.loss_weighting import LOSS_WEIGHTINGS
from lerobot_awm.policy.objects import OBJECTS_CLASS_ID, OBJECTS_POSE, OBJECTS_PRESENT, box_key, is_object_key
from lerobot_awm.utils.config_errors import logs_config_errors

VISION_BACKBONES = ("cnn", "efficientnet_lite0", "pretrained")
OBJECT_TARGET_SOURCES = ("state", "pixels")
ACTION_CONTEXTS = ("observation", "future_tokens")
MGDA_NORMALIZATIONS = ("none", "l2", "loss", "loss+")
OPTIMIZER_BETAS = (0.95, 0.999)  # AdamW's, as multi_task_dit's preset
OPTIMIZER_EPS = 1e-8
OPTIMIZER_GRAD_CLIP_NORM = 1.0  # gradient-norm clip applied by lerobot-train
SCHEDULER_DECAY_LR = 3e-6  # learning rate at the end of the cosine decay


@PreTrainedConfig.register_subclass("awm_vla")
@dataclass
class AWMVLAConfig(PreTrainedConfig):
    """AWM-VLA: a flow-matching DiT action head whose future tokens are aligned, at a middle layer, with an
    target encoder g's embedding of the observation `future_offset` frames ahead (global alignment) and,
    through a small decoder, with per-object embeddings of that future (object alignment).

    Defaults follow the paper and FLARE (M=32 future tokens, chunk 16, 8 executed steps, alignment after
    block 6 of 8, 4 Euler steps, EMA 0.995, weight 0.2) at a width sized for a 2-core CPU; `configs/gpu.json`
    is a larger preset. Each field is documented by its comment, which `lerobot-train --help` shows.
    """

    chunk_size: int = 16  # Actions predicted per flow-matching sample
    n_action_steps: int = 8  # Actions executed from each chunk before predicting again
    normalization_mapping: dict[str, NormalizationMode] = field(
        default_factory=lambda: {
            "VISUAL": NormalizationMode.IDENTITY,
            "STATE": NormalizationMode.MEAN_STD,
            "ACTION": NormalizationMode.MIN_MAX,
        }
    )  # Normalization per feature type (object annotations are never normalized)

    # Vision and language
    image_resize_shape: tuple[int, int] | None = None  # (H, W) the model resizes images to; None keeps them
    vision_backbone: str = "cnn"  # "cnn" (from scratch), "efficientnet_lite0" (ImageNet, frozen; bundled) or
    # "pretrained" (a transformers vision model)
    pretrained_vision_model: str | None = None  # Hub id or local path used when vision_backbone="pretrained"
    cnn_channels: tuple[int, ...] = (32, 64, 128)  # CNN stage widths; stage 1 is a stride-4 patchify conv
    language_model_path: str | None = None  # Frozen sentence encoder; None = the bundled all-MiniLM-L6-v2
    instruction_paraphrases: str | None = None  # JSON {task string: [paraphrases]}: in training half the
    # samples get one of their instruction's paraphrases instead (None: no augmentation)
    instruction_film: bool = False  # Scale and shift the camera tokens by the instruction (FiLM of a learned
    # query's attention over its words) before the fuser, so that the words can select what the eyes report
    instruction_film_layers: int = 0  # Trainable self-attention layers over the frozen instruction tokens
    # before FiLM's pooling reads them, so that a negated colour ("not the green one") counts against its goal
    instruction_contrast_weight: float = 0.0  # Weight of L_words, a supervised contrast that pulls the FiLM
    # pooling's vectors of one goal's phrasings together and pushes other goals' apart (goals: the task
    # strings sharing paraphrases); needs instruction_film and instruction_paraphrases; 0 = off

    # Transformers
    hidden_dim: int = 128  # Width of the fuser, Q-former and DiT
    num_heads: int = 4  # Attention heads per layer
    mlp_ratio: float = 4.0  # MLP hidden width as a multiple of hidden_dim
    fuser_layers: int = 1  # Self-attention layers fusing vision and language tokens
    qformer_layers: int = 1  # Q-former layers compressing the fused tokens into num_vl_queries tokens
    num_vl_queries: int = 32  # Q-former queries, i.e. the vision-language tokens the DiT cross-attends to
    dit_layers: int = 8  # DiT blocks (even: cross-attention to the VL tokens, odd: self-attention)
    num_future_tokens: int = 32  # Future tokens M in the DiT sequence; 0 = none (policy-only models only)
    alignment_layer: int = 6  # Future-token activations are aligned and read after this many DiT blocks
    action_context: str = "observation"  # "observation" (actions read the VL tokens) or "future_tokens" (only
    # the future tokens: faithful rationales for some success, see docs/method.md)
    dropout: float = 0.0  # Dropout in attention and MLP layers
    num_inference_steps: int = 4  # Euler steps from noise to actions at inference

    # World model
    global_alignment: bool = True  # Align the future tokens with the target g's camera tokens H frames on (g:
    # the frozen trunk with vision_backbone="efficientnet_lite0", else an EMA copy of the encoder)
    future_offset: int = 16  # H: how many frames ahead the alignment targets are taken
    object_alignment: bool | None = None  # Object alignment; None = on iff the dataset has object annotations
    object_target_source: str = "state"  # Object targets: "state" (pose + class) or "pixels" (g's box tokens)
    loss_weighting: str = "mgda_ub"  # "fixed" (the weights below), "mgda" (exact) or "mgda_ub" (shared repr.)
    mgda_normalization: str = "l2"  # MGDA gradient normalisation: "none" (exact guarantee), "l2", "loss(+)"
    global_alignment_weight: float = 0.2  # Weight of the global alignment loss when loss_weighting="fixed"
    object_alignment_weight: float = 0.2  # Weight of the object alignment loss when loss_weighting="fixed"
    ema_decay: float = 0.995  # EMA rate of the target (target <- decay * target + ...); 1.0 = frozen. Unused
    # with a frozen trunk, which is its own target
    rationale_dir: str | None = None  # Write each episode's rationales here as JSON (e.g. in an eval run)

    # Optimizer and scheduler presets
    optimizer_lr: float = 3e-4  # Peak AdamW learning rate
    optimizer_weight_decay: float = 1e-5  # AdamW weight decay
    scheduler_warmup_steps: int = 200  # Linear warm-up steps of the cosine schedule
    scheduler_decay_steps: int = 30_000  # Cosine decay steps (LeRobot scales them down for shorter runs)

    schema_version: int = SCHEMA_VERSION  # Config schema the checkpoint was written with; set by the plugin

    @logs_config_errors
    def __post_init__(self):
        super().__post_init__()
        check_schema(self)
        self._validate_values()

    def _validate_values(self) -> None:
        def require(condition: bool, field_name: str, expected: str) -> None:
            if not condition:
                raise ValueError(
                    f"awm_vla config: `{field_name}` = {getattr(self, field_name)!r}; expected {expected}."
                )

        require(self.n_obs_steps == 1, "n_obs_steps", "1 (the policy conditions on the current frame only)")
        require(self.chunk_size >= 1, "chunk_size", "a positive integer")
        require(
            1 <= self.n_action_steps <= self.chunk_size,
            "n_action_steps",
            f"in [1, chunk_size={self.chunk_size}]",
        )
        require(self.vision_backbone in VISION_BACKBONES, "vision_backbone", f"one of {VISION_BACKBONES}")
        require(self.instruction_contrast_weight >= 0, "instruction_contrast_weight", "non-negative")
        require(
            self.instruction_film_layers == 0 or (self.instruction_film and self.instruction_film_layers > 0),
            "instruction_film_layers",
            "0, or a positive count with instruction_film=true (the layers feed FiLM's pooling)",
        )
        require(
            self.instruction_contrast_weight == 0
            or (self.instruction_film and bool(self.instruction_paraphrases)),
            "instruction_contrast_weight",
            "0 unless instruction_film=true and instruction_paraphrases is set (it shapes FiLM's pooling, "
            "and the paraphrase table says which instructions name the same goal)",
        )
        require(
            self.vision_backbone != "pretrained" or bool(self.pretrained_vision_model),
            "pretrained_vision_model",
            'a hub id or local path when vision_backbone="pretrained"',
        )
        require(
            len(self.cnn_channels) >= 1 and all(c > 0 for c in self.cnn_channels),
            "cnn_channels",
            "positive widths",
        )
        require(
            self.image_resize_shape is None
            or (len(self.image_resize_shape) == 2 and all(s >= 16 for s in self.image_resize_shape)),
            "image_resize_shape",
            "None or (height, width) of at least 16 px each",
        )
        require(self.hidden_dim > 0, "hidden_dim", "a positive integer")
        require(
            self.num_heads > 0 and self.hidden_dim % self.num_heads == 0,
            "num_heads",
            f"a divisor of hidden_dim={self.hidden_dim}",
        )
        require(self.mlp_ratio > 0, "mlp_ratio", "positive")
        require(self.fuser_layers >= 0, "fuser_layers", "a non-negative integer")
        require(self.qformer_layers >= 1, "qformer_layers", "a positive integer")
        require(self.num_vl_queries >= 1, "num_vl_queries", "a positive integer")
        require(
            self.dit_layers >= 2,
            "dit_layers",
            "at least 2 (one cross-attention and one self-attention block)",
        )
        require(
            self.num_future_tokens >= (1 if self.uses_future_frames else 0),
            "num_future_tokens",
            "a positive integer with alignment on (0, no future tokens, is allowed for a policy-only model)",
        )
        require(
            1 <= self.alignment_layer <= self.dit_layers,
            "alignment_layer",
            f"in [1, dit_layers={self.dit_layers}]",
        )
        require(
            self.action_context in ACTION_CONTEXTS, "action_context", f"one of {ACTION_CONTEXTS}"
        )
        require(
            self.action_context == "observation"
            or (self.num_future_tokens >= 1 and self.alignment_layer < self.dit_layers),
            "action_context",
            f'"observation" unless num_future_tokens >= 1 and blocks follow alignment_layer='
            f"{self.alignment_layer} among dit_layers={self.dit_layers} (the others compute the actions "
            "there, from the future tokens)",
        )
        require(
            self.action_context != "future_tokens" or self.cross_attention_after_alignment_layer,
            "action_context",
            '"observation" unless a cross-attention block (an even one, from 0) '
            f"follows alignment_layer={self.alignment_layer} among dit_layers={self.dit_layers} "
            '("future_tokens" reads the future tokens only by cross-attention)',
        )
        require(0.0 <= self.dropout < 1.0, "dropout", "in [0, 1)")
        require(self.num_inference_steps >= 1, "num_inference_steps", "a positive integer")
        require(self.future_offset >= 1, "future_offset", "a positive number of frames")
        require(self.loss_weighting in LOSS_WEIGHTINGS, "loss_weighting", f"one of {LOSS_WEIGHTINGS}")
        require(
            self.object_target_source in OBJECT_TARGET_SOURCES,
            "object_target_source",
            f"one of {OBJECT_TARGET_SOURCES}",
        )
        require(
            self.mgda_normalization in MGDA_NORMALIZATIONS,
            "mgda_normalization",
            f"one of {MGDA_NORMALIZATIONS}",
        )
        require(self.global_alignment_weight >= 0, "global_alignment_weight", "non-negative")
        require(self.object_alignment_weight >= 0, "object_alignment_weight", "non-negative")
        require(0.0 <= self.ema_decay <= 1.0, "ema_decay", "in [0, 1]")

    # --- LeRobot hooks -------------------------------------------------------------------------------

    def get_optimizer_preset(self) -> AdamWConfig:
        return AdamWConfig(
            lr=self.optimizer_lr,
            betas=OPTIMIZER_BETAS,
            eps=OPTIMIZER_EPS,
            weight_decay=self.optimizer_weight_decay,
            grad_clip_norm=OPTIMIZER_GRAD_CLIP_NORM,
        )

    def get_scheduler_preset(self) -> CosineDecayWithWarmupSchedulerConfig:
        return CosineDecayWithWarmupSchedulerConfig(
            peak_lr=self.optimizer_lr,
            decay_lr=SCHEDULER_DECAY_LR,
            num_warmup_steps=self.scheduler_warmup_steps,
            num_decay_steps=self.scheduler_decay_steps,
        )

    @property
    def cross_attention_after_alignment_layer(self) -> bool:
        """Whether a DiT block after `alignment_layer` cross-attends (even blocks, counting from 0, do)."""
        return any(block % 2 == 0 for block in range(self.alignment_layer, self.dit_layers))

    @property
    def uses_future_frames(self) -> bool:
        # object_alignment=None may still turn on once the dataset's features are known.
        return self.global_alignment or self.object_alignment is not False

    @property
    def uses_alignment_target(self) -> bool:
        """A target encoder g runs in training: for global alignment and for object targets from pixels."""
        return self.global_alignment or bool(self.object_alignment and self.object_target_source == "pixels")

    @property
    def target_is_frozen_trunk(self) -> bool:
        """g is the frozen pretrained trunk itself (the paper's pretrained target); otherwise an EMA copy of
        the vision-language encoder."""
        return self.vision_backbone == "efficientnet_lite0"

    @property
    def uses_ema_target(self) -> bool:
        return self.uses_alignment_target and not self.target_is_frozen_trunk

    @property
    def alignment_target_dim(self) -> int:
        """Width of g's tokens: the trunk's channels, or the model width for the EMA target."""
        return TRUNK_CHANNELS if self.target_is_frozen_trunk else self.hidden_dim

    @property
    def num_objects(self) -> int:
        present = self.input_features.get(OBJECTS_PRESENT)
        return present.shape[0] if present is not None else 0

    def box_camera_keys(self) -> list[str]:
        """Camera keys that have per-object boxes, in image_features order."""
        return [key for key in self.image_features if box_key(camera_name(key)) in self.input_features]

    @property
    def observation_delta_indices(self) -> list[int] | None:
        # The future frame is requested only when an alignment loss needs it; inference never reads it.
        return [0, self.future_offset] if self.uses_future_frames else None

    @property
    def action_delta_indices(self) -> list[int]:
        return list(range(self.chunk_size))

    @property
    def reward_delta_indices(self) -> None:
        return None

    @property
    def object_features(self) -> dict:
        """Per-object annotations (alignment targets only, never policy inputs)."""
        return {k: ft for k, ft in self.input_features.items() if is_object_key(k)}

    def validate_features(self) -> None:
        """Check the dataset/env features against what the policy reads: >=1 camera, state, action."""
        if not self.image_features:
            raise ValueError(
                "awm_vla needs at least one camera: no VISUAL feature (`observation.image` or "
                f"`observation.images.<name>`) among input_features {sorted(self.input_features)}."
            )
        for key, ft in self.image_features.items():
            if len(ft.shape) != 3 or ft.shape[0] != 3:
                raise ValueError(
                    f"awm_vla: image feature `{key}` has shape {ft.shape}; expected (3, H, W) RGB."
                )
        if self.robot_state_feature is None:
            raise ValueError(
                f"awm_vla needs proprioceptive state: `{OBS_STATE}` is missing from input_features "
                f"{sorted(self.input_features)}."
            )
        if self.action_feature is None or len(self.action_feature.shape) != 1:
            raise ValueError(f"awm_vla needs a 1-d `{ACTION}` output feature; got {self.output_features}.")
        for key, ft in self.input_features.items():
            if ft.type is FeatureType.VISUAL and key not in self.image_features:
                raise ValueError(f"awm_vla: unsupported visual feature `{key}`.")
        has_objects = all(k in self.input_features for k in (OBJECTS_PRESENT, OBJECTS_CLASS_ID, OBJECTS_POSE))
        if self.object_alignment is None:
            self.object_alignment = has_objects
        if self.object_alignment and not has_objects:
            raise ValueError(
                f"awm_vla: object_alignment=True needs per-object annotations {OBJECTS_PRESENT}, "
                f"{OBJECTS_CLASS_ID} and {OBJECTS_POSE} in the dataset (see lerobot_awm/policy/objects.py); "
                f"found {sorted(self.object_features)}."
            )
        if self.object_alignment and self.object_target_source == "pixels":
            if self.vision_backbone == "pretrained":
                raise ValueError(
                    'awm_vla: object_target_source="pixels" pools token grids; it needs vision_backbone='
                    '"cnn" or "efficientnet_lite0".'
                )
            if not self.box_camera_keys():
                raise ValueError(
                    'awm_vla: object_target_source="pixels" needs per-object boxes '
                    f'`{box_key("<camera>")}` for at '
                    f"least one camera; found {sorted(self.object_features)}."
                )



def camera_name(image_key: str) -> str:
    """`observation.images.front` -> `front`; `observation.image` -> `image`."""
    return image_key.rsplit(".", 1)[-1]
