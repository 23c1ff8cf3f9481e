"""The results file: what a cell records, and whether an existing file may be resumed.

The file holds the experiment's definition, the scenes' seeds and one entry per evaluated cell (successes
scene by scene, costs, the commit and machine, diagnose's scores); checkpoints stay in the work directory.
"""

from __future__ import annotations

import json
import os
import platform
import subprocess
from dataclasses import MISSING, fields
from pathlib import Path

import numpy as np

from lerobot_awm.experiments.spec import FIRST_SCENE_SEED, Dataset, Experiment, Row
from lerobot_awm.tools.training_plot import parse_training_log

RESULTS_VERSION = 1
# What a cell keeps of diagnose's report: the world model's scores next to the policy's success.
# The readout's scores (diagnose's report, and its token probe for any model's future tokens).
READOUT_METRICS = (
    "position_error_future_m",
    "position_error_future_slot_mean_m",
    "moving_object_accuracy",
    "moving_object_majority_baseline",
    "direction_cosine",
)
WORLD_MODEL_METRICS = (
    "align_cosine",
    "align_cosine_current_frame",
    "align_cosine_shuffled",
    "align_target_current_vs_future",
    "obj_cosine",
    "obj_cosine_shuffled",
    "faithfulness_swap_cosine",
    *READOUT_METRICS,
)


def cell_key(row: Row, dataset: Dataset, seed: int, budget: int) -> str:
    return f"{row.name}|{dataset.key}|seed{seed}|{budget}"


def cells_of(results: dict, row_name: str, dataset_key: str, budget: int) -> list[dict]:
    """The finished cells of one row on one dataset at one budget (every seed done so far)."""
    return [
        c
        for c in results["cells"].values()
        if (c["row"], c["dataset"], c["budget"]) == (row_name, dataset_key, budget)
    ]


def scene_seeds(experiment: Experiment) -> dict:
    first = FIRST_SCENE_SEED
    return {
        "scenes": experiment.scenes,
        "seed_split": experiment.seed_split,
        "seeds": [first, first + experiment.eval_episodes - 1],
        "note": "user seeds of lerobot-eval (--seed); the suite adds the split's offset",
    }


def load_results(experiment: Experiment, path: Path) -> dict:
    """The results of `experiment` at `path`, or new ones; refused when they were written for another
    definition, since their cells would not mean what the experiment's new cells mean."""
    spec = experiment.to_json()
    if not path.is_file():
        return {
            "version": RESULTS_VERSION,
            "experiment": spec,
            "scene_seeds": scene_seeds(experiment),
            "cells": {},
        }
    results = json.loads(path.read_text())
    recorded = results.get("experiment", {})
    # Rows and datasets may be added to an experiment; anything that changes what a cell means may not.
    # A field that results written before it existed lack had its default then.
    defaults = {
        f.name: f.default if f.default is not MISSING else f.default_factory()
        for f in fields(Experiment)
        if f.default is not MISSING or f.default_factory is not MISSING
    }
    fixed = [
        k
        for k in spec
        if k not in ("rows", "datasets", "notes") and recorded.get(k, defaults.get(k)) != spec[k]
    ]
    before = {row["name"]: row for row in recorded.get("rows", [])}
    fixed += [f"rows[{row['name']}]" for row in spec["rows"] if before.get(row["name"], row) != row]
    fixed += [
        f"datasets[{dataset['suite_spec']}]"
        for dataset in recorded.get("datasets", [])
        if dataset not in spec["datasets"]
    ]
    if results.get("version") != RESULTS_VERSION or fixed:
        raise ValueError(
            f"{path} was written for another definition of `{experiment.name}` "
            f"(differs in {fixed or ['version']}): rename the experiment or move the old results away."
        )
    results["experiment"] = spec
    return results


def machine(device: str = "cpu") -> dict:
    """The machine a cell ran on; with `device="cuda"`, the card too."""
    info = {
        "platform": platform.platform(),
        "processor": platform.processor() or platform.machine(),
        "cpus": os.cpu_count(),
        "python": platform.python_version(),
    }
    if device == "cuda":
        import torch

        info["gpu"] = torch.cuda.get_device_name(0)
    return info


def commit() -> str:
    """The code a cell ran: the short commit, marked when tracked files differ from it."""
    try:
        head = subprocess.run(
            ["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True, check=True
        )
        dirty = subprocess.run(
            ["git", "status", "--porcelain", "--untracked-files=no"],
            capture_output=True,
            text=True,
            check=True,
        ).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"
    return head.stdout.strip() + ("+uncommitted" if dirty else "")


def read_successes(eval_info: Path) -> dict[str, list[int]]:
    """Per task, the 0/1 outcome of each evaluation scene in seed order (lerobot-eval's eval_info.json)."""
    info = json.loads(eval_info.read_text())
    return {
        entry["task_group"]: [int(bool(s)) for s in entry["metrics"]["successes"]]
        for entry in info["per_task"]
    }


def success_rate(successes: dict[str, list[int]]) -> float:
    outcomes = [s for per_task in successes.values() for s in per_task]
    return sum(outcomes) / max(len(outcomes), 1)


def logged_loss_weighting(train_log: str) -> dict[str, float]:
    """Mean over the logged steps of the loss weights and gradient cosines lerobot-train printed
    (`weight_fm`, `grad_cos_fm_align`, ...): what the weighting did through training, not at one step."""
    return {
        name: float(np.mean([value for _, value in values]))
        for name, values in parse_training_log(train_log).items()
        if name.startswith(("weight_", "grad_cos_"))
    }


def world_model_scores(report: dict) -> dict:
    """What a cell keeps of diagnose's `report`."""
    scores = {key: report.get(key) for key in WORLD_MODEL_METRICS}
    # Whether the encoders know the scene, and whether Psi's predictions hold the future positions that
    # the readout reads: linear-probe position error over the slot-mean error.
    for encoder, probe in (report.get("scene_probe") or {}).items():
        scores[f"{encoder}_probe_error_ratio"] = probe["position_error_m"] / probe["slot_mean_error_m"]
    for embeddings, probe in (report.get("object_probe") or {}).items():
        scores[f"{embeddings}_object_probe_error_ratio"] = (
            probe["position_error_m"] / probe["slot_mean_error_m"]
        )
    # The same readout scores from a linear read of the future tokens: defined for policy-only too.
    if tokens := report.get("token_probe"):
        scores["token_probe"] = {key: tokens.get(key) for key in READOUT_METRICS}
    return scores
