"""Start the vision-language encoder, and so the EMA target g, from another awm_vla checkpoint's encoder.

The paper pretrains an action-aware embedding on other robots' data and post-trains the policy with the
aligned world model from it; its target g starts as that embedding (Alg. 1). Without hub weights, the
counterpart here is a checkpoint trained on every recorded suite's data, e.g. policy-only (the README's
recipe; the experiment runner's `pretrain_encoder`): `--policy.encoder_init_path=DIR` copies its encoder
into the new policy's encoder and target before training. A checkpoint loaded later (from_pretrained,
resume, lerobot-eval) has its own weights and never reads the path again, so it stays loadable where DIR
does not exist.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

from torch import nn

from lerobot_awm.policy.checkpoints import CheckpointError, read_verified_tensors, state_dict_problems
from lerobot_awm.policy.configuration_awm_vla import AWMVLAConfig

ENCODER_PREFIX = "model.vl_encoder."  # the encoder's keys in an AWMVLAPolicy state dict
# Fields that shape the encoder or give its weights their meaning; they must match the source checkpoint's.
ENCODER_FIELDS = (
    "vision_backbone",
    "pretrained_vision_model",
    "cnn_channels",
    "cnn_stage_blocks",
    "vision_keypoints",
    "image_resize_shape",
    "hidden_dim",
    "num_heads",
    "mlp_ratio",
    "fuser_layers",
    "qformer_layers",
    "num_vl_queries",
    "language_model_path",
    "max_instruction_tokens",
)


def _as_json(value):
    return json.loads(json.dumps(value))  # tuples and lists compare equal, as config.json stores them


def _cameras(features: dict) -> dict[str, list[int]]:
    return {key: _as_json(list(ft["shape"])) for key, ft in features.items() if ft["type"] == "VISUAL"}


def initialise_encoder(encoder: nn.Module, target: nn.Module | None, config: AWMVLAConfig) -> None:
    """Copy the encoder of the checkpoint at `config.encoder_init_path` into `encoder` and `target`."""
    path = Path(config.encoder_init_path)
    field = f"awm_vla config: `encoder_init_path` = {config.encoder_init_path!r}"
    config_file = path / "config.json"
    if not config_file.is_file():
        raise FileNotFoundError(
            f"{field}: no config.json there; expected an awm_vla checkpoint directory (its pretrained_model, "
            "holding config.json and model.safetensors)."
        )
    source = json.loads(config_file.read_text())
    if source.get("type") != "awm_vla":
        raise ValueError(f"{field}: the checkpoint is of type {source.get('type')!r}; expected 'awm_vla'.")
    defaults = {f.name: f.default for f in dataclasses.fields(AWMVLAConfig) if f.name in ENCODER_FIELDS}
    mismatched = [
        f"{name}={source.get(name, defaults[name])!r} there, {getattr(config, name)!r} here"
        for name in ENCODER_FIELDS
        if _as_json(source.get(name, defaults[name])) != _as_json(getattr(config, name))
    ]
    here = {key: _as_json(list(ft.shape)) for key, ft in config.image_features.items()}
    there = _cameras(source.get("input_features", {}))
    if there != here:
        mismatched.append(f"cameras {there} there, {here} here")
    if mismatched:
        raise ValueError(
            f"{field}: its encoder was built differently ({'; '.join(mismatched)}); expected a checkpoint "
            "whose encoder has this policy's architecture, cameras and language model."
        )
    tensors = read_verified_tensors(path / "model.safetensors", "cpu")
    weights = {k.removeprefix(ENCODER_PREFIX): v for k, v in tensors.items() if k.startswith(ENCODER_PREFIX)}
    problems = state_dict_problems(encoder, weights)
    if problems:
        raise CheckpointError(f"{field}: its encoder weights do not fit this policy ({'; '.join(problems)}).")
    encoder.load_state_dict(weights, strict=False)  # completeness checked above
    if target is not None:
        target.load_state_dict(encoder.state_dict())
