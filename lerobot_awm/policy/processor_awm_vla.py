"""Pre/post-processing pipelines of `awm_vla` (saved with every checkpoint by LeRobot)."""

from __future__ import annotations

from typing import Any

import torch
from lerobot.processor import (
    NormalizerProcessorStep,
    PolicyAction,
    PolicyProcessorPipeline,
    make_default_policy_processor_steps,
    make_policy_processor_pipelines,
)

from lerobot_awm.policy.configuration_awm_vla import AWMVLAConfig
from lerobot_awm.policy.objects import is_object_key


def make_awm_vla_pre_post_processors(
    config: AWMVLAConfig,
    dataset_stats: dict[str, dict[str, torch.Tensor]] | None = None,
) -> tuple[
    PolicyProcessorPipeline[dict[str, Any], dict[str, Any]],
    PolicyProcessorPipeline[PolicyAction, PolicyAction],
]:
    """LeRobot's default steps (rename, batch dim, device, normalize / unnormalize, to CPU).

    The instruction passes through as a string: the policy embeds it with its frozen, cached encoder.
    Per-object annotations are left unnormalized: presence masks, class ids and image boxes keep
    their meaning, and poses stay in metres for the rationale readout.
    """
    steps = make_default_policy_processor_steps(config, dataset_stats)
    normalized_features = {
        key: ft
        for key, ft in {**config.input_features, **config.output_features}.items()
        if not is_object_key(key)
    }
    normalize = NormalizerProcessorStep(
        features=normalized_features, norm_map=config.normalization_mapping, stats=dataset_stats
    )
    input_steps = [steps.rename_observations, steps.add_batch_dim, steps.to_device, normalize]
    output_steps = [steps.unnormalize, steps.to_cpu]
    return make_policy_processor_pipelines(input_steps=input_steps, output_steps=output_steps)
