import os
import sys
from dataclasses import dataclass
from pathlib import Path

import pytest

# Tests run offline and render MuJoCo on the CPU.
os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("TOKENIZERS_PARALLELISM", "false")


@dataclass
class FirstRun:
    """What a user's first run leaves: a small video dataset, and a 3-step `lerobot-train` on it that
    evaluated in simulation, pushed to the hub (intercepted, test_hub.py) and logged to an offline wandb
    run."""

    dataset: Path  # LeRobotDataset, cameras stored as MP4
    train_dir: Path  # lerobot-train's output_dir
    checkpoint: Path  # train_dir/checkpoints/last/pretrained_model
    uploaded: Path  # what the push would have uploaded
    train_stderr: str
    outcomes: Path  # the outcomes file of the run's evaluation (--env.outcomes_file)


DATASET_REPO_ID = "local/mw_video"
HUB_REPO_ID = "awm-tests/tiny-awm-vla"


@pytest.fixture(scope="session")
def first_run(tmp_path_factory) -> FirstRun:
    """One training run shared by the hub, video-dataset and wandb tests: each LeRobot process costs 15-25 s
    of imports here."""
    from test_cli import TINY_POLICY_FLAGS, run_cli
    from test_hub import CAPTURE_ENV

    from lerobot_awm.envs import recording

    tmp = tmp_path_factory.mktemp("first_run")
    dataset = tmp / "mw_video"
    recording.main([
        "--suite", "metaworld:button-press-topdown", "--episodes-per-task", "2", "--root", str(dataset),
        "--repo-id", DATASET_REPO_ID, "--render-size", "48", "--use-videos",
    ])  # fmt: skip
    capture = tmp / "uploaded"
    os.environ[CAPTURE_ENV] = str(capture)
    try:
        trained = run_cli([
            sys.executable, Path(__file__).parent / "test_hub.py", "--lerobot-train", "--policy.type=awm_vla",
            "--policy.device=cpu", "--policy.push_to_hub=true", f"--policy.repo_id={HUB_REPO_ID}",
            f"--dataset.repo_id={DATASET_REPO_ID}", f"--dataset.root={dataset}",
            f"--output_dir={tmp / 'train'}",
            "--steps=3", "--batch_size=4", "--num_workers=0", "--save_freq=3", "--log_freq=1",
            "--wandb.enable=true", "--wandb.mode=offline", *TINY_POLICY_FLAGS,
            # An evaluation at the last step (two 5-step episodes), recorded for the model card.
            "--env.type=awm_metaworld", "--env.task=button-press-topdown", "--env.render_size=48",
            "--env.episode_length=5", f"--env.outcomes_file={tmp / 'outcomes.jsonl'}", "--env_eval_freq=3",
            "--eval.n_episodes=2", "--eval.batch_size=2",
        ], cwd=tmp)  # fmt: skip
    finally:
        del os.environ[CAPTURE_ENV]
    train_dir = tmp / "train"
    return FirstRun(dataset, train_dir, train_dir / "checkpoints" / "last" / "pretrained_model",
                    capture / HUB_REPO_ID, trained.stderr, tmp / "outcomes.jsonl")
