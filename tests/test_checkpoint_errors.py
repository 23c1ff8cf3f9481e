"""Damaged or foreign checkpoints give a clear error naming what is wrong, never a silent wrong policy."""

import dataclasses
import json
import shutil

import pytest
import torch
from policy_helpers import inference_batch, tiny_policy, training_batch
from safetensors import safe_open
from safetensors.torch import load_file, save_file

from lerobot_awm import AWMVLAConfig, AWMVLAPolicy, make_awm_vla_pre_post_processors
from lerobot_awm.policy.checkpoints import DIGEST_KEY, CheckpointError
from lerobot_awm.policy.config_schema import RETIRED_OPTIONS, RETIRED_VALUES, SCHEMA_VERSION


@pytest.fixture(scope="module")
def saved(tmp_path_factory):
    """A trained tiny policy saved with its processors, as lerobot-train writes pretrained_model/."""
    policy = tiny_policy()
    optimizer = torch.optim.AdamW(policy.get_optim_params(), lr=1e-2)
    for seed in range(2):
        policy.forward(training_batch(policy.config, seed=seed))[0].backward()
        optimizer.step()
        optimizer.zero_grad()
        policy.update()
    directory = tmp_path_factory.mktemp("ckpt") / "pretrained_model"
    policy.save_pretrained(directory)
    pre, post = make_awm_vla_pre_post_processors(policy.config, None)
    pre.save_pretrained(directory)
    post.save_pretrained(directory)
    return policy, directory


@pytest.fixture
def copy(saved, tmp_path):
    def make(name="copy"):
        target = tmp_path / name
        shutil.copytree(saved[1], target)
        return target
    return make


def actions(policy):
    noise = torch.randn(2, policy.config.chunk_size, 2, generator=torch.Generator().manual_seed(0))
    return policy.predict_action_chunk(inference_batch(policy.config), noise=noise)


def edit_config(directory, change):
    path = directory / "config.json"
    data = json.loads(path.read_text())
    change(data)
    path.write_text(json.dumps(data))


# --- weights -----------------------------------------------------------------------------------------------


def test_save_records_a_digest_and_an_intact_checkpoint_loads_identically(saved):
    policy, directory = saved
    with safe_open(str(directory / "model.safetensors"), framework="pt") as f:
        assert len(f.metadata()[DIGEST_KEY]) == 64
    loaded = AWMVLAPolicy.from_pretrained(directory)
    torch.testing.assert_close(actions(loaded), actions(policy), rtol=0, atol=0)
    assert sorted(p.name for p in directory.iterdir()) == [  # no temp files
        "config.json", "model.safetensors", "policy_postprocessor.json", "policy_preprocessor.json"]


@pytest.mark.parametrize("keep", [0.5, 0.999, 0.0])
def test_truncated_weights_are_refused(copy, keep):
    directory = copy()
    path = directory / "model.safetensors"
    data = path.read_bytes()
    path.write_bytes(data[: int(len(data) * keep)])
    with pytest.raises(
        CheckpointError,
        match=r"model\.safetensors is not a readable safetensors file \(truncated or corrupted",
    ):
        AWMVLAPolicy.from_pretrained(directory)


def test_corrupted_header_is_refused(copy):
    directory = copy()
    path = directory / "model.safetensors"
    data = bytearray(path.read_bytes())
    data[8:24] = b"#" * 16  # inside the JSON header
    path.write_bytes(bytes(data))
    with pytest.raises(CheckpointError, match="not a readable safetensors file"):
        AWMVLAPolicy.from_pretrained(directory)


def test_corrupted_tensor_bytes_are_caught_by_the_digest(copy):
    directory = copy()
    path = directory / "model.safetensors"
    data = bytearray(path.read_bytes())
    # tensor data: still a valid file, silently wrong values
    for i in range(len(data) - 2000, len(data) - 1900):
        data[i] ^= 0xFF
    path.write_bytes(bytes(data))
    with pytest.raises(CheckpointError, match="do not match the digest"):
        AWMVLAPolicy.from_pretrained(directory)


def test_missing_weights_file_names_it(copy):
    directory = copy()
    (directory / "model.safetensors").unlink()
    with pytest.raises(FileNotFoundError, match=r"weights file .*model\.safetensors not found"):
        AWMVLAPolicy.from_pretrained(directory)


def test_missing_tensors_are_refused_instead_of_left_random(copy):
    directory = copy()
    tensors = load_file(directory / "model.safetensors")
    save_file(
        {k: v for k, v in tensors.items() if not k.startswith("model.target_encoder.")},
        directory / "model.safetensors",
    )
    with pytest.raises(CheckpointError, match=r"missing tensors `model\.target_encoder\..*partial load"):
        AWMVLAPolicy.from_pretrained(directory)


def test_unexpected_tensors_are_refused(copy):
    directory = copy()
    tensors = load_file(directory / "model.safetensors")
    tensors["extra_head.weight"] = torch.zeros(3)
    save_file(tensors, directory / "model.safetensors")
    with pytest.raises(CheckpointError, match="unexpected tensors `extra_head.weight`"):
        AWMVLAPolicy.from_pretrained(directory)


def test_weights_from_another_architecture_name_the_shape_mismatch(copy):
    directory = copy()
    edit_config(directory, lambda c: c.update(num_future_tokens=4))  # config edited, weights not
    with pytest.raises(
        CheckpointError,
        match=r"shape mismatches `model.action_head.future_tokens` \(1, 8, 32\) in the file vs \(1, 4, 32\)",
    ):
        AWMVLAPolicy.from_pretrained(directory)


def test_weights_saved_without_a_digest_still_load(saved, copy):
    """Files from before the digest existed get the structural checks only (documented)."""
    directory = copy()
    tensors = load_file(directory / "model.safetensors")
    save_file(tensors, directory / "model.safetensors")  # no metadata
    torch.testing.assert_close(
        actions(AWMVLAPolicy.from_pretrained(directory)), actions(saved[0]), rtol=0, atol=0
    )


def test_missing_processor_file_is_named(copy, saved):
    from lerobot.policies.factory import make_pre_post_processors

    directory = copy()
    (directory / "policy_preprocessor.json").unlink()
    with pytest.raises(FileNotFoundError, match="policy_preprocessor.json"):
        make_pre_post_processors(saved[0].config, pretrained_path=str(directory))


# --- config.json from other plugin versions -----------------------------------------------------------------


def test_a_saved_config_carries_the_schema_version(saved):
    assert json.loads((saved[1] / "config.json").read_text())["schema_version"] == SCHEMA_VERSION


def test_unknown_field_from_a_newer_version_is_an_error(copy):
    directory = copy()
    edit_config(directory, lambda c: c.update(future_loss="contrastive"))
    with pytest.raises(CheckpointError, match=r"`future_loss` unknown to lerobot_policy_awm_vla .* newer"):
        AWMVLAPolicy.from_pretrained(directory)


def test_a_config_written_before_schemas_is_refused_with_the_version_that_reads_it(copy):
    directory = copy()
    edit_config(directory, lambda c: c.pop("schema_version"))
    with pytest.raises(CheckpointError, match=r"no `schema_version`.*0\.1\.0 \(commit fdce605\) or earlier"):
        AWMVLAPolicy.from_pretrained(directory)


def test_another_schema_version_is_refused(copy):
    directory = copy()
    edit_config(directory, lambda c: c.update(schema_version=SCHEMA_VERSION + 1))
    with pytest.raises(CheckpointError, match=f"`schema_version` = {SCHEMA_VERSION + 1}"):
        AWMVLAPolicy.from_pretrained(directory)


@pytest.mark.parametrize(
    ("retired", "value"),
    [("vision_keypoints", 0), ("global_target", "camera_tokens"), ("optimizer_eps", 1e-8)],
)
def test_a_retired_option_is_refused_naming_it_and_its_last_version(copy, retired, value):
    """By the policy's loader; draccus, where LeRobot's CLI parses the file first, names the field too."""
    from lerobot.configs.policies import PreTrainedConfig

    directory = copy()
    edit_config(directory, lambda c: c.update({retired: value}))
    expected = rf"`{retired}` retired; the last version that had it is 0\.1\.0 \(commit fdce605\)"
    with pytest.raises(CheckpointError, match=expected):
        AWMVLAPolicy.from_pretrained(directory)
    with pytest.raises(Exception, match=f"`{retired}`"):  # draccus' DecodingError
        PreTrainedConfig.from_pretrained(directory)


def test_a_retired_value_of_a_kept_option_is_refused(copy):
    from lerobot.configs.policies import PreTrainedConfig

    directory = copy()
    edit_config(directory, lambda c: c.update(action_context="future_sequence"))
    with pytest.raises(CheckpointError, match="`action_context` = 'future_sequence' was retired.*0\\.1\\.0"):
        AWMVLAPolicy.from_pretrained(directory)
    with pytest.raises(Exception, match="AWMVLAConfig"):  # draccus' error, after our message in the log
        PreTrainedConfig.from_pretrained(directory)
    with pytest.raises(ValueError, match="`action_context` = 'future_sequence' was retired.*0\\.1\\.0"):
        AWMVLAConfig(device="cpu", action_context="future_sequence")


def test_every_retired_option_is_gone_from_the_config():
    fields = {f.name for f in dataclasses.fields(AWMVLAConfig)}
    assert not fields & set(RETIRED_OPTIONS)
    assert all(option in fields for option, _ in RETIRED_VALUES)


def test_resume_config_with_a_retired_policy_field_names_it(tmp_path):
    """train_config.json (what --resume reads) is decoded by draccus directly: its own error names it."""
    import draccus
    from lerobot.configs.default import DatasetConfig
    from lerobot.configs.train import TrainPipelineConfig

    cfg = TrainPipelineConfig(dataset=DatasetConfig(repo_id="local/x"), policy=tiny_policy().config)
    cfg.save_pretrained(tmp_path)
    path = tmp_path / "train_config.json"
    data = json.loads(path.read_text())
    data["policy"]["image_shift"] = 4
    path.write_text(json.dumps(data))
    with pytest.raises(Exception, match="`image_shift`"):  # draccus' DecodingError
        with draccus.config_type("json"):
            draccus.parse(TrainPipelineConfig, config_path=str(path), args=[])


def test_an_empty_readout_can_be_refit_without_touching_the_other_weights():
    from policy_helpers import tiny_object_policy
    from test_object_alignment import object_batch

    policy = tiny_object_policy()
    batch = object_batch(policy)
    policy.train()
    policy.forward(batch)  # the readout observes one batch
    prefix = "model.object_alignment.readout."
    readout = policy.model.object_alignment.readout
    readout.reset()
    assert not readout.gram.any() and not readout.moments.any()
    state = {name: value.clone() for name, value in policy.state_dict().items()}
    assert policy.refit_readout([batch, batch]) == 2 and readout.gram.any()
    assert all(torch.equal(v, policy.state_dict()[n]) for n, v in state.items() if not n.startswith(prefix))
