"""The experiment runner: spec checks, resumable cells, atomic results, statistics and reports.

The CLI calls are replaced by a fake that writes what lerobot-train / lerobot-eval / the recorder would, so
these tests run in seconds; `test_runner_end_to_end_with_the_real_clis` (slow) runs the real ones on a tiny
setting.
"""

from __future__ import annotations

import importlib.util
import json
import re
import shutil
from dataclasses import fields
from pathlib import Path

import numpy as np
import pytest
from lerobot.envs.configs import EnvConfig

from lerobot_awm.envs.metaworld import paraphrases
from lerobot_awm.envs.metaworld.tasks import TASKS
from lerobot_awm.envs.suites import parse_suite_spec
from lerobot_awm.experiments.__main__ import main as experiments_main
from lerobot_awm.experiments.commands import ENV_TYPES, cli_environment, data_path
from lerobot_awm.experiments.comparison import across_suites, against, comparison, pooled
from lerobot_awm.experiments.goal_choice import instruction_pairs
from lerobot_awm.experiments.options import option_errors
from lerobot_awm.experiments.report import markdown, success_matrices, summary
from lerobot_awm.experiments.runner import ExperimentRunner
from lerobot_awm.experiments.spec import Row, load_experiment
from lerobot_awm.experiments.stats import paired_difference, summarize
from lerobot_awm.utils import frame_cache

REPO = Path(__file__).resolve().parent.parent
SPEC = {
    "name": "tiny",
    "rows": [
        {"name": "awm", "policy": "awm_vla"},
        {"name": "act", "policy": "act", "flags": ["--policy.chunk_size=16"]},
    ],
    "datasets": [{"suite_spec": "metaworld:reach,push", "episodes_per_task": 2, "render_size": 32}],
    "seeds": [0, 1, 2],
    "budgets": [2, 4],
    "eval_episodes": 5,
    "scenes": "validation",
}


def write_spec(tmp_path: Path, **changes) -> Path:
    path = tmp_path / "spec.json"
    path.write_text(json.dumps({**SPEC, **changes}))
    return path


class FakeCLIs:
    """Writes what each CLI would; `fail_on` makes the n-th call raise, as an interrupted run would."""

    def __init__(self, fail_on: int | None = None):
        self.calls: list[list[str]] = []
        self.fail_on = fail_on

    def __call__(self, command: list[str], log_file: Path) -> float:
        self.calls.append(command)
        if self.fail_on is not None and len(self.calls) == self.fail_on:
            raise RuntimeError("interrupted")
        flags = dict(arg[2:].split("=", 1) for arg in command if arg.startswith("--") and "=" in arg)
        if command[1:3] == ["-m", "lerobot_awm.envs.metaworld.paraphrases"]:
            paraphrases.main(command[3:])  # the real table: it is built in milliseconds
        elif command[1:3] == ["-m", "lerobot_awm.envs.recording"]:
            root = Path(command[command.index("--root") + 1])
            (root / "meta").mkdir(parents=True)
            (root / "meta" / "info.json").write_text("{}")
        elif command[0].endswith("lerobot-train"):
            aligned = "policy.global_alignment" not in flags and flags["policy.type"] == "awm_vla"
            config = {
                "type": flags["policy.type"],
                "global_alignment": aligned,
                "object_alignment": False,
                "num_future_tokens": 0 if flags["policy.type"] == "act" else 32,
            }
            logged = " weight_fm:0.900 weight_align:1.100 grad_cos_fm_align:0.100" if aligned else ""
            log_file.parent.mkdir(parents=True, exist_ok=True)  # as run_command does
            log_file.write_text(
                f"INFO step:2 smpl:64 loss:1.0{logged}\nTraining: 3/4\n"
                f"INFO step:4 smpl:128 loss:0.5{logged.replace('0.900', '0.700').replace('0.100', '0.300')}\n"
            )
            for step in range(int(flags["save_freq"]), int(flags["steps"]) + 1, int(flags["save_freq"])):
                checkpoint = Path(flags["output_dir"]) / "checkpoints" / f"{step:06d}" / "pretrained_model"
                checkpoint.mkdir(parents=True)
                (checkpoint / "config.json").write_text(json.dumps(config))
        elif command[1:3] == ["-m", "lerobot_awm.tools.diagnose"]:
            aligned = json.loads((Path(flags["policy-path"]) / "config.json").read_text())["global_alignment"]
            tokens = {
                "position_error_future_m": 0.04 if aligned else 0.08,
                "position_error_future_slot_mean_m": 0.1,
            }
            report = {"world_model": aligned, "token_probe": tokens}
            if aligned:  # a policy-only checkpoint gets the token probe only
                report |= {
                    "align_cosine": 0.9,
                    "align_cosine_current_frame": 0.7,
                    "align_cosine_shuffled": 0.5,
                    "align_target_current_vs_future": 0.95,
                    "faithfulness_swap_cosine": 0.45,
                    "scene_probe": {"target": {"position_error_m": 0.03, "slot_mean_error_m": 0.06}},
                    "object_probe": {"predicted": {"position_error_m": 0.02, "slot_mean_error_m": 0.08}},
                }
            Path(flags["out"]).write_text(json.dumps({**report, "frames": int(flags["frames"])}))
        elif command[0].endswith("lerobot-eval"):
            # Deterministic outcomes that depend on the checkpoint: the row (flags) and the budget.
            checkpoint = flags["policy.path"]
            bias = 0.8 if "/act/" in checkpoint else 0.4
            per_task = [
                {
                    "task_group": task,
                    "task_id": 0,
                    "metrics": {
                        "successes": [
                            bool((i * 7 + len(checkpoint) + j) % 10 < 10 * bias)
                            for i in range(int(flags["eval.n_episodes"]))
                        ]
                    },
                }
                for j, task in enumerate(flags["env.task"].split(","))
            ]
            out = Path(flags["output_dir"])
            out.mkdir(parents=True)
            (out / "eval_info.json").write_text(json.dumps({"per_task": per_task}))
            with open(flags["env.outcomes_file"], "a") as outcomes:  # what the suites' envs append
                for entry in per_task:
                    colour = entry["task_group"].rsplit("-", 1)[-1]
                    for i, success in enumerate(entry["metrics"]["successes"]):
                        outcome = {
                            "task": entry["task_group"],
                            "is_success": success,
                            "instruction": f"go to the {colour} one, take {i % 2}",
                        }
                        if entry["task_group"].endswith(("-blue", "-green")):
                            outcome["did_other_task"] = not success and i % 2 == 0
                        outcomes.write(json.dumps(outcome) + "\n")
        return 1.5


def runner(tmp_path: Path, execute, **changes) -> ExperimentRunner:
    experiment = load_experiment(write_spec(tmp_path, **changes))
    return ExperimentRunner(
        experiment,
        tmp_path / "results" / "tiny.json",
        tmp_path / "work",
        execute=execute,
        bin_dir=Path("/bin"),
        log=lambda message: None,
    )


@pytest.mark.parametrize(
    ("change", "field"),
    [
        ({"seeds": [0, 0]}, "seeds"),
        ({"budgets": [4, 2]}, "budgets"),
        ({"scenes": "test-ish"}, "scenes"),
        ({"rows": [{"name": "a b", "policy": "act"}]}, "rows[0].name"),
        ({"rows": [{"name": "a", "policy": "act", "flags": ["policy.x=1"]}]}, "rows[0].flags"),
        (
            {"datasets": [{"suite_spec": "metaworld:reach", "episodes_per_task": 0}]},
            "datasets[0].episodes_per_task",
        ),
        ({"eval_episodes": 0}, "eval_episodes"),
        (
            {"datasets": [{"suite_spec": "metaworld:reach", "episodes_per_task": 1, "cameras": ["front"]}]},
            "datasets[0].cameras",
        ),
        (
            {"datasets": [{"suite_spec": "metaworld:reach", "episodes_per_task": 1, "dart_noise": -0.1}]},
            "datasets[0].dart_noise",
        ),
        (
            {"datasets": [{"suite_spec": "metaworld:reach", "episodes_per_task": 1, "frames": 16}]},
            "datasets[0]",
        ),
        (  # retired: the message names its last version
            {"datasets": [{"suite_spec": "metaworld:reach", "episodes_per_task": 1,
                           "frames_after_success": 8}]},  # fmt: skip
            "datasets[0].frames_after_success",
        ),
        ({"rows": [{"name": "a", "policy": "act", "trained_as": "b"}]}, "rows[0].trained_as"),
        (
            {"rows": [{"name": "a", "policy": "act"}, {"name": "b", "policy": "act", "trained_as": "a",
                                                      "flags": ["--policy.x=1"]}]},
            "rows[1]",
        ),
        ({"rows": [{"name": "a", "policy": "act", "eval_flags": ["x=1"]}]}, "rows[0].eval_flags"),
        ({"diagnose_episodes": -1}, "diagnose_episodes"),
        ({"device": "gpu"}, "device"),
        ({"colour": "blue"}, "<keys>"),
        ({"pretrain_encoder": {}}, "pretrain_encoder"),  # retired: the message names its last version
    ],
)
def test_experiment_errors_name_the_field(tmp_path, change, field):
    with pytest.raises(ValueError, match=rf"`{__import__('re').escape(field)}`"):
        load_experiment(write_spec(tmp_path, **change))


def test_commands_use_the_same_data_steps_and_scenes_for_every_row(tmp_path):
    fake = FakeCLIs()
    runner(tmp_path, fake).run()
    trains = [c for c in fake.calls if c[0].endswith("lerobot-train")]
    evals = [c for c in fake.calls if c[0].endswith("lerobot-eval")]
    recordings = [c for c in fake.calls if "lerobot_awm.envs.recording" in c]
    assert len(recordings) == 1 and len(trains) == 2 * 3 and len(evals) == 2 * 3 * 2
    assert "--policy.chunk_size=16" in trains[1] and "--policy.chunk_size=16" not in trains[0]
    for train in trains:  # one run per (row, seed) to the largest budget, a checkpoint at every budget
        assert {"--steps=4", "--save_freq=2", "--batch_size=32"} <= set(train)
    for command in evals:  # validation scenes, the same first scene seed and episode count for every row
        assert {
            "--env.seed_split=validation",
            "--seed=1000",
            "--eval.n_episodes=5",
            "--env.task=reach,push",
            "--env.instruction_split=heldout",
        } <= set(command)


def test_a_cuda_experiment_trains_and_evaluates_on_cuda_and_names_the_card(tmp_path, monkeypatch):
    import torch

    monkeypatch.setattr(torch.cuda, "is_available", lambda: True)
    monkeypatch.setattr(torch.cuda, "get_device_name", lambda index=0: "NVIDIA Test Card")
    fake = FakeCLIs()
    runner(tmp_path, fake, device="cuda", seeds=[0]).run()
    policy_calls = [c for c in fake.calls if c[0].endswith(("lerobot-train", "lerobot-eval"))]
    assert policy_calls and all("--policy.device=cuda" in c for c in policy_calls)
    cells = json.loads((tmp_path / "results" / "tiny.json").read_text())["cells"]
    assert {cell["machine"]["gpu"] for cell in cells.values()} == {"NVIDIA Test Card"}


def test_a_cuda_experiment_without_a_gpu_stops_before_any_cli_call(tmp_path, monkeypatch):
    import torch

    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    fake = FakeCLIs()
    with pytest.raises(RuntimeError, match=r"`device` = 'cuda'"):
        runner(tmp_path, fake, device="cuda").run()
    assert fake.calls == []


def test_the_gpu_preset_is_a_valid_cuda_experiment_of_the_full_and_policy_only_rows():
    experiment = load_experiment(REPO / "benchmarks" / "experiments" / "gpu_preset.json")
    assert experiment.device == "cuda"
    assert [row.name for row in experiment.rows] == ["awm_vla", "awm_vla_policy_only"]
    assert all("--config_path=configs/gpu.json" in row.flags for row in experiment.rows)
    assert [error for row in experiment.rows for error in option_errors(row)] == []


@pytest.mark.parametrize(
    "path", sorted((REPO / "benchmarks" / "experiments").glob("*.json")), ids=lambda path: path.stem
)
def test_every_committed_experiment_names_real_suites_and_options_or_retired_ones(path, monkeypatch):
    """A misspelt flag would otherwise surface only when its CLI call comes, after hours of earlier cells; a
    retired one is what a file that ran at an older commit may name, and the runner refuses it by name."""
    monkeypatch.chdir(REPO)  # where --config_path files are read from, as lerobot-train reads them
    try:
        experiment = load_experiment(path)
    except ValueError as error:  # a retired experiment field
        assert "was retired; the last version that had it is" in str(error)
        return
    env_types = set()
    for dataset in experiment.datasets:
        suite, tasks = parse_suite_spec(dataset.suite_spec)
        assert tasks, dataset.suite_spec
        env_types.add(ENV_TYPES[suite.name])
    for row in experiment.rows:
        errors = option_errors(row)
        assert all("was retired; the last version that had it is" in error for error in errors), errors
        for flag in (*row.flags, *row.eval_flags):
            name = flag.removeprefix("--").partition("=")[0]
            group, _, field_name = name.partition(".")
            if group == "env":
                for env_type in env_types:
                    env_fields = {f.name for f in fields(EnvConfig.get_choice_class(env_type))}
                    assert field_name in env_fields, f"{path.name}, row {row.name}: {flag} ({env_type})"
            elif group != "policy":
                assert name == "config_path" and (REPO / flag.partition("=")[2]).is_file(), flag


RETIRED = "was retired; the last version that had it is 0.1.0 (commit fdce605); check that commit out"


def test_a_row_with_a_retired_or_unknown_option_is_refused_before_anything_runs(tmp_path):
    rows = [
        *SPEC["rows"],
        {"name": "awm_keypoints", "policy": "awm_vla", "flags": ["--policy.vision_keypoints=4"]},
        {"name": "awm_typo", "policy": "awm_vla", "flags": ["--policy.no_such_option=1"]},
    ]
    fake = FakeCLIs()
    with pytest.raises(ValueError) as refused:
        runner(tmp_path, fake, rows=rows).run()
    assert f"row 'awm_keypoints': --policy.vision_keypoints {RETIRED} to rerun this row" in str(refused.value)
    assert "row 'awm_typo': --policy.no_such_option is not an option of awm_vla" in str(refused.value)
    assert fake.calls == [] and not (tmp_path / "results" / "tiny.json").exists()
    valid = FakeCLIs()  # only the rows that would run are checked
    runner(tmp_path, valid, rows=rows, seeds=[0]).run(["awm", "act"])
    assert valid.calls


@pytest.mark.parametrize(
    ("row", "errors"),
    [
        # LeRobot's base PreTrainedConfig fields are options too.
        (Row("a", "awm_vla", ("--policy.hidden_dim=32", "--policy.device=cpu", "--policy.use_amp=true")), []),
        (
            Row("a", "awm_vla", ("--policy.action_context=future_sequence",)),
            [f"row 'a': --policy.action_context=future_sequence {RETIRED} to rerun this row"],
        ),
        (  # an inference setting's eval flags, checked against the policy it evaluates
            Row("e", "awm_vla", (), ("--policy.n_action_steps=4", "--policy.inference_candidates=4"), "a"),
            [f"row 'e': --policy.inference_candidates {RETIRED} to rerun this row"],
        ),
        (Row("a", "act", ("--policy.chunk_size=16", "--policy.optimizer_lr_backbone=1e-4")), []),
        (  # awm_vla's retired options are no other policy's business
            Row("a", "act", ("--policy.image_shift=4",)),
            ["row 'a': --policy.image_shift is not an option of act"],
        ),
        (Row("a", "diffusion", ("--policy.normalization_mapping.VISUAL=MEAN_STD",)), []),  # the first name
        (Row("a", "no_such_policy"), ["row 'a': 'no_such_policy' is not a LeRobot policy type"]),
        (  # a placeholder the runner no longer fills
            Row("a", "awm_vla", ("--policy.instruction_paraphrases={paraphrases_lexicon}",)),
            ["row 'a': {paraphrases_lexicon} in --policy.instruction_paraphrases={paraphrases_lexicon} was "
             "retired; the last version that had it is commit 165cd56; check that commit out to rerun "
             "this row"],
        ),
    ],
)
def test_policy_options_are_checked_against_the_rows_policy_config(row, errors):
    assert option_errors(row) == errors


def test_a_config_file_is_checked_as_its_flags_are(tmp_path):
    config = tmp_path / "old.json"
    policy = {"type": "awm_vla", "hidden_dim": 32, "vision_keypoints": 4, "no_such_option": 1}
    config.write_text(json.dumps({"batch_size": 8, "policy": policy}))
    flag = f"--config_path={config}"
    assert option_errors(Row("a", "awm_vla", (flag,))) == [
        f"row 'a': {flag}: policy.vision_keypoints {RETIRED} to rerun this row",
        f"row 'a': {flag}: policy.no_such_option is not an option of awm_vla",
    ]
    with pytest.raises(ValueError, match="row 'a': cannot read --config_path="):
        option_errors(Row("a", "awm_vla", (f"--config_path={tmp_path / 'missing.json'}",)))


def test_an_inference_setting_row_evaluates_the_checkpoints_of_the_row_it_names(tmp_path):
    rows = [*SPEC["rows"], {"name": "awm_4_steps", "policy": "awm_vla", "trained_as": "awm",
                            "eval_flags": ["--policy.n_action_steps=4"]}]  # fmt: skip
    fake = FakeCLIs()
    runner(tmp_path, fake, rows=rows).run()
    trains = [c for c in fake.calls if c[0].endswith("lerobot-train")]
    evals = [c for c in fake.calls if c[0].endswith("lerobot-eval")]
    assert len(trains) == 2 * 3 and len(evals) == 3 * 3 * 2  # no training of its own
    setting = [c for c in evals if "--policy.n_action_steps=4" in c]
    assert len(setting) == 3 * 2
    for command in setting:
        checkpoint = next(a for a in command if a.startswith("--policy.path="))
        assert "/runs/awm/" in checkpoint and "/eval_" not in checkpoint
        assert any(a.startswith("--output_dir=") and "/runs/awm_4_steps/" in a for a in command)
    cells = json.loads((tmp_path / "results" / "tiny.json").read_text())["cells"]
    cell = cells["awm_4_steps|metaworld:reach,push|2|32px|seed0|2"]
    assert cell["trained_as"] == "awm" and cell["eval_flags"] == ["--policy.n_action_steps=4"]
    assert cell["train_s"] == cells["awm|metaworld:reach,push|2|32px|seed0|2"]["train_s"]


def test_results_without_the_newer_row_fields_still_match_their_definition(tmp_path):
    runner(tmp_path, FakeCLIs()).run()
    path = tmp_path / "results" / "tiny.json"
    results = json.loads(path.read_text())
    assert all(set(row) == {"name", "policy", "flags"} for row in results["experiment"]["rows"])
    again = FakeCLIs()
    runner(tmp_path, again).run()
    assert again.calls == []


def test_a_run_limited_to_some_rows_runs_those_first_and_leaves_the_rest(tmp_path):
    fake = FakeCLIs()
    runner(tmp_path, fake).run(["act"])
    trains = [c for c in fake.calls if c[0].endswith("lerobot-train")]
    assert len(trains) == 3 and all("--policy.type=act" in c for c in trains)
    cells = json.loads((tmp_path / "results" / "tiny.json").read_text())["cells"]
    assert {c["row"] for c in cells.values()} == {"act"}
    with pytest.raises(ValueError, match=r"\['nope'\] are not rows"):
        runner(tmp_path, FakeCLIs()).run(["nope"])
    rest = FakeCLIs()
    runner(tmp_path, rest).run()
    assert all("--policy.type=awm_vla" in c for c in rest.calls if c[0].endswith("lerobot-train"))


def test_a_run_limited_to_one_dataset_runs_only_its_cells(tmp_path):
    cheap = {"suite_spec": "metaworld:reach", "episodes_per_task": 2, "render_size": 32}
    datasets = [*SPEC["datasets"], cheap]
    runner(tmp_path, FakeCLIs(), datasets=datasets).run(["awm"], ["metaworld:reach"])
    cells = json.loads((tmp_path / "results" / "tiny.json").read_text())["cells"]
    assert {(c["row"], c["dataset"].split("|")[0]) for c in cells.values()} == {("awm", "metaworld:reach")}
    assert len(cells) == 3 * 2
    with pytest.raises(ValueError, match=r"\['metaworld:nope'\] are not suite specs"):
        runner(tmp_path, FakeCLIs(), datasets=datasets).run(None, ["metaworld:nope"])


def test_a_dataset_with_cameras_records_and_evaluates_them_and_keeps_its_own_cells(tmp_path):
    both = {"suite_spec": "metaworld:reach", "episodes_per_task": 2, "render_size": 32}
    both["cameras"] = "front,top"
    fake = FakeCLIs()
    runner(tmp_path, fake, datasets=[*SPEC["datasets"], both], seeds=[0], budgets=[2]).run(["awm"])
    recordings = [c for c in fake.calls if c[1:3] == ["-m", "lerobot_awm.envs.recording"]]
    cameras = [c[c.index("--cameras") + 1] if "--cameras" in c else None for c in recordings]
    assert cameras == [None, "front,top"]
    evals = [c for c in fake.calls if c[0].endswith("lerobot-eval")]
    assert ["--env.cameras=front,top" in c for c in evals] == [False, True]
    results = json.loads((tmp_path / "results" / "tiny.json").read_text())
    assert {c["dataset"] for c in results["cells"].values()} == {
        "metaworld:reach,push|2|32px",
        "metaworld:reach|2|32px|front,top",
    }
    assert "## metaworld:reach, 2 episodes per task, 32 px, cameras front,top, 2 steps" in markdown(results)


def test_a_dart_dataset_records_noisy_episodes_with_the_experts_labels_and_keeps_its_own_cells(tmp_path):
    dart = {"suite_spec": "metaworld:reach", "episodes_per_task": 2, "render_size": 32, "dart_noise": 0.3}
    fake = FakeCLIs()
    runner(tmp_path, fake, datasets=[*SPEC["datasets"], dart], seeds=[0], budgets=[2]).run(["awm"])
    recordings = [c for c in fake.calls if c[1:3] == ["-m", "lerobot_awm.envs.recording"]]
    noise = [c[c.index("--action-noise") + 1 :][:3] if "--action-noise" in c else None for c in recordings]
    assert noise == [None, ["0.3", "--action-labels", "expert"]]
    results = json.loads((tmp_path / "results" / "tiny.json").read_text())
    assert {c["dataset"] for c in results["cells"].values()} == {
        "metaworld:reach,push|2|32px",
        "metaworld:reach|2|32px|dart0.3",
    }
    assert "## metaworld:reach, 2 episodes per task, 32 px, DART noise 0.3, 2 steps" in markdown(results)


def test_goal_choice_cells_record_and_report_the_other_task(tmp_path):
    choice = [{"suite_spec": "metaworld:reach-blue,reach-green", "episodes_per_task": 2, "render_size": 32}]
    runner(tmp_path, FakeCLIs(), datasets=choice, seeds=[0], budgets=[2]).run()
    results = json.loads((tmp_path / "results" / "tiny.json").read_text())
    for cell in results["cells"].values():
        assert set(cell["did_other_task"]) == {"reach-blue", "reach-green"}
        for task, other in cell["did_other_task"].items():
            successes = cell["successes"][task]
            assert len(other) == 5 and not any(o and s for o, s in zip(other, successes, strict=True))
    assert "(other task " in markdown(results)
    assert "| a marker under both |" in markdown(results)
    # Each episode's phrasing is kept, and the report counts where each phrasing led.
    cell = next(iter(results["cells"].values()))
    first_two = ["go to the blue one, take 0", "go to the blue one, take 1"]
    assert cell["instructions"]["reach-blue"][:2] == first_two
    phrasing = r"\| \S+ \| reach-blue \| go to the blue one, take 0 \| (\d+) \| (\d+) \| (\d+) \|"
    table = re.search(phrasing, markdown(results))
    named = sum(cell["successes"]["reach-blue"][0::2])
    other = sum(cell["did_other_task"]["reach-blue"][0::2])
    assert table and table.groups() == ("3", str(named), str(other))
    # A row with seeds still to run shows the other task beside each finished seed's success.
    results["experiment"]["seeds"] = [0, 1]
    incomplete = r"incomplete \(1/2 seeds\) \| \| \| seed 0: [0-9.]+ \(other task [0-9.]+\)"
    assert re.search(incomplete, markdown(results))
    (tmp_path / "plain").mkdir()
    ordinary = runner(tmp_path / "plain", FakeCLIs(), seeds=[0], budgets=[2])
    ordinary.run()
    assert all("did_other_task" not in c for c in ordinary.results["cells"].values())


def test_a_paraphrase_row_trains_on_the_table_the_runner_builds_once_for_its_dataset(tmp_path):
    choice = [{"suite_spec": "metaworld:reach-table-blue,reach-table-green", "episodes_per_task": 2,
               "render_size": 32}]
    rows = [{"name": "awm", "policy": "awm_vla"},
            {"name": "awm_paraphrases", "policy": "awm_vla",
             "flags": ["--policy.instruction_paraphrases={paraphrases}"]}]
    clis = FakeCLIs()
    experiment = runner(tmp_path, clis, rows=rows, datasets=choice, seeds=[0, 1], budgets=[2])
    experiment.run()
    builds = [c for c in clis.calls if c[1:3] == ["-m", "lerobot_awm.envs.metaworld.paraphrases"]]
    assert len(builds) == 1  # deterministic: built once, read by every seed
    trains = [c for c in clis.calls if c[0].endswith("lerobot-train")]
    flags = [f for c in trains for f in c if f.startswith("--policy.instruction_paraphrases=")]
    assert len(trains) == 4 and len(flags) == 2
    table = json.loads(Path(flags[0].partition("=")[2]).read_text())
    assert set(table) == {*TASKS["reach-table-blue"].train_instructions,
                          *TASKS["reach-table-green"].train_instructions}
    # The results keep the placeholder, which names the same table on any machine.
    cell = experiment.results["cells"][next(k for k in experiment.results["cells"] if "awm_paraphrases" in k)]
    assert cell["flags"] == ["--policy.instruction_paraphrases={paraphrases}"]


def test_a_paraphrase_row_on_a_suite_without_a_generator_is_refused_naming_the_placeholder(tmp_path):
    rows = [{"name": "awm_paraphrases", "policy": "awm_vla",
             "flags": ["--policy.instruction_paraphrases={paraphrases}"]}]
    aloha = [{"suite_spec": "aloha:transfer_cube", "episodes_per_task": 2, "render_size": 32}]
    with pytest.raises(ValueError, match=r"\{paraphrases\}.*expected metaworld:"):
        runner(tmp_path, FakeCLIs(), rows=rows, datasets=aloha, seeds=[0], budgets=[2]).run()


def test_instruction_pairs_tell_a_policy_that_ignores_the_words_from_one_that_follows_them():
    # Scenes 0-4 of one pair: both named; blue's marker under both; green's under both; swapped; one missed.
    cell = {
        "successes": {"reach-blue": [1, 1, 0, 0, 0], "reach-green": [1, 0, 1, 0, 1], "push-blue": [1]},
        "did_other_task": {"reach-blue": [0, 0, 1, 1, 0], "reach-green": [0, 1, 0, 1, 0], "push-blue": [0]},
    }
    counts = {"pairs": 5, "both_reached": 4, "named": 1, "same": 2, "swapped": 1}
    assert instruction_pairs([cell]) == counts  # push-blue has no pair in the cell: not counted
    assert instruction_pairs([cell, cell]) == {k: 2 * v for k, v in counts.items()}
    assert instruction_pairs([{"successes": {"reach": [1]}}])["pairs"] == 0  # not a goal-choice cell


def test_world_model_scores_sit_next_to_success_for_awm_rows_and_policy_only_gets_the_token_probe(tmp_path):
    rows = [
        *SPEC["rows"],
        {"name": "policy_only", "policy": "awm_vla", "flags": ["--policy.global_alignment=false"]},
        {"name": "awm_4_steps", "policy": "awm_vla", "trained_as": "awm",
         "eval_flags": ["--policy.n_action_steps=4"]},  # fmt: skip
    ]
    fake = FakeCLIs()
    runner(tmp_path, fake, rows=rows, seeds=[0], budgets=[2, 4], diagnose_episodes=3).run()
    cells = json.loads((tmp_path / "results" / "tiny.json").read_text())["cells"]
    scored = {(c["row"], c["budget"]) for c in cells.values() if "world_model" in c}
    assert scored == {("awm", 2), ("awm", 4), ("policy_only", 2), ("policy_only", 4)}
    world = next(c["world_model"] for c in cells.values() if c["row"] == "awm")
    floor = next(c["world_model"] for c in cells.values() if c["row"] == "policy_only")
    assert floor["align_cosine"] is None and floor["token_probe"]["position_error_future_m"] == 0.08
    assert world["align_cosine"] == 0.9 and world["direction_cosine"] is None
    assert world["target_probe_error_ratio"] == pytest.approx(0.5)
    assert world["predicted_object_probe_error_ratio"] == pytest.approx(0.25)
    recordings = [c for c in fake.calls if c[1:3] == ["-m", "lerobot_awm.envs.recording"]]
    assert len(recordings) == 2  # the training data, then the held-out episodes once
    heldout = recordings[1]
    assert heldout[heldout.index("--seed") + 1] == "100000"
    assert heldout[heldout.index("--episodes-per-task") + 1] == "3"
    diagnoses = [c for c in fake.calls if c[1:3] == ["-m", "lerobot_awm.tools.diagnose"]]
    assert len(diagnoses) == 4 and all(any(a.startswith("--dataset-root=") for a in c) for c in diagnoses)
    table = markdown(json.loads((tmp_path / "results" / "tiny.json").read_text()))
    assert "World model" in table and "| awm | 1 | +0.200 | +0.050 | +0.400 |" in table
    world_row = next(line for line in table.splitlines() if line.startswith("| awm | 1 | +0.200"))
    assert world_row.endswith("| +0.500 | +0.450 |")  # the target probe, the swap faithfulness
    assert "| awm | 1 | +0.400 |" in table and "| policy_only | 1 | +0.800 |" in table  # token probe
    assert table.count("| policy_only | 1 |") == 2  # a token-probe row per budget, no world-model row


def test_rediagnose_adds_newer_scores_to_finished_cells_whose_checkpoint_is_kept(tmp_path):
    fake = FakeCLIs()
    runner(tmp_path, fake, seeds=[0, 1], budgets=[4], diagnose_episodes=3).run()
    results_file = tmp_path / "results" / "tiny.json"
    awm_cells = {k for k, c in json.loads(results_file.read_text())["cells"].items() if "world_model" in c}
    assert len(awm_cells) == 2

    def newer_diagnose(command: list[str], log_file: Path) -> float:  # diagnose has gained a score
        seconds = fake(command, log_file)
        if command[1:3] == ["-m", "lerobot_awm.tools.diagnose"]:
            out = Path(next(a for a in command if a.startswith("--out="))[len("--out="):])
            out.write_text(json.dumps({**json.loads(out.read_text()), "faithfulness_swap_cosine": 0.6}))
        return seconds

    (gone,) = (tmp_path / "work" / "runs" / "awm").glob("*/seed1/train")
    shutil.rmtree(gone)
    again = runner(tmp_path, newer_diagnose, seeds=[0, 1], budgets=[4], diagnose_episodes=3)
    assert again.rediagnose() == 1
    cells = json.loads(results_file.read_text())["cells"]
    scores = {cells[k]["seed"]: cells[k]["world_model"].get("faithfulness_swap_cosine") for k in awm_cells}
    assert scores == {0: 0.6, 1: 0.45}  # seed 1's checkpoint is gone: its scores stay as they were
    assert cells[next(iter(awm_cells))]["success_rate"] is not None


def test_cells_keep_the_loss_weights_training_logged(tmp_path):
    policy_only = {"name": "policy_only", "policy": "awm_vla", "flags": ["--policy.global_alignment=false"]}
    runner(tmp_path, FakeCLIs(), rows=[*SPEC["rows"], policy_only], seeds=[0]).run()
    results = json.loads((tmp_path / "results" / "tiny.json").read_text())
    logged = {c["row"]: c.get("loss_weighting") for c in results["cells"].values()}
    assert logged["awm"] == pytest.approx({"weight_fm": 0.8, "weight_align": 1.1, "grad_cos_fm_align": 0.2})
    assert logged["act"] is None and logged["policy_only"] is None  # nothing weighted: nothing kept
    table = markdown(results)
    assert "| row | seeds | `weight_align` | `weight_fm` | `grad_cos_fm_align` |" in table
    assert "| awm | 1 | 1.100 | 0.800 | 0.200 |" in table


def test_results_are_written_after_every_cell_and_a_rerun_runs_nothing(tmp_path):
    first = runner(tmp_path, FakeCLIs())
    first.run()
    results = json.loads((tmp_path / "results" / "tiny.json").read_text())
    assert len(results["cells"]) == 2 * 3 * 2
    cell = results["cells"]["act|metaworld:reach,push|2|32px|seed1|4"]
    assert set(cell["successes"]) == {"reach", "push"} and len(cell["successes"]["push"]) == 5
    assert cell["train_s"] == 1.5 and cell["eval_s"] == 1.5 and len(cell["load_avg_1min"]) == 3
    assert cell["data_path"] == "frame_cache"
    assert results["scene_seeds"]["seed_split"] == "validation" and results["scene_seeds"]["seeds"] == [
        1000,
        1004,
    ]
    again = FakeCLIs()
    runner(tmp_path, again).run()
    assert again.calls == []


def test_every_cli_reads_data_through_the_frame_cache_unless_the_caller_turns_it_off(monkeypatch):
    monkeypatch.delenv(frame_cache.ENV_VAR, raising=False)
    monkeypatch.delenv("HF_HUB_OFFLINE", raising=False)
    env = cli_environment()
    assert frame_cache.enabled_by_environment(env) and env["HF_HUB_OFFLINE"] == "1"
    assert data_path() == "frame_cache"
    monkeypatch.setenv(frame_cache.ENV_VAR, "0")
    assert not frame_cache.enabled_by_environment(cli_environment()) and data_path() == "lerobot"


def test_an_interrupted_run_loses_at_most_the_cell_in_progress(tmp_path):
    # Calls: 1 recording, then per (seed, row): 1 train + 2 evals. Fail on the 6th: the first eval of row act.
    interrupted = FakeCLIs(fail_on=6)
    with pytest.raises(RuntimeError, match="interrupted"):
        runner(tmp_path, interrupted).run()
    saved = json.loads((tmp_path / "results" / "tiny.json").read_text())["cells"]
    assert sorted(saved) == [f"awm|metaworld:reach,push|2|32px|seed0|{budget}" for budget in (2, 4)]
    resumed = FakeCLIs()
    runner(tmp_path, resumed).run()
    kinds = [c[0].rsplit("/", 1)[-1] for c in resumed.calls]
    # act seed 0 had finished training: only its evals are redone; no recording, nothing of awm seed 0.
    assert kinds[:2] == ["lerobot-eval", "lerobot-eval"] and "python" not in kinds
    assert len(json.loads((tmp_path / "results" / "tiny.json").read_text())["cells"]) == 12


def test_an_unfinished_training_run_is_started_again(tmp_path):
    interrupted = FakeCLIs(fail_on=2)  # the first lerobot-train
    with pytest.raises(RuntimeError):
        runner(tmp_path, interrupted).run()
    resumed = FakeCLIs()
    runner(tmp_path, resumed).run()
    assert resumed.calls[0][0].endswith("lerobot-train")


def test_results_of_another_definition_are_refused(tmp_path):
    runner(tmp_path, FakeCLIs()).run()
    with pytest.raises(ValueError, match=r"differs in \['budgets'\]"):
        runner(tmp_path, FakeCLIs(), budgets=[2, 4, 8])
    with_cameras = {**SPEC["datasets"][0], "cameras": "front,top"}
    with pytest.raises(ValueError, match=r"differs in \['datasets\[metaworld:reach,push\]'\]"):
        runner(tmp_path, FakeCLIs(), datasets=[with_cameras])
    changed_row = [{"name": "awm", "policy": "awm_vla", "flags": ["--policy.ema_decay=1.0"]}, SPEC["rows"][1]]
    with pytest.raises(ValueError, match=r"differs in \['rows\[awm\]'\]"):
        runner(tmp_path, FakeCLIs(), rows=changed_row)
    added = FakeCLIs()  # adding a row is allowed: only its cells run
    runner(tmp_path, added, rows=[*SPEC["rows"], {"name": "dp", "policy": "diffusion"}]).run()
    assert {c[1] for c in added.calls if c[0].endswith("lerobot-train")} == {"--policy.type=diffusion"}
    added = FakeCLIs()  # so is adding a dataset (e.g. another camera framing): only its cells run
    runner(tmp_path, added, datasets=[*SPEC["datasets"], with_cameras]).run()
    trains = [c for c in added.calls if c[0].endswith("lerobot-train")]
    assert len(trains) == 6 and len({f for c in trains for f in c if f.startswith("--dataset.root=")}) == 1
    assert all("--env.cameras=front,top" in c for c in added.calls if c[0].endswith("lerobot-eval"))


def test_results_written_before_a_field_existed_still_resume(tmp_path):
    runner(tmp_path, FakeCLIs()).run()
    results_file = tmp_path / "results" / "tiny.json"
    results = json.loads(results_file.read_text())
    for name in ("diagnose_episodes", "extra"):  # a default value, a default factory
        del results["experiment"][name]
    results["experiment"]["pretrain_encoder"] = {}  # as written while the runner pretrained encoders
    assert "cameras" not in results["experiment"]["datasets"][0]  # as written before datasets named cameras
    results_file.write_text(json.dumps(results))
    rerun = FakeCLIs()
    runner(tmp_path, rerun).run()
    assert rerun.calls == []


def test_interval_covers_both_seed_and_scene_variation():
    assert summarize(np.ones((3, 50)))["ci95"] == [1.0, 1.0]
    rng = np.random.default_rng(0)
    same_seeds = (rng.random((1, 50)) < 0.5).repeat(3, axis=0).astype(float)
    spread_seeds = same_seeds.copy()
    spread_seeds[0], spread_seeds[2] = 0.0, 1.0  # seeds disagree: one fails everything, one succeeds
    narrow, wide = summarize(same_seeds), summarize(spread_seeds)
    assert narrow["std_over_seeds"] == 0.0 and wide["std_over_seeds"] > 0.4
    assert wide["ci95"][1] - wide["ci95"][0] > narrow["ci95"][1] - narrow["ci95"][0] > 0.1
    assert narrow["ci95"][0] <= narrow["mean"] <= narrow["ci95"][1]


def test_paired_difference_is_scene_by_scene():
    rng = np.random.default_rng(1)
    base = (rng.random((3, 50)) < 0.5).astype(float)
    better = np.maximum(base, (rng.random((3, 50)) < 0.3))  # never worse on any scene
    difference = paired_difference(better, base)
    assert difference["mean"] == pytest.approx(better.mean() - base.mean())
    assert difference["ci95"][0] > 0  # a consistent gain on the same scenes is significant
    with pytest.raises(ValueError, match="same seeds and scenes"):
        paired_difference(better[:2], base)


def test_report_tabulates_complete_groups_and_says_what_is_missing(tmp_path):
    interrupted = FakeCLIs(fail_on=6)
    with pytest.raises(RuntimeError):
        runner(tmp_path, interrupted).run()
    results = json.loads((tmp_path / "results" / "tiny.json").read_text())
    assert summary(results) == {}  # one seed of three: nothing complete
    assert "| awm | incomplete (1/3 seeds) | | | seed 0: " in markdown(results)
    runner(tmp_path, FakeCLIs()).run()
    results = json.loads((tmp_path / "results" / "tiny.json").read_text())
    table = summary(results)
    act, awm = table["act|metaworld:reach,push|2|32px|4"], table["awm|metaworld:reach,push|2|32px|4"]
    assert act["all"]["mean"] > awm["all"]["mean"]
    assert act["difference_vs_awm"]["mean"] == pytest.approx(act["all"]["mean"] - awm["all"]["mean"])
    assert set(act) >= {"reach", "push", "all"}
    text = markdown(results)
    assert "validation" in text and "two-way bootstrap" in text and "incomplete" not in text


def test_report_command_writes_table_and_chart(tmp_path, capsys):
    runner(tmp_path, FakeCLIs()).run()
    results_path = tmp_path / "results" / "tiny.json"
    experiments_main(["report", str(results_path)])
    assert results_path.with_suffix(".md").read_text().startswith("# tiny")
    assert results_path.with_suffix(".png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "| act |" in capsys.readouterr().out


def test_compare_pairs_any_two_rows_on_the_same_seeds_and_scenes(tmp_path, capsys):
    runner(tmp_path, FakeCLIs()).run()
    results_path = tmp_path / "results" / "tiny.json"
    results = json.loads(results_path.read_text())
    act = success_matrices(results)[("act", "metaworld:reach,push|2|32px", 4)]
    awm = success_matrices(results)[("awm", "metaworld:reach,push|2|32px", 4)]
    difference = paired_difference(act["all"], awm["all"])
    experiments_main(["compare", str(results_path), "act", "awm"])
    out = capsys.readouterr().out
    assert f"act - awm: {100 * difference['mean']:+.1f} points" in out
    counts = " / ".join(str(int(act[task].sum())) for task in ("push", "reach"))
    assert f"(push / reach): act {counts}, awm " in out
    with pytest.raises(ValueError, match="'act' and 'diffusion' share no complete"):
        comparison(results, "act", "diffusion")


def test_compare_pools_more_seeds_run_later_as_their_own_experiment(tmp_path, capsys):
    first, more = tmp_path / "first", tmp_path / "more"
    first.mkdir(), more.mkdir()
    runner(first, FakeCLIs()).run()
    extra_row = {"name": "awm_here_only", "policy": "awm_vla", "flags": ["--policy.global_alignment=false"]}
    runner(more, FakeCLIs(), seeds=[3, 4], rows=[*SPEC["rows"], extra_row]).run()
    results = [json.loads((d / "results" / "tiny.json").read_text()) for d in (first, more)]
    both = pooled(results)
    assert both["experiment"]["seeds"] == [0, 1, 2, 3, 4]
    assert [row["name"] for row in both["experiment"]["rows"]] == ["awm", "act"]  # only rows in every file
    act = success_matrices(both)[("act", "metaworld:reach,push|2|32px", 4)]
    awm = success_matrices(both)[("awm", "metaworld:reach,push|2|32px", 4)]
    assert act["all"].shape == (5, 10)
    difference = paired_difference(act["all"], awm["all"])
    first_path, more_path = (str(d / "results" / "tiny.json") for d in (first, more))
    experiments_main(["compare", first_path, "act", "awm", "--pool", more_path])
    out = capsys.readouterr().out
    assert "(5 seeds x 5 scenes per task)" in out
    assert f"act - awm: {100 * difference['mean']:+.1f} points" in out
    with pytest.raises(ValueError, match=r"training seeds \[0, 1, 2\] appear in more than one"):
        pooled([results[0], results[0]])
    act_redefined = [{**row, "eval_flags": ["--policy.n_action_steps=4"]} if row["name"] == "act" else row
                     for row in results[1]["experiment"]["rows"]]
    redefined = {**results[1], "experiment": {**results[1]["experiment"], "rows": act_redefined}}
    assert [row["name"] for row in pooled([results[0], redefined])["experiment"]["rows"]] == ["awm"]
    other_scenes = {**results[1], "experiment": {**results[1]["experiment"], "eval_episodes": 6}}
    with pytest.raises(ValueError, match="has eval_episodes=6, expected 5"):
        pooled([results[0], other_scenes])


def test_pool_pools_two_rows_over_suites_each_from_its_own_files(tmp_path, capsys):
    names = ("both", "first_only", "second_seed0", "second_seeds12")
    both, first_only, second_seed0, second_seeds12 = (tmp_path / name for name in names)
    for directory in (both, first_only, second_seed0, second_seeds12):
        directory.mkdir()
    runner(both, FakeCLIs()).run()
    other_suite = [{"suite_spec": "metaworld:reach", "episodes_per_task": 2, "render_size": 32}]
    runner(first_only, FakeCLIs(), datasets=other_suite, eval_episodes=3).run(["act"])
    for directory, seeds in ((second_seed0, [0]), (second_seeds12, [1, 2])):  # one row's seeds in two files
        second_only = runner(directory, FakeCLIs(), datasets=other_suite, eval_episodes=3, seeds=seeds)
        second_only.run(["awm"])
    paths = [d / "results" / "tiny.json" for d in (both, first_only, second_seed0, second_seeds12)]
    results = [json.loads(path.read_text()) for path in paths]

    def budget_mean(matrices, dataset):
        return np.mean(
            [matrices[("act", dataset, b)]["all"] - matrices[(second, dataset, b)]["all"] for b in (2, 4)],
            axis=0,
        )

    second = "awm"
    in_one = budget_mean(success_matrices(results[0]), "metaworld:reach,push|2|32px")  # (3, 10)
    merged, second = against(results[1], pooled(results[2:]), "awm")
    apart = budget_mean(success_matrices(merged), "metaworld:reach|2|32px")  # (3, 3)
    expected = summarize(np.concatenate([in_one, apart], axis=1))
    experiments_main(["pool", "act", "awm", str(paths[0]), f"{paths[1]}+{paths[2]}+{paths[3]}"])
    out = capsys.readouterr().out
    assert "(3 seeds x 13 scenes" in out
    assert f"pooled: {100 * expected['mean']:+.1f} points" in out
    assert f"metaworld:reach|2|32px (tiny, budgets [2, 4], 3 scenes): {100 * apart.mean():+.1f}" in out
    with pytest.raises(ValueError, match="no dataset on which rows 'act' and 'diffusion' are complete"):
        across_suites([(results[0], "diffusion")], "act")
    fewer_seeds = {**results[0], "experiment": {**results[0]["experiment"], "seeds": [0, 1]}}
    with pytest.raises(ValueError, match=r"has seeds=\[0, 1\], expected \[0, 1, 2\]"):
        across_suites([(results[0], "awm"), (fewer_seeds, "awm")], "act")


def test_reporting_a_results_file_whose_dataset_names_a_retired_option_says_which_commit_ran_it(tmp_path):
    runner(tmp_path, FakeCLIs(), seeds=[0], budgets=[2]).run(["awm"])
    results = json.loads((tmp_path / "results" / "tiny.json").read_text())
    results["experiment"]["datasets"][0]["frames_after_success"] = 16
    with pytest.raises(ValueError, match=r"`datasets\[0\]\.frames_after_success` was retired.*46a663f"):
        markdown(results)


def test_compare_against_pairs_a_row_on_a_dataset_recorded_another_way(tmp_path, capsys):
    plain, noisy = tmp_path / "plain", tmp_path / "noisy"
    plain.mkdir(), noisy.mkdir()
    runner(plain, FakeCLIs()).run(["awm"])
    dart = [{**SPEC["datasets"][0], "dart_noise": 0.3}]
    runner(noisy, FakeCLIs(), datasets=dart, name="tiny_dart").run(["awm"])
    plain_path, noisy_path = plain / "results" / "tiny.json", noisy / "results" / "tiny.json"
    results, other = (json.loads(path.read_text()) for path in (noisy_path, plain_path))
    merged, name = against(results, other, "awm")
    assert name == "awm@tiny"
    key = "metaworld:reach,push|2|32px|dart0.3"
    ours, theirs = success_matrices(merged)[("awm", key, 4)], success_matrices(merged)[(name, key, 4)]
    plain_awm = success_matrices(other)[("awm", "metaworld:reach,push|2|32px", 4)]
    np.testing.assert_array_equal(theirs["all"], plain_awm["all"])
    difference = paired_difference(ours["all"], theirs["all"])
    experiments_main(["compare", str(noisy_path), "awm", "awm", "--against", str(plain_path)])
    assert f"awm - awm@tiny: {100 * difference['mean']:+.1f} points" in capsys.readouterr().out
    with pytest.raises(ValueError, match="has no row 'diffusion'"):
        against(results, other, "diffusion")
    with pytest.raises(ValueError, match="has no cells of row 'act'"):
        against(results, other, "act")
    with pytest.raises(ValueError, match="has seeds=\\[0\\], expected"):
        against(results, {**other, "experiment": {**other["experiment"], "seeds": [0]}}, "awm")
    elsewhere = [{**SPEC["datasets"][0], "render_size": 64}]
    other_images = {**other, "experiment": {**other["experiment"], "datasets": elsewhere}}
    with pytest.raises(ValueError, match="has no cells of row 'awm' on a dataset recorded from the same"):
        against(results, other_images, "awm")


def test_readme_blocks_are_regenerated_from_the_results_file(tmp_path):
    runner(tmp_path, FakeCLIs()).run()
    results_path = tmp_path / "results" / "tiny.json"
    readme = tmp_path / "README.md"
    readme.write_text("intro\n<!-- results: tiny -->\nold table\n<!-- /results: tiny -->\nafter\n")
    experiments_main(["readme", str(readme), str(results_path)])
    text = readme.read_text()
    assert text.startswith("intro\n<!-- results: tiny -->")
    assert text.endswith("<!-- /results: tiny -->\nafter\n")
    assert "old table" not in text and "| act |" in text and "# tiny" not in text
    experiments_main(["readme", str(readme), str(results_path)])
    assert readme.read_text() == text  # idempotent
    readme.write_text("no block here\n")
    with pytest.raises(ValueError, match="expected one `<!-- results: tiny -->`"):
        experiments_main(["readme", str(readme), str(results_path)])


@pytest.mark.slow
def test_runner_end_to_end_with_the_real_clis(tmp_path):
    spec = {
        "name": "e2e",
        "seeds": [0],
        "budgets": [2, 4],
        "eval_episodes": 2,
        "batch_size": 4,
        "num_workers": 0,
        "rows": [
            {
                "name": "awm",
                "policy": "awm_vla",
                "flags": [
                    "--policy.hidden_dim=32",
                    "--policy.num_heads=2",
                    "--policy.cnn_channels=[8,16]",
                    "--policy.num_vl_queries=8",
                    "--policy.num_future_tokens=8",
                    "--policy.dit_layers=4",
                    "--policy.alignment_layer=3",
                    "--policy.chunk_size=4",
                    "--policy.n_action_steps=2",
                    "--policy.future_offset=3",
                ],
            }
        ],
        "datasets": [{"suite_spec": "metaworld:reach", "episodes_per_task": 1, "render_size": 32}],
    }
    path = tmp_path / "e2e.json"
    path.write_text(json.dumps(spec))
    experiments_main(
        ["run", str(path), "--results-dir", str(tmp_path / "results"), "--work-dir", str(tmp_path / "work")]
    )
    results = json.loads((tmp_path / "results" / "e2e.json").read_text())
    assert len(results["cells"]) == 2
    assert all(len(cell["successes"]["reach"]) == 2 for cell in results["cells"].values())
    assert (tmp_path / "results" / "e2e.md").is_file() and (tmp_path / "results" / "e2e.png").is_file()


@pytest.mark.slow
def test_the_gpu_preset_script_runs_its_pipeline_tiny_on_the_cpu(tmp_path):
    """benchmarks/gpu_preset.py --tiny: the preset's rows with its config file recorded, trained, scored."""
    spec = importlib.util.spec_from_file_location("gpu_preset", REPO / "benchmarks" / "gpu_preset.py")
    gpu_preset = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(gpu_preset)
    results = gpu_preset.main(["--tiny", "--results-dir", str(tmp_path / "out"), "--work-dir", str(tmp_path)])
    assert results["experiment"]["device"] == "cpu"
    assert {cell["row"] for cell in results["cells"].values()} == {"awm_vla", "awm_vla_policy_only"}
    assert all(len(cell["successes"]["reach"]) == 1 for cell in results["cells"].values())
    assert (tmp_path / "out" / "gpu_preset_tiny.md").is_file()
