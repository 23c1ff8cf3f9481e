"""Object instances and `novel_objects`: held-out pucks and pegs never drawn for training, resting on the
table, boxed by the segmentation, and handled by the experts (issue 12)."""

import os

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("HF_HUB_OFFLINE", "1")

import numpy as np
import pytest

pytest.importorskip("metaworld")

from metaworld.env_dict import ALL_V3_ENVIRONMENTS
from suite_helpers import expert_episode

from lerobot_awm.envs.metaworld.config import AwmMetaWorldEnv
from lerobot_awm.envs.metaworld.env import MetaWorldEnv
from lerobot_awm.envs.metaworld.object_instances import (
    INSTANCE_SETS,
    PEGS,
    PUCKS,
    InstanceSet,
    InstanceSetter,
    ObjectInstance,
)
from lerobot_awm.envs.suites import sim_seed

SCENES = {"push": PUCKS, "peg-insert-side": PEGS}  # a task of each instance set
INSTANCES = [(task, instance) for task, instances in SCENES.items() for instance in instances.instances]
INSTANCE_IDS = [instance.name.replace(" ", "-") for _, instance in INSTANCES]


def _held_out(instances: InstanceSet) -> list[ObjectInstance]:
    return [instance for instance in instances.instances if instance.heldout]


def _seed_showing(instances: InstanceSet, name: str, split: str, novel: bool) -> int:
    """The first user seed of `split` whose scene draws the instance `name`."""
    return next(s for s in range(10_000) if instances.choose(sim_seed(s, split), novel).name == name)


def _resting_pose_height(instances: InstanceSet, instance: ObjectInstance) -> float:
    """The object slot's pose height at rest: the body's centre (pucks) or the peg's grasp site above it."""
    sites = instances.sites(np.array(instance.half_extents))
    return instance.half_height + sites.get("pegGrasp", (0.0, 0.0, 0.0))[2]


def test_every_scene_with_an_object_to_handle_takes_instances():
    assert set(INSTANCE_SETS) == {"reach-v3", "push-v3", "pick-place-v3", "peg-insert-side-v3"}


@pytest.mark.parametrize("instances", [PUCKS, PEGS], ids=["pucks", "pegs"])
def test_a_fifth_of_the_instances_is_held_out_and_never_drawn_for_training(instances):
    held_out, every = _held_out(instances), instances.instances
    assert len(held_out) / len(every) >= 0.2
    assert len({p.name for p in every}) == len(every)
    training = {instances.choose(sim_seed(s, "train"), novel=False).name for s in range(300)}
    assert training == {p.name for p in every if not p.heldout}  # every training instance, no held-out one
    novel = {instances.choose(sim_seed(s, "eval"), novel=True).name for s in range(100)}
    assert novel == {p.name for p in held_out}
    # Held-out instances differ from every training one in colour and in shape or size.
    for held in held_out:
        for seen in (p for p in every if not p.heldout):
            assert held.rgb != seen.rgb and (held.shape, held.half_extents) != (seen.shape, seen.half_extents)


@pytest.mark.parametrize(
    ("env_name", "instance_name"), [("push-v3", "wooden puck"), ("peg-insert-side-v3", "green peg")]
)
def test_meta_worlds_own_object_is_an_instance_that_changes_nothing(env_name, instance_name):
    """Applying Meta-World's own object gives back the model's geom and the sites the experts read."""
    sim = ALL_V3_ENVIRONMENTS[env_name]()
    try:
        model, instances = sim.model, INSTANCE_SETS[env_name]
        geom = model.geom(instances.geom)
        original = (geom.type.copy(), geom.size.copy(), model.site_pos.copy(), geom.rbound.copy())
        setter = InstanceSetter(model, instances)
        setter.apply(next(p for p in instances.instances if p.heldout))  # another one first
        setter.apply(next(p for p in instances.instances if p.name == instance_name))
        for before, after in zip(original, (geom.type, geom.size, model.site_pos, geom.rbound), strict=True):
            np.testing.assert_allclose(after, before, atol=1e-6)
    finally:
        sim.close()


@pytest.mark.parametrize("task", SCENES)
def test_a_scene_does_not_depend_on_the_episodes_before_it(task):
    fresh, used = MetaWorldEnv(task, render_size=32), MetaWorldEnv(task, render_size=32)
    try:
        for seed in range(6):  # several instances of other heights first
            used.reset(seed=seed)
        first, again = fresh.reset(seed=9)[0], used.reset(seed=9)[0]
        for key in ("objects.pose", "agent_pos"):
            np.testing.assert_array_equal(first[key], again[key])
        np.testing.assert_array_equal(first["pixels"]["front"], again["pixels"]["front"])
    finally:
        fresh.close()
        used.close()


@pytest.mark.parametrize("task", SCENES)
def test_the_same_scene_with_novel_objects_changes_only_the_object(task):
    plain, novel = (MetaWorldEnv(task, render_size=64, novel_objects=flag) for flag in (False, True))
    try:
        seed = _seed_showing(SCENES[task], _held_out(SCENES[task])[0].name, "eval", novel=True)
        p, _ = plain.reset(seed=seed)
        n, _ = novel.reset(seed=seed)
        assert novel.object_instance.heldout and not plain.object_instance.heldout
        np.testing.assert_array_equal(p["agent_pos"], n["agent_pos"])
        np.testing.assert_allclose(p["objects.pose"][1, :2], n["objects.pose"][1, :2])  # same place
        # The same goal (push puts its height at the object's centre, which the instance changes).
        np.testing.assert_allclose(p["objects.pose"][3], n["objects.pose"][3], atol=0.01)
        assert not np.array_equal(p["pixels"]["front"], n["pixels"]["front"])
        assert plain.task_description == novel.task_description
    finally:
        plain.close()
        novel.close()


@pytest.fixture(scope="module")
def paired_envs():
    """Per task, a 128 px two-camera env with training and one with held-out instances, built once."""
    built: dict[str, list[MetaWorldEnv]] = {}

    def get(task: str) -> list[MetaWorldEnv]:
        if task not in built:
            kwargs = {"render_size": 128, "cameras": "front,top"}
            built[task] = [MetaWorldEnv(task, **kwargs, novel_objects=f) for f in (False, True)]
        return built[task]

    yield get
    for envs in built.values():
        for env in envs:
            env.close()


@pytest.mark.parametrize(("task", "instance"), INSTANCES, ids=INSTANCE_IDS)
def test_every_instance_rests_on_the_table_inside_its_box(task, instance, paired_envs):
    """The same scene with a training and a held-out instance: every pixel that differs lies in the two
    objects' boxes (or the goal marker's where it is in view: push sets the goal's height to the object's
    centre), and each object box holds changed pixels; then the object stays at rest on the table."""
    seed = _seed_showing(SCENES[task], instance.name, "eval", instance.heldout)
    envs = paired_envs(task)
    observations = [env.reset(seed=seed)[0] for env in envs]
    assert instance in (envs[0].object_instance, envs[1].object_instance)
    for camera in ("front", "top"):
        images = [obs["pixels"][camera].astype(int) for obs in observations]
        changed = np.abs(images[0] - images[1]).max(-1) > 30  # (S, S)
        inside = np.zeros_like(changed)
        for obs in observations:
            for slot in (1, 3):  # the object, the goal (inside the peg's hole: out of view)
                box = obs[f"objects.box.{camera}"][slot] * changed.shape[0]
                x0, y0, x1, y1 = np.round(box).astype(int)
                if slot == 1:
                    assert x1 > x0 and y1 > y0 and changed[y0:y1, x0:x1].any(), camera
                inside[max(y0 - 1, 0) : y1 + 1, max(x0 - 1, 0) : x1 + 1] = True
        assert not (changed & ~inside).any(), camera
    env = envs[int(instance.heldout)]
    for _ in range(15):  # the hand stays up; the object must neither sink nor jump
        obs, *_ = env.step(np.zeros(4, dtype=np.float32))
    rest = _resting_pose_height(SCENES[task], instance)
    assert obs["objects.pose"][1, 2] == pytest.approx(rest, abs=2e-3)


@pytest.mark.parametrize("task", ["push", "pick-place", "peg-insert-side"])
def test_expert_handles_held_out_instances(task):
    env = MetaWorldEnv(task, render_size=32, novel_objects=True)
    instances = INSTANCE_SETS[env.spec_task.env_name]
    try:
        for held in _held_out(instances):
            final = expert_episode(env, _seed_showing(instances, held.name, "eval", novel=True))
            assert final["is_success"], (task, held.name)
    finally:
        env.close()


def test_env_config_passes_novel_objects_and_tasks_without_an_object_to_handle_ignore_it():
    assert AwmMetaWorldEnv(task="push", novel_objects=True).gym_kwargs["novel_objects"] is True
    env = MetaWorldEnv("drawer-close", render_size=32, novel_objects=True)
    try:
        env.reset(seed=0)
        assert env.object_instance is None
    finally:
        env.close()


@pytest.mark.slow
@pytest.mark.parametrize("task", ["push", "pick-place", "push-blue", "pick-place-green", "peg-insert-side"])
def test_expert_succeeds_on_nine_of_ten_novel_object_scenes(task):
    env = MetaWorldEnv(task, render_size=32, novel_objects=True)
    try:
        successes = sum(expert_episode(env, seed)["is_success"] for seed in range(20))
    finally:
        env.close()
    assert successes >= 18
