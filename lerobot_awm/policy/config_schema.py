"""`config.json` across plugin versions: a schema version, and retired options refused by name.

The plugin is pre-release, so a checkpoint is read only by the schema that wrote it; there are no
translations of older files to keep. `AWMVLAPolicy.from_pretrained` (the Python API, and every LeRobot path
that builds the policy from a checkpoint) reads the raw file first: a retired option is named with the last
version that had it, a file without `schema_version` predates schemas. Where LeRobot's CLI decodes the file
itself before building the policy (`lerobot-eval --policy.path`, `--resume`), draccus' own error comes first
and names the field ("The fields `...` are not valid for AWMVLAConfig"): a custom draccus decoder would say
more, but draccus forbids one on a choice type such as a policy config.
"""

from __future__ import annotations

import dataclasses
import json
import os
from pathlib import Path
from typing import Any

from lerobot_awm.policy.checkpoints import CheckpointError

# The config schema this version writes and reads. A config.json of another schema is refused: the plugin is
# pre-release, so instead of translating old files it says which version wrote them. Bump it whenever a field
# is removed or changes meaning, and list removed fields in RETIRED_OPTIONS.
SCHEMA_VERSION = 2
SCHEMA_FIELD = "schema_version"

# Option removed from the config -> the last plugin version (and commit) that had it. The notebook
# (benchmarks/results/NOTEBOOK.md, "Retired options") keeps each one's measured verdict; check that commit
# out to rerun it.
LAST_VERSION_WITH_OPTION = "0.1.0 (commit fdce605)"
RETIRED_OPTIONS: dict[str, str] = dict.fromkeys(
    (
        "vision_keypoints", "cnn_stage_blocks", "image_shift", "inference_noise_scale",
        "inference_candidates",
        "weight_average_decay", "dit_instruction_conditioning", "vision_instruction_conditioning",
        "vision_instruction_pooling", "future_padding", "mgda_normalized_step", "global_target",
        "dit_observation_conditioning", "encoder_init_path", "time_sampling_alpha", "time_sampling_beta",
        "time_sampling_scale", "time_sampling_offset", "instruction_cache_size", "max_instruction_tokens",
        "optimizer_eps", "optimizer_betas", "rationale_move_threshold", "rationales",
        "optimizer_grad_clip_norm", "scheduler_decay_lr",
    ),
    LAST_VERSION_WITH_OPTION,
)  # fmt: skip

# Removed during 0.2.0's development, after they lost on validation (the notebook has the verdict).
RETIRED_OPTIONS |= dict.fromkeys(
    ("episode_start_seconds", "episode_start_weight"), "0.2.0.dev (commit 7a52d2a)"
)
RETIRED_OPTIONS["future_state_weight"] = "0.2.0.dev (commit 2c31a13)"
RETIRED_OPTIONS["guidance_scale"] = "0.2.0.dev (commit b5d9eee)"
RETIRED_OPTIONS["instruction_dropout"] = "0.2.0.dev (commit f241061)"

# A value of a kept option that was removed -> (option, the last version that had the value).
RETIRED_VALUES: dict[tuple[str, str], str] = {("action_context", "future_sequence"): LAST_VERSION_WITH_OPTION}


def _listing(names) -> str:
    return ", ".join(f"`{name}`" for name in sorted(names))


def _plugin_version() -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("lerobot_policy_awm_vla")
    except PackageNotFoundError:
        return "an unknown version"


def check_config_values(raw: dict[str, Any], source: str, known_fields: set[str]) -> None:
    """Refuse a config whose options this version does not have, naming them and where they were last."""
    retired = set(raw) & set(RETIRED_OPTIONS)
    if retired:
        versions = sorted({RETIRED_OPTIONS[name] for name in retired})
        raise CheckpointError(
            f"awm_vla config {source}: {_listing(retired)} retired; the last version that had "
            f"{'it' if len(retired) == 1 else 'them'} is {', '.join(versions)} (pip install that version or "
            "check the commit out to use this checkpoint, or retrain with this version)."
        )
    for (name, value), version in RETIRED_VALUES.items():
        if raw.get(name) == value:
            raise CheckpointError(
                f"awm_vla config {source}: `{name}` = {value!r} was retired; the last version that had it is "
                f"{version}."
            )
    unknown = set(raw) - known_fields - {"type"}
    if unknown:
        raise CheckpointError(
            f"awm_vla config {source}: {_listing(unknown)} unknown to lerobot_policy_awm_vla "
            f"{_plugin_version()}: the file was written by a newer version; upgrade the plugin."
        )
    schema = raw.get(SCHEMA_FIELD, SCHEMA_VERSION)
    if schema != SCHEMA_VERSION:
        raise CheckpointError(
            f"awm_vla config {source}: `{SCHEMA_FIELD}` = {schema!r}; this version "
            f"({_plugin_version()}) reads schema {SCHEMA_VERSION} only."
        )


def init_field_names(config_cls) -> set[str]:
    return {f.name for f in dataclasses.fields(config_cls) if f.init}


def check_config_file(config_file: str | os.PathLike, config_cls) -> None:
    """A checkpoint's config.json must be a JSON object written with this schema (module docstring)."""
    config_file = Path(config_file)
    try:
        raw = json.loads(config_file.read_text())
    except (OSError, ValueError) as error:
        raise CheckpointError(f"awm_vla checkpoint: cannot read {config_file} as JSON ({error}).") from error
    if not isinstance(raw, dict):
        raise CheckpointError(
            f"awm_vla checkpoint: {config_file} holds a {type(raw).__name__}; expected a JSON object."
        )
    check_config_values(raw, str(config_file), init_field_names(config_cls))
    if SCHEMA_FIELD not in raw:
        raise CheckpointError(
            f"awm_vla checkpoint: {config_file} has no `{SCHEMA_FIELD}`: it was written by "
            f"{LAST_VERSION_WITH_OPTION} or earlier, whose schema this version does not read; load it with "
            "that version, or retrain."
        )


def check_schema(config) -> None:
    """Run by AWMVLAConfig.__post_init__: a config object (however built) carries this schema and no retired
    value."""
    for (name, value), version in RETIRED_VALUES.items():
        if getattr(config, name) == value:
            raise ValueError(
                f"awm_vla config: `{name}` = {value!r} was retired; the last version that had it is "
                f"{version}."
            )
    if config.schema_version != SCHEMA_VERSION:
        raise ValueError(
            f"awm_vla config: `{SCHEMA_FIELD}` = {config.schema_version!r}; expected {SCHEMA_VERSION} (the "
            "plugin sets it; a checkpoint of another schema needs the version that wrote it)."
        )

