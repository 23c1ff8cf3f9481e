"""LeRobot's own CLIs and factory find and run the plugin (fresh subprocesses, as a user would)."""

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from lerobot_awm.training_plot import parse_training_log

BIN = Path(sys.executable).parent
TINY_POLICY_FLAGS = [
    "--policy.hidden_dim=32", "--policy.num_heads=2", "--policy.cnn_channels=[8,16]",
    "--policy.num_vl_queries=8", "--policy.num_future_tokens=8", "--policy.dit_layers=4",
    "--policy.alignment_layer=3", "--policy.future_offset=4",
]


def run_cli(args, cwd, timeout=600):
    env = {**os.environ, "HF_HUB_OFFLINE": "1", "OMP_NUM_THREADS": "2", "WANDB_MODE": "disabled"}
    result = subprocess.run(args, cwd=cwd, env=env, capture_output=True, text=True, timeout=timeout)
    assert result.returncode == 0, (
        f"{' '.join(map(str, args))} failed:\n{result.stdout[-3000:]}\n{result.stderr[-6000:]}"
    )
    return result


def make_pusht_like_dataset(root: Path, episodes: int = 2, length: int = 12):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    features = {
        "observation.image": {
            "dtype": "image", "shape": (96, 96, 3), "names": ["height", "width", "channel"]
        },
        "observation.state": {"dtype": "float32", "shape": (2,), "names": None},
        "action": {"dtype": "float32", "shape": (2,), "names": None},
    }
    dataset = LeRobotDataset.create(
        repo_id="local/tiny_pusht", fps=10, features=features, root=root, use_videos=False
    )
    rng = np.random.default_rng(0)
    for episode in range(episodes):
        for _ in range(length):
            state = rng.uniform(0, 512, size=2).astype(np.float32)
            dataset.add_frame({
                "observation.image": rng.integers(0, 255, size=(96, 96, 3), dtype=np.uint8),
                "observation.state": state,
                "action": (state + rng.normal(0, 5, size=2)).astype(np.float32),
                "task": "push the T onto the target" if episode % 2 == 0 else "move the T block to the goal",
            })
        dataset.save_episode()
    dataset.finalize()
    return root


def test_train_help_lists_every_field_with_its_explanation(tmp_path):
    out = run_cli([BIN / "lerobot-train", "--policy.type=awm_vla", "--help"], cwd=tmp_path).stdout
    for field, words in [("future_offset", "frames ahead"),
                         ("global_alignment_weight", "Weight of the global"),
                         ("ema_decay", "EMA rate"), ("num_future_tokens", "future tokens"),
                         ("alignment_layer", "read after")]:
        assert f"--policy.{field}" in out and words in out, field


def test_factory_resolves_config_policy_and_processors(tmp_path):
    code = """
from lerobot.utils.import_utils import register_third_party_plugins
register_third_party_plugins()
from lerobot.policies.factory import get_policy_class, make_policy_config, make_pre_post_processors
from lerobot.configs.types import FeatureType, PolicyFeature
cfg = make_policy_config("awm_vla", device="cpu", input_features={
    "observation.image": PolicyFeature(FeatureType.VISUAL, (3, 32, 32)),
    "observation.state": PolicyFeature(FeatureType.STATE, (2,))},
    output_features={"action": PolicyFeature(FeatureType.ACTION, (2,))})
cls = get_policy_class("awm_vla")
pre, post = make_pre_post_processors(cfg)
print(type(cfg).__name__, cls.__name__, cls.__module__, pre.name, post.name)
"""
    out = run_cli([sys.executable, "-c", code], cwd=tmp_path).stdout.split()
    assert out[:3] == ["AWMVLAConfig", "AWMVLAPolicy", "lerobot_awm.modeling_awm_vla"]


@pytest.mark.slow
def test_lerobot_train_then_lerobot_eval_end_to_end(tmp_path):
    dataset_root = make_pusht_like_dataset(tmp_path / "data")
    out_dir = tmp_path / "train"
    trained = run_cli([
        BIN / "lerobot-train", "--policy.type=awm_vla", "--policy.device=cpu", "--policy.push_to_hub=false",
        "--dataset.repo_id=local/tiny_pusht", f"--dataset.root={dataset_root}", f"--output_dir={out_dir}",
        "--steps=3", "--batch_size=4", "--num_workers=0", "--save_freq=3", "--log_freq=1",
        "--wandb.enable=false", *TINY_POLICY_FLAGS,
    ], cwd=tmp_path)
    logged = parse_training_log(trained.stdout + trained.stderr)  # every sub-loss and weight, as numbers
    for name in ("loss", "loss_fm", "loss_align", "weight_fm", "weight_align", "align_cosine"):
        assert [step for step, _ in logged[name]] == [1, 2, 3], name
    checkpoint = out_dir / "checkpoints" / "last" / "pretrained_model"
    files = sorted(p.name for p in checkpoint.iterdir())
    assert {
        "config.json", "model.safetensors", "policy_preprocessor.json", "policy_postprocessor.json"
    } <= set(files)
    assert json.loads((checkpoint / "config.json").read_text())["type"] == "awm_vla"

    eval_dir = tmp_path / "eval"
    run_cli([
        BIN / "lerobot-eval", f"--policy.path={checkpoint}", "--policy.device=cpu", "--env.type=pusht",
        "--env.observation_height=96", "--env.observation_width=96", "--env.episode_length=16",
        "--eval.n_episodes=1", "--eval.batch_size=1", "--eval.use_async_envs=false",
        f"--output_dir={eval_dir}",
    ], cwd=tmp_path)
    info = json.loads((eval_dir / "eval_info.json").read_text())
    assert info["overall"]["n_episodes"] == 1


@pytest.mark.parametrize(("cli", "flags", "words"), [
    ("lerobot-train", ["--policy.type=awm_vla", "--policy.hidden_dim=130", "--policy.num_heads=4"],
     "`num_heads` = 4; expected a divisor of hidden_dim=130"),
    ("lerobot-train", ["--policy.type=awm_vla", "--policy.loss_weighting=magic"],
     "`loss_weighting` = 'magic'; expected one of ('fixed', 'mgda', 'mgda_ub')"),
    ("lerobot-eval", ["--policy.path=unused", "--env.type=awm_metaworld", "--env.render_size=8"],
     "render_size: expected an int in [32, 512] (pixels), got 8"),
])
def test_config_errors_reach_the_cli_user_in_our_words(tmp_path, cli, flags, words):
    # draccus would otherwise end with "Couldn't instantiate class ... using the given arguments" alone.
    env = {**os.environ, "HF_HUB_OFFLINE": "1", "WANDB_MODE": "disabled"}
    dataset = ["--dataset.repo_id=local/none", f"--dataset.root={tmp_path / 'none'}"]
    args = [BIN / cli, *flags, *(dataset if cli == "lerobot-train" else [])]
    result = subprocess.run(args, cwd=tmp_path, env=env, capture_output=True, text=True, timeout=300)
    assert result.returncode != 0 and words in result.stdout + result.stderr
