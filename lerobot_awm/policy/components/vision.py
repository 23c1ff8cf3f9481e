"""Image encoders: each camera image becomes a grid of tokens of width hidden_dim."""

from __future__ import annotations

from typing import NamedTuple

import torch
import torch.nn.functional as F  # noqa: N812
from lerobot.policies.diffusion.modeling_diffusion import SpatialSoftmax
from torch import Tensor, nn

LAYERS_PER_STAGE = 3  # every ConvTokenizer stage is conv, GroupNorm, GELU


class TokenLayout(NamedTuple):
    """How `MultiCameraEncoder` lays out its output: cameras in order, each a row-major token grid."""

    camera_keys: list[str]
    per_camera: int  # tokens per camera
    grid: tuple[int, int] | None  # (h, w) of one camera's tokens (CNN backbone only)


class SpatialKeypoints(nn.Module):
    """Spatial softmax (LeRobot's port of robomimic's, as Diffusion Policy uses it): each of K heatmaps over a
    feature map becomes its expected (x, y) in [-1, 1], then one token.

    Why: a 6 x 6 token grid places an object only to within a cell (~16 px at 96 px), while the expected
    position under a softmax is continuous, which is the precision a press or a grasp needs from little data.
    """

    def __init__(self, feature_shape: tuple[int, int, int], num_keypoints: int, out_dim: int):
        super().__init__()
        self.softmax = SpatialSoftmax(feature_shape, num_kp=num_keypoints)  # (C, h, w) -> (K, 2)
        self.coordinates_proj = nn.Linear(2, out_dim)
        self.keypoint_embed = nn.Parameter(torch.randn(1, num_keypoints, out_dim) * 0.02)

    def forward(self, features: Tensor) -> Tensor:  # (N, C, h, w) -> (N, K, D)
        return self.coordinates_proj(self.softmax(features)) + self.keypoint_embed


class ResidualConvBlock(nn.Module):
    """x + norm(conv(GELU(norm(conv(x))))), at the same resolution and width.

    The second norm's scale starts at zero (ResNet's zero-gamma), so a CNN with blocks starts as the CNN
    without them and the blocks grow in only as far as the loss asks.
    """

    def __init__(self, channels: int):
        super().__init__()
        self.residual = nn.Sequential(
            nn.Conv2d(channels, channels, kernel_size=3, padding=1), nn.GroupNorm(1, channels), nn.GELU(),
            nn.Conv2d(channels, channels, kernel_size=3, padding=1), nn.GroupNorm(1, channels),
        )
        nn.init.zeros_(self.residual[-1].weight)

    def forward(self, x: Tensor) -> Tensor:  # (N, C, h, w) -> (N, C, h, w)
        return x + self.residual(x)


class ConvTokenizer(nn.Module):
    """Small CNN trained from scratch: a stride-4 patchify stem, then stride-2 conv stages, each stage
    optionally followed by `blocks_per_stage` residual blocks.

    Cheap on purpose: the EMA target runs it again on the future frame, so its cost is what global
    alignment adds to a training step. With `num_keypoints`, spatial-softmax keypoints read the input of the
    last stage (twice the grid's resolution) and come back as extra tokens.
    """

    def __init__(self, channels: tuple[int, ...], out_dim: int, num_keypoints: int = 0,
                 image_shape: tuple[int, int] | None = None, condition_dim: int = 0,
                 blocks_per_stage: int = 0):
        super().__init__()
        layers: list[nn.Module] = [
            nn.Conv2d(3, channels[0], kernel_size=4, stride=4), nn.GroupNorm(1, channels[0]), nn.GELU()
        ]
        for c_in, c_out in zip(channels[:-1], channels[1:], strict=True):
            layers += [
                nn.Conv2d(c_in, c_out, kernel_size=3, stride=2, padding=1), nn.GroupNorm(1, c_out), nn.GELU()
            ]
        self.body = nn.Sequential(*layers)
        # Empty Sequentials (the identity, no weights) without blocks, so such checkpoints load unchanged.
        self.stage_blocks = nn.ModuleList(
            nn.Sequential(*(ResidualConvBlock(c) for _ in range(blocks_per_stage))) for c in channels
        )
        self.proj = nn.Conv2d(channels[-1], out_dim, kernel_size=1)
        # One FiLM per stage, zero-initialised so that the conditioned CNN starts as the plain one.
        self.stage_film = None
        if condition_dim:
            self.stage_film = nn.ModuleList(nn.Linear(condition_dim, 2 * c) for c in channels)
            for film in self.stage_film:
                nn.init.zeros_(film.weight)
                nn.init.zeros_(film.bias)
        # Keypoints read the body after this many layers: the last stage's input (the stem's output when the
        # stem is the only stage).
        self.keypoint_depth = max(len(self.body) - LAYERS_PER_STAGE, LAYERS_PER_STAGE)
        self.keypoints = None
        if num_keypoints:
            with torch.no_grad():
                keypoint_input = self.body[: self.keypoint_depth](torch.zeros(1, 3, *image_shape))
            self.keypoints = SpatialKeypoints(tuple(keypoint_input.shape[1:]), num_keypoints, out_dim)

    @property
    def condition_dim(self) -> int:
        return self.stage_film[0].in_features if self.stage_film is not None else 0

    def forward(self, images: Tensor, condition: Tensor | None = None) -> tuple[Tensor, Tensor | None]:
        """images: (N, 3, H, W) in [0, 1]; condition: (N, condition_dim), what the stages' FiLM reads.

        Returns the grid tokens (N, h*w, D), row-major over the (h, w) grid, and the keypoint tokens
        (N, K, D) or None."""
        if (condition is None) != (self.stage_film is None):
            raise ValueError(
                f"ConvTokenizer: expected `condition` (N, {self.condition_dim}) exactly when built with "
                f"condition_dim > 0; got condition={'None' if condition is None else tuple(condition.shape)}"
            )
        hidden = self._run_body(images * 2.0 - 1.0, 0, self.keypoint_depth, condition)
        features = self._run_body(hidden, self.keypoint_depth, len(self.body), condition)  # (N, C, h, w)
        grid = self.proj(features).flatten(2).transpose(1, 2)  # (N, h*w, D)
        return grid, self.keypoints(hidden) if self.keypoints is not None else None

    def _run_body(self, x: Tensor, start: int, stop: int, condition: Tensor | None) -> Tensor:
        """Layers [start, stop) of the body; each stage's normalised features are scaled and shifted by its
        FiLM of the condition, and its output goes through its residual blocks (every stage is conv, norm,
        GELU)."""
        for index in range(start, stop):
            x = self.body[index](x)
            stage = index // LAYERS_PER_STAGE
            if self.stage_film is not None and isinstance(self.body[index], nn.GroupNorm):
                scale, shift = self.stage_film[stage](condition).chunk(2, dim=-1)  # (N, C) each
                x = x * (1.0 + scale[:, :, None, None]) + shift[:, :, None, None]
            if index % LAYERS_PER_STAGE == LAYERS_PER_STAGE - 1:  # the stage's last layer
                x = self.stage_blocks[stage](x)
        return x

    def grid_shape(self, image_shape: tuple[int, int]) -> tuple[int, int]:
        with torch.no_grad():
            return tuple(self.body(torch.zeros(1, 3, *image_shape)).shape[-2:])


class PretrainedTokenizer(nn.Module):
    """A transformers vision model (ViT, DINOv2, SigLIP vision tower, ...) loaded by name or path.

    Its patch tokens (`last_hidden_state`) are projected to hidden_dim. Pixels are normalised with the
    model's image mean/std when its image processor config provides them, else ImageNet statistics.
    """

    def __init__(self, name_or_path: str, out_dim: int):
        super().__init__()
        from transformers import AutoConfig, AutoModel

        model_config = AutoConfig.from_pretrained(name_or_path)
        model_config = getattr(model_config, "vision_config", model_config)
        self.model = AutoModel.from_pretrained(name_or_path, config=model_config)
        self.proj = nn.Linear(model_config.hidden_size, out_dim)
        mean, std = _image_statistics(name_or_path)
        self.register_buffer("pixel_mean", torch.tensor(mean).view(1, 3, 1, 1), persistent=False)
        self.register_buffer("pixel_std", torch.tensor(std).view(1, 3, 1, 1), persistent=False)
        self.image_size = getattr(model_config, "image_size", None)

    def forward(self, images: Tensor, condition: Tensor | None = None) -> tuple[Tensor, None]:
        """images: (N, 3, H, W) in [0, 1]. A pretrained model takes no FiLM `condition` (config refuses
        it)."""
        if condition is not None:
            raise ValueError(
                'PretrainedTokenizer: got a FiLM condition; vision_instruction_conditioning needs '
                'vision_backbone="cnn".'
            )
        if self.image_size is not None and images.shape[-1] != self.image_size:
            images = F.interpolate(
                images, size=(self.image_size, self.image_size), mode="bilinear", align_corners=False
            )
        hidden = self.model(
            pixel_values=(images - self.pixel_mean) / self.pixel_std
        ).last_hidden_state  # (N, T, C)
        return self.proj(hidden), None  # (N, T, D); no keypoints


def _image_statistics(name_or_path: str) -> tuple[list[float], list[float]]:
    try:
        from transformers import AutoImageProcessor

        processor = AutoImageProcessor.from_pretrained(name_or_path)
        return list(processor.image_mean), list(processor.image_std)
    except (OSError, ValueError, AttributeError, TypeError):
        return [0.485, 0.456, 0.406], [0.229, 0.224, 0.225]


class CameraTokens(NamedTuple):
    grid: Tensor  # (B, C*T, D) every camera's token grid, in `TokenLayout` order
    keypoints: Tensor | None  # (B, C*K, D) spatial-softmax keypoint tokens, or None


class MultiCameraEncoder(nn.Module):
    """Shared tokenizer over all cameras plus a learned embedding per camera and per token position."""

    def __init__(self, *, camera_keys: list[str], image_shape: tuple[int, int], backbone: str,
                 pretrained_name: str | None, cnn_channels: tuple[int, ...], out_dim: int,
                 num_keypoints: int = 0, condition_dim: int = 0, cnn_stage_blocks: int = 0):
        super().__init__()
        self.camera_keys = list(camera_keys)
        self.image_shape = tuple(image_shape)  # (H, W) the tokenizer sees
        self.condition_dim = condition_dim
        if backbone == "cnn":
            self.tokenizer: nn.Module = ConvTokenizer(
                tuple(cnn_channels), out_dim, num_keypoints, self.image_shape, condition_dim, cnn_stage_blocks
            )
        else:
            self.tokenizer = PretrainedTokenizer(pretrained_name, out_dim)
        with torch.no_grad():
            probe_condition = torch.zeros(1, condition_dim) if condition_dim else None
            num_tokens = self.tokenizer(torch.zeros(1, 3, *self.image_shape), probe_condition)[0].shape[1]
        self.camera_embed = nn.Parameter(torch.zeros(len(self.camera_keys), 1, out_dim))
        self.position_embed = nn.Parameter(torch.randn(1, num_tokens, out_dim) * 0.02)
        self.tokens_per_camera = num_tokens
        # Token grid (h, w) of one camera, for pooling tokens inside object boxes (CNN backbone only).
        self.grid_shape = self.tokenizer.grid_shape(self.image_shape) if backbone == "cnn" else None

    @property
    def token_layout(self) -> TokenLayout:
        return TokenLayout(self.camera_keys, self.tokens_per_camera, self.grid_shape)

    def forward(self, images: dict[str, Tensor], condition: Tensor | None = None) -> CameraTokens:
        """images: camera key -> (B, 3, H, W) in [0, 1]; condition: (B, condition_dim), the same for every
        camera of a sample, where the CNN is conditioned."""
        stacked = torch.stack([images[key] for key in self.camera_keys], dim=1)  # (B, C, 3, H, W)
        batch, n_cams = stacked.shape[:2]
        flat = stacked.flatten(0, 1)  # (B*C, 3, H, W)
        if tuple(flat.shape[-2:]) != self.image_shape:
            flat = F.interpolate(flat, size=self.image_shape, mode="bilinear", align_corners=False)
        if condition is not None:
            condition = condition.repeat_interleave(n_cams, dim=0)  # (B*C, condition_dim)
        grid, keypoints = self.tokenizer(flat, condition)  # (B*C, T, D), (B*C, K, D) | None
        camera_embed = self.camera_embed.unsqueeze(0)  # (1, C, 1, D)
        grid = (grid + self.position_embed).view(batch, n_cams, self.tokens_per_camera, -1) + camera_embed
        if keypoints is not None:
            keypoints = (keypoints.view(batch, n_cams, keypoints.shape[1], -1) + camera_embed).flatten(1, 2)
        return CameraTokens(grid.flatten(1, 2), keypoints)
