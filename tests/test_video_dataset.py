"""Cameras stored as video, as LeRobot's hub datasets store them: the first run (conftest.py) records one
and trains on it; test_hub.py evaluates that policy in the suite's env through lerobot-eval."""

import json

from conftest import DATASET_REPO_ID


def test_a_video_dataset_records_decodes_and_trains(first_run):
    root = first_run.dataset
    info = json.loads((root / "meta" / "info.json").read_text())
    assert info["features"]["observation.images.front"]["dtype"] == "video"
    assert list(root.glob("videos/**/*.mp4"))

    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    dataset = LeRobotDataset(
        DATASET_REPO_ID, root=root, delta_timestamps={"observation.images.front": [0.0, 0.2]}
    )
    frames = dataset[5]["observation.images.front"]
    assert frames.shape == (2, 3, 48, 48) and 0.0 <= frames.min() and frames.max() <= 1.0 and frames.std() > 0
    # torchcodec loads (scripts/setup.sh) or LeRobot falls back quietly
    assert "Traceback" not in first_run.train_stderr
    assert (first_run.checkpoint / "model.safetensors").is_file()
