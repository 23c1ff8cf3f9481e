"""Damaged or foreign checkpoints give a clear error or a documented compatible load, never a silent wrong
policy."""

import dataclasses
import json
import logging
import shutil

import pytest
import torch
from policy_helpers import inference_batch, tiny_policy, training_batch
from safetensors import safe_open
from safetensors.torch import load_file, save_file

from lerobot_awm import AWMVLAConfig, AWMVLAPolicy, make_awm_vla_pre_post_processors
from lerobot_awm.policy import checkpoints as checkpoint_compat
from lerobot_awm.policy.checkpoints import DIGEST_KEY, CheckpointError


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


def test_unknown_field_from_a_newer_version_is_an_error(copy):
    directory = copy()
    edit_config(directory, lambda c: c.update(future_loss="contrastive"))
    with pytest.raises(
        CheckpointError, match=r"`future_loss` that this version of lerobot_policy_awm_vla .* newer version"
    ):
        AWMVLAPolicy.from_pretrained(directory)


def test_fields_added_since_an_older_version_take_their_documented_values(tmp_path, caplog):
    """A config.json without the added fields, next to weights of the architecture that version built
    (`DEFAULTS_BEFORE_FIELD` where a default changed since), loads as that policy: from the directory alone
    and with the config parsed first, as lerobot-eval --policy.path does."""
    from lerobot.configs.policies import PreTrainedConfig

    old = tiny_policy(**checkpoint_compat.DEFAULTS_BEFORE_FIELD).eval()
    old.save_pretrained(tmp_path)
    edit_config(tmp_path, lambda c: [c.pop(k) for k in checkpoint_compat.ADDED_FIELDS])
    with caplog.at_level(logging.WARNING, logger="lerobot_awm.policy.checkpoints"):
        loaded = AWMVLAPolicy.from_pretrained(tmp_path)
    assert "written by an older plugin version" in caplog.text and "mgda_normalization" in caplog.text
    defaults = AWMVLAConfig(device="cpu")
    assert loaded.config.mgda_normalization == defaults.mgda_normalization
    for name, value in checkpoint_compat.DEFAULTS_BEFORE_FIELD.items():
        assert getattr(loaded.config, name) == value != getattr(defaults, name)
    torch.testing.assert_close(actions(loaded), actions(old), rtol=0, atol=0)
    parsed = PreTrainedConfig.from_pretrained(tmp_path)
    through_cli = AWMVLAPolicy.from_pretrained(tmp_path, config=parsed)
    torch.testing.assert_close(actions(through_cli), actions(old), rtol=0, atol=0)


def test_a_missing_field_that_changes_the_architecture_is_refused_not_guessed(tmp_path):
    """An older config without `object_alignment` on an object dataset now means "on": the weights lack the
    heads."""
    from policy_helpers import tiny_object_policy

    tiny_object_policy(object_alignment=False).save_pretrained(tmp_path)
    edit_config(tmp_path, lambda c: c.pop("object_alignment"))
    with pytest.raises(CheckpointError, match=r"missing tensors `model\.object_alignment\.decoder\."):
        AWMVLAPolicy.from_pretrained(tmp_path)


def test_field_every_version_writes_missing_means_an_incomplete_file(copy):
    directory = copy()
    edit_config(directory, lambda c: c.pop("hidden_dim"))
    with pytest.raises(CheckpointError, match="lacks field.*`hidden_dim`.*incomplete"):
        AWMVLAPolicy.from_pretrained(directory)


@dataclasses.dataclass
class ConfigWithDeprecatedFields(AWMVLAConfig):
    """How a future version keeps old names: deprecated fields listed in RENAMED_FIELDS / REMOVED_FIELDS."""

    target_ema_rate: float | None = None  # deprecated: renamed ema_decay
    use_legacy_fuser: bool | None = None  # deprecated: removed, only False was kept


@pytest.fixture
def deprecated_fields(monkeypatch):
    monkeypatch.setitem(checkpoint_compat.RENAMED_FIELDS, "target_ema_rate", "ema_decay")
    monkeypatch.setitem(
        checkpoint_compat.REMOVED_FIELDS, "use_legacy_fuser", (False, "the legacy fuser was dropped")
    )


def test_renamed_field_is_read_under_its_new_name(deprecated_fields, tmp_path):
    import draccus

    assert ConfigWithDeprecatedFields(device="cpu", target_ema_rate=0.5).ema_decay == 0.5
    path = tmp_path / "config.json"
    path.write_text(json.dumps({"device": "cpu", "target_ema_rate": 0.7}))
    with draccus.config_type("json"):
        parsed = draccus.parse(ConfigWithDeprecatedFields, config_path=str(path), args=[])
    assert parsed.ema_decay == 0.7 and parsed.target_ema_rate is None
    with pytest.raises(
        ValueError, match="`target_ema_rate` \\(the old name of `ema_decay`\\) = 0.5 conflicts"
    ):
        ConfigWithDeprecatedFields(device="cpu", target_ema_rate=0.5, ema_decay=0.9)


def test_removed_field_loads_only_with_the_behaviour_that_was_kept(deprecated_fields):
    ConfigWithDeprecatedFields(device="cpu", use_legacy_fuser=False)
    with pytest.raises(ValueError, match="`use_legacy_fuser` = True, a field this version removed"):
        ConfigWithDeprecatedFields(device="cpu", use_legacy_fuser=True)


def test_every_config_field_is_registered_for_compatibility():
    """A new field must say, in checkpoint_compat.ADDED_FIELDS, why configs written before it still mean the
    same."""
    from lerobot.configs.policies import PreTrainedConfig

    base = {f.name for f in dataclasses.fields(PreTrainedConfig)}
    own = {f.name for f in dataclasses.fields(AWMVLAConfig)} - base
    registered = (checkpoint_compat.FIRST_VERSION_FIELDS | set(checkpoint_compat.ADDED_FIELDS)
                  | set(checkpoint_compat.RENAMED_FIELDS) | set(checkpoint_compat.REMOVED_FIELDS))
    assert own - registered == set(), "register new config fields in checkpoint_compat.ADDED_FIELDS"
    assert registered - own == set(), "a renamed or removed field must stay a (deprecated) config field"
    assert set(checkpoint_compat.RENAMED_FIELDS.values()) <= own
    assert all(reason for reason in checkpoint_compat.ADDED_FIELDS.values())


def test_resume_config_with_an_unknown_policy_field_names_it(tmp_path):
    """train_config.json (what --resume reads) is decoded by draccus directly: its own error names the
    field."""
    import draccus
    from lerobot.configs.default import DatasetConfig
    from lerobot.configs.train import TrainPipelineConfig

    cfg = TrainPipelineConfig(dataset=DatasetConfig(repo_id="local/x"), policy=tiny_policy().config)
    cfg.save_pretrained(tmp_path)
    path = tmp_path / "train_config.json"
    data = json.loads(path.read_text())
    data["policy"]["future_loss"] = "contrastive"
    path.write_text(json.dumps(data))
    with pytest.raises(Exception, match="`future_loss`"):  # draccus' DecodingError
        with draccus.config_type("json"):
            draccus.parse(TrainPipelineConfig, config_path=str(path), args=[])


def test_an_earlier_mlp_readout_loads_empty_with_a_warning_and_can_be_refit(tmp_path, caplog):
    """Checkpoints from before the closed-form readout carry an MLP's weights, which cannot give its sums."""
    from policy_helpers import tiny_object_policy
    from test_object_alignment import object_batch

    policy = tiny_object_policy()
    batch = object_batch(policy)
    policy.train()
    policy.forward(batch)  # the readout observes one batch
    policy.save_pretrained(tmp_path)
    prefix = "model.object_alignment.readout."
    tensors = load_file(tmp_path / "model.safetensors")
    earlier = {name: value for name, value in tensors.items() if not name.startswith(prefix)}
    earlier |= {f"{prefix}net.0.weight": torch.ones(16, 32), f"{prefix}net.0.bias": torch.ones(16)}
    save_file(earlier, tmp_path / "model.safetensors")
    with caplog.at_level(logging.WARNING):
        loaded = AWMVLAPolicy.from_pretrained(tmp_path)
    assert "object readout is the MLP of earlier versions" in caplog.text and "refit_readout" in caplog.text
    readout = loaded.model.object_alignment.readout
    assert not readout.gram.any() and not readout.moments.any()
    state = {name: value.clone() for name, value in loaded.state_dict().items()}
    for name, value in state.items():
        if not name.startswith(prefix):
            assert torch.equal(value, policy.state_dict()[name]), name
    assert loaded.refit_readout([batch, batch]) == 2 and readout.gram.any()
    assert all(torch.equal(v, loaded.state_dict()[n]) for n, v in state.items() if not n.startswith(prefix))
