"""Runs an experiment cell by cell through LeRobot's own CLIs, resumably.

A cell is (row, dataset, training seed, step budget). For each (row, dataset, seed) one `lerobot-train` run
goes to the largest budget and saves a checkpoint at every budget; `lerobot-eval` then scores each checkpoint
on the experiment's scenes. After every evaluated cell the results file is rewritten whole (temporary file,
then rename), so an interrupted run loses at most the cell in progress. A cell already in the results file is
never rerun; a training run that did not finish is deleted and started again.

Datasets are recorded once by the suites' scripted experts (`python -m lerobot_awm.envs.recording`) into the
work directory; checkpoints stay there too (never in the results file).
"""

from __future__ import annotations

import json
import os
import platform
import shutil
import subprocess
import sys
import time
from collections.abc import Callable
from dataclasses import MISSING, fields
from pathlib import Path

import numpy as np

from lerobot_awm.envs.outcomes import read_other_task
from lerobot_awm.experiments.spec import ENCODER_PLACEHOLDER, FIRST_SCENE_SEED, Dataset, Experiment, Row
from lerobot_awm.tools.training_plot import parse_training_log
from lerobot_awm.utils import frame_cache
from lerobot_awm.utils.files import write_json_atomically

ENV_TYPES = {"metaworld": "awm_metaworld", "aloha": "awm_aloha"}
RESULTS_VERSION = 1
DIAGNOSE_FIRST_SEED = 100_000  # recorder seeds of the held-out episodes: beyond every training attempt
DIAGNOSE_FRAMES = 256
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
OUTCOMES_FILE = "outcomes.jsonl"  # per-episode outcomes the suites' envs append (lerobot_awm.envs.outcomes)


def checkpoint_dir(train_dir: Path, steps: int) -> Path:
    """Where lerobot-train, run with `--output_dir=train_dir`, saves the model of step `steps`."""
    return train_dir / "checkpoints" / f"{steps:06d}" / "pretrained_model"


def cell_key(row: Row, dataset: Dataset, seed: int, budget: int) -> str:
    return f"{row.name}|{dataset.key}|seed{seed}|{budget}"


def _slug(text: str) -> str:
    return "".join(c if c.isalnum() or c in "-_." else "_" for c in text)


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


def require_device(device: str) -> None:
    """Stop before recording or training anything when the experiment's device is not on this machine."""
    if device == "cuda":
        import torch

        if not torch.cuda.is_available():
            raise RuntimeError(
                "experiment: `device` = 'cuda', but this machine has no CUDA GPU that torch can use "
                "(torch.cuda.is_available() is False); run it on a GPU machine or set \"device\": \"cpu\"."
            )


def _commit() -> str:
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


def cli_environment() -> dict[str, str]:
    """The environment of every CLI call. Datasets and weights are local: no hub look-ups, no wandb, unless
    the caller's environment asks; every policy reads its dataset through the frame cache unless the caller
    turned it off, so that none waits on data longer than another."""
    return {"HF_HUB_OFFLINE": "1", "WANDB_MODE": "disabled", frame_cache.ENV_VAR: "1", **os.environ}


def data_path() -> str:
    """How training runs read their datasets: "frame_cache" or "lerobot" (LeRobot's own reader)."""
    return "frame_cache" if frame_cache.enabled_by_environment(cli_environment()) else "lerobot"


def run_command(command: list[str], log_file: Path) -> float:
    """Runs one CLI call with its output in `log_file`; returns its wall-clock seconds (a failure names the
    log)."""
    log_file.parent.mkdir(parents=True, exist_ok=True)
    env = cli_environment()
    start = time.monotonic()
    with log_file.open("w") as log:
        status = subprocess.run(
            command, stdout=log, stderr=subprocess.STDOUT, env=env, check=False
        ).returncode
    if status != 0:
        raise RuntimeError(f"{' '.join(command[:2])} failed (exit {status}); see {log_file}")
    return time.monotonic() - start


class ExperimentRunner:
    """`run()` completes every missing cell of `experiment` and keeps `results_path` up to date.

    `execute` runs one CLI call (tests replace it); `bin_dir` holds the lerobot CLIs and this Python;
    `on_save` is called with the results after every save (the CLI rewrites the table and chart there).
    """

    def __init__(
        self,
        experiment: Experiment,
        results_path: Path,
        work_dir: Path,
        execute: Callable[[list[str], Path], float] = run_command,
        bin_dir: Path | None = None,
        log: Callable[[str], None] = print,
        on_save: Callable[[dict], None] | None = None,
    ):
        self.experiment, self.results_path, self.work_dir = experiment, Path(results_path), Path(work_dir)
        self.execute, self.log, self.on_save = execute, log, on_save
        self.bin_dir = Path(bin_dir) if bin_dir is not None else Path(sys.executable).parent
        self.results = self._load_results()

    # --- results file ------------------------------------------------------------------------------------

    def _load_results(self) -> dict:
        spec = self.experiment.to_json()
        if not self.results_path.is_file():
            return {
                "version": RESULTS_VERSION,
                "experiment": spec,
                "scene_seeds": self.scene_seeds(),
                "cells": {},
            }
        results = json.loads(self.results_path.read_text())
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
                f"{self.results_path} was written for another definition of `{self.experiment.name}` "
                f"(differs in {fixed or ['version']}): rename the experiment or move the old results away."
            )
        results["experiment"] = spec
        return results

    def scene_seeds(self) -> dict:
        first = FIRST_SCENE_SEED
        return {
            "scenes": self.experiment.scenes,
            "seed_split": self.experiment.seed_split,
            "seeds": [first, first + self.experiment.eval_episodes - 1],
            "note": "user seeds of lerobot-eval (--seed); the suite adds the split's offset",
        }

    def _save(self) -> None:
        write_json_atomically(self.results_path, self.results)
        if self.on_save is not None:
            self.on_save(self.results)

    # --- one experiment ------------------------------------------------------------------------------------

    def pending(
        self, row_names: list[str] | None = None, suite_specs: list[str] | None = None
    ) -> list[tuple[Row, Dataset, int, list[int]]]:
        """(row, dataset, seed, budgets still missing), seed-major: an interrupted run has every row at the
        first seeds. `row_names` keeps only those rows, in that order within each seed; `suite_specs` only
        the datasets of those suites (a cheap dataset at every seed before an expensive one)."""
        rows = self.experiment.rows
        datasets = self.experiment.datasets
        if suite_specs is not None:
            known_specs = [dataset.suite_spec for dataset in datasets]
            unknown = [spec for spec in suite_specs if spec not in known_specs]
            if unknown:
                raise ValueError(
                    f"datasets: {unknown} are not suite specs of {self.experiment.name} ({known_specs})"
                )
            datasets = tuple(dataset for dataset in datasets if dataset.suite_spec in suite_specs)
        if row_names is not None:
            known = {row.name for row in rows}
            unknown = [name for name in row_names if name not in known]
            if unknown:
                raise ValueError(f"rows: {unknown} are not rows of {self.experiment.name} ({sorted(known)})")
            rows = tuple(self.experiment.row(name) for name in row_names)
        out = []
        for seed in self.experiment.seeds:
            for dataset in datasets:
                for row in rows:
                    missing = [
                        b
                        for b in self.experiment.budgets
                        if cell_key(row, dataset, seed, b) not in self.results["cells"]
                    ]
                    if missing:
                        out.append((row, dataset, seed, missing))
        return out

    def run(self, row_names: list[str] | None = None, suite_specs: list[str] | None = None) -> dict:
        todo = self.pending(row_names, suite_specs)
        if todo:
            require_device(self.experiment.device)
        self.log(
            f"{self.experiment.name}: {sum(len(b) for *_, b in todo)} cells to run "
            f"({len(self.results['cells'])} already in {self.results_path})"
        )
        if any(ENCODER_PLACEHOLDER in flag for row, *_ in todo for flag in self._trained(row).flags):
            self.pretrain_encoder()
        for row, dataset, seed, budgets in todo:
            data_root = self.dataset_root(dataset)
            run_dir = self.run_dir(row, dataset, seed)
            trained = self._trained(row)
            train_dir = self.run_dir(trained, dataset, seed) / "train"
            train = self.train(trained, dataset, data_root, seed, train_dir)
            for budget in budgets:
                checkpoint = checkpoint_dir(train_dir, budget)
                self.log(f"== eval {row.name} {dataset.suite_spec} seed {seed} at {budget} steps")
                load_before = os.getloadavg()
                eval_dir = run_dir / f"eval_{budget}"
                shutil.rmtree(eval_dir, ignore_errors=True)
                eval_s = self.execute(
                    self.eval_command(row, dataset, checkpoint, eval_dir), run_dir / f"eval_{budget}.log"
                )
                successes = read_successes(eval_dir / "eval_info.json")
                other_task = read_other_task(eval_dir / OUTCOMES_FILE)
                self.results["cells"][cell_key(row, dataset, seed, budget)] = {
                    "row": row.name,
                    "policy": row.policy,
                    "flags": list(trained.flags),
                    "trained_as": row.trained_as,
                    "eval_flags": list(row.eval_flags),
                    "dataset": dataset.key,
                    "seed": seed,
                    "budget": budget,
                    "successes": successes,
                    "success_rate": _rate(successes),
                    **({"did_other_task": other_task} if other_task else {}),
                    **self.world_model(row, dataset, checkpoint, run_dir / f"diagnose_{budget}.json"),
                    **({"loss_weighting": train["loss_weighting"]} if train.get("loss_weighting") else {}),
                    "train_s": train["train_s"],
                    "train_s_per_step": train["train_s"] / max(self.experiment.budgets),
                    # Runs recorded before the frame cache existed read through LeRobot's reader.
                    "data_path": train.get("data_path", "lerobot"),
                    "eval_s": eval_s,
                    "load_avg_1min": [train["load_avg_1min"], load_before[0], os.getloadavg()[0]],
                    "commit": _commit(),
                    "machine": machine(self.experiment.device),
                }
                self._save()
        return self.results

    def rediagnose(self, row_names: list[str] | None = None) -> int:
        """Diagnose again every finished cell with world-model scores (of `row_names`, default all) whose
        checkpoint is still in the work directory, replacing its scores: for scores diagnose gained after the
        cell ran. The results file is rewritten after each cell; returns how many were diagnosed."""
        datasets = {dataset.key: dataset for dataset in self.experiment.datasets}
        count = 0
        for key, cell in self.results["cells"].items():
            if "world_model" not in cell or (row_names is not None and cell["row"] not in row_names):
                continue
            row, dataset, budget = self.experiment.row(cell["row"]), datasets[cell["dataset"]], cell["budget"]
            train_dir = self.run_dir(self._trained(row), dataset, cell["seed"]) / "train"
            checkpoint = checkpoint_dir(train_dir, budget)
            if not checkpoint.is_dir():
                self.log(f"== {key}: no checkpoint of step {budget} in {train_dir}, its scores stay")
                continue
            report_path = self.run_dir(row, dataset, cell["seed"]) / f"diagnose_{budget}.json"
            cell.update(self.world_model(row, dataset, checkpoint, report_path))
            self._save()
            count += 1
        return count

    def world_model(self, row: Row, dataset: Dataset, checkpoint: Path, report_path: Path) -> dict:
        """{"world_model": diagnose's scores} for an awm_vla checkpoint with future tokens when the experiment
        asks for them (policy-only ones get the token probe only: the floor); {} otherwise (other policies,
        re-evaluated checkpoints)."""
        if not self.experiment.diagnose_episodes or row.policy != "awm_vla" or row.trained_as:
            return {}
        if not json.loads((checkpoint / "config.json").read_text()).get("num_future_tokens"):
            return {}
        heldout = self.dataset_root(dataset, heldout=True)
        self.log(f"== diagnose {row.name} {dataset.suite_spec} {checkpoint.parent.name}")
        command = [
            str(self.bin_dir / "python"),
            "-m",
            "lerobot_awm.tools.diagnose",
            f"--policy-path={checkpoint}",
            f"--dataset-root={heldout}",
            f"--frames={DIAGNOSE_FRAMES}",
            f"--out={report_path}",
        ]
        self.execute(command, report_path.with_suffix(".log"))
        report = json.loads(report_path.read_text())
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
        return {"world_model": scores}

    def _trained(self, row: Row) -> Row:
        """The row whose runs `row` evaluates (itself unless it is `trained_as` another)."""
        return self.experiment.row(row.trained_as) if row.trained_as else row

    @property
    def pretraining_dir(self) -> Path:
        """The lerobot-train output directory of the experiment's encoder pretraining."""
        return self.work_dir / "pretrained_encoder" / _slug(self.experiment.encoder_pretraining.dataset.key)

    @property
    def encoder_checkpoint(self) -> Path:
        """Where the experiment's pretrained encoder is (see `pretrain_encoder`)."""
        steps = self.experiment.encoder_pretraining.steps
        return checkpoint_dir(self.pretraining_dir / "train", steps)

    def pretrain_encoder(self) -> Path:
        """The experiment's encoder pretraining run, trained on first use; its cost goes in the results."""
        spec = self.experiment.encoder_pretraining
        row = Row("pretrained_encoder", "awm_vla", spec.flags)
        data_root = self.dataset_root(spec.dataset)
        train_dir = self.pretraining_dir / "train"
        record = self.train(row, spec.dataset, data_root, spec.seed, train_dir, spec.steps, spec.steps)
        if "pretrained_encoder" not in self.results:
            where = machine(self.experiment.device)
            self.results["pretrained_encoder"] = {**record, "commit": _commit(), "machine": where}
            self._save()
        return self.encoder_checkpoint

    # --- the CLI calls -------------------------------------------------------------------------------------

    def dataset_root(self, dataset: Dataset, heldout: bool = False) -> Path:
        """The training dataset, or (`heldout`) `diagnose_episodes` expert episodes per task from other
        scenes, recorded on first use."""
        root = self.work_dir / "data" / (_slug(dataset.key) + ("_heldout" if heldout else ""))
        episodes = self.experiment.diagnose_episodes if heldout else dataset.episodes_per_task
        if not (root / "meta" / "info.json").is_file():
            self.log(f"== recording {episodes} expert episodes per task of {dataset.suite_spec}")
            shutil.rmtree(
                root, ignore_errors=True
            )  # the recorder writes atomically; a stale tree is leftover
            self.execute(
                [
                    str(self.bin_dir / "python"),
                    "-m",
                    "lerobot_awm.envs.recording",
                    "--suite",
                    dataset.suite_spec,
                    "--episodes-per-task",
                    str(episodes),
                    "--root",
                    str(root),
                    "--repo-id",
                    f"local/{root.name}",
                    "--render-size",
                    str(dataset.render_size),
                    *(["--cameras", dataset.cameras] if dataset.cameras else []),
                    *(["--seed", str(DIAGNOSE_FIRST_SEED)] if heldout else []),
                ],
                root.with_suffix(".log"),
            )
        return root

    def train(
        self,
        row: Row,
        dataset: Dataset,
        data_root: Path,
        seed: int,
        train_dir: Path,
        steps: int | None = None,
        save_freq: int | None = None,
    ) -> dict:
        """One lerobot-train run to `steps` with a checkpoint every `save_freq` (defaults: the largest budget,
        a checkpoint at every budget), or the one already finished in `train_dir`."""
        done_file = train_dir.parent / "train_done.json"
        if done_file.is_file():
            return json.loads(done_file.read_text())
        shutil.rmtree(train_dir, ignore_errors=True)
        done_file.unlink(missing_ok=True)
        steps = steps or max(self.experiment.budgets)
        save_freq = save_freq or self.experiment.save_freq
        self.log(f"== train {row.name} on {dataset.suite_spec}, seed {seed}, {steps} steps")
        load = os.getloadavg()[0]
        log_file = train_dir.parent / "train.log"
        train_s = self.execute(
            self.train_command(row, dataset, data_root, seed, train_dir, steps, save_freq), log_file
        )
        record = {
            "train_s": train_s,
            "load_avg_1min": load,
            "data_path": data_path(),
            "loss_weighting": logged_loss_weighting(log_file.read_text(errors="replace")),
        }
        write_json_atomically(done_file, record)
        return record

    def train_command(
        self,
        row: Row,
        dataset: Dataset,
        data_root: Path,
        seed: int,
        train_dir: Path,
        steps: int,
        save_freq: int,
    ) -> list[str]:
        e = self.experiment
        flags = [
            flag.replace(ENCODER_PLACEHOLDER, str(self.encoder_checkpoint))
            if ENCODER_PLACEHOLDER in flag
            else flag
            for flag in row.flags
        ]
        return [
            str(self.bin_dir / "lerobot-train"),
            f"--policy.type={row.policy}",
            *flags,
            f"--policy.device={e.device}",
            "--policy.push_to_hub=false",
            f"--dataset.repo_id=local/{_slug(dataset.key)}",
            f"--dataset.root={data_root}",
            f"--output_dir={train_dir}",
            f"--steps={steps}",
            f"--batch_size={e.batch_size}",
            f"--num_workers={e.num_workers}",
            f"--save_freq={save_freq}",
            "--log_freq=50",
            "--wandb.enable=false",
            f"--seed={seed}",
        ]

    def run_dir(self, row: Row, dataset: Dataset, seed: int) -> Path:
        return self.work_dir / "runs" / row.name / _slug(dataset.key) / f"seed{seed}"

    def eval_command(self, row: Row, dataset: Dataset, checkpoint: Path, eval_dir: Path) -> list[str]:
        e = self.experiment
        suite, _, tasks = dataset.suite_spec.partition(":")
        if suite not in ENV_TYPES:
            raise ValueError(
                f"dataset suite_spec {dataset.suite_spec!r}: expected a suite of {sorted(ENV_TYPES)}"
            )
        command = [
            str(self.bin_dir / "lerobot-eval"),
            f"--policy.path={checkpoint}",
            f"--policy.device={e.device}",
            f"--env.type={ENV_TYPES[suite]}",
            f"--env.instruction_split={e.instruction_split}",
            f"--env.render_size={dataset.render_size}",
            f"--env.seed_split={e.seed_split}",
            f"--eval.n_episodes={e.eval_episodes}",
            "--eval.batch_size=1",
            "--eval.use_async_envs=false",
            f"--seed={FIRST_SCENE_SEED}",
            f"--output_dir={eval_dir}",
            f"--env.outcomes_file={eval_dir / OUTCOMES_FILE}",
            *([f"--env.cameras={dataset.cameras}"] if dataset.cameras else []),
            *row.eval_flags,
        ]
        return command + ([f"--env.task={tasks}"] if tasks else [])


def logged_loss_weighting(train_log: str) -> dict[str, float]:
    """Mean over the logged steps of the loss weights and gradient cosines lerobot-train printed
    (`weight_fm`, `grad_cos_fm_align`, ...): what the weighting did through training, not at one step."""
    return {
        name: float(np.mean([value for _, value in values]))
        for name, values in parse_training_log(train_log).items()
        if name.startswith(("weight_", "grad_cos_"))
    }


def read_successes(eval_info: Path) -> dict[str, list[int]]:
    """Per task, the 0/1 outcome of each evaluation scene in seed order (lerobot-eval's eval_info.json)."""
    info = json.loads(eval_info.read_text())
    return {
        entry["task_group"]: [int(bool(s)) for s in entry["metrics"]["successes"]]
        for entry in info["per_task"]
    }


def _rate(successes: dict[str, list[int]]) -> float:
    outcomes = [s for per_task in successes.values() for s in per_task]
    return sum(outcomes) / max(len(outcomes), 1)
