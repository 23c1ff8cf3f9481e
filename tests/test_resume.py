"""Resume: a run interrupted at a checkpoint and resumed reaches exactly the weights of the uninterrupted run.

The fast test drives LeRobot's own training pieces in-process (update_policy, save_checkpoint,
from_pretrained as make_policy calls it, make_optimizer_and_scheduler, load_training_state, which also
restores the RNG). The slow test runs `lerobot-train` and `lerobot-train --resume=true`.

LeRobot 0.6.1 quirk the slow test neutralises (it is not the policy's): creating the DataLoader iterator
draws the loader's base seed from the *global* torch RNG. The uninterrupted run does that once at the start;
the resumed run does it after load_training_state restored the RNG, so from then on its flow-matching noise
is one draw off and the weights differ slightly (~1e-4 here). The CLI test therefore runs both commands
through `main` below, which gives DataLoaders their own generator; everything else is lerobot-train
unchanged. (Separately, accelerate's DataLoaderShard.__iter__ calls sampler.set_epoch(its own counter, 0
after a restart), which overrides the epoch EpisodeAwareSampler restored: a resume after the first epoch
replays epoch 0's order. The checkpoint here lies inside epoch 0.)
"""

from __future__ import annotations

import json
import shutil
import sys
from pathlib import Path

import pytest
import torch
from policy_helpers import IMAGE, add_objects, tiny_config, training_batch
from safetensors.torch import load_file

from lerobot_awm import AWMVLAPolicy

HERE = Path(__file__).resolve()
STEPS, INTERRUPT = 6, 3


def _batch(config, step):
    batch = add_objects(training_batch(config, seed=step), seed=step)
    batch[f"{IMAGE}_is_pad"][step % 4, 1] = True
    batch["action_is_pad"][(step + 1) % 4, -1] = True
    return batch


def _train(policy, optimizer, scheduler, accelerator, steps):
    from lerobot.scripts.lerobot_train import update_policy
    from lerobot.utils.logging_utils import AverageMeter, MetricsTracker

    meters = {k: AverageMeter(k, ":.3f") for k in ("loss", "grad_norm", "lr", "update_s")}
    tracker = MetricsTracker(4, 100, 2, meters, accelerator=accelerator)
    infos = []
    for step in steps:
        tracker, info = update_policy(tracker, policy, _batch(policy.config, step), optimizer,
                                      policy.config.get_optimizer_preset().grad_clip_norm, accelerator,
                                      lr_scheduler=scheduler)
        infos.append(info)
    return infos


@pytest.fixture
def accelerator():
    from accelerate import Accelerator
    from accelerate.state import AcceleratorState

    yield Accelerator(cpu=True, step_scheduler_with_optimizer=False)
    AcceleratorState._reset_state(reset_partial_state=True)


def _pipeline_config(policy_config):
    from lerobot.configs.default import DatasetConfig
    from lerobot.configs.train import TrainPipelineConfig

    cfg = TrainPipelineConfig(
        dataset=DatasetConfig(repo_id="local/tiny"), policy=policy_config, steps=STEPS, batch_size=4
    )
    cfg.optimizer, cfg.scheduler = policy_config.get_optimizer_preset(), policy_config.get_scheduler_preset()
    return cfg


def _fresh_run(seed=0):
    from lerobot.optim.factory import make_optimizer_and_scheduler
    from lerobot.utils.random_utils import set_seed
    from policy_helpers import object_features

    set_seed(seed)
    config = tiny_config(ema_decay=0.9, scheduler_warmup_steps=2, optimizer_lr=1e-3)
    config.input_features.update(object_features())
    policy = AWMVLAPolicy(config)
    cfg = _pipeline_config(config)
    return cfg, policy, *make_optimizer_and_scheduler(cfg, policy)


def _resume(checkpoint: Path, cfg, load_training_state_too=True):
    """What lerobot-train --resume=true does with a checkpoint, in a process whose RNG is elsewhere."""
    from lerobot.common.train_utils import load_training_state
    from lerobot.optim.factory import make_optimizer_and_scheduler

    torch.manual_seed(12345)
    policy = AWMVLAPolicy.from_pretrained(checkpoint / "pretrained_model", config=cfg.policy)
    optimizer, scheduler = make_optimizer_and_scheduler(cfg, policy)
    step = 0
    if load_training_state_too:
        step, optimizer, scheduler = load_training_state(checkpoint, optimizer, scheduler)
    return step, policy, optimizer, scheduler


def test_interrupted_then_resumed_run_matches_the_uninterrupted_run_exactly(tmp_path, accelerator):
    from lerobot.common.train_utils import save_checkpoint

    _, reference, ref_optimizer, ref_scheduler = _fresh_run()
    reference_infos = _train(reference, ref_optimizer, ref_scheduler, accelerator, range(STEPS))

    cfg, policy, optimizer, scheduler = _fresh_run()
    _train(policy, optimizer, scheduler, accelerator, range(INTERRUPT))
    checkpoint = tmp_path / "checkpoints" / f"{INTERRUPT:06d}"
    save_checkpoint(checkpoint, INTERRUPT, cfg, policy, optimizer, scheduler)
    saved_target = {k: v.clone() for k, v in policy.model.target_encoder.state_dict().items()}
    del policy, optimizer, scheduler  # the interruption

    step, resumed, optimizer, scheduler = _resume(checkpoint, cfg)
    assert step == INTERRUPT and scheduler.last_epoch == INTERRUPT
    # The EMA target comes back from the checkpoint (not re-copied from the online encoder).
    for name, value in resumed.model.target_encoder.state_dict().items():
        assert torch.equal(value, saved_target[name]), name
    online = resumed.model.vl_encoder.state_dict()
    assert any(not torch.equal(v, online[k]) for k, v in resumed.model.target_encoder.state_dict().items())
    resumed_infos = _train(resumed, optimizer, scheduler, accelerator, range(INTERRUPT, STEPS))

    for name, value in reference.state_dict().items():  # online weights and EMA target
        assert torch.equal(value, resumed.state_dict()[name]), name
    reference_state, resumed_state = ref_optimizer.state_dict(), optimizer.state_dict()
    for index, per_param in reference_state["state"].items():
        for key, value in per_param.items():
            assert torch.equal(value, resumed_state["state"][index][key]), (index, key)
    assert ref_scheduler.state_dict() == scheduler.state_dict()
    assert reference_infos[INTERRUPT:] == resumed_infos  # same losses and MGDA weights, step by step
    assert {"weight_fm", "weight_align", "weight_obj"} <= set(resumed_infos[-1])


def test_resume_without_the_training_state_does_not_match(tmp_path, accelerator):
    """Control: the comparison above detects a resume that restarts the optimizer, scheduler and RNG."""
    from lerobot.common.train_utils import save_checkpoint

    _, reference, ref_optimizer, ref_scheduler = _fresh_run()
    _train(reference, ref_optimizer, ref_scheduler, accelerator, range(STEPS))
    cfg, policy, optimizer, scheduler = _fresh_run()
    _train(policy, optimizer, scheduler, accelerator, range(INTERRUPT))
    checkpoint = tmp_path / "checkpoint"
    save_checkpoint(checkpoint, INTERRUPT, cfg, policy, optimizer, scheduler)
    _, resumed, optimizer, scheduler = _resume(checkpoint, cfg, load_training_state_too=False)
    _train(resumed, optimizer, scheduler, accelerator, range(INTERRUPT, STEPS))
    assert any(not torch.equal(v, resumed.state_dict()[k]) for k, v in reference.state_dict().items())


@pytest.mark.slow
def test_lerobot_train_resume_reaches_the_uninterrupted_weights(tmp_path):
    from test_cli import TINY_POLICY_FLAGS, make_pusht_like_dataset, run_cli

    dataset_root = make_pusht_like_dataset(tmp_path / "data")  # 24 frames: 6 batches of 4 per epoch
    common = [f"--dataset.root={dataset_root}", "--num_workers=0", "--log_freq=1", "--wandb.enable=false"]
    run_cli([sys.executable, HERE, "--lerobot-train",
             "--policy.type=awm_vla", "--policy.device=cpu", "--policy.push_to_hub=false",
             "--dataset.repo_id=local/tiny_pusht",
             f"--output_dir={tmp_path / 'full'}", f"--steps={STEPS}", "--batch_size=4",
             f"--save_freq={INTERRUPT}",
             "--policy.scheduler_warmup_steps=2", "--policy.ema_decay=0.9", "--policy.optimizer_lr=1e-3",
             *TINY_POLICY_FLAGS, *common], cwd=tmp_path)
    # The interrupted run: everything up to the checkpoint at step 3, nothing after it.
    interrupted = tmp_path / "interrupted" / "checkpoints"
    interrupted.mkdir(parents=True)
    shutil.copytree(tmp_path / "full" / "checkpoints" / f"{INTERRUPT:06d}", interrupted / f"{INTERRUPT:06d}")
    (interrupted / "last").symlink_to(f"{INTERRUPT:06d}")
    resumed_log = run_cli([sys.executable, HERE, "--lerobot-train", "--resume=true",
                           f"--config_path={interrupted / 'last' / 'pretrained_model' / 'train_config.json'}",
                           f"--output_dir={tmp_path / 'interrupted'}", *common], cwd=tmp_path)
    assert (
        f"Resuming data order at epoch 0, sample {INTERRUPT * 4}" in resumed_log.stdout + resumed_log.stderr
    )

    final = f"{STEPS:06d}"
    full, resumed = (tmp_path / run / "checkpoints" / final for run in ("full", "interrupted"))
    weights_full = load_file(full / "pretrained_model" / "model.safetensors")
    weights_resumed = load_file(resumed / "pretrained_model" / "model.safetensors")
    assert weights_full.keys() == weights_resumed.keys() and any(
        k.startswith("model.target_encoder.") for k in weights_full
    )
    for name, value in weights_full.items():
        assert torch.equal(value, weights_resumed[name]), name
    optimizer_full = load_file(full / "training_state" / "optimizer_state.safetensors")
    optimizer_resumed = load_file(resumed / "training_state" / "optimizer_state.safetensors")
    for name, value in optimizer_full.items():
        assert torch.equal(value, optimizer_resumed[name]), name
    for name in ("scheduler_state.json", "training_step.json", "optimizer_param_groups.json"):
        assert json.loads((full / "training_state" / name).read_text()) == json.loads(
            (resumed / "training_state" / name).read_text()
        )


def _lerobot_train_with_seeded_loaders(args: list[str]) -> None:
    """lerobot-train, with DataLoaders drawing their base seed from their own generator (see the
    docstring)."""
    import torch.utils.data

    class SeededDataLoader(torch.utils.data.DataLoader):
        def __init__(self, *a, **kw):
            kw["generator"] = kw.get("generator") or torch.Generator().manual_seed(0)
            super().__init__(*a, **kw)

    torch.utils.data.DataLoader = SeededDataLoader
    from lerobot.scripts.lerobot_train import main

    sys.argv = ["lerobot-train", *args]
    main()


if __name__ == "__main__":
    if sys.argv[1:2] != ["--lerobot-train"]:
        raise SystemExit(f"usage: {sys.argv[0]} --lerobot-train <lerobot-train args>")
    _lerobot_train_with_seeded_loaders(sys.argv[2:])
