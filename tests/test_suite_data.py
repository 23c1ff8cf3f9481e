"""The suites' task files and env-type arguments, without a simulator: `tasks.json` is what each suite
serves, and a bad argument is a ValueError in Python but the DecodingError that LeRobot's CLI prints in one
line when draccus builds the config."""

import json
from pathlib import Path

import draccus
import pytest
from draccus.utils import DecodingError

from lerobot_awm.envs.aloha import tasks as aloha_tasks
from lerobot_awm.envs.aloha.config import AwmAlohaEnv
from lerobot_awm.envs.metaworld import tasks as metaworld_tasks
from lerobot_awm.envs.metaworld.config import AwmMetaWorldEnv
from lerobot_awm.envs.suites import load_tasks
from lerobot_awm.policy.objects import OBJECT_VOCABULARY


@pytest.mark.parametrize("module", [aloha_tasks, metaworld_tasks], ids=lambda m: m.SUITE.name)
def test_each_suite_serves_its_tasks_json(module):
    raw = json.loads(Path(module.__file__).with_name("tasks.json").read_text())
    suite = module.SUITE
    assert list(suite.tasks) == list(raw["tasks"])
    for name, entry in raw["tasks"].items():
        task = suite.tasks[name]
        assert task.name == name and list(task.train_instructions) == entry["train"]
        assert list(task.heldout_instructions) == entry["heldout"]
    assert {name: list(members) for name, members in suite.task_sets.items()} == raw["suites"]


def test_aloha_tasks_json_has_what_the_suite_needs():
    pytest.importorskip("gym_aloha")
    from lerobot_awm.envs.aloha.env import OBJECT_BODIES, SIDES, XML_FILES

    assert set(aloha_tasks.TASKS) == set(XML_FILES) == {"transfer_cube", "insertion"}
    assert aloha_tasks.SUITE.task_sets == {"all": ("transfer_cube", "insertion")}
    assert aloha_tasks.NUM_SLOTS == 4
    grippers = {f"{side} gripper" for side in SIDES}
    for task in aloha_tasks.TASKS.values():
        assert set(task.objects) <= set(OBJECT_VOCABULARY), task.name
        assert set(task.objects) - grippers <= set(OBJECT_BODIES), task.name  # each slot has a body to track
        assert task.train_instructions and task.heldout_instructions, task.name


@pytest.mark.parametrize(("tasks", "task_sets", "error"), [
    ({"a": {"train": ["go"], "heldout": ["go", "come"]}}, {"all": ["a"]},
     "task 'a' has phrasings in both splits: ['go']"),
    ({"a": {"train": ["go"], "heldout": ["come"]}}, {"all": ["a", "b"]},
     "task set 'all' names unknown tasks ['b']"),
])
def test_load_tasks_rejects_leaked_phrasings_and_unknown_tasks_in_sets(tmp_path, tasks, task_sets, error):
    path = tmp_path / "tasks.json"
    path.write_text(json.dumps({"tasks": tasks, "suites": task_sets}))
    with pytest.raises(ValueError) as raised:
        load_tasks(path, lambda entry, **common: aloha_tasks.AlohaTask(**common, objects=()))
    assert error in str(raised.value)


@pytest.mark.parametrize(("config_class", "args", "message"), [
    (AwmMetaWorldEnv, {"task": "button-press"}, "task: unknown Meta-World task or task set 'button-press'"),
    (AwmAlohaEnv, {"render_size": 8}, "render_size: expected an int in [32, 512] (pixels), got 8"),
])
def test_bad_env_arguments_are_decoding_errors_for_draccus_and_value_errors_in_python(
    config_class, args, message
):
    with pytest.raises(ValueError) as raised:
        config_class(**args)
    assert str(raised.value).startswith(message)
    cli_args = [f"--{field}={value}" for field, value in args.items()]
    with pytest.raises(DecodingError) as raised:
        draccus.parse(config_class=config_class, args=cli_args)
    assert str(raised.value).startswith(f"{config_class.__name__}: {message}")
