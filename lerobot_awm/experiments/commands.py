"""The CLI calls of an experiment, as argument lists, and how one is run.

Every cell goes through LeRobot's own CLIs (`lerobot-train`, `lerobot-eval`) and the plugin's recorder and
diagnose, so that a result means what a user running those commands would get.
"""

from __future__ import annotations

import os
import subprocess
import time
from pathlib import Path

from lerobot_awm.experiments.spec import FIRST_SCENE_SEED, Dataset, Experiment, Row
from lerobot_awm.utils import frame_cache

ENV_TYPES = {"metaworld": "awm_metaworld", "aloha": "awm_aloha"}
DIAGNOSE_FIRST_SEED = 100_000  # recorder seeds of the held-out episodes: beyond every training attempt
DIAGNOSE_FRAMES = 256
OUTCOMES_FILE = "outcomes.jsonl"  # per-episode outcomes the suites' envs append (lerobot_awm.envs.outcomes)
# In a row's flags, the paraphrase file the runner builds for the dataset's goal-choice tasks (a path that
# depends on the work directory cannot be written into a committed experiment file).
PARAPHRASES = "{paraphrases}"


def slug(text: str) -> str:
    """`text` as a file name."""
    return "".join(c if c.isalnum() or c in "-_." else "_" for c in text)


def checkpoint_dir(train_dir: Path, steps: int) -> Path:
    """Where lerobot-train, run with `--output_dir=train_dir`, saves the model of step `steps`."""
    return train_dir / "checkpoints" / f"{steps:06d}" / "pretrained_model"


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


def record_command(bin_dir: Path, dataset: Dataset, episodes: int, root: Path, heldout: bool) -> list[str]:
    """The scripted experts' recording of `dataset` (`heldout`: from scenes no training run sees)."""
    return [
        str(bin_dir / "python"),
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
        # Held-out episodes (diagnose's) stay noiseless: they measure the world model on the expert's states.
        *(
            ["--action-noise", str(dataset.dart_noise), "--action-labels", "expert"]
            if dataset.dart_noise and not heldout
            else []
        ),
        *(["--seed", str(DIAGNOSE_FIRST_SEED)] if heldout else []),
    ]


def paraphrases_command(bin_dir: Path, dataset: Dataset, out: Path) -> list[str]:
    """The paraphrase table of `dataset`'s goal-choice tasks (`lerobot_awm.envs.metaworld.paraphrases`)."""
    suite, _, tasks = dataset.suite_spec.partition(":")
    if suite != "metaworld" or not tasks:
        raise ValueError(
            f"a row flag names {PARAPHRASES}, which exists for Meta-World goal-choice tasks; dataset "
            f"suite_spec {dataset.suite_spec!r}: expected metaworld:<task set or tasks>"
        )
    return [str(bin_dir / "python"), "-m", "lerobot_awm.envs.metaworld.paraphrases", "--tasks", tasks,
            "--out", str(out)]


def train_command(
    experiment: Experiment,
    bin_dir: Path,
    row: Row,
    dataset: Dataset,
    data_root: Path,
    seed: int,
    train_dir: Path,
    paraphrases: Path | None = None,
) -> list[str]:
    """One training run to the largest budget, with a checkpoint at every budget (`paraphrases`: the file
    that replaces PARAPHRASES in the row's flags)."""
    flags = [flag.replace(PARAPHRASES, str(paraphrases)) if paraphrases else flag for flag in row.flags]
    return [
        str(bin_dir / "lerobot-train"),
        f"--policy.type={row.policy}",
        *flags,
        f"--policy.device={experiment.device}",
        "--policy.push_to_hub=false",
        f"--dataset.repo_id=local/{slug(dataset.key)}",
        f"--dataset.root={data_root}",
        f"--output_dir={train_dir}",
        f"--steps={max(experiment.budgets)}",
        f"--batch_size={experiment.batch_size}",
        f"--num_workers={experiment.num_workers}",
        f"--save_freq={experiment.save_freq}",
        "--log_freq=50",
        "--wandb.enable=false",
        f"--seed={seed}",
    ]


def eval_command(
    experiment: Experiment, bin_dir: Path, row: Row, dataset: Dataset, checkpoint: Path, eval_dir: Path
) -> list[str]:
    """One checkpoint on the experiment's scenes, the same for every row and seed."""
    suite, _, tasks = dataset.suite_spec.partition(":")
    if suite not in ENV_TYPES:
        raise ValueError(
            f"dataset suite_spec {dataset.suite_spec!r}: expected a suite of {sorted(ENV_TYPES)}"
        )
    command = [
        str(bin_dir / "lerobot-eval"),
        f"--policy.path={checkpoint}",
        f"--policy.device={experiment.device}",
        f"--env.type={ENV_TYPES[suite]}",
        f"--env.instruction_split={experiment.instruction_split}",
        f"--env.render_size={dataset.render_size}",
        f"--env.seed_split={experiment.seed_split}",
        f"--eval.n_episodes={experiment.eval_episodes}",
        "--eval.batch_size=1",
        "--eval.use_async_envs=false",
        f"--seed={FIRST_SCENE_SEED}",
        f"--output_dir={eval_dir}",
        f"--env.outcomes_file={eval_dir / OUTCOMES_FILE}",
        *([f"--env.cameras={dataset.cameras}"] if dataset.cameras else []),
        *row.eval_flags,
    ]
    return command + ([f"--env.task={tasks}"] if tasks else [])


def diagnose_command(
    bin_dir: Path, checkpoint: Path, heldout: Path, training_data: Path, report_path: Path
) -> list[str]:
    """Diagnose's scores of a checkpoint's world model on held-out expert episodes (its scene probe fit on
    the training data)."""
    return [
        str(bin_dir / "python"),
        "-m",
        "lerobot_awm.tools.diagnose",
        f"--policy-path={checkpoint}",
        f"--dataset-root={heldout}",
        f"--fit-dataset-root={training_data}",
        f"--frames={DIAGNOSE_FRAMES}",
        f"--out={report_path}",
    ]
