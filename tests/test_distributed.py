"""Multi-process training with accelerate on the CPU (gloo): synchronised gradients, MGDA weights and EMA
target.

The fast test launches `accelerate launch --num_processes 2 --cpu` on this file (it doubles as the worker, see
`main`): each process trains the tiny policy with LeRobot's own `update_policy` (forward,
accelerator.backward, clipping, AdamW step, scheduler, policy.update) on its half of a global batch, and a
single process runs the same code on the whole global batch. The flow-matching noise and times are drawn for
the global batch and sliced per process, so that both runs see the same random draws; everything else is
LeRobot's and the policy's own code.

The slow test runs the real `lerobot-train` CLI under `accelerate launch` and records, on every process, what
the policy holds after each optimizer step.
"""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
from pathlib import Path

import pytest
import torch

HERE = Path(__file__).resolve()
BIN = Path(sys.executable).parent
GLOBAL_BATCH = 8
STEPS = 3
MODES = ("mgda_ub", "mgda", "unsynchronised")  # the last one disables the cross-process MGDA sync (control)
# Parameters after STEPS AdamW steps: Adam turns the ~1e-7 rounding differences of near-zero gradients (DDP
# sums two halves, one process the whole batch) into ~1e-5 differences; a wrong MGDA weight moves them by
# ~lr = 1e-3.
PARAM_ATOL = 1e-4


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _env() -> dict:
    return {**os.environ, "HF_HUB_OFFLINE": "1", "OMP_NUM_THREADS": "1", "WANDB_MODE": "disabled",
            "TOKENIZERS_PARALLELISM": "false", "PYTHONPATH": str(HERE.parent)}


# --- worker (runs in each process) ---------------------------------------------------------------------


def _make_accelerator():
    from accelerate import Accelerator
    from accelerate.utils import DistributedDataParallelKwargs

    # As lerobot-train builds it (DDP with find_unused_parameters=True, scheduler stepped by hand).
    return Accelerator(cpu=True, step_scheduler_with_optimizer=False,
                       kwargs_handlers=[DistributedDataParallelKwargs(find_unused_parameters=True)])


def _train_all_modes(accelerator) -> dict:
    """Train STEPS steps per mode on this process's share of each global batch; return what was observed."""
    from lerobot.policies.common.flow_matching import sample_noise, sample_time_beta
    from lerobot.scripts.lerobot_train import update_policy
    from lerobot.utils.logging_utils import AverageMeter, MetricsTracker
    from policy_helpers import IMAGE, tiny_policy, training_batch

    import lerobot_awm.policy.loss_weighting as weighting_module
    import lerobot_awm.policy.objectives as objectives
    from lerobot_awm.policy.objectives import (
        TIME_SAMPLING_ALPHA,
        TIME_SAMPLING_BETA,
        TIME_SAMPLING_OFFSET,
        TIME_SAMPLING_SCALE,
    )

    rank, world = accelerator.process_index, accelerator.num_processes
    per_process = GLOBAL_BATCH // world
    mine = slice(rank * per_process, (rank + 1) * per_process)
    draws = {}

    def global_draw(kind):
        def sliced(shape_or_batch, device, **kwargs):  # same call signature as LeRobot's samplers
            return draws[kind][mine].to(device)
        return sliced

    originals = (objectives.sample_noise, objectives.sample_time_beta, weighting_module.world_size)
    objectives.sample_noise, objectives.sample_time_beta = global_draw("noise"), global_draw("time")
    results = {}
    try:
        for mode in MODES:
            weighting_module.world_size = (lambda: 1) if mode == "unsynchronised" else originals[2]
            weighting = "mgda_ub" if mode == "unsynchronised" else mode
            # mgda_normalization="none": with "l2" and two losses the min-norm point is always the midpoint
            # (1, 1).
            policy = tiny_policy(seed=0, loss_weighting=weighting, mgda_normalization="none", ema_decay=0.9,
                                 scheduler_warmup_steps=0, optimizer_lr=1e-3)
            config = policy.config
            optimizer = config.get_optimizer_preset().build(policy.get_optim_params())
            scheduler = config.get_scheduler_preset().build(optimizer, STEPS)
            policy, optimizer, scheduler = accelerator.prepare(policy, optimizer, scheduler)
            unwrapped = accelerator.unwrap_model(policy)
            grads: list[torch.Tensor] = []
            # the gradient each process steps with (synced, clipped)
            optimizer.optimizer.register_step_pre_hook(
                lambda opt, args, kwargs, grads=grads, unwrapped=unwrapped: grads.append(torch.cat([
                    (p.grad if p.grad is not None else torch.zeros_like(p)).flatten().clone()
                    for p in unwrapped.parameters() if p.requires_grad
                ]))
            )
            meters = {k: AverageMeter(k, ":.3f") for k in ("loss", "grad_norm", "lr", "update_s")}
            tracker = MetricsTracker(per_process, 100, 2, meters, accelerator=accelerator)
            record = {"weights": [], "losses": [], "lr": []}
            for step in range(STEPS):
                batch = training_batch(config, batch_size=GLOBAL_BATCH, seed=100 + step)
                batch[f"{IMAGE}_is_pad"][:: GLOBAL_BATCH // 2, 1] = True  # samples 0 and 4: one per half
                with torch.random.fork_rng():
                    torch.manual_seed(1000 + step)
                    draws["noise"] = sample_noise(
                        (GLOBAL_BATCH, config.chunk_size, batch["action"].shape[-1]), "cpu"
                    )
                    draws["time"] = sample_time_beta(
                        GLOBAL_BATCH, "cpu", alpha=TIME_SAMPLING_ALPHA, beta=TIME_SAMPLING_BETA,
                        scale=TIME_SAMPLING_SCALE, offset=TIME_SAMPLING_OFFSET,
                    )
                local = {k: v[mine] for k, v in batch.items()}
                tracker, info = update_policy(tracker, policy, local, optimizer,
                                              config.get_optimizer_preset().grad_clip_norm, accelerator,
                                              lr_scheduler=scheduler)
                record["weights"].append(
                    {k: v for k, v in info.items() if k.startswith(("weight_", "grad_cos_"))}
                )
                record["losses"].append({k: v for k, v in info.items() if k.startswith("loss_")})
                record["lr"].append(optimizer.param_groups[0]["lr"])
            record["grads"] = torch.stack(grads)
            record["state"] = {k: v.clone() for k, v in unwrapped.state_dict().items()}
            results[mode] = record
            accelerator.free_memory()
    finally:
        objectives.sample_noise, objectives.sample_time_beta, weighting_module.world_size = originals
    return results


def _worker(out_dir: Path) -> None:
    torch.set_num_threads(1)
    accelerator = _make_accelerator()
    results = _train_all_modes(accelerator)
    torch.save(results, out_dir / f"rank{accelerator.process_index}_of{accelerator.num_processes}.pt")
    accelerator.wait_for_everyone()


# --- observer around the real lerobot-train CLI ----------------------------------------------------------


def _cli_observer(out_dir: Path, train_args: list[str]) -> None:
    """Run lerobot-train unchanged, recording what each process's policy holds after every update()."""
    import lerobot_awm.policy.modeling_awm_vla as modeling

    rank = int(os.environ.get("RANK", "0"))
    log = []
    original_forward, original_update = modeling.AWMVLAPolicy.forward, modeling.AWMVLAPolicy.update
    last_info = {}

    def forward(self, batch, *args, **kwargs):
        loss, info = original_forward(self, batch, *args, **kwargs)
        if torch.is_grad_enabled():
            last_info.clear()
            last_info.update(info)
        return loss, info

    def update(self):
        original_update(self)

        def flat(module):
            return torch.cat([p.detach().flatten() for p in module.parameters()]).double()

        online, target = flat(self.model.vl_encoder), flat(self.model.target_encoder)
        log.append({
            "weights": {k: v for k, v in last_info.items() if k.startswith("weight_")},
            "loss_fm": last_info.get("loss_fm"),
            "online_sum": online.sum().item(), "online_sq": (online ** 2).sum().item(),
            "target_sum": target.sum().item(), "target_sq": (target ** 2).sum().item(),
            "head_sum": flat(self.model.action_head).sum().item(),
        })
        (out_dir / f"cli_rank{rank}.json").write_text(json.dumps(log))

    modeling.AWMVLAPolicy.forward, modeling.AWMVLAPolicy.update = forward, update
    from lerobot.scripts.lerobot_train import main

    sys.argv = ["lerobot-train", *train_args]
    main()


# --- tests -------------------------------------------------------------------------------------------------


def _launch(args: list[str]) -> subprocess.Popen:
    # A session of its own, so that a timeout can kill the workers too: a worker left behind keeps the pipe
    # open.
    return subprocess.Popen(args, env=_env(), stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            cwd=HERE.parent, start_new_session=True)


def _finish(process: subprocess.Popen, timeout: int) -> str:
    try:
        out, _ = process.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        os.killpg(process.pid, signal.SIGKILL)
        out, _ = process.communicate()
        raise AssertionError(f"{process.args} timed out:\n{out[-4000:]}") from None
    assert process.returncode == 0, f"{process.args} failed:\n{out[-6000:]}"
    return out


def _accelerate(num_processes: int, *script_args) -> list[str]:
    # accelerate's torchrun launcher. With Accelerator(cpu=True), which lerobot-train creates for
    # --policy.device=cpu, the processes form a MULTI_CPU group over gloo. (`--cpu` alone runs ONE process.)
    return [str(BIN / "accelerate"), "launch", "--multi_gpu", "--num_processes", str(num_processes),
            "--num_machines", "1", "--mixed_precision", "no", "--dynamo_backend", "no",
            "--main_process_port", str(_free_port()), *script_args]


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    from accelerate.state import AcceleratorState

    out = tmp_path_factory.mktemp("ddp")
    distributed = _launch(_accelerate(2, str(HERE), "--worker", str(out)))
    try:  # meanwhile, the single-process reference on the whole global batch, in this process
        single = _train_all_modes(_make_accelerator())
    finally:
        AcceleratorState._reset_state(reset_partial_state=True)
        _finish(distributed, 300)
    load = lambda name: torch.load(out / name, weights_only=False)  # noqa: E731
    return load("rank0_of2.pt"), load("rank1_of2.pt"), single


@pytest.mark.parametrize("mode", ["mgda_ub", "mgda"])
def test_processes_stay_identical_and_match_single_process_training(runs, mode):
    rank0, rank1, single = (r[mode] for r in runs)
    # Gradients are synchronised: after the all-reduce (and clipping) both processes step with the same
    # gradient, the one single-process training computes on the whole global batch.
    torch.testing.assert_close(rank0["grads"], rank1["grads"], rtol=0, atol=0)
    torch.testing.assert_close(rank0["grads"], single["grads"], rtol=1e-4, atol=1e-6)
    # MGDA weights (and the gradient cosines logged with them) are computed from the global batch: identical
    # across processes and equal to single-process.
    for w0, w1, ws in zip(rank0["weights"], rank1["weights"], single["weights"], strict=True):
        assert w0 == w1
        assert set(w0) == {"weight_fm", "weight_align", "grad_cos_fm_align"}
        for key in w0:
            assert w0[key] == pytest.approx(ws[key], abs=1e-5)
    assert any(abs(w["weight_fm"] - 1.0) > 1e-3 for w in single["weights"])  # MGDA is not the trivial (1, 1)
    # Parameters and the EMA target (in the state dict) end identical across processes and match
    # single-process.
    assert rank0["state"].keys() == single["state"].keys()
    for name, value in rank0["state"].items():
        assert torch.equal(value, rank1["state"][name]), name
        torch.testing.assert_close(value, single["state"][name], rtol=0, atol=PARAM_ATOL, msg=name)
    target = {k: v for k, v in rank0["state"].items() if k.startswith("model.target_encoder.")}
    online = {k.replace("model.target_encoder.", "model.vl_encoder.", 1): v for k, v in target.items()}
    assert target and any(
        not torch.equal(v, rank0["state"][k]) for k, v in zip(online, target.values(), strict=True)
    )
    assert rank0["lr"] == rank1["lr"] == single["lr"]


def test_without_the_mgda_sync_processes_disagree(runs):
    """Control: each process solving MGDA on its own half gives different weights (what the sync prevents)."""
    rank0, rank1, _ = (r["unsynchronised"] for r in runs)
    assert any(w0 != w1 for w0, w1 in zip(rank0["weights"], rank1["weights"], strict=True))
    # ... and the trained parameters then miss single-process MGDA by far more than the tolerance above.
    single = runs[2]["mgda_ub"]["state"]
    assert max(
        (v - single[k]).abs().max().item() for k, v in rank0["state"].items() if v.is_floating_point()
    ) > 10 * PARAM_ATOL


def test_fsdp_wrap_units_are_declared_and_never_mix_frozen_and_trainable_weights():
    from accelerate.utils.dataclasses import get_module_class_from_name
    from policy_helpers import tiny_object_policy

    policy = tiny_object_policy()
    declared = policy._no_split_modules
    classes = tuple(get_module_class_from_name(policy, name) for name in declared)
    # every name resolves to a module class of the policy
    assert all(cls is not None for cls in classes), declared
    # Assign every parameter to its innermost wrap unit (the root unit if none), as FSDP's transformer wrap
    # does.
    unit_of = {}
    for module_name, module in policy.named_modules():
        if isinstance(module, classes):
            for name, _ in module.named_parameters(prefix=module_name):
                unit_of[name] = module_name  # deeper modules come later and overwrite
    units: dict[str, set[bool]] = {}
    for name, param in policy.named_parameters():
        units.setdefault(unit_of.get(name, "<root>"), set()).add(param.requires_grad)
    assert all(len(flags) == 1 for flags in units.values()), {u: f for u, f in units.items() if len(f) > 1}
    assert units["model.target_encoder"] == {False} and units["model.vl_encoder"] == {True}
    assert sum(name.startswith("model.action_head.blocks.") for name in units) == policy.config.dit_layers


@pytest.mark.slow
def test_lerobot_train_under_accelerate_launch_keeps_processes_identical(tmp_path):
    from test_cli import TINY_POLICY_FLAGS, make_pusht_like_dataset

    dataset_root = make_pusht_like_dataset(tmp_path / "data")
    out_dir = tmp_path / "train"
    steps = 3
    train_args = [
        "--policy.type=awm_vla", "--policy.device=cpu", "--policy.push_to_hub=false",
        "--dataset.repo_id=local/tiny_pusht", f"--dataset.root={dataset_root}", f"--output_dir={out_dir}",
        f"--steps={steps}", "--batch_size=2", "--num_workers=0", f"--save_freq={steps}", "--log_freq=1",
        "--wandb.enable=false", "--policy.scheduler_warmup_steps=0", "--policy.mgda_normalization=none",
        *TINY_POLICY_FLAGS,
    ]
    output = _finish(
        _launch(_accelerate(2, str(HERE), "--cli-observer", str(tmp_path), "--", *train_args)), 600
    )
    assert "Effective batch size: 2 x 2 = 4" in output
    logs = [json.loads((tmp_path / f"cli_rank{r}.json").read_text()) for r in (0, 1)]
    assert len(logs[0]) == len(logs[1]) == steps
    for step0, step1 in zip(*logs, strict=True):
        # Each process trained on different samples (different local losses) ...
        assert step0["loss_fm"] != step1["loss_fm"]
        # ... yet the weights, the parameters after the step and the EMA target agree exactly.
        assert step0["weights"] == step1["weights"]
        for key in ("online_sum", "online_sq", "target_sum", "target_sq", "head_sum"):
            assert step0[key] == step1[key], key
    assert logs[0][-1]["target_sum"] != logs[0][-1]["online_sum"]
    checkpoint = out_dir / "checkpoints" / "last" / "pretrained_model"
    from lerobot_awm import AWMVLAPolicy

    loaded = AWMVLAPolicy.from_pretrained(checkpoint)
    target = torch.cat([p.flatten() for p in loaded.model.target_encoder.parameters()]).double()
    assert target.sum().item() == pytest.approx(logs[0][-1]["target_sum"], rel=1e-9)


if __name__ == "__main__":
    if sys.argv[1] == "--worker":
        _worker(Path(sys.argv[2]))
    elif sys.argv[1] == "--cli-observer":
        _cli_observer(Path(sys.argv[2]), sys.argv[4:])
    else:
        raise SystemExit(
            f"usage: {sys.argv[0]} --worker OUT_DIR | --cli-observer OUT_DIR -- <lerobot-train args>"
        )
