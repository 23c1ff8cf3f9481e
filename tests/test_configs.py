"""Every ablation file under configs/ parses as a lerobot-train config with the switches it names."""

import json
from pathlib import Path

import draccus
import pytest
from lerobot.configs.train import TrainPipelineConfig

import lerobot_awm  # noqa: F401  (registers awm_vla)

CONFIGS = sorted((Path(__file__).parent.parent / "configs").glob("*.json"))


def test_the_paper_ablations_have_files():
    names = {p.stem for p in CONFIGS}
    assert {
        "policy_only", "global_only", "object_only", "full",
        "fixed_weights", "future_tokens_8", "frozen_target",
    } <= names


@pytest.mark.parametrize("path", CONFIGS, ids=lambda p: p.stem)
def test_config_file_parses_with_its_switches(path):
    cfg = draccus.parse(TrainPipelineConfig, config_path=str(path), args=["--dataset.repo_id=local/x"])
    assert cfg.policy.type == "awm_vla"
    for field, value in json.loads(path.read_text())["policy"].items():
        if field not in ("type", "device"):  # device falls back to the CPU here
            got = getattr(cfg.policy, field)
            assert (list(got) if isinstance(got, tuple) else got) == value, field


def test_cli_flag_overrides_a_config_file():
    path = next(p for p in CONFIGS if p.stem == "full")
    cfg = draccus.parse(
        TrainPipelineConfig,
        config_path=str(path),
        args=["--dataset.repo_id=local/x", "--policy.ema_decay=1.0"],
    )
    assert cfg.policy.ema_decay == 1.0 and cfg.policy.loss_weighting == "mgda_ub"
