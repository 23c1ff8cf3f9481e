"""What the offline tools (`diagnose`, `refit_readout`, the benchmark scripts) read: a checkpoint on the CPU
with its processors, and frames sampled from a dataset with the past and future frames that the checkpoint's
config asks for."""

from __future__ import annotations

import json
from pathlib import Path

import torch
from lerobot.configs.policies import PreTrainedConfig
from lerobot.datasets.factory import resolve_delta_timestamps
from lerobot.datasets.lerobot_dataset import LeRobotDataset, LeRobotDatasetMetadata
from lerobot.policies.factory import get_policy_class, make_pre_post_processors

from lerobot_awm.policy.modeling_awm_vla import AWMVLAPolicy
from lerobot_awm.policy.objects import is_object_key


def config_settings(specs: list[str]) -> dict:
    """`FIELD=JSON_VALUE` strings (a script's repeatable `--set`) -> {field: value}."""
    settings = {}
    for spec in specs:
        field, _, value = spec.partition("=")
        if not field or not value:
            raise ValueError(f"--set {spec!r}: expected FIELD=JSON_VALUE")
        settings[field] = json.loads(value)
    return settings


def load_any_policy(policy_path: str, settings: dict):
    """(policy in eval mode on the CPU, preprocessor, postprocessor) of any LeRobot policy checkpoint, its
    config changed by `settings` (field -> value) first: inference settings a diagnosis varies."""
    config = PreTrainedConfig.from_pretrained(policy_path)
    config.device = "cpu"
    for field, value in settings.items():
        if not hasattr(config, field):
            raise ValueError(f"--set {field}: {config.type} has no such config field")
        setattr(config, field, value)
    policy = get_policy_class(config.type).from_pretrained(policy_path, config=config).eval()
    preprocessor, postprocessor = make_pre_post_processors(config, pretrained_path=policy_path)
    return policy, preprocessor, postprocessor


def load_checkpoint(policy_path: str):
    """(awm_vla policy on the CPU, its preprocessor) from a pretrained_model directory."""
    policy, preprocessor, _ = load_any_policy(policy_path, {})
    if not isinstance(policy, AWMVLAPolicy):
        raise ValueError(f"{policy_path}: a {policy.config.type} checkpoint; expected awm_vla")
    return policy, preprocessor


def sample_frames(
    config, dataset_root: str, frames: int, batch_size: int, seed: int, objects_offset: int | None = None
):
    """A DataLoader over `frames` frames of the dataset drawn without replacement (seeded), in order.

    `objects_offset`: also read the object annotations (`observation.objects.*`) of the frame that many steps
    ahead, (B, 2, ...), whatever the config asks for (a policy-only config asks for no future frame).
    """
    repo_id = f"local/{Path(dataset_root).name}"
    meta = LeRobotDatasetMetadata(repo_id, root=dataset_root)
    delta_timestamps = resolve_delta_timestamps(config, meta) or {}
    if objects_offset is not None:
        for key in filter(is_object_key, meta.features):
            delta_timestamps[key] = [0.0, objects_offset / meta.fps]
    dataset = LeRobotDataset(repo_id, root=dataset_root, delta_timestamps=delta_timestamps)
    chosen = torch.randperm(len(dataset), generator=torch.Generator().manual_seed(seed))[:frames].tolist()
    return torch.utils.data.DataLoader(torch.utils.data.Subset(dataset, chosen), batch_size=batch_size)
