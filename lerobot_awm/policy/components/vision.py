"""Image encoders: each camera image becomes a grid of tokens of width hidden_dim."""

from __future__ import annotations

from typing import NamedTuple

import torch
import torch.nn.functional as F  # noqa: N812
from torch import Tensor, nn

from lerobot_awm.policy.components.efficientnet import EfficientNetTokenizer


class TokenLayout(NamedTuple):
    """How `MultiCameraEncoder` lays out its output: cameras in order, each a row-major token grid."""

    camera_keys: list[str]
    per_camera: int  # tokens per camera
    grid: tuple[int, int] | None  # (h, w) of one camera's tokens (CNN backbone only)


class ConvTokenizer(nn.Module):
    """Small CNN trained from scratch: a stride-4 patchify stem, then stride-2 conv stages.

    Cheap on purpose: the EMA target runs it again on the future frame, so its cost is what global
    alignment adds to a training step.
    """

    def __init__(self, channels: tuple[int, ...], out_dim: int):
        super().__init__()
        layers: list[nn.Module] = [
            nn.Conv2d(3, channels[0], kernel_size=4, stride=4), nn.GroupNorm(1, channels[0]), nn.GELU()
        ]
        for c_in, c_out in zip(channels[:-1], channels[1:], strict=True):
            layers += [
                nn.Conv2d(c_in, c_out, kernel_size=3, stride=2, padding=1), nn.GroupNorm(1, c_out), nn.GELU()
            ]
        self.body = nn.Sequential(*layers)
        self.proj = nn.Conv2d(channels[-1], out_dim, kernel_size=1)

    def forward(self, images: Tensor) -> Tensor:
        """images: (N, 3, H, W) in [0, 1] -> grid tokens (N, h*w, D), row-major over the (h, w) grid."""
        return self.proj(self.body(images * 2.0 - 1.0)).flatten(2).transpose(1, 2)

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

    def forward(self, images: Tensor) -> Tensor:
        """images: (N, 3, H, W) in [0, 1] -> patch tokens (N, T, D)."""
        if self.image_size is not None and images.shape[-1] != self.image_size:
            images = F.interpolate(
                images, size=(self.image_size, self.image_size), mode="bilinear", align_corners=False
            )
        hidden = self.model(
            pixel_values=(images - self.pixel_mean) / self.pixel_std
        ).last_hidden_state  # (N, T, C)
        return self.proj(hidden)  # (N, T, D)


def _image_statistics(name_or_path: str) -> tuple[list[float], list[float]]:
    try:
        from transformers import AutoImageProcessor

        processor = AutoImageProcessor.from_pretrained(name_or_path)
        return list(processor.image_mean), list(processor.image_std)
    except (OSError, ValueError, AttributeError, TypeError):
        return [0.485, 0.456, 0.406], [0.229, 0.224, 0.225]


class MultiCameraEncoder(nn.Module):
    """Shared tokenizer over all cameras plus a learned embedding per camera and per token position."""

    def __init__(self, *, camera_keys: list[str], image_shape: tuple[int, int], backbone: str,
                 pretrained_name: str | None, cnn_channels: tuple[int, ...], out_dim: int):
        super().__init__()
        self.camera_keys = list(camera_keys)
        self.image_shape = tuple(image_shape)  # (H, W) the tokenizer sees
        if backbone == "cnn":
            self.tokenizer: nn.Module = ConvTokenizer(tuple(cnn_channels), out_dim)
        elif backbone == "efficientnet_lite0":
            self.tokenizer = EfficientNetTokenizer(out_dim)
        else:
            self.tokenizer = PretrainedTokenizer(pretrained_name, out_dim)
        with torch.no_grad():  # in eval mode, so that this probe image enters no feature cache
            num_tokens = self.tokenizer.eval()(torch.zeros(1, 3, *self.image_shape)).shape[1]
        self.tokenizer.train()
        self.camera_embed = nn.Parameter(torch.zeros(len(self.camera_keys), 1, out_dim))
        self.position_embed = nn.Parameter(torch.randn(1, num_tokens, out_dim) * 0.02)
        self.tokens_per_camera = num_tokens
        # Token grid (h, w) of one camera, for pooling tokens inside object boxes (convolutional backbones).
        grid_shape = getattr(self.tokenizer, "grid_shape", None)
        self.grid_shape = grid_shape(self.image_shape) if grid_shape is not None else None

    @property
    def token_layout(self) -> TokenLayout:
        return TokenLayout(self.camera_keys, self.tokens_per_camera, self.grid_shape)

    @property
    def has_frozen_trunk(self) -> bool:
        """Whether the tokenizer is a frozen pretrained trunk under a trainable projection."""
        return isinstance(self.tokenizer, EfficientNetTokenizer)

    def _flat_images(self, images: dict[str, Tensor]) -> Tensor:
        """Every camera's image at the tokenizer's size, cameras innermost: (B*C, 3, H, W)."""
        flat = torch.stack([images[key] for key in self.camera_keys], dim=1).flatten(0, 1)
        if tuple(flat.shape[-2:]) != self.image_shape:
            flat = F.interpolate(flat, size=self.image_shape, mode="bilinear", align_corners=False)
        return flat

    def forward(self, images: dict[str, Tensor]) -> Tensor:
        """images: camera key -> (B, 3, H, W) in [0, 1]. Returns every camera's token grid (B, C*T, D), in
        `token_layout` order."""
        batch = next(iter(images.values())).shape[0]
        grid = self.tokenizer(self._flat_images(images))  # (B*C, T, D)
        grid = (grid + self.position_embed).view(batch, len(self.camera_keys), self.tokens_per_camera, -1)
        return (grid + self.camera_embed.unsqueeze(0)).flatten(1, 2)  # (B, C*T, D)

    @torch.no_grad()
    def frozen_features(self, images: dict[str, Tensor]) -> Tensor:
        """The frozen trunk's features as tokens in `token_layout` order, (B, C*T, 80): the pretrained
        target g (only with a frozen trunk)."""
        batch = next(iter(images.values())).shape[0]
        features = self.tokenizer.trunk_features(self._flat_images(images))  # (B*C, 80, h, w)
        tokens = features.flatten(2).transpose(1, 2)  # (B*C, T, 80)
        return tokens.reshape(batch, len(self.camera_keys) * self.tokens_per_camera, -1)
