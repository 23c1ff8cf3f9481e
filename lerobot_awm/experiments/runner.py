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
import shutil
import sys
from collections.abc import Callable
from pathlib import Path

from lerobot_awm.envs.outcomes import read_instructions, read_other_task
from lerobot_awm.experiments.commands import (
    OUTCOMES_FILE,
    PARAPHRASES,
    checkpoint_dir,
    data_path,
    diagnose_command,
    eval_command,
    paraphrases_command,
    record_command,
    run_command,
    slug,
    train_command,
)
from lerobot_awm.experiments.options import check_options
from lerobot_awm.experiments.results_file import (
    cell_key,
    commit,
    load_results,
    logged_loss_weighting,
    machine,
    read_successes,
    success_rate,
    world_model_scores,
)
from lerobot_awm.experiments.spec import Dataset, Experiment, Row
from lerobot_awm.utils.files import write_json_atomically


def require_device(device: str) -> None:
    """Stop before recording or training anything when the experiment's device is not on this machine."""
    if device == "cuda":
        import torch

        if not torch.cuda.is_available():
            raise RuntimeError(
                "experiment: `device` = 'cuda', but this machine has no CUDA GPU that torch can use "
                '(torch.cuda.is_available() is False); run it on a GPU machine or set "device": "cpu".'
            )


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
        self.results = load_results(experiment, self.results_path)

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
        # Before anything is recorded: a retired or misspelt option would otherwise fail at its row's turn.
        check_options(dict.fromkeys(r for row, *_ in todo for r in (self._trained(row), row)))
        if todo:
            require_device(self.experiment.device)
        self.log(
            f"{self.experiment.name}: {sum(len(b) for *_, b in todo)} cells to run "
            f"({len(self.results['cells'])} already in {self.results_path})"
        )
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
                command = eval_command(self.experiment, self.bin_dir, row, dataset, checkpoint, eval_dir)
                eval_s = self.execute(command, run_dir / f"eval_{budget}.log")
                successes = read_successes(eval_dir / "eval_info.json")
                other_task = read_other_task(eval_dir / OUTCOMES_FILE)
                instructions = read_instructions(eval_dir / OUTCOMES_FILE)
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
                    "success_rate": success_rate(successes),
                    **({"did_other_task": other_task} if other_task else {}),
                    **({"instructions": instructions} if instructions else {}),
                    **self.world_model(row, dataset, checkpoint, run_dir / f"diagnose_{budget}.json"),
                    **({"loss_weighting": train["loss_weighting"]} if train.get("loss_weighting") else {}),
                    "train_s": train["train_s"],
                    "train_s_per_step": train["train_s"] / max(self.experiment.budgets),
                    # Runs recorded before the frame cache existed read through LeRobot's reader.
                    "data_path": train.get("data_path", "lerobot"),
                    "eval_s": eval_s,
                    "load_avg_1min": [train["load_avg_1min"], load_before[0], os.getloadavg()[0]],
                    "commit": commit(),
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
        command = diagnose_command(self.bin_dir, checkpoint, heldout, self.dataset_root(dataset), report_path)
        self.execute(command, report_path.with_suffix(".log"))
        return {"world_model": world_model_scores(json.loads(report_path.read_text()))}

    def _trained(self, row: Row) -> Row:
        """The row whose runs `row` evaluates (itself unless it is `trained_as` another)."""
        return self.experiment.row(row.trained_as) if row.trained_as else row

    # --- the CLI calls -------------------------------------------------------------------------------------

    def dataset_root(self, dataset: Dataset, heldout: bool = False) -> Path:
        """The training dataset, or (`heldout`) `diagnose_episodes` expert episodes per task from other
        scenes, recorded on first use."""
        root = self.work_dir / "data" / (slug(dataset.key) + ("_heldout" if heldout else ""))
        episodes = self.experiment.diagnose_episodes if heldout else dataset.episodes_per_task
        if not (root / "meta" / "info.json").is_file():
            self.log(f"== recording {episodes} expert episodes per task of {dataset.suite_spec}")
            shutil.rmtree(
                root, ignore_errors=True
            )  # the recorder writes atomically; a stale tree is leftover
            command = record_command(self.bin_dir, dataset, episodes, root, heldout)
            self.execute(command, root.parent / f"{root.name}.log")  # the name may hold a dot (dart0.5)
        return root

    def paraphrase_file(self, dataset: Dataset) -> Path:
        """The paraphrase table of `dataset`'s goal-choice tasks, built on first use (it is deterministic)."""
        path = self.work_dir / "data" / f"{slug(dataset.key)}_paraphrases.json"
        if not path.is_file():
            self.execute(paraphrases_command(self.bin_dir, dataset, path), path.with_suffix(".log"))
        return path

    def train(self, row: Row, dataset: Dataset, data_root: Path, seed: int, train_dir: Path) -> dict:
        """One lerobot-train run to the largest budget with a checkpoint at every budget, or the one already
        finished in `train_dir`."""
        done_file = train_dir.parent / "train_done.json"
        if done_file.is_file():
            return json.loads(done_file.read_text())
        shutil.rmtree(train_dir, ignore_errors=True)
        done_file.unlink(missing_ok=True)
        steps = max(self.experiment.budgets)
        self.log(f"== train {row.name} on {dataset.suite_spec}, seed {seed}, {steps} steps")
        load = os.getloadavg()[0]
        log_file = train_dir.parent / "train.log"
        paraphrases = self.paraphrase_file(dataset) if any(PARAPHRASES in f for f in row.flags) else None
        command = train_command(
            self.experiment, self.bin_dir, row, dataset, data_root, seed, train_dir, paraphrases
        )
        train_s = self.execute(command, log_file)
        record = {
            "train_s": train_s,
            "load_avg_1min": load,
            "data_path": data_path(),
            "loss_weighting": logged_loss_weighting(log_file.read_text(errors="replace")),
        }
        write_json_atomically(done_file, record)
        return record

    def run_dir(self, row: Row, dataset: Dataset, seed: int) -> Path:
        return self.work_dir / "runs" / row.name / slug(dataset.key) / f"seed{seed}"
