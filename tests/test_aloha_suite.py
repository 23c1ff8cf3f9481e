"""ALOHA suite: registration, arguments, experts, fidelity to gym-aloha, annotations, seeds, recording."""

import os
import subprocess
import sys
from types import SimpleNamespace

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("HF_HUB_OFFLINE", "1")

import numpy as np
import pytest

pytest.importorskip("gym_aloha")

from lerobot.datasets.lerobot_dataset import LeRobotDataset
from lerobot.envs.factory import make_env, make_env_config
from lerobot.envs.utils import env_to_policy_features, preprocess_observation
from lerobot.utils.constants import ACTION

import lerobot_awm  # noqa: F401  (registers the env types)
from lerobot_awm.envs import recording
from lerobot_awm.envs.aloha.config import AwmAlohaEnv
from lerobot_awm.envs.aloha.env import AlohaEnv
from lerobot_awm.envs.aloha.expert import AlohaExpert
from lerobot_awm.envs.aloha.tasks import NUM_SLOTS, SUITE, TASKS
from lerobot_awm.envs.suites import SEEDS_PER_SPLIT, get_suite, sim_seed
from lerobot_awm.policy.objects import OBJECT_VOCABULARY

resolve_tasks = SUITE.resolve_tasks

SMALL = {"render_size": 32}
DATASET_DEFAULT_KEYS = {"timestamp", "frame_index", "episode_index", "index", "task_index"}


def _env(task="transfer_cube", **kwargs):
    return AlohaEnv(task, **{**SMALL, **kwargs})


def _run_expert(env, seed):
    """Roll the expert out from `seed` -> (success, steps, executed actions, observations)."""
    obs, _ = env.reset(seed=seed)
    expert = AlohaExpert(env)
    expert.reset()
    actions, observations = [], [obs]
    while True:
        actions.append(expert.act())
        obs, _, terminated, truncated, info = env.step(actions[-1])
        observations.append(obs)
        if terminated or truncated:
            return info["is_success"], len(actions), actions, observations


def test_registration_module_imports_no_simulator():
    """`aloha.config` and `aloha.tasks` are imported with the package: their module-level imports must stay
    light (simulator modules are imported when an env is built). test_cli.py checks it at run time, in a
    fresh interpreter."""
    import ast
    import inspect

    from lerobot_awm.envs import suites
    from lerobot_awm.envs.aloha import config, tasks

    heavy = {
        "mujoco",
        "gym_aloha",
        "dm_control",
        "lerobot_awm.envs.aloha.env",
        "lerobot_awm.envs.aloha.expert",
    }
    top_level = set()
    for module in (config, tasks, suites):
        for node in ast.parse(inspect.getsource(module)).body:
            if isinstance(node, ast.Import):
                top_level |= {alias.name for alias in node.names}
            elif isinstance(node, ast.ImportFrom):
                top_level.add(node.module)
    assert not {m for m in top_level for h in heavy if m == h or m.startswith(h + ".")}
    assert isinstance(make_env_config("awm_aloha", task="insertion"), AwmAlohaEnv)
    assert get_suite("aloha") is SUITE


def test_task_names_and_phrasing_splits():
    assert resolve_tasks("all") == ["transfer_cube", "insertion"]
    assert resolve_tasks("insertion,aloha_transfer_cube,insertion") == ["insertion", "transfer_cube"]
    for spec in TASKS.values():
        train, heldout = set(spec.train_instructions), set(spec.heldout_instructions)
        assert not train & heldout and len(train) >= 3
        assert len(heldout) / (len(train) + len(heldout)) >= 0.3
        assert all(name in OBJECT_VOCABULARY for name in spec.objects)


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"task": "fold_towel"}, "task"),
        ({"task": "all"}, "task"),  # several tasks are not one env
        ({"render_size": 8}, "render_size"),
        ({"render_size": 64.0}, "render_size"),
        ({"cameras": "overhead,side"}, "cameras"),
        ({"cameras": "top,top"}, "cameras"),
        ({"instruction_split": "test"}, "instruction_split"),
        ({"seed_split": "val"}, "seed_split"),
        ({"episode_length": 0}, "episode_length"),
        ({"render_mode": "human"}, "render_mode"),
    ],
)
def test_env_bad_arguments_name_the_field(kwargs, field):
    kwargs = {"task": "transfer_cube", **kwargs}
    with pytest.raises(ValueError, match=field):
        AlohaEnv(kwargs.pop("task"), **kwargs)


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"task": "transfer_cube,fold"}, "fold"),
        ({"render_size": 2048}, "render_size"),
        ({"fps": 30}, "fps"),
        ({"instruction_split": "novel"}, "instruction_split"),
        ({"cameras": ""}, "cameras"),
        ({"episode_length": -3}, "episode_length"),
    ],
)
def test_config_bad_arguments_name_the_field(kwargs, field):
    with pytest.raises(ValueError, match=field):
        AwmAlohaEnv(**kwargs)


def test_bad_step_and_seed_inputs():
    env = _env()
    with pytest.raises(RuntimeError, match="reset"):
        env.step(np.zeros(14, dtype=np.float32))
    env.reset(seed=0)
    with pytest.raises(ValueError, match="action"):
        env.step(np.zeros(7, dtype=np.float32))
    with pytest.raises(ValueError, match="action"):
        env.step(np.full(14, np.nan, dtype=np.float32))
    with pytest.raises(ValueError, match="seed"):
        env.reset(seed=SEEDS_PER_SPLIT)
    with pytest.raises(TypeError, match="seed"):
        sim_seed(1.5, "train")
    with pytest.raises(TypeError, match="env"):
        AlohaExpert(SimpleNamespace(unwrapped="not an env"))
    env.close()


@pytest.mark.parametrize(("suite", "task"), [("aloha", "transfer_cube"), ("metaworld", "reach")])
def test_every_suite_rejects_non_finite_actions_and_clips_out_of_range_ones(suite, task):
    """One action contract in every suite (the env base class): a NaN or inf is an error naming the action,
    a value beyond the action space acts as the bound."""
    if suite == "metaworld":
        pytest.importorskip("metaworld")
    make = get_suite(suite).make_env
    env, reference = make(task, **SMALL), make(task, **SMALL)
    try:
        env.reset(seed=1)
        reference.reset(seed=1)
        low, high = env.action_space.low, env.action_space.high  # (A,) each
        for bad in (np.nan, np.inf):
            action = (low + high) / 2
            action[0] = bad
            with pytest.raises(
                ValueError, match=r"action: expected shape .* of finite values .*got non-finite"
            ):
                env.step(action)
        beyond = np.where(np.arange(len(low)) % 2 == 0, high + 1.0, low - 1.0).astype(np.float32)
        obs, *_ = env.step(beyond)
        expected, *_ = reference.step(np.clip(beyond, low, high))
        np.testing.assert_array_equal(obs["agent_pos"], expected["agent_pos"])
        np.testing.assert_array_equal(obs["objects.pose"], expected["objects.pose"])
    finally:
        env.close()
        reference.close()


def test_expert_transfers_the_cube_on_eval_seeds():
    env = _env(seed_split="eval", episode_length=180)
    outcomes = [_run_expert(env, seed)[:2] for seed in range(4)]
    env.close()
    successes = [ok for ok, _ in outcomes]
    assert np.mean(successes) >= 0.9, outcomes
    assert all(steps < 180 for ok, steps in outcomes if ok)  # terminated on success, not truncated


def test_expert_inserts_the_peg_on_eval_seeds():
    env = _env("insertion", seed_split="eval", episode_length=220)
    successes = [_run_expert(env, seed)[0] for seed in range(3)]
    env.close()
    assert np.mean(successes) >= 0.9, successes


@pytest.mark.parametrize(
    ("task", "gym_id"),
    [("transfer_cube", "gym_aloha/AlohaTransferCube-v0"), ("insertion", "gym_aloha/AlohaInsertion-v0")],
)
def test_expert_actions_succeed_in_gym_aloha_itself(task, gym_id):
    """The 14-d actions mean the same in gym-aloha's own env (what LeRobot's `aloha` type runs): replayed
    open-loop on the same scene they follow the same joint trajectory and succeed at the same step."""
    import gym_aloha  # noqa: F401  (registers its envs)
    import gymnasium as gym

    env = _env(task, seed_split="train")  # train seed s is gym-aloha's scene seed s
    ok, steps, actions, observations = _run_expert(env, seed=2)
    env.close()
    assert ok
    stock = gym.make(gym_id, obs_type="pixels_agent_pos", disable_env_checker=True)
    sim_task = stock.unwrapped._env.task
    # gym-aloha renders three 640x480 cameras per step; the physics does not depend on them, skip them.
    sim_task.get_observation = lambda physics: {
        "qpos": sim_task.get_qpos(physics),
        "images": {"top": np.zeros((2, 2, 3), dtype=np.uint8)},
    }
    stock.reset(seed=2)
    for t, action in enumerate(actions):
        obs, _, _, _, info = stock.step(action)
        np.testing.assert_allclose(obs["agent_pos"], observations[t + 1]["agent_pos"], atol=1e-4)
    assert info["is_success"]
    stock.close()


def test_observations_follow_the_layout_and_annotations_track_the_scene():
    env = _env(cameras="overhead,angle")
    obs, _ = env.reset(seed=5)
    assert obs.keys() == env.observation_space.spaces.keys()
    assert env.observation_space.contains(obs)
    assert obs["pixels"]["overhead"].std() > 5  # a scene, not a black frame
    names = TASKS["transfer_cube"].objects
    assert obs["objects.class_id"].tolist() == [OBJECT_VOCABULARY.index(n) for n in names] + [-1.0]
    assert obs["objects.present"].tolist() == [1.0, 1.0, 1.0, 0.0]
    cube_pos, _ = env.object_pose("cube")
    np.testing.assert_allclose(obs["objects.pose"][2, :3], cube_pos, atol=1e-6)
    for cam in ("overhead", "angle"):
        boxes = obs[f"objects.box.{cam}"]  # (K, 4)
        assert np.all(boxes[:3, 2] > boxes[:3, 0]) and np.all(boxes[:3, 3] > boxes[:3, 1]), cam
        assert np.all(boxes[3] == 0)
        assert (boxes[2, 2] - boxes[2, 0]) < 0.2  # the cube is small in the image

    # while the expert works, the cube's slot rises off the table and its box moves
    ok, _, _, observations = _run_expert(env, seed=5)
    heights = [o["objects.pose"][2, 2] for o in observations]
    assert ok and max(heights) > 0.15 and observations[0]["objects.pose"][2, 2] < 0.06
    assert not np.allclose(
        observations[0]["objects.box.overhead"][2], observations[-1]["objects.box.overhead"][2]
    )
    env.close()


def test_seeds_are_deterministic_and_splits_disjoint():
    env = _env(seed_split="train")
    a, _ = env.reset(seed=7)
    text_a = env.task_description
    b, _ = env.reset(seed=7)
    np.testing.assert_array_equal(a["objects.pose"], b["objects.pose"])
    np.testing.assert_array_equal(a["pixels"]["overhead"], b["pixels"]["overhead"])
    assert env.task_description == text_a
    c, _ = env.reset(seed=8)
    assert not np.allclose(a["objects.pose"][2], c["objects.pose"][2])
    env.close()
    eval_env = _env(seed_split="eval")
    d, _ = eval_env.reset(seed=7)
    assert not np.allclose(a["objects.pose"][2], d["objects.pose"][2])
    eval_env.close()
    train_seeds = {sim_seed(s, "train") for s in (0, 1, SEEDS_PER_SPLIT - 1)}
    assert not train_seeds & {sim_seed(s, "eval") for s in (0, 1, SEEDS_PER_SPLIT - 1)}


def test_instruction_split_draws_only_its_phrasings():
    for split in ("train", "heldout"):
        env = _env("insertion", instruction_split=split)
        drawn = set()
        for seed in range(12):
            env.reset(seed=seed)
            drawn.add(env.task_description)
        env.close()
        assert drawn <= set(TASKS["insertion"].instructions(split)) and len(drawn) >= 2, split


def test_novel_appearance_recolours_table_and_robot_only():
    plain, novel = _env(), _env(novel_appearance=True)
    a, _ = plain.reset(seed=3)
    b, _ = novel.reset(seed=3)
    table = plain.model.body("table").id
    table_geoms = plain.model.geom_bodyid == table
    assert not np.allclose(plain.model.geom_rgba[table_geoms], novel.model.geom_rgba[table_geoms])
    cube = plain.model.geom("red_box").id
    np.testing.assert_array_equal(plain.model.geom_rgba[cube], novel.model.geom_rgba[cube])
    assert np.abs(a["pixels"]["overhead"].astype(int) - b["pixels"]["overhead"]).mean() > 5
    np.testing.assert_array_equal(a["objects.pose"], b["objects.pose"])
    plain.close()
    novel.close()


def test_lerobot_factory_builds_one_group_per_task_and_observations_match_features():
    cfg = make_env_config("awm_aloha", task="transfer_cube,insertion", render_size=32, episode_length=3)
    envs = make_env(cfg, n_envs=2)
    assert list(envs) == ["transfer_cube", "insertion"]
    features = env_to_policy_features(cfg)
    for group, tasks in envs.items():
        vec = tasks[0]
        obs, _ = vec.reset(seed=[0, 1])
        batch = preprocess_observation(obs)
        assert set(batch) == set(features) - {ACTION}, group
        for key, value in batch.items():
            assert tuple(value.shape[1:]) == features[key].shape, key
        texts = vec.call("task_description")
        assert set(texts) <= set(TASKS[group].train_instructions)
        for _ in range(3):
            _, _, terminated, truncated, _ = vec.step(np.stack([vec.single_action_space.sample()] * 2))
        assert np.all(truncated | terminated)
        assert vec.call("_max_episode_steps")[0] == 3
        vec.close()


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    root = tmp_path_factory.mktemp("rec") / "aloha"
    summary = recording.main(
        [
            "--suite", "aloha:transfer_cube",
            "--episodes-per-task", "1",
            "--root", str(root),
            "--repo-id", "local/aloha_test",
            "--seed", "4",
            "--render-size", "32",
            "--cameras", "overhead,right_wrist",
            "--episode-length", "180",
        ]
    )  # fmt: skip
    return root, summary


def test_recorded_dataset_loads_with_expected_keys_shapes_and_tasks(recorded):
    root, summary = recorded
    ds = LeRobotDataset("local/aloha_test", root=root)
    assert ds.num_episodes == 1 and ds.fps == SUITE.fps
    assert summary.counts["transfer_cube"].kept == 1
    assert ds.num_frames == summary.counts["transfer_cube"].kept_frames < 180

    # Env observations, as the policy sees them in lerobot-eval, and dataset features agree key for key.
    cfg = AwmAlohaEnv(task="transfer_cube", cameras="overhead,right_wrist", render_size=32)
    policy_features = env_to_policy_features(cfg)
    assert set(ds.features) - DATASET_DEFAULT_KEYS == set(policy_features)
    item = ds[0]
    for key, feature in policy_features.items():
        assert tuple(item[key].shape) == feature.shape, key
    assert item[ACTION].shape == (14,) and item["observation.objects.pose"].shape == (NUM_SLOTS, 7)

    # No held-out phrasing is ever written into a training dataset.
    tasks = set(ds.meta.tasks.index)
    assert tasks and tasks <= set(TASKS["transfer_cube"].train_instructions)
    assert not tasks & set(TASKS["transfer_cube"].heldout_instructions)

    # The recorded actions replay to the recorded states: frames pair each observation with its action.
    env = _env(seed_split="train", cameras="overhead,right_wrist")
    env.reset(seed=4)
    states = ds.hf_dataset["observation.state"]
    actions = ds.hf_dataset["action"]
    for t in range(20):
        np.testing.assert_allclose(env.joint_state(), np.asarray(states[t]), atol=1e-5)
        env.step(np.asarray(actions[t]))
    env.close()


def _run_cli(args, env):
    result = subprocess.run(args, env=env, capture_output=True, text=True, timeout=900)
    assert result.returncode == 0, f"{args[0].name} failed:\n{result.stderr[-4000:]}"


@pytest.mark.slow
def test_lerobot_train_and_eval_on_the_aloha_suite(recorded, tmp_path):
    """A policy trained on an ALOHA recording runs in `lerobot-eval --env.type=awm_aloha`."""
    import json
    from pathlib import Path

    root, _ = recorded
    bin_dir = Path(sys.executable).parent
    env = {**os.environ, "OMP_NUM_THREADS": "2", "WANDB_MODE": "disabled"}
    tiny = ["--policy.hidden_dim=32", "--policy.num_heads=2", "--policy.cnn_channels=[8,16]",
            "--policy.num_vl_queries=8", "--policy.num_future_tokens=8", "--policy.dit_layers=4",
            "--policy.alignment_layer=3", "--policy.future_offset=4"]  # fmt: skip
    train = [
        bin_dir / "lerobot-train", "--policy.type=awm_vla", "--policy.device=cpu",
        "--policy.push_to_hub=false", "--dataset.repo_id=local/aloha_test", f"--dataset.root={root}",
        f"--output_dir={tmp_path / 'train'}", "--steps=2", "--batch_size=4", "--num_workers=0",
        "--save_freq=2", "--wandb.enable=false", *tiny,
    ]  # fmt: skip
    _run_cli(train, env)
    checkpoint = tmp_path / "train" / "checkpoints" / "last" / "pretrained_model"
    evaluate = [
        bin_dir / "lerobot-eval", f"--policy.path={checkpoint}", "--policy.device=cpu",
        "--env.type=awm_aloha", "--env.task=transfer_cube", "--env.render_size=32",
        "--env.cameras=overhead,right_wrist", "--env.episode_length=10", "--eval.n_episodes=1",
        "--eval.batch_size=1", "--eval.use_async_envs=false", f"--output_dir={tmp_path / 'eval'}",
    ]  # fmt: skip
    _run_cli(evaluate, env)
    info = json.loads((tmp_path / "eval" / "eval_info.json").read_text())
    assert info["per_group"]["transfer_cube"]["n_episodes"] == 1
