"""The processor pipelines normalize what the policy reads, leave object annotations alone, and round trip."""

import torch
from lerobot.policies.factory import make_pre_post_processors
from policy_helpers import IMAGE, object_features, tiny_config

from lerobot_awm import make_awm_vla_pre_post_processors

STATS = {
    IMAGE: {"mean": torch.zeros(3, 1, 1), "std": torch.ones(3, 1, 1)},
    "observation.state": {"mean": torch.tensor([1.0, 2.0, 3.0]), "std": torch.tensor([2.0, 2.0, 2.0])},
    "action": {"min": torch.tensor([-2.0, 0.0]), "max": torch.tensor([2.0, 4.0])},
    "observation.objects.pose": {"mean": torch.full((3, 7), 5.0), "std": torch.full((3, 7), 3.0)},
}


def make_pipelines():
    config = tiny_config()
    config.input_features.update(object_features())
    return make_awm_vla_pre_post_processors(config, dataset_stats=STATS)


def observation():
    return {IMAGE: torch.linspace(0, 1, 3 * 32 * 32).view(3, 32, 32),
            "observation.state": torch.tensor([3.0, 2.0, 1.0]),
            "observation.objects.pose": torch.ones(3, 7), "task": "push the block"}


def test_state_is_normalized_objects_are_not_and_actions_are_unnormalized():
    pre, post = make_pipelines()
    out = pre(observation())
    torch.testing.assert_close(out["observation.state"], torch.tensor([[1.0, 0.0, -1.0]]))
    torch.testing.assert_close(out["observation.objects.pose"], torch.ones(3, 7))  # unnormalized
    assert out["task"] == ["push the block"]
    torch.testing.assert_close(post(torch.tensor([[0.0, 1.0]])), torch.tensor([[0.0, 4.0]]))


def test_pipelines_round_trip_through_save_and_load(tmp_path):
    pre, post = make_pipelines()
    pre.save_pretrained(tmp_path)
    post.save_pretrained(tmp_path)
    config = tiny_config()
    config.input_features.update(object_features())
    # how lerobot-eval loads them
    pre2, post2 = make_pre_post_processors(config, pretrained_path=str(tmp_path))
    a, b = pre(observation()), pre2(observation())
    for key in (IMAGE, "observation.state", "observation.objects.pose"):
        torch.testing.assert_close(a[key], b[key])
    action = torch.tensor([[0.5, -0.5]])
    torch.testing.assert_close(post(action), post2(action))
