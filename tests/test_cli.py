"""LeRobot's own CLIs and factory find and run the plugin, in a fresh process as a user would.

Every process that imports LeRobot spends 15-25 s here on imports alone, so the checks that need nothing but
a fresh interpreter share one (`fresh_process`): this file, run as a script, imports the package first (the
env-import and MUJOCO_GL checks need a clean interpreter), builds an env, resolves the plugin through
LeRobot's factory, and then calls the entry points that the `lerobot-train` and `lerobot-eval` console
scripts call, with a user's arguments and their terminal output captured per call.
"""

import json
import os
import subprocess
import sys
import traceback
from pathlib import Path

import numpy as np
import pytest

HERE = Path(__file__).resolve()
BIN = Path(sys.executable).parent
TINY_POLICY_FLAGS = [
    "--policy.hidden_dim=32", "--policy.num_heads=2", "--policy.cnn_channels=[8,16]",
    "--policy.num_vl_queries=8", "--policy.num_future_tokens=8", "--policy.dit_layers=4",
    "--policy.alignment_layer=3", "--policy.future_offset=4",
]
SIMULATORS = ("mujoco", "metaworld", "gym_aloha", "dm_control")
# (name, console script, arguments): lerobot-train's calls first, as lerobot-eval's configures logging.
CLI_CALLS = [
    ("train_help", "lerobot-train", ["--policy.type=awm_vla", "--help"]),
    ("hidden_dim", "lerobot-train",
     ["--policy.type=awm_vla", "--policy.hidden_dim=130", "--policy.num_heads=4"]),
    ("loss_weighting", "lerobot-train", ["--policy.type=awm_vla", "--policy.loss_weighting=magic"]),
    ("render_size", "lerobot-eval",
     ["--policy.path=unused", "--env.type=awm_metaworld", "--env.render_size=8"]),
    ("unknown_task", "lerobot-eval",
     ["--policy.path=unused", "--env.type=awm_metaworld", "--env.task=button-press"]),
]


def run_cli(args, cwd, timeout=600, environment=None):
    base = os.environ if environment is None else environment
    env = {**base, "HF_HUB_OFFLINE": "1", "OMP_NUM_THREADS": "2", "WANDB_MODE": "disabled"}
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
    from lerobot_awm.tools.training_plot import parse_training_log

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


@pytest.fixture(scope="module")
def fresh_process(tmp_path_factory):
    """What one fresh interpreter saw (see `fresh_process_checks`), read from the JSON it wrote."""
    out = tmp_path_factory.mktemp("fresh")
    headless = {k: v for k, v in os.environ.items() if k not in ("MUJOCO_GL", "DISPLAY")}
    run_cli([sys.executable, HERE, "--fresh-process", out], cwd=out, environment=headless)
    return json.loads((out / "report.json").read_text())


def test_package_import_registers_envs_without_simulators_or_environment_variables(fresh_process):
    imported = fresh_process["import"]
    assert {"awm_metaworld", "awm_aloha"} <= set(imported["env_types"])
    assert imported["simulators"] == [] and not imported["sets_mujoco_gl"]


def test_building_an_env_picks_egl_before_mujoco_is_imported(fresh_process):
    """lerobot-eval renders on a headless machine: building an env sets MUJOCO_GL=egl, not the import."""
    assert fresh_process["env"] == {"MUJOCO_GL": "egl", "gl_context": "mujoco.egl"}


def test_factory_resolves_config_policy_and_processors(fresh_process):
    assert fresh_process["factory"] == [
        "AWMVLAConfig", "AWMVLAPolicy", "lerobot_awm.policy.modeling_awm_vla", "policy_preprocessor",
        "policy_postprocessor",
    ]


def test_train_help_lists_every_field_with_its_explanation(fresh_process):
    call = fresh_process["cli"]["train_help"]
    assert call["exit"] == 0
    for field, words in [("future_offset", "frames ahead"),
                         ("global_alignment_weight", "Weight of the global"),
                         ("ema_decay", "EMA rate"), ("num_future_tokens", "future tokens"),
                         ("alignment_layer", "read after")]:
        assert f"--policy.{field}" in call["output"] and words in call["output"], field


@pytest.mark.parametrize(("call", "words"), [
    ("hidden_dim", "`num_heads` = 4; expected a divisor of hidden_dim=130"),
    ("loss_weighting", "`loss_weighting` = 'magic'; expected one of ('fixed', 'mgda', 'mgda_ub')"),
])
def test_config_errors_reach_the_cli_user_in_our_words(fresh_process, call, words):
    # draccus would otherwise end with "Couldn't instantiate class ... using the given arguments" alone.
    result = fresh_process["cli"][call]
    assert result["exit"] != 0 and words in result["output"], result


@pytest.mark.parametrize(("call", "message"), [
    ("render_size", ["render_size: expected an int in [32, 512] (pixels), got 8"]),
    ("unknown_task", ["task: unknown Meta-World task or task set 'button-press'", "task sets: ['all',",
                      "tasks: ['button-press-topdown',"]),
])
def test_env_config_errors_end_lerobot_eval_in_one_line_without_a_traceback(fresh_process, call, message):
    # lerobot-eval's `env` is not Optional: draccus's "Couldn't instantiate class" escaped as a traceback.
    result = fresh_process["cli"][call]
    last_line = result["output"].strip().splitlines()[-1]
    assert result["exit"] == 1 and last_line.startswith("error: AwmMetaWorldEnv: "), result
    assert all(words in last_line for words in message), result
    assert "Traceback" not in result["output"] and result["output"].count(message[0]) == 1, result


# --- the fresh process ---------------------------------------------------------------------------------


def call_entry_point(script: str, args: list[str], log: Path) -> int:
    """Run a console script's entry point as the script would (`sys.exit(main())`), with its stdout and
    stderr (file descriptors 1 and 2: logging and C code too) written to `log`. Returns the exit code."""
    import importlib.metadata

    (entry,) = importlib.metadata.entry_points(group="console_scripts", name=script)
    sys.argv = [script, *args]
    saved = os.dup(1), os.dup(2)
    with log.open("w") as sink:
        sys.stdout.flush(), sys.stderr.flush()
        os.dup2(sink.fileno(), 1), os.dup2(sink.fileno(), 2)
        try:
            entry.load()()
            code = 0
        except SystemExit as stop:
            code = stop.code if isinstance(stop.code, int) else (0 if stop.code is None else 1)
        except Exception:  # what the interpreter does with an uncaught exception: a traceback, exit 1
            traceback.print_exc()
            code = 1
        finally:
            sys.stdout.flush(), sys.stderr.flush()
            os.dup2(saved[0], 1), os.dup2(saved[1], 2)
    return code


def fresh_process_checks(out: Path) -> None:
    import lerobot_awm  # noqa: F401, I001  (first: no LeRobot module is imported yet)
    from lerobot.envs.configs import EnvConfig

    report = {"import": {
        "env_types": sorted(EnvConfig.get_known_choices()),
        "simulators": [m for m in SIMULATORS if m in sys.modules],
        "sets_mujoco_gl": "MUJOCO_GL" in os.environ,
    }}
    from lerobot.envs.factory import make_env, make_env_config

    make_env(make_env_config("awm_metaworld", task="reach", render_size=32), n_envs=1)
    import mujoco

    report["env"] = {"MUJOCO_GL": os.environ.get("MUJOCO_GL"), "gl_context": mujoco.GLContext.__module__}

    from lerobot.configs.types import FeatureType, PolicyFeature
    from lerobot.policies.factory import get_policy_class, make_policy_config, make_pre_post_processors
    from lerobot.utils.import_utils import register_third_party_plugins

    register_third_party_plugins()
    config = make_policy_config("awm_vla", device="cpu", input_features={
        "observation.image": PolicyFeature(FeatureType.VISUAL, (3, 32, 32)),
        "observation.state": PolicyFeature(FeatureType.STATE, (2,))},
        output_features={"action": PolicyFeature(FeatureType.ACTION, (2,))})
    policy_class = get_policy_class("awm_vla")
    preprocessor, postprocessor = make_pre_post_processors(config)
    report["factory"] = [type(config).__name__, policy_class.__name__, policy_class.__module__,
                         preprocessor.name, postprocessor.name]

    dataset = ["--dataset.repo_id=local/none", f"--dataset.root={out / 'none'}"]
    report["cli"] = {}
    for name, script, args in CLI_CALLS:
        log = out / f"{name}.log"
        code = call_entry_point(script, [*args, *(dataset if script == "lerobot-train" else [])], log)
        report["cli"][name] = {"exit": code, "output": log.read_text()}
    (out / "report.json").write_text(json.dumps(report))


if __name__ == "__main__":
    if sys.argv[1:2] != ["--fresh-process"]:
        raise SystemExit(f"usage: {sys.argv[0]} --fresh-process OUT_DIR")
    fresh_process_checks(Path(sys.argv[2]))
