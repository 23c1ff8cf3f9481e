"""The training-log plot reads LeRobot's log lines, numbers only, and draws every group it finds."""

import glob
from pathlib import Path

import pytest

from lerobot_awm.tools.training_plot import main, parse_training_log, read_wandb_run

LOG = (
    "INFO 2026-12-15 20:28:41 ot_train.py:420 Start offline training on a fixed dataset\n"
    "Training:  12%|#2   | 49/400 [01:03<07:30,  1.28s/step]\r"
    "Training:  12%|#2   | 50/400 [01:04<07:29,  1.28s/step]INFO 2026-12-15 20:29:41 ot_train.py:641 "
    "step:50 smpl:2K ep:24 epch:0.81 loss:0.901 grdn:2.171 lr:2.9e-04 updt_s:0.489 data_s:0.394 smp/s:36 "
    "loss_fm:0.651 loss_align:0.25 weight_fm:1.000 weight_align:0.991 align_cosine:-0.12\n"
    "INFO 2026-12-15 20:30:41 ot_train.py:641 step:100 smpl:3K ep:48 epch:1.62 loss:0.5 grdn:1.1 "
    "lr:1.5e-04 updt_s:0.41 data_s:0.01 smp/s:40 loss_fm:0.4 loss_align:0.1 weight_fm:0.98 "
    "weight_align:1.01 align_cosine:0.6\n"
)


def test_every_logged_number_is_read_with_its_step():
    series = parse_training_log(LOG)
    assert series["loss_fm"] == [(50, 0.651), (100, 0.4)]
    assert series["lr"] == [(50, 2.9e-4), (100, 1.5e-4)]
    assert series["align_cosine"] == [(50, -0.12), (100, 0.6)]
    assert series["weight_align"] == [(50, 0.991), (100, 1.01)]
    assert not {"smpl", "ep", "epch", "smp/s", "s", "py"} & set(series)  # counters and the logger's own text


def test_the_command_draws_a_png_beside_the_log(tmp_path, capsys):
    log = tmp_path / "train.log"
    log.write_text(LOG)
    main([str(log)])
    assert (tmp_path / "train.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "loss_align" in capsys.readouterr().out


def test_a_log_without_training_lines_is_a_clear_error(tmp_path):
    log = tmp_path / "empty.log"
    log.write_text("INFO nothing here\n")
    with pytest.raises(ValueError, match="no `step:N"):
        main([str(log)])
    with pytest.raises(SystemExit):
        main([str(tmp_path / "missing.log")])


def test_offline_wandb_training_logs_every_sub_loss_and_weight_as_a_number(first_run, tmp_path):
    (run_file,) = glob.glob(str(first_run.train_dir / "wandb" / "offline-run-*" / "run-*.wandb"))
    series = read_wandb_run(Path(run_file))
    logged = ["loss", "loss_fm", "loss_align", "loss_obj", "weight_fm", "weight_align", "weight_obj"]
    logged += ["align_cosine", "obj_cosine", "grad_cos_fm_align", "grad_cos_fm_obj", "grad_cos_align_obj"]
    for name in logged:
        assert [step for step, _ in series[name]] == [1, 2, 3], name
        assert all(isinstance(value, float) for _, value in series[name]), name
    main([run_file, "--out", str(tmp_path / "wandb.png")])
    assert (tmp_path / "wandb.png").is_file()
