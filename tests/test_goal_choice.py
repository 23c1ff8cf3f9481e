"""Goal-choice scenes: two goal markers, the instruction alone names the goal (issue 12)."""

import os

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("HF_HUB_OFFLINE", "1")

import numpy as np
import pytest

pytest.importorskip("metaworld")

from suite_helpers import expert_episode, vector_expert_episode

from lerobot_awm.envs.metaworld import goal_choice
from lerobot_awm.envs.metaworld.config import AwmMetaWorldEnv
from lerobot_awm.envs.metaworld.env import MetaWorldEnv
from lerobot_awm.envs.metaworld.expert import MetaWorldExpert
from lerobot_awm.envs.metaworld.tasks import GOAL_COLOURS, SUITES, TASKS, MetaWorldTask
from lerobot_awm.envs.outcomes import main as outcomes_main
from lerobot_awm.envs.outcomes import summarize

SUITE_TASKS = SUITES["goal-choice6"]
CHOICE_TASKS = tuple(name for name, task in TASKS.items() if task.goal_choice is not None)
FAMILIES = sorted({name.rsplit("-", 1)[0] for name in CHOICE_TASKS})


def _pair(family: str, **kwargs) -> dict[str, MetaWorldEnv]:
    return {c: MetaWorldEnv(f"{family}-{c}", render_size=32, **kwargs) for c in GOAL_COLOURS}


def test_the_suite_has_six_tasks_in_three_scene_families_with_a_phrasing_split():
    assert len(SUITE_TASKS) == 6 and len({name.rsplit("-", 1)[0] for name in SUITE_TASKS}) == 3
    for name in CHOICE_TASKS:
        task = TASKS[name]
        assert len(task.train_instructions) >= 5 and len(task.heldout_instructions) >= 3
        assert not set(task.train_instructions) & set(task.heldout_instructions)
        # Every phrasing names the instructed colour: nothing else in the scene tells the goal.
        assert all(task.goal_choice in p for p in task.train_instructions + task.heldout_instructions)
        assert task.slot_names() == ("gripper", "puck", "goal", "goal")


@pytest.mark.parametrize("family", FAMILIES)
def test_first_observation_does_not_depend_on_the_instruction(family):
    envs = _pair(family, cameras="front,top")
    try:
        for seed in range(3):
            blue, green = (envs[c].reset(seed=seed)[0] for c in ("blue", "green"))
            for key in ("agent_pos", "objects.present", "objects.class_id"):
                np.testing.assert_array_equal(blue[key], green[key])
            for camera in ("front", "top"):
                np.testing.assert_array_equal(blue["pixels"][camera], green["pixels"][camera])
            # The annotations do differ: slot 3 is the instructed marker, slot 2 the other one.
            np.testing.assert_allclose(blue["objects.pose"][3], green["objects.pose"][2])
            np.testing.assert_allclose(blue["objects.pose"][2], green["objects.pose"][3])
            assert np.linalg.norm(blue["objects.pose"][2, :2] - blue["objects.pose"][3, :2]) >= 0.15
            assert (blue["objects.box.front"][2:, 2] > blue["objects.box.front"][2:, 0]).all()  # both drawn
    finally:
        for env in envs.values():
            env.close()


@pytest.mark.parametrize("task", CHOICE_TASKS)
def test_expert_reaches_the_instructed_goal(task):
    env = MetaWorldEnv(task, render_size=32)
    try:
        outcomes = [expert_episode(env, seed) for seed in range(3)]
    finally:
        env.close()
    assert all(o["is_success"] and not o["did_other_task"] for o in outcomes), outcomes


@pytest.mark.parametrize("family", FAMILIES)
def test_going_to_the_other_goal_fails_and_is_counted(family):
    """Both envs of a pair start identically; the green expert's actions, replayed in the blue env, take it
    to the marker the blue instruction does not name."""
    envs = _pair(family, episode_length=120)
    try:
        for env in envs.values():
            env.reset(seed=4)
        expert = MetaWorldExpert(envs["green"])
        expert.reset()
        while True:
            action = expert.act()
            _, _, green_done, _, _ = envs["green"].step(action)
            _, _, blue_done, truncated, info = envs["blue"].step(action)
            assert not blue_done
            if green_done:
                break
        while not truncated:
            _, _, blue_done, truncated, info = envs["blue"].step(np.zeros(4, dtype=np.float32))
            assert not blue_done
        assert info["final_info"] == {"task": f"{family}-blue", "is_success": False, "did_other_task": True}
    finally:
        for env in envs.values():
            env.close()


def test_outcomes_file_counts_success_the_other_task_and_neither(tmp_path, capsys):
    path = tmp_path / "outcomes.jsonl"
    envs = _pair("reach", episode_length=100, outcomes_file=str(path))
    try:
        for env in envs.values():
            env.reset(seed=5)
        expert = MetaWorldExpert(envs["green"])
        expert.reset()
        green_done = blue_done = False
        while not blue_done:  # green succeeds; blue, replaying green's actions, then waits until truncated
            action = expert.act() if not green_done else np.zeros(4, dtype=np.float32)
            if not green_done:
                _, _, green_done, _, _ = envs["green"].step(action)
            _, _, terminated, truncated, _ = envs["blue"].step(action)
            blue_done = terminated or truncated
        envs["blue"].reset(seed=6)  # an episode that stays put: neither goal
        for _ in range(100):
            envs["blue"].step(np.zeros(4, dtype=np.float32))
    finally:
        for env in envs.values():
            env.close()
    summary = summarize(path)
    assert summary["reach-green"] == {"episodes": 1, "success": 1.0, "did_other_task": 0.0, "neither": 0.0}
    assert summary["reach-blue"] == {"episodes": 2, "success": 0.0, "did_other_task": 0.5, "neither": 0.5}
    outcomes_main([str(path)])
    assert "reach-blue" in capsys.readouterr().out
    # Each episode's outcome names the phrasing it was given; per phrasing, the shares add up per task.
    by_instruction = summarize(path, by_instruction=True)
    blue_phrasings = [key for key in by_instruction if key.startswith("reach-blue: ")]
    assert blue_phrasings and sum(by_instruction[k]["episodes"] for k in blue_phrasings) == 2
    phrasings = envs["blue"].spec_task.instructions(envs["blue"].instruction_split)
    assert all(key.removeprefix("reach-blue: ") in phrasings for key in blue_phrasings)
    outcomes_main([str(path), "--by-instruction"])
    assert blue_phrasings[0] in capsys.readouterr().out
    path.write_text(path.read_text() + "not json\n")
    with pytest.raises(ValueError, match="line 4: expected a JSON outcome"):
        summarize(path)


def test_lerobot_vector_envs_write_outcomes_and_report_the_other_task(tmp_path):
    """What lerobot-eval builds from `--env.task=goal-choice6 --env.outcomes_file=F`: one vector env per task,
    whose final_info carries did_other_task and whose episodes land in F."""
    path = tmp_path / "outcomes.jsonl"
    cfg = AwmMetaWorldEnv(task="reach-blue", render_size=32, outcomes_file=str(path))
    assert AwmMetaWorldEnv(task="goal-choice6").gym_kwargs["outcomes_file"] is None
    _, final = vector_expert_episode(cfg, "reach-blue")
    assert final["is_success"][0] and not final["did_other_task"][0]
    assert summarize(path)["reach-blue"]["success"] == 1.0


def test_ordinary_tasks_report_no_other_task():
    env = MetaWorldEnv("reach", render_size=32)
    try:
        assert "did_other_task" not in expert_episode(env, 0)
    finally:
        env.close()


def test_goal_choice_task_records_are_checked():
    base = dict(
        name="x",
        env_name="reach-v3",
        expert="SawyerReachV3Policy",
        second_object_site=None,
        train_instructions=("a",),
        heldout_instructions=("b",),
    )
    with pytest.raises(ValueError, match="goal_choice must be one of"):
        MetaWorldTask(**base, objects=(("puck", "obj"), None), goal_site="goal", goal_choice="purple")
    with pytest.raises(ValueError, match="keeps slot 2"):
        MetaWorldTask(**base, objects=(("puck", "obj"), ("peg", "peg")), goal_site="goal", goal_choice="blue")
    with pytest.raises(ValueError, match="goal_scene is only for goal-choice tasks"):
        MetaWorldTask(**base, objects=(("puck", "obj"), None), goal_site="goal", goal_scene="reach-table")
    with pytest.raises(ValueError, match="'reach-tabel' has no goal-choice scene"):
        goal_choice.scene_for("reach-tabel")


def _marker_areas(observation: dict) -> np.ndarray:
    box = observation["objects.box.front"][2:]  # (2, 4) both goal markers: x0, y0, x1, y1, frame fractions
    return (box[:, 2] - box[:, 0]) * (box[:, 3] - box[:, 1])  # (2,)


def test_table_scene_puts_both_goals_at_one_height_with_wider_markers():
    """Same scene seed, same goal xy as the reach pair; the markers lie at one height and are drawn twice
    as wide, so that one camera places them (README, "Language that decides the goal")."""
    floating = MetaWorldEnv("reach-blue", render_size=96)
    table = MetaWorldEnv("reach-table-blue", render_size=96)
    height = goal_choice.SCENES["reach-table"].goal_height
    try:
        for seed in range(3):
            before, after = floating.reset(seed=seed)[0], table.reset(seed=seed)[0]
            np.testing.assert_allclose(before["objects.pose"][2:, :2], after["objects.pose"][2:, :2])
            np.testing.assert_allclose(after["objects.pose"][2:, 2], height)
            assert table.privileged_state[38] == height  # the goal the expert reads
            assert (_marker_areas(after) > 2 * _marker_areas(before)).all()  # twice as wide, if not as near
    finally:
        floating.close()
        table.close()


@pytest.mark.slow
@pytest.mark.parametrize("task", CHOICE_TASKS)
def test_expert_succeeds_on_nineteen_of_twenty_evaluation_scenes(task):
    env = MetaWorldEnv(task, render_size=32)
    try:
        outcomes = [expert_episode(env, seed) for seed in range(20)]
    finally:
        env.close()
    assert sum(o["is_success"] for o in outcomes) >= 19
