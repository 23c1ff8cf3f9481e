"""Cameras stored as video, as LeRobot's hub datasets store them: record, train, evaluate end to end."""

import json
import sys
from pathlib import Path

import pytest

pytest.importorskip("metaworld")

from test_cli import TINY_POLICY_FLAGS, run_cli

BIN = Path(sys.executable).parent


def test_a_video_dataset_records_trains_and_evaluates(tmp_path):
    root = tmp_path / "mw_video"
    run_cli([
        sys.executable, "-m", "lerobot_awm.envs.recording", "--suite", "metaworld:button-press-topdown",
        "--episodes-per-task", "2", "--root", str(root), "--repo-id", "local/mw_video",
        "--render-size", "48", "--use-videos",
    ], cwd=tmp_path)  # fmt: skip
    info = json.loads((root / "meta" / "info.json").read_text())
    assert info["features"]["observation.images.front"]["dtype"] == "video"
    assert list(root.glob("videos/**/*.mp4"))

    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    dataset = LeRobotDataset(
        "local/mw_video", root=root, delta_timestamps={"observation.images.front": [0.0, 0.2]}
    )
    frames = dataset[5]["observation.images.front"]
    assert frames.shape == (2, 3, 48, 48) and 0.0 <= frames.min() and frames.max() <= 1.0 and frames.std() > 0

    trained = run_cli([
        BIN / "lerobot-train", "--policy.type=awm_vla", "--policy.device=cpu", "--policy.push_to_hub=false",
        "--dataset.repo_id=local/mw_video", f"--dataset.root={root}", f"--output_dir={tmp_path / 'train'}",
        "--steps=2", "--batch_size=4", "--num_workers=0", "--save_freq=2", "--log_freq=1",
        "--wandb.enable=false", *TINY_POLICY_FLAGS,
    ], cwd=tmp_path)  # fmt: skip
    assert (
        "Traceback" not in trained.stderr
    )  # torchcodec loads (scripts/setup.sh) or LeRobot falls back quietly
    checkpoint = tmp_path / "train" / "checkpoints" / "last" / "pretrained_model"
    run_cli([
        BIN / "lerobot-eval", f"--policy.path={checkpoint}", "--policy.device=cpu",
        "--env.type=awm_metaworld", "--env.task=button-press-topdown", "--env.render_size=48",
        "--env.episode_length=16",
        "--eval.n_episodes=1", "--eval.batch_size=1", "--eval.use_async_envs=false",
        f"--output_dir={tmp_path / 'eval'}",
    ], cwd=tmp_path)  # fmt: skip
    assert json.loads((tmp_path / "eval" / "eval_info.json").read_text())["overall"]["n_episodes"] == 1
