"""Meta-World language suite: registration, arguments, observations vs features, seeds, phrasings, expert."""

import ast
import itertools
import os
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("HF_HUB_OFFLINE", "1")

import numpy as np
import pytest

pytest.importorskip("metaworld")
import mujoco
from lerobot.envs.configs import EnvConfig
from lerobot.envs.factory import make_env
from lerobot.envs.utils import NEW_ROLLOUT_OPTION, env_to_policy_features, preprocess_observation
from lerobot.utils.constants import ACTION
from suite_helpers import expert_episode, vector_expert_episode

import lerobot_awm
from lerobot_awm.envs.metaworld.config import AwmMetaWorldEnv
from lerobot_awm.envs.metaworld.env import CAMERA_VIEWS, OUT_OF_VIEW_BODIES, MetaWorldEnv
from lerobot_awm.envs.metaworld.tasks import SUITE, SUITES, TASKS
from lerobot_awm.envs.suites import SEEDS_PER_SPLIT, sim_seed
from lerobot_awm.policy.objects import OBJECT_VOCABULARY

resolve_tasks = SUITE.resolve_tasks

SMALL = {"render_size": 48}


def _env(task="reach", **kwargs):
    return MetaWorldEnv(task, **{**SMALL, **kwargs})


def test_registration_modules_do_not_import_simulators():
    """Modules imported with the package (a static check; test_cli.py does the real import)."""
    heavy = {"mujoco", "metaworld", "gymnasium", "gym_aloha"}
    modules = ["envs/__init__.py", "envs/suites.py", "envs/config.py", "policy/objects.py"]
    modules += [f"envs/metaworld/{name}.py" for name in ("__init__", "config", "tasks")]
    for module in modules:
        tree = ast.parse((Path(lerobot_awm.__file__).parent / module).read_text())
        for node in tree.body:  # module level only: imports inside functions run when an env is built
            names = [a.name for a in node.names] if isinstance(node, ast.Import) else []
            names += [node.module or ""] if isinstance(node, ast.ImportFrom) else []
            assert not {n.split(".")[0] for n in names} & heavy, f"{module} imports {names} at module level"


def test_suites_and_task_names():
    assert len(SUITES["mt10"]) == 10 and set(SUITES["mt10"]) < set(SUITES["mt12"])
    assert {"faucet-open", "faucet-close"} <= set(SUITES["mt12"]) and SUITES["all"] == SUITES["mt12"]
    assert resolve_tasks("easy3,reach,metaworld-push-v3") == [*SUITES["easy3"], "push"]
    assert SUITE.resolve_tasks("drawer-open-v3") == ["drawer-open"]


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"task": "no-such-task"}, "task"),
        ({"task": "mt10"}, "task"),  # a suite is not one env
        ({"render_size": 8}, "render_size"),
        ({"render_size": 96.0}, "render_size"),
        ({"cameras": "front,side"}, "cameras"),
        ({"cameras": "front,front"}, "cameras"),
        ({"instruction_split": "test"}, "instruction_split"),
        ({"seed_split": "val"}, "seed_split"),
        ({"episode_length": 0}, "episode_length"),
    ],
)
def test_env_bad_arguments_name_the_field(kwargs, field):
    kwargs = {"task": "reach", **kwargs}
    with pytest.raises(ValueError, match=field):
        MetaWorldEnv(kwargs.pop("task"), **kwargs)


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"task": "easy3,pushh"}, "pushh"),
        ({"render_size": 1024}, "render_size"),
        ({"cameras": "wrist"}, "cameras"),
        ({"instruction_split": "held_out"}, "instruction_split"),
        ({"fps": 30}, "fps"),
        ({"seed_split": "train"}, "seed_split"),  # lerobot-eval never evaluates on recorded scenes
    ],
)
def test_config_bad_arguments_name_the_field(kwargs, field):
    with pytest.raises(ValueError, match=field):
        AwmMetaWorldEnv(**kwargs)


def test_validation_scenes_are_a_third_disjoint_range():
    assert AwmMetaWorldEnv().gym_kwargs["seed_split"] == "eval"  # lerobot-eval's test scenes by default
    assert AwmMetaWorldEnv(seed_split="validation").gym_kwargs["seed_split"] == "validation"
    last = SEEDS_PER_SPLIT - 1
    assert sim_seed(last, "train") < sim_seed(0, "eval") <= sim_seed(last, "eval") < sim_seed(0, "validation")


def test_bad_seed_and_action():
    env = _env()
    try:
        with pytest.raises(ValueError, match="seed"):
            env.reset(seed=SEEDS_PER_SPLIT)
        with pytest.raises(RuntimeError, match="reset"):
            env.step(np.zeros(4, np.float32))
        env.reset(seed=0)
        with pytest.raises(ValueError, match="action"):
            env.step(np.zeros(3, np.float32))
    finally:
        env.close()


def test_phrasing_split():
    for name, task in TASKS.items():
        train, heldout = set(task.train_instructions), set(task.heldout_instructions)
        assert len(train) == len(task.train_instructions) and len(heldout) == len(task.heldout_instructions)
        assert len(train) + len(heldout) >= 5, name
        assert not train & heldout, name
        assert len(heldout) / (len(train) + len(heldout)) >= 0.3, name


def test_seed_splits_are_disjoint_and_deterministic():
    assert sim_seed(SEEDS_PER_SPLIT - 1, "train") < sim_seed(0, "eval")
    a, b, c = (
        _env("push", seed_split="train"),
        _env("push", seed_split="train"),
        _env("push", seed_split="eval"),
    )
    try:
        (oa, ia), (ob, ib), (oc, ic) = a.reset(seed=7), b.reset(seed=7), c.reset(seed=7)
        assert ia["sim_seed"] == ib["sim_seed"] != ic["sim_seed"]
        np.testing.assert_array_equal(oa["pixels"]["front"], ob["pixels"]["front"])
        np.testing.assert_array_equal(oa["objects.pose"], ob["objects.pose"])
        assert a.task_description == b.task_description
        assert not np.array_equal(oa["objects.pose"], oc["objects.pose"])  # another scene
    finally:
        for env in (a, b, c):
            env.close()


def test_instruction_drawn_per_episode_from_its_split():
    for split in ("train", "heldout"):
        env = _env("drawer-open", instruction_split=split)
        try:
            seen = set()
            for seed in range(12):
                env.reset(seed=seed)
                seen.add(env.task_description)
            assert seen <= set(TASKS["drawer-open"].instructions(split))
            assert len(seen) >= 2  # drawn per episode, not fixed
        finally:
            env.close()


def test_object_annotations():
    env = _env("peg-insert-side", cameras="front,top")
    try:
        obs, _ = env.reset(seed=3)
        cls = obs["objects.class_id"]
        assert [OBJECT_VOCABULARY[int(i)] for i in cls] == ["gripper", "peg", "hole", "goal"]
        np.testing.assert_array_equal(obs["objects.present"], [1, 1, 1, 1])
        pose = obs["objects.pose"]  # (K, 7)
        np.testing.assert_allclose(np.linalg.norm(pose[:, 3:], axis=1), 1.0, atol=1e-4)
        np.testing.assert_allclose(pose[3, :3], env.privileged_state[36:39], atol=1e-6)
        np.testing.assert_allclose(pose[0, :3], env.privileged_state[:3], atol=0.06)  # tcp below the hand
        for cam in ("front", "top"):
            box = obs[f"objects.box.{cam}"]  # (K, 4)
            assert ((box >= 0) & (box <= 1)).all()
            assert (box[:3, 2] > box[:3, 0]).all() and (box[:3, 3] > box[:3, 1]).all(), cam  # all 3 seen

        env1 = _env("reach")
        obs1, _ = env1.reset(seed=0)
        np.testing.assert_array_equal(obs1["objects.present"], [1, 1, 0, 1])
        assert obs1["objects.class_id"][2] == -1 and not obs1["objects.pose"][2].any()
        assert not obs1["objects.box.front"][2].any()
        assert obs1["objects.box.front"][3, 2] > obs1["objects.box.front"][3, 0]  # the goal marker is drawn
        env1.close()
    finally:
        env.close()


def test_bodies_not_drawn_are_never_in_view():
    """OUT_OF_VIEW_BODIES are skipped for speed: drawn again, no camera sees them at the hand's extremes."""
    env = _env("reach", cameras="front,top", render_size=64)
    env.reset(seed=0)
    sim = env._sim
    model, data = sim.model, sim.data
    bodies = [model.body(name).id for name in OUT_OF_VIEW_BODIES]
    skipped = np.flatnonzero(np.isin(model.geom_bodyid, bodies) & (model.geom_group == 5))
    assert len(skipped) >= 8
    model.geom_group[skipped] = 1
    renderer = mujoco.Renderer(model, 64, 64)
    renderer.enable_segmentation_rendering()
    mocap = model.body_mocapid[model.body("mocap").id]
    try:
        for corner in itertools.product(*zip(sim.mocap_low, sim.mocap_high, strict=True)):
            for _ in range(60):  # the mocap weld pulls the hand there
                data.mocap_pos[mocap] = corner
                data.mocap_quat[mocap] = [1, 0, 1, 0]
                sim.do_simulation([-1, 1], sim.frame_skip)
            for cam in CAMERA_VIEWS.values():
                renderer.update_scene(data, camera=cam.to_mjv())
                seg = renderer.render()  # (H, W, 2)
                seen = seg[..., 0][seg[..., 1] == int(mujoco.mjtObj.mjOBJ_GEOM)]
                assert not np.isin(seen, skipped).any(), corner
    finally:
        renderer.close()
        env.close()


def test_novel_appearance_changes_colours_not_scene():
    plain, novel = _env("drawer-close"), _env("drawer-close", novel_appearance=True)
    try:
        op, _ = plain.reset(seed=5)
        on, _ = novel.reset(seed=5)
        np.testing.assert_array_equal(op["objects.pose"], on["objects.pose"])
        np.testing.assert_array_equal(op["agent_pos"], on["agent_pos"])
        assert plain.task_description == novel.task_description
        diff = np.abs(op["pixels"]["front"].astype(int) - on["pixels"]["front"].astype(int)).sum(-1)
        assert (diff > 60).mean() > 0.2  # table and drawer recoloured: a large part of the image
    finally:
        plain.close()
        novel.close()


def test_vector_env_observations_match_config_features():
    cfg = AwmMetaWorldEnv(task="reach,drawer-close", cameras="front,top", render_size=48, episode_length=5)
    envs = make_env(cfg, n_envs=2, use_async_envs=False)
    try:
        assert list(envs) == ["reach", "drawer-close"] and all(list(g) == [0] for g in envs.values())
        expected = {k: v for k, v in env_to_policy_features(cfg).items() if k != ACTION}
        vec = envs["reach"][0]
        obs, _ = vec.reset(seed=[0, 1])
        batch = preprocess_observation(obs)
        assert set(batch) == set(expected)
        for key, feature in expected.items():
            assert tuple(batch[key].shape) == (2, *feature.shape), key
        assert vec.call("_max_episode_steps") == (5, 5)
        assert all(d in TASKS["reach"].train_instructions for d in vec.call("task_description"))
        for _ in range(5):
            obs, _, terminated, truncated, info = vec.step(np.zeros((2, 4), np.float32))
        assert truncated.all() and not terminated.any()
        assert "final_info" in info and not info["final_info"]["is_success"].any()
    finally:
        for group in envs.values():
            for vec in group.values():
                vec.close()


def test_success_reaches_lerobot_eval_through_final_info():
    """lerobot-eval reads success from info["final_info"]["is_success"] of the vector env."""
    cfg = AwmMetaWorldEnv(task="reach", render_size=32, episode_length=150)
    terminated, final = vector_expert_episode(cfg, "reach")
    assert terminated and final["is_success"][0]


@pytest.mark.slow
def test_async_vector_env_builds_in_worker_processes():
    cfg = AwmMetaWorldEnv(task="reach", render_size=32, episode_length=3)
    vec = make_env(cfg, n_envs=2, use_async_envs=True)["reach"][0]
    try:
        obs, _ = vec.reset(seed=[0, 1], options={NEW_ROLLOUT_OPTION: True})
        assert obs["pixels"]["front"].shape == (2, 32, 32, 3)
        assert len(set(vec.call("task_description"))) >= 1
    finally:
        vec.close()


def test_expert_succeeds_on_two_tasks():
    for task in ("reach", "faucet-open"):
        env = _env(task, seed_split="train", render_size=32)
        try:
            successes = sum(expert_episode(env, seed)["is_success"] for seed in range(10))
        finally:
            env.close()
        assert successes >= 9, f"{task}: expert succeeded in {successes}/10"


def test_peg_expert_inserts_where_meta_worlds_policy_puts_the_peg_down():
    """Evaluation scenes 3, 7 and 15, which Meta-World's own peg policy fails (it goes back down to a peg
    that sags in the hand, or never counts the hand as down at its lowest height): the adapted one inserts."""
    env = _env("peg-insert-side", render_size=32)
    try:
        for seed in (3, 7, 15):
            assert expert_episode(env, seed)["is_success"], seed
    finally:
        env.close()


def test_registered_config_is_the_one_lerobot_finds():
    assert EnvConfig.get_choice_class("awm_metaworld") is AwmMetaWorldEnv
    assert AwmMetaWorldEnv().gym_kwargs["seed_split"] == "eval"
