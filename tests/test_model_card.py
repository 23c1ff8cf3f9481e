"""The hub card's evaluation section (policy/model_card.py): what a training run's outcomes file says
about its last evaluation. End to end through `lerobot-train --policy.push_to_hub=true`: tests/test_hub.py."""

import json
from types import SimpleNamespace

from lerobot_awm.envs.metaworld.config import AwmMetaWorldEnv
from lerobot_awm.envs.outcomes import append_outcome, summarize
from lerobot_awm.policy.model_card import training_evaluation_section


def _write(path, evaluation, outcomes):
    for task, success, *other in outcomes:
        outcome = {"task": task, "is_success": success, "evaluation": evaluation}
        if other:
            outcome["did_other_task"] = other[0]
        append_outcome(path, outcome)


def _train_config(env, eval_freq=100):
    return SimpleNamespace(env=env, env_eval_freq=eval_freq, steps=450)


def test_the_card_reports_the_last_evaluation_per_task_and_overall(tmp_path):
    path = tmp_path / "outcomes.jsonl"
    _write(path, "first", [("reach", False), ("reach", False)])  # an earlier evaluation of the same run
    _write(path, "last", [("reach", True), ("push", False), ("reach", False), ("push", True), ("push", True)])
    env = AwmMetaWorldEnv(task="reach,push", outcomes_file=str(path), seed_split="validation")
    section = training_evaluation_section(_train_config(env))
    assert "task `reach,push` (validation scenes, train phrasings), every 100 steps" in section
    assert "The last evaluation (step 400)" in section
    assert "| reach | 2 | 50.0% |" in section and "| push | 3 | 66.7% |" in section
    assert "| all | 5 | 60.0% |" in section
    assert "Did the other task" not in section  # ordinary tasks have no other goal


def test_goal_choice_runs_also_report_the_other_task(tmp_path):
    path = tmp_path / "outcomes.jsonl"
    _write(path, "only", [("reach-blue", True, False), ("reach-blue", False, True)])
    env = AwmMetaWorldEnv(task="reach-blue", outcomes_file=str(path))
    assert "(test scenes, train phrasings)" in training_evaluation_section(_train_config(env))
    section = training_evaluation_section(_train_config(env))
    assert "| Task | Episodes | Success | Did the other task |" in section
    assert "| reach-blue | 2 | 50.0% | 50.0% |" in section


def test_a_run_that_did_not_record_outcomes_says_how_to(tmp_path):
    env = AwmMetaWorldEnv(task="reach")
    assert "--env.outcomes_file" in training_evaluation_section(_train_config(env))
    missing = AwmMetaWorldEnv(task="reach", outcomes_file=str(tmp_path / "never_written.jsonl"))
    assert "--env.outcomes_file" in training_evaluation_section(_train_config(missing))


def test_a_run_that_did_not_evaluate_adds_nothing():
    assert training_evaluation_section(_train_config(None)) == ""
    assert training_evaluation_section(_train_config(AwmMetaWorldEnv(task="reach"), eval_freq=0)) == ""
    assert training_evaluation_section(None) == ""


def test_outcomes_are_read_back_from_the_files_last_evaluation_only(tmp_path):
    path = tmp_path / "outcomes.jsonl"
    _write(path, "a", [("reach", True)])
    _write(path, "b", [("reach", False), ("reach", False)])
    assert summarize(path)["reach"] == {"episodes": 2, "success": 0.0, "did_other_task": 0.0, "neither": 1.0}
    legacy = tmp_path / "no_ids.jsonl"  # lines without an evaluation id: one evaluation
    legacy.write_text("".join(json.dumps({"task": "reach", "is_success": s}) + "\n" for s in (True, False)))
    assert summarize(legacy)["reach"]["episodes"] == 2
