"""Expert recording: a loadable LeRobotDataset with the env's keys and train phrasings only; atomic."""

import dataclasses
import json
import os

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("HF_HUB_OFFLINE", "1")

import numpy as np
import pytest

pytest.importorskip("metaworld")

from lerobot.datasets.lerobot_dataset import LeRobotDataset
from lerobot.envs.utils import env_to_policy_features
from lerobot.utils.constants import ACTION

from lerobot_awm.envs import recording
from lerobot_awm.envs.metaworld.config import AwmMetaWorldEnv
from lerobot_awm.envs.metaworld.tasks import SUITE, TASKS
from lerobot_awm.envs.suites import parse_suite_spec

TASKS_RECORDED = ["reach", "button-press-topdown"]
DATASET_DEFAULT_KEYS = {"timestamp", "frame_index", "episode_index", "index", "task_index"}


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    root = tmp_path_factory.mktemp("rec") / "mw"
    summary = recording.main(
        [
            "--suite", f"metaworld:{','.join(TASKS_RECORDED)}",
            "--episodes-per-task", "2",
            "--root", str(root),
            "--repo-id", "local/mw_test",
            "--action-noise", "0.05",
            "--seed", "3",
            "--render-size", "40",
            "--cameras", "front,top",
        ]
    )  # fmt: skip
    return root, summary


def test_recorded_dataset_loads_with_expected_keys_shapes_and_tasks(recorded):
    root, summary = recorded
    ds = LeRobotDataset("local/mw_test", root=root)
    assert ds.num_episodes == 4 and ds.fps == SUITE.fps
    assert {t: c.kept for t, c in summary.counts.items()} == dict.fromkeys(TASKS_RECORDED, 2)
    assert all(c.attempted >= c.kept for c in summary.counts.values())
    assert ds.num_frames == sum(c.kept_frames for c in summary.counts.values())

    # Env observations (as the policy sees them in lerobot-eval) and dataset features agree key for key.
    cfg = AwmMetaWorldEnv(task="reach", cameras="front,top", render_size=40)
    policy_features = env_to_policy_features(cfg)
    assert set(ds.features) - DATASET_DEFAULT_KEYS == set(policy_features)
    item = ds[0]
    for key, feature in policy_features.items():
        assert tuple(item[key].shape) == feature.shape, key
    assert ds.meta.camera_keys == ["observation.images.front", "observation.images.top"]

    actions = np.stack([ds[i][ACTION].numpy() for i in range(0, ds.num_frames, 7)])
    assert (np.abs(actions) <= 1).all()
    train = {p for t in TASKS_RECORDED for p in TASKS[t].train_instructions}
    assert set(ds.meta.tasks.index) <= train
    info = json.loads((root / recording.RECORDING_INFO).read_text())
    assert info["env_kwargs"]["seed_split"] == "train" and info["action_noise"] == 0.05


def test_no_heldout_phrasing_in_training_data(recorded):
    root, _ = recorded
    ds = LeRobotDataset("local/mw_test", root=root)
    heldout = {p for task in TASKS.values() for p in task.heldout_instructions}
    recorded_tasks = set(ds.meta.tasks.index)
    assert recorded_tasks and not recorded_tasks & heldout
    frames_tasks = {ds[i]["task"] for i in range(0, ds.num_frames, 5)}
    assert not frames_tasks & heldout


def test_episode_is_deterministic_and_records_the_executed_action():
    env = SUITE.make_env("reach", seed_split="train", render_size=32)
    expert = SUITE.make_expert(env)
    try:
        runs = [recording.run_episode(env, expert, 11, 0.3, np.random.default_rng(5)) for _ in range(2)]
        clean, _ = recording.run_episode(env, expert, 11, 0.0, np.random.default_rng(5))
    finally:
        env.close()
    (a, ok_a), (b, ok_b) = runs
    assert len(a) == len(b) and ok_a == ok_b
    for fa, fb in zip(a, b, strict=True):
        np.testing.assert_array_equal(fa[ACTION], fb[ACTION])
        np.testing.assert_array_equal(fa["observation.images.front"], fb["observation.images.front"])
    noisy = np.stack([f[ACTION] for f in a])
    assert (np.abs(noisy) <= 1).all()
    assert not np.allclose(
        noisy[: len(clean)][:5], np.stack([f[ACTION] for f in clean])[:5]
    )  # noise was added


class _InterruptingSuite:
    """The Meta-World suite, but Ctrl-C arrives after `after` expert actions."""

    def __init__(self, after):
        self.name, self.fps, self.after = SUITE.name, SUITE.fps, after

    def resolve_tasks(self, spec):
        return SUITE.resolve_tasks(spec)

    def make_env(self, task, **kwargs):
        return SUITE.make_env(task, **kwargs)

    def make_expert(self, env):
        inner, suite = SUITE.make_expert(env), self

        class Expert:
            def reset(self):
                inner.reset()

            def act(self):
                suite.after -= 1
                if suite.after < 0:
                    raise KeyboardInterrupt
                return inner.act()

        return Expert()


def test_interrupted_recording_leaves_no_dataset(tmp_path):
    root = tmp_path / "mw"
    with pytest.raises(KeyboardInterrupt):
        # reach takes ~45 steps: one episode is saved, the second is cut off mid-way.
        recording.record(
            _InterruptingSuite(after=70), ["reach"], 3, root, "local/x", env_kwargs={"render_size": 32}
        )
    assert not root.exists()
    assert list(tmp_path.iterdir()) == []  # the partial directory was removed too
    with pytest.raises(Exception):  # noqa: B017  (offline: not on disk, and the hub cannot be reached)
        LeRobotDataset("local/x", root=root)


def test_dart_labels_are_the_experts_actions_while_the_noisy_ones_are_executed(tmp_path):
    def actions(name, **noise):
        recording.record(SUITE, ["reach"], 1, tmp_path / name, f"local/{name}", seed=3,
                         env_kwargs={"render_size": 32}, **noise)  # fmt: skip
        ds = LeRobotDataset(f"local/{name}", root=tmp_path / name)
        return np.stack([ds[i][ACTION].numpy() for i in range(ds.num_frames)])  # (T, A)

    clean = actions("clean")
    executed = actions("executed", action_noise=0.3)
    expert = actions("expert", action_noise=0.3, action_labels="expert")
    # Frame 0 is the same state in all three: only the executed label carries the noise.
    np.testing.assert_array_equal(expert[0], clean[0])
    assert np.abs(executed[0] - clean[0]).max() > 0.05
    # Later the noise has moved the episode off the expert's path, and the expert's labels correct for it.
    steps = min(len(clean), len(expert))
    assert np.abs(expert[:steps] - clean[:steps]).max() > 0.05
    info = json.loads((tmp_path / "expert" / recording.RECORDING_INFO).read_text())
    assert info["action_noise"] == 0.3 and info["action_labels"] == "expert"


def test_bad_recording_arguments(tmp_path):
    with pytest.raises(ValueError, match="episodes_per_task"):
        recording.record(SUITE, ["reach"], 0, tmp_path / "a", "local/a")
    with pytest.raises(ValueError, match="action_noise"):
        recording.record(SUITE, ["reach"], 1, tmp_path / "a", "local/a", action_noise=-0.1)
    with pytest.raises(ValueError, match="action_labels"):
        recording.record(SUITE, ["reach"], 1, tmp_path / "a", "local/a", action_labels="noisy")
    (tmp_path / "taken").mkdir()
    with pytest.raises(FileExistsError, match="root"):
        recording.record(SUITE, ["reach"], 1, tmp_path / "taken", "local/a")
    with pytest.raises(ValueError, match="suite"):
        parse_suite_spec("robocasa:all")
    with pytest.raises(ValueError, match="task"):
        parse_suite_spec("metaworld:push,flip")
    with pytest.raises(ValueError, match="render_size"):
        recording.record(SUITE, ["reach"], 1, tmp_path / "b", "local/b", env_kwargs={"render_size": 4})
    assert sorted(p.name for p in tmp_path.iterdir()) == ["taken"]


def test_diagnose_scores_a_policy_against_the_real_future_of_a_recorded_dataset(recorded, tmp_path):
    import torch
    from lerobot.policies.factory import make_pre_post_processors
    from lerobot.utils.feature_utils import dataset_to_policy_features

    from lerobot_awm import AWMVLAConfig, AWMVLAPolicy
    from lerobot_awm.tools.diagnose import diagnose

    root, _ = recorded
    ds = LeRobotDataset("local/mw_test", root=root)
    features = dataset_to_policy_features(ds.meta.features)
    outputs = {k: f for k, f in features.items() if k == ACTION}
    inputs = {k: f for k, f in features.items() if k != ACTION}
    torch.manual_seed(0)
    config = AWMVLAConfig(
        device="cpu",
        input_features=inputs,
        output_features=outputs,
        hidden_dim=32,
        num_heads=2,
        cnn_channels=(8, 16),
        num_vl_queries=8,
        num_future_tokens=8,
        dit_layers=4,
        alignment_layer=3,
        chunk_size=4,
        n_action_steps=2,
        future_offset=3,
        mlp_ratio=2.0,
    )
    policy = AWMVLAPolicy(config)
    assert policy.config.object_alignment  # the recorded annotations turn it on
    checkpoint = tmp_path / "ckpt"
    policy.save_pretrained(checkpoint)
    preprocessor, postprocessor = make_pre_post_processors(config, dataset_stats=ds.meta.stats)
    preprocessor.save_pretrained(checkpoint)
    postprocessor.save_pretrained(checkpoint)

    report = diagnose(str(checkpoint), str(root), frames=24, batch_size=8, seed=0, fit_dataset_root=str(root))
    assert report["frames"] == 24 and report["objects_scored"] > 0
    for key in (
        "align_cosine",
        "align_cosine_shuffled",
        "align_cosine_current_frame",
        "align_target_current_vs_future",
        "obj_cosine",
        "obj_cosine_shuffled",
    ):
        assert -1.0 <= report[key] <= 1.0, key
    assert 0.5 <= report["moving_object_majority_baseline"] <= 1.0
    assert 0.0 <= report["moving_object_accuracy"] <= 1.0 and 0.0 <= report["slot_presence_accuracy"] <= 1.0
    for key in ("position_error_now_m", "position_error_future_m", "position_error_future_slot_mean_m"):
        assert 0.0 <= report[key] < 10.0, key
    for probe in report["scene_probe"].values():  # fit on the fit dataset's frames, scored on the others
        assert probe["fit_frames"] == 24 and 0.0 <= probe["position_error_m"] < 10.0
    # The world model's future object embeddings, and the targets they aim at, read by the same linear probe.
    assert set(report["object_probe"]) == {"predicted", "target"}
    for probe in report["object_probe"].values():
        assert probe["features"] == config.num_objects * config.hidden_dim and probe["frames"] == 24
        assert 0.0 <= probe["position_error_m"] < 10.0 and 0.0 < probe["slot_mean_error_m"] < 10.0

    # The future tokens read by a linear probe: the same scores for this policy and for a policy-only one.
    assert report["world_model"] and report["token_probe"]["features"] == 8 * 32
    policy_only = AWMVLAPolicy(dataclasses.replace(config, global_alignment=False, object_alignment=False))
    policy_only.save_pretrained(tmp_path / "policy_only")
    preprocessor.save_pretrained(tmp_path / "policy_only")
    postprocessor.save_pretrained(tmp_path / "policy_only")
    floor = diagnose(str(tmp_path / "policy_only"), str(root), frames=24, batch_size=8, seed=0)
    assert floor["world_model"] is False and "align_cosine" not in floor and "object_probe" not in floor
    probe = floor["token_probe"]
    assert probe["frames"] == 24 and probe["features"] == 8 * 32 and probe["objects_scored"] > 0
    assert 0.0 <= probe["moving_object_accuracy"] <= 1.0
    assert 0.0 <= probe["position_error_future_m"] < 10.0 and probe["position_error_future_slot_mean_m"] > 0.0

    # Closed-loop rationales: every chunk scored, the empty-slot count among them, pictures written.
    from lerobot_awm.tools.explain import explain

    suite = f"metaworld:{TASKS_RECORDED[0]}"
    metrics = explain(str(checkpoint), suite, 1, tmp_path / "explain", 6, draws=1, seed=0)
    assert metrics["chunks"] == 3 and 0 <= metrics["chunks_naming_an_empty_slot"] <= 3  # 6 steps, 2 per chunk
    # chunks 2 and 3 get the future tokens of an earlier one (none left out once the readout is fit)
    assert metrics["faithfulness_draws"] <= 2
    assert metrics["objects_scored"] > 0
    written = sorted(p.name for p in (tmp_path / "explain").iterdir())
    assert written == ["metrics.json", "rationale_000.gif", "rationale_000.png", "rationales_000.json"]

    # The readout refit on the recording: a complete new checkpoint, the source and the policy unchanged.
    from lerobot_awm.tools.refit_readout import refit_readout

    out = tmp_path / "refit"
    assert refit_readout(str(checkpoint), str(root), out, frames=16, batch_size=8, seed=0) == 16
    assert sorted(p.name for p in out.iterdir()) == sorted(p.name for p in checkpoint.iterdir())
    refit = AWMVLAPolicy.from_pretrained(out)
    assert refit.model.object_alignment.readout.gram.any()
    assert not policy.model.object_alignment.readout.gram.any()  # saved before any training step
    for name, value in policy.state_dict().items():
        if ".readout." not in name:
            assert torch.equal(value, refit.state_dict()[name]), name
    with pytest.raises(FileExistsError, match="--out"):
        refit_readout(str(checkpoint), str(root), out, frames=16, batch_size=8, seed=0)
