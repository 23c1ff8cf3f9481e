"""Hub round trip through LeRobot's own code, offline: push with `lerobot-train --policy.push_to_hub=true`,
pull by repo id from the Hugging Face cache.

Only the network calls are replaced (in the `lerobot-train` subprocess this file starts as a script):
`HfApi.create_repo`, `HfApi.upload_folder` (which copies what would be uploaded into a local folder) and
`RepoCard.validate` (the hub's card check). Everything else is LeRobot's and huggingface_hub's own code.
"""

import fnmatch
import json
import os
import re
import shutil
import sys
from pathlib import Path

import pytest
import torch
from conftest import DATASET_REPO_ID, HUB_REPO_ID

from lerobot_awm.envs.outcomes import summarize

HERE = str(Path(__file__).resolve())
CAPTURE_ENV = "AWM_TEST_HUB_CAPTURE"
PROCESSOR_FILES = {"policy_preprocessor.json", "policy_postprocessor.json"}


def install_fake_hub(capture: Path) -> None:
    """HfApi's repo creation and upload write into `capture/<repo_id>/` instead of the network."""
    from huggingface_hub import HfApi, RepoCard, RepoUrl
    from huggingface_hub.hf_api import CommitInfo

    def create_repo(self, repo_id, **kwargs):
        return RepoUrl(f"https://huggingface.co/{repo_id}")

    def upload_folder(self, *, repo_id, folder_path, allow_patterns=None, ignore_patterns=None, **kwargs):
        target = capture / repo_id
        for path in Path(folder_path).rglob("*"):
            name = str(path.relative_to(folder_path))
            allowed = allow_patterns is None or any(fnmatch.fnmatch(name, p) for p in allow_patterns)
            ignored = any(fnmatch.fnmatch(name, p) for p in ignore_patterns or [])
            if path.is_file() and allowed and not ignored:
                (target / name).parent.mkdir(parents=True, exist_ok=True)
                shutil.copy2(path, target / name)
        return CommitInfo(f"https://huggingface.co/{repo_id}/commit/{'0' * 40}", "upload", "", "0" * 40)

    HfApi.create_repo = create_repo
    HfApi.upload_folder = upload_folder
    RepoCard.validate = lambda self, repo_type=None: None


def cache_as_downloaded(folder: Path, cache: Path, repo_id: str) -> Path:
    """Lay `folder` out as huggingface_hub caches a download of `repo_id` (refs/main -> snapshot)."""
    revision = "1" * 40
    repo = cache / f"models--{repo_id.replace('/', '--')}"
    shutil.copytree(folder, repo / "snapshots" / revision)
    (repo / "refs").mkdir(parents=True)
    (repo / "refs" / "main").write_text(revision)
    return repo / "snapshots" / revision


def test_push_uploads_weights_config_processors_train_config_and_a_card(first_run):
    uploaded = first_run.uploaded
    files = {p.name for p in uploaded.iterdir()}
    assert {"config.json", "model.safetensors", "train_config.json", "README.md"} | PROCESSOR_FILES <= files
    assert json.loads((uploaded / "config.json").read_text())["type"] == "awm_vla"
    card = (uploaded / "README.md").read_text()
    assert "pip install lerobot_policy_awm_vla" in card  # how to install the plugin
    assert DATASET_REPO_ID in card and "awm_vla" in card  # what it was trained on, and as what
    assert "| Training steps | 3 |" in card  # for how long
    # and how well it did: the last evaluation's episodes, as the outcomes file holds them
    evaluated = summarize(first_run.outcomes)["button-press-topdown"]
    assert evaluated["episodes"] == 2
    assert f"| button-press-topdown | 2 | {100 * evaluated['success']:.1f}% |" in card
    train_config = json.loads((uploaded / "train_config.json").read_text())
    assert train_config["steps"] == 3 and train_config["dataset"]["repo_id"] == DATASET_REPO_ID


def test_a_pulled_checkpoint_acts_like_the_local_one(first_run, tmp_path, monkeypatch):
    from huggingface_hub import constants
    from lerobot.datasets.lerobot_dataset import LeRobotDataset
    from lerobot.policies.factory import make_pre_post_processors

    from lerobot_awm import AWMVLAPolicy

    cache = tmp_path / "hub-cache"
    cache_as_downloaded(first_run.uploaded, cache, HUB_REPO_ID)
    monkeypatch.setattr(constants, "HF_HUB_CACHE", str(cache))
    monkeypatch.setattr(constants, "HF_HUB_OFFLINE", True)
    frame = LeRobotDataset(DATASET_REPO_ID, root=first_run.dataset)[5]  # one observation, as recorded
    batch = {k: v[None] if isinstance(v, torch.Tensor) else [v] for k, v in frame.items()}
    actions = []
    for source in (first_run.checkpoint, HUB_REPO_ID):
        policy = AWMVLAPolicy.from_pretrained(source)
        preprocessor, _ = make_pre_post_processors(policy.config, pretrained_path=str(source))
        torch.manual_seed(0)
        actions.append(policy.predict_action_chunk(preprocessor(dict(batch))))
    assert torch.equal(actions[0], actions[1])


def test_lerobot_eval_runs_a_checkpoint_by_repo_id_as_the_local_one(first_run, tmp_path):
    """In the suite's own env: the policy was trained on its video recording (test_video_dataset.py)."""
    from test_cli import run_cli

    cache = tmp_path / "hub-cache"
    cache_as_downloaded(first_run.uploaded, cache, HUB_REPO_ID)
    os.environ["HF_HUB_CACHE"] = str(cache)
    results = []
    try:
        for name, source in (("hub", HUB_REPO_ID), ("local", first_run.checkpoint)):
            run_cli([
                Path(sys.executable).parent / "lerobot-eval", f"--policy.path={source}",
                "--policy.device=cpu",
                "--env.type=awm_metaworld", "--env.task=button-press-topdown", "--env.render_size=48",
                "--env.episode_length=16", "--eval.n_episodes=1", "--eval.batch_size=1",
                "--eval.use_async_envs=false", f"--output_dir={tmp_path / name}",
            ], cwd=tmp_path)  # fmt: skip
            results.append(json.loads((tmp_path / name / "eval_info.json").read_text())["overall"])
    finally:
        del os.environ["HF_HUB_CACHE"]
    assert results[0]["n_episodes"] == 1
    for key in ("avg_sum_reward", "avg_max_reward", "pc_success"):  # same seed, same rollout
        assert results[0][key] == results[1][key], key


def test_a_file_missing_from_the_cached_repo_is_named(first_run, tmp_path, monkeypatch):
    from huggingface_hub import constants

    from lerobot_awm import AWMVLAPolicy

    snapshot = cache_as_downloaded(first_run.uploaded, tmp_path / "hub-cache", HUB_REPO_ID)
    (snapshot / "model.safetensors").unlink()
    monkeypatch.setattr(constants, "HF_HUB_CACHE", str(tmp_path / "hub-cache"))
    monkeypatch.setattr(constants, "HF_HUB_OFFLINE", True)
    with pytest.raises(FileNotFoundError, match=rf"{HUB_REPO_ID}.*model\.safetensors"):
        AWMVLAPolicy.from_pretrained(HUB_REPO_ID)


def test_a_processor_missing_from_the_cached_repo_is_named(first_run, tmp_path, monkeypatch, caplog):
    """The policy still loads; the warning names the repository and the file before LeRobot's processor
    loader fails on it (with a migration hint that does not apply)."""
    from huggingface_hub import constants

    from lerobot_awm import AWMVLAPolicy

    snapshot = cache_as_downloaded(first_run.uploaded, tmp_path / "hub-cache", HUB_REPO_ID)
    (snapshot / "policy_preprocessor.json").unlink()
    monkeypatch.setattr(constants, "HF_HUB_CACHE", str(tmp_path / "hub-cache"))
    monkeypatch.setattr(constants, "HF_HUB_OFFLINE", True)
    with caplog.at_level("WARNING", logger="lerobot_awm.policy.checkpoints"):
        AWMVLAPolicy.from_pretrained(HUB_REPO_ID)
    assert re.search(rf"{HUB_REPO_ID}.*policy_preprocessor\.json.* is missing", caplog.text)
    assert "policy_postprocessor.json` is missing" not in caplog.text


if __name__ == "__main__":
    if sys.argv[1:2] != ["--lerobot-train"]:
        raise SystemExit(f"usage: {sys.argv[0]} --lerobot-train <lerobot-train args>")
    install_fake_hub(Path(os.environ[CAPTURE_ENV]))
    from lerobot.scripts.lerobot_train import main

    sys.argv = ["lerobot-train", *sys.argv[2:]]
    main()
