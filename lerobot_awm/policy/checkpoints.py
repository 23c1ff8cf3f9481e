"""Checkpoint robustness: verified weights, and a hub checkpoint's files named when one is missing.

Weights (`model.safetensors`)
    Saving adds a SHA-256 digest of every tensor (name, dtype, shape, bytes) to the file's safetensors
    metadata. Loading refuses, with a `CheckpointError` that names the file and what is wrong:
    a file that safetensors cannot parse (truncated, corrupted header), tensors that do not match the
    digest (corrupted data), missing or unexpected tensors, and tensors whose shape differs from the one
    the config builds. LeRobot's default (`strict=False`, mismatches only logged) would otherwise give a
    policy that is partly randomly initialised: a silent wrong policy. Files written before the digest
    existed carry none and get the structural checks only.

`config.json`: see config_schema.py (a schema version; retired options refused by name).
"""

from __future__ import annotations

import hashlib
import logging
import os
import tempfile
from pathlib import Path

import torch
from torch import nn

logger = logging.getLogger(__name__)

DIGEST_KEY = "awm_vla.sha256"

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


def load_verified_state_dict(model: nn.Module, model_file: str | os.PathLike, device: str) -> None:
    """Load model_file into model, refusing anything but a complete, intact, matching checkpoint."""
    tensors = read_verified_tensors(model_file, device)
    problems = state_dict_problems(model, tensors)
    if problems:
        raise CheckpointError(
            f"awm_vla checkpoint: {model_file} does not hold the policy its config.json describes "
            f"({'; '.join(problems)}). "
            "config.json and model.safetensors must come from the same save; a partial load would leave "
            "parts of the policy randomly initialised."
        )
    model.load_state_dict(tensors, strict=False)  # completeness checked above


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
