"""Checkpoint robustness: verified weights and version-tolerant `config.json` for `awm_vla`.

Weights (`model.safetensors`)
    Saving adds a SHA-256 digest of every tensor (name, dtype, shape, bytes) to the file's safetensors
    metadata. Loading refuses, with a `CheckpointError` that names the file and what is wrong:
    a file that safetensors cannot parse (truncated, corrupted header), tensors that do not match the
    digest (corrupted data), missing or unexpected tensors, and tensors whose shape differs from the one
    the config builds. LeRobot's default (`strict=False`, mismatches only logged) would otherwise give a
    policy that is partly randomly initialised: a silent wrong policy. Files written before the digest
    existed carry none and get the structural checks only.

`config.json` from another version of the plugin (checked by `AWMVLAPolicy.from_pretrained`, which LeRobot
calls for every pretrained checkpoint: --policy.path in lerobot-eval / lerobot-train, resume, the Python API)
    * A field this version does not know (written by a newer plugin) is an error naming the field: its meaning
      is unknown here, so no guess is made; upgrade the plugin. (Where LeRobot's CLI parses the file itself
      first, e.g. `lerobot-eval --policy.path`, draccus' own error comes first: "The fields `...` are not
      valid for AWMVLAConfig".)
    * A field missing from the file (written by an older plugin) takes its default, or, for a field whose
      default changed after it was added, the value files without it meant (`DEFAULTS_BEFORE_FIELD`, applied
      by `AWMVLAPolicy.from_pretrained` to the config it builds); every field added after the first version
      is listed in `ADDED_FIELDS` with why that value reproduces what versions without it did, and a warning
      names the missing ones. Fields that change the architecture cannot be silently wrong:
      the strict weight check above refuses the mismatch. A missing field that every version writes means the
      file is incomplete: an error.
    * Fields are never removed without an alias: a renamed field keeps its old name as a deprecated config
      field (default None) listed in `RENAMED_FIELDS`, whose value `apply_field_aliases` (run by the config's
      __post_init__) moves to the new name; a removed field stays as a deprecated field listed in
      `REMOVED_FIELDS` with the only value whose behaviour was kept, any other value being an error.
    Fields of LeRobot's base `PreTrainedConfig` follow LeRobot's own rules.
"""

from __future__ import annotations

import dataclasses
import hashlib
import logging
import os
import tempfile
from pathlib import Path
from typing import Any

import torch
from torch import nn

logger = logging.getLogger(__name__)

DIGEST_KEY = "awm_vla.sha256"

# Old name -> new name. The old name stays a field of AWMVLAConfig (`old: T | None = None`,
# "deprecated: use new").
RENAMED_FIELDS: dict[str, str] = {}

# Removed field -> (the value whose behaviour this version still implements, why it was removed). The field
# stays in AWMVLAConfig as `name: T | None = None` so that old files still parse.
REMOVED_FIELDS: dict[str, tuple[Any, str]] = {}

# The plugin's own fields of the first version (commit 7d85dae): every config.json written by any version has
# them. (n_obs_steps, input/output features, device, ... belong to LeRobot's PreTrainedConfig.)
FIRST_VERSION_FIELDS = frozenset({
    "chunk_size", "n_action_steps", "normalization_mapping", "image_resize_shape", "vision_backbone",
    "pretrained_vision_model", "cnn_channels", "language_model_path", "max_instruction_tokens",
    "instruction_cache_size", "hidden_dim", "num_heads", "mlp_ratio", "fuser_layers", "qformer_layers",
    "num_vl_queries", "dit_layers", "num_future_tokens", "alignment_layer", "dropout", "num_inference_steps",
    "time_sampling_alpha", "time_sampling_beta", "time_sampling_scale", "time_sampling_offset",
    "global_alignment", "future_offset", "loss_weighting", "global_alignment_weight", "ema_decay",
    "optimizer_lr", "optimizer_betas", "optimizer_eps", "optimizer_weight_decay", "optimizer_grad_clip_norm",
    "scheduler_warmup_steps", "scheduler_decay_steps", "scheduler_decay_lr",
})

# Field added later -> why its default reproduces what versions without it did. Add an entry with every new
# field.
ADDED_FIELDS: dict[str, str] = {
    # Added with object-centric alignment and MGDA (commit 718f1f1); before, neither existed.
    "object_alignment": "None turns it on only for datasets with observation.objects.*; a checkpoint trained "
                        "without it on such a dataset has no object heads and is refused by the weight check",
    "object_target_source": 'only read with object alignment; "state" was the only source',
    "mgda_normalization": 'only read with loss_weighting="mgda"/"mgda_ub", which older configs cannot have',
    "object_alignment_weight": "only read with object alignment",
    "rationales": "only read with object alignment",
    "rationale_dir": "None: no rationale files, as before",
    "rationale_move_threshold": "only read with rationales",
    "image_shift": "0: no augmentation, as before; training-only, so inference never reads it",
    "inference_noise_scale": "1.0: unit noise, as before; inference-only",
    "inference_candidates": "1: one sample per re-plan, as before; inference-only",
    "vision_keypoints": "0: no keypoint tokens and no keypoint weights, as before",
    "cnn_stage_blocks": "0: the CNN is its stages alone, with no residual-block weights, as before",
    "dit_observation_conditioning": "files without it get False (DEFAULTS_BEFORE_FIELD): the DiT's norms "
                                    "read the time only, as before",
    "future_padding": '"mask": frames whose future lies past the episode end had no alignment target, as '
                      "before; training-only",
    "global_target": 'files without it get "vl_tokens" (DEFAULTS_BEFORE_FIELD), the only global target '
                     "then; training-only",
    "mgda_normalized_step": "False: losses weighted by n * lambda_i (Sener & Koltun), as before; "
                            "training-only",
    "encoder_init_path": "None: encoders start from their own initialisation, as before; read only when a "
                         "policy is built fresh, never on load",
    "action_context": '"observation": the actions cross-attend to the vision-language tokens, as before',
    "weight_average_decay": "0.0: inference reads the trained weights, as before (no averaged copy)",
    "dit_instruction_conditioning": "False: the instruction reaches the DiT through the vision-language "
                                    "tokens only, as before",
    "vision_instruction_conditioning": "False: the CNN sees the image alone, as before",
    "vision_instruction_pooling": '"mean": the CNN\'s FiLM reads the mean token embedding, as before',
}

# Added field whose default is not what files without it meant -> the value such files get. Every new
# config.json holds every field, so only files written before the field existed are affected.
DEFAULTS_BEFORE_FIELD: dict[str, Any] = {
    "dit_observation_conditioning": False,  # default True since the validation round of issue 10
    "global_target": "vl_tokens",  # default "camera_tokens" since horizon_validation (issue 11)
}


# Tensor-name prefix of an earlier version whose module was replaced by one that cannot be built from its
# weights -> (the replacement's prefix, what a file with the old tensors gets). On load the old tensors are
# dropped, the replacement keeps the state a fresh policy has, and a warning says what that means.
REPLACED_TENSORS: dict[str, tuple[str, str]] = {
    "model.object_alignment.readout.net.": (
        "model.object_alignment.readout.",
        "its object readout is the MLP of earlier versions; the readout is now fit in closed form while "
        "training, which an MLP's weights cannot give, so it starts empty (rationales read every slot as "
        "empty). Fit it with `python -m lerobot_awm.tools.refit_readout --policy-path ... "
        "--dataset-root <training data> --out ...`",
    ),
}


class CheckpointError(ValueError):
    """A checkpoint file that cannot be loaded as the policy its config describes."""


# --- weights -------------------------------------------------------------------------------------------


def tensor_digest(tensors: dict[str, torch.Tensor]) -> str:
    """SHA-256 over (name, dtype, shape, raw bytes) of every tensor, in name order."""
    digest = hashlib.sha256()
    for name in sorted(tensors):
        tensor = tensors[name].detach().cpu().contiguous()
        digest.update(f"{name}|{tensor.dtype}|{tuple(tensor.shape)}|".encode())
        digest.update(tensor.reshape(-1).view(torch.uint8).numpy().tobytes())
    return digest.hexdigest()


def add_digest(model_file: str | os.PathLike) -> None:
    """Rewrite a saved model.safetensors with the digest of its tensors in its metadata (atomic replace)."""
    from safetensors import safe_open
    from safetensors.torch import save_file

    model_file = Path(model_file)
    with safe_open(str(model_file), framework="pt") as f:
        metadata = dict(f.metadata() or {})
        tensors = {name: f.get_tensor(name) for name in f.keys()}
    metadata.setdefault("format", "pt")
    metadata[DIGEST_KEY] = tensor_digest(tensors)
    fd, tmp = tempfile.mkstemp(prefix=".model-", suffix=".safetensors", dir=model_file.parent)
    os.close(fd)
    try:
        save_file(tensors, tmp, metadata=metadata)
        os.replace(tmp, model_file)
    finally:
        if os.path.exists(tmp):
            os.remove(tmp)


def _tied_duplicates(state: dict[str, torch.Tensor]) -> set[str]:
    """Keys whose tensor shares memory with an earlier key (safetensors stores such tensors once)."""
    seen: dict[tuple, str] = {}
    duplicates = set()
    for name, tensor in state.items():
        if tensor.device.type == "meta" or tensor.numel() == 0:
            continue
        key = (
            tensor.untyped_storage().data_ptr(), tensor.storage_offset(), tuple(tensor.shape), tensor.dtype
        )
        if key in seen:
            duplicates.add(name)
        else:
            seen[key] = name
    return duplicates


def _listing(names, limit: int = 8) -> str:
    names = sorted(names)
    shown = ", ".join(f"`{n}`" for n in names[:limit])
    return shown + (f" and {len(names) - limit} more" if len(names) > limit else "")


def read_verified_tensors(model_file: str | os.PathLike, device: str) -> dict[str, torch.Tensor]:
    """Every tensor of an intact model.safetensors (readable, and matching its digest when it has one)."""
    from safetensors import SafetensorError, safe_open

    model_file = Path(model_file)
    if not model_file.is_file():
        raise FileNotFoundError(
            f"awm_vla checkpoint: weights file {model_file} not found; the checkpoint directory must hold "
            f"config.json and model.safetensors (saved by save_pretrained / lerobot-train)."
        )
    try:
        with safe_open(str(model_file), framework="pt", device=device) as f:
            metadata = f.metadata() or {}
            tensors = {name: f.get_tensor(name) for name in f.keys()}
    except (SafetensorError, OSError, RuntimeError, ValueError) as error:
        raise CheckpointError(
            f"awm_vla checkpoint: {model_file} is not a readable safetensors file (truncated or corrupted: "
            f"{error}). Re-download or re-save the checkpoint."
        ) from error

    expected_digest = metadata.get(DIGEST_KEY)
    if expected_digest is not None and tensor_digest(tensors) != expected_digest:
        raise CheckpointError(
            f"awm_vla checkpoint: the tensors in {model_file} do not match the digest saved with them "
            f"(`{DIGEST_KEY}` in its metadata): the file was corrupted after saving. "
            "Re-download or re-save it."
        )
    return tensors


def state_dict_problems(module: nn.Module, tensors: dict[str, torch.Tensor]) -> list[str]:
    """What keeps `tensors` from replacing every weight of `module` exactly: missing, unexpected and
    mis-shaped tensors (empty when it fits)."""
    state = module.state_dict()
    expected = set(state) - _tied_duplicates(state)
    missing, unexpected = expected - set(tensors), set(tensors) - set(state)
    wrong_shape = {
        name: (tuple(tensors[name].shape), tuple(state[name].shape))
        for name in expected & set(tensors) if tuple(tensors[name].shape) != tuple(state[name].shape)
    }
    problems = []
    if missing:
        problems.append(f"missing tensors {_listing(missing)}")
    if unexpected:
        problems.append(f"unexpected tensors {_listing(unexpected)}")
    if wrong_shape:
        shown = ", ".join(
            f"`{n}` {got} in the file vs {want} from the config"
            for n, (got, want) in sorted(wrong_shape.items())[:5]
        )
        problems.append(
            f"shape mismatches {shown}"
            + (f" and {len(wrong_shape) - 5} more" if len(wrong_shape) > 5 else "")
        )
    return problems


def replace_earlier_tensors(
    model: nn.Module, tensors: dict[str, torch.Tensor], model_file: str | os.PathLike
) -> dict[str, torch.Tensor]:
    """`tensors` with those of replaced modules (REPLACED_TENSORS) swapped for the fresh replacement's."""
    for old, (new, meaning) in REPLACED_TENSORS.items():
        if any(name.startswith(old) for name in tensors):
            fresh = {n: v for n, v in model.state_dict().items() if n.startswith(new) and n not in tensors}
            tensors = {n: v for n, v in tensors.items() if not n.startswith(old)} | fresh
            logger.warning("awm_vla checkpoint %s: %s", model_file, meaning)
    return tensors


def load_verified_state_dict(model: nn.Module, model_file: str | os.PathLike, device: str) -> None:
    """Load model_file into model, refusing anything but a complete, intact, matching checkpoint."""
    tensors = replace_earlier_tensors(model, read_verified_tensors(model_file, device), model_file)
    problems = state_dict_problems(model, tensors)
    if problems:
        raise CheckpointError(
            f"awm_vla checkpoint: {model_file} does not hold the policy its config.json describes "
            f"({'; '.join(problems)}). "
            "config.json and model.safetensors must come from the same save; a partial load would leave "
            "parts of the policy randomly initialised."
        )
    model.load_state_dict(tensors, strict=False)  # completeness checked above


# --- config.json ---------------------------------------------------------------------------------------


def _own_field_names(config_cls) -> set[str]:
    from lerobot.configs.policies import PreTrainedConfig

    base = {f.name for f in dataclasses.fields(PreTrainedConfig)}
    return {f.name for f in dataclasses.fields(config_cls) if f.init} - base


def _plugin_version() -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("lerobot_policy_awm_vla")
    except PackageNotFoundError:
        return "unknown version"


def check_config_file(config_file: str | os.PathLike, config_cls) -> dict[str, Any]:
    """Compare a checkpoint's config.json with this version's fields (see the module docstring).

    Returns the values that fields missing from the file must take instead of their defaults
    (`DEFAULTS_BEFORE_FIELD`)."""
    import json

    config_file = Path(config_file)
    try:
        raw = json.loads(config_file.read_text())
    except (OSError, ValueError) as error:
        raise CheckpointError(f"awm_vla checkpoint: cannot read {config_file} as JSON ({error}).") from error
    if not isinstance(raw, dict):
        raise CheckpointError(
            f"awm_vla checkpoint: {config_file} holds a {type(raw).__name__}; expected a JSON object."
        )
    known = {f.name for f in dataclasses.fields(config_cls) if f.init} | {"type"}
    unknown = set(raw) - known
    if unknown:
        raise CheckpointError(
            f"awm_vla checkpoint: {config_file} has field(s) {_listing(unknown)} that this version of "
            f"lerobot_policy_awm_vla ({_plugin_version()}) does not know: it was written by a newer version. "
            "Upgrade the plugin (pip install -U lerobot_policy_awm_vla); the fields are not ignored, their "
            "meaning is unknown here."
        )
    missing = _own_field_names(config_cls) - set(raw)
    incomplete = missing & FIRST_VERSION_FIELDS
    if incomplete:
        raise CheckpointError(
            f"awm_vla checkpoint: {config_file} lacks field(s) {_listing(incomplete)}, which every version "
            "of the plugin writes: the file is incomplete or was edited. Restore it from the checkpoint."
        )
    older = sorted(missing & set(ADDED_FIELDS))
    if older:
        logger.warning(
            "awm_vla checkpoint: %s was written by an older plugin version; missing field(s) take the "
            "values that reproduce it: %s",
            config_file,
            "; ".join(f"{name} ({ADDED_FIELDS[name]})" for name in older),
        )
    return {name: DEFAULTS_BEFORE_FIELD[name] for name in missing & set(DEFAULTS_BEFORE_FIELD)}


def apply_field_aliases(config) -> None:
    """Run by AWMVLAConfig.__post_init__: renamed fields move to their new name; removed fields are
    checked."""
    for old, new in RENAMED_FIELDS.items():
        value = getattr(config, old, None)
        if value is None:
            continue
        default = next(f for f in dataclasses.fields(config) if f.name == new).default
        current = getattr(config, new)
        if current != default and current != value:
            raise ValueError(
                f"awm_vla config: `{old}` (the old name of `{new}`) = {value!r} conflicts with "
                f"`{new}` = {current!r}; set only `{new}`."
            )
        logger.warning("awm_vla config: `%s` was renamed `%s`; using %r for `%s`.", old, new, value, new)
        setattr(config, new, value)
        setattr(config, old, None)
    for name, (kept, why) in REMOVED_FIELDS.items():
        value = getattr(config, name, None)
        if value is not None and value != kept:
            raise ValueError(
                f"awm_vla config: `{name}` = {value!r}, a field this version removed ({why}); only {kept!r} "
                "(the behaviour that was kept) can be loaded."
            )


HUB_CHECKPOINT_FILES = ("config.json", "model.safetensors")
# What lerobot-train pushes besides; the policy loads without them, LeRobot's processor loader does not (and
# when they are missing it suggests a normalisation migration that does not apply).
HUB_PROCESSOR_FILES = ("policy_preprocessor.json", "policy_postprocessor.json")


def checkpoint_config_file(name_or_path, kwargs: dict) -> str | None:
    """The checkpoint's config.json on disk: in a local directory (None if absent: LeRobot's loader then
    reports it), or from the hub or its cache, after every file a hub checkpoint needs has been fetched, so
    that a missing one is reported by repository and file name rather than by huggingface_hub's generic
    cache message."""
    if os.path.isdir(name_or_path):
        path = os.path.join(name_or_path, "config.json")
        return path if os.path.isfile(path) else None
    from huggingface_hub import hf_hub_download

    paths = {}
    for filename in HUB_CHECKPOINT_FILES + HUB_PROCESSOR_FILES:
        try:
            paths[filename] = hf_hub_download(
                repo_id=str(name_or_path), filename=filename, revision=kwargs.get("revision"),
                cache_dir=kwargs.get("cache_dir"), token=kwargs.get("token"),
                local_files_only=kwargs.get("local_files_only", False),
            )  # fmt: skip
        except (OSError, ValueError) as error:  # not found, not cached while offline, unreachable
            where = (
                f"awm_vla checkpoint `{name_or_path}`: `{filename}` is missing from the repository or, "
                f"offline, from the Hugging Face cache ({type(error).__name__})."
            )
            if filename in HUB_PROCESSOR_FILES:
                logger.warning(
                    "%s The policy loads, but lerobot-eval and make_pre_post_processors(pretrained_path=...) "
                    "need the processors that lerobot-train pushes (%s).",
                    where, ", ".join(HUB_PROCESSOR_FILES),
                )  # fmt: skip
                continue
            raise FileNotFoundError(
                f"{where} A checkpoint holds {', '.join(HUB_CHECKPOINT_FILES)}."
            ) from error
    return paths["config.json"]
