"""The frame cache returns LeRobot's own items, bit for bit, and falls back to LeRobot where it must."""

import numpy as np
import pytest
import torch
from lerobot.datasets.dataset_reader import DatasetReader
from lerobot.datasets.lerobot_dataset import LeRobotDataset

from lerobot_awm.utils import frame_cache

FPS = 10
EPISODE_LENGTHS = [7, 12, 9]
TASKS = ["press the button", "push the button down", "press the red button"]


@pytest.fixture(scope="module")
def dataset_root(tmp_path_factory):
    """Two cameras, a state, a 2-D object feature, three episodes of different lengths and tasks."""
    root = tmp_path_factory.mktemp("frames") / "ds"
    features = {
        "observation.images.front": {"dtype": "image", "shape": (16, 20, 3), "names": ["h", "w", "c"]},
        "observation.images.top": {"dtype": "image", "shape": (12, 12, 3), "names": ["h", "w", "c"]},
        "observation.state": {"dtype": "float32", "shape": (3,), "names": None},
        "observation.objects.pose": {"dtype": "float32", "shape": (2, 7), "names": None},
        "action": {"dtype": "float32", "shape": (4,), "names": None},
    }
    dataset = LeRobotDataset.create(repo_id="local/frames", fps=FPS, features=features, root=root)
    rng = np.random.default_rng(0)
    for length, task in zip(EPISODE_LENGTHS, TASKS, strict=True):
        for _ in range(length):
            dataset.add_frame({
                "observation.images.front": rng.integers(0, 256, size=(16, 20, 3), dtype=np.uint8),
                "observation.images.top": rng.integers(0, 256, size=(12, 12, 3), dtype=np.uint8),
                "observation.state": rng.normal(size=3).astype(np.float32),
                "observation.objects.pose": rng.normal(size=(2, 7)).astype(np.float32),
                "action": rng.normal(size=4).astype(np.float32),
                "task": task,
            })  # fmt: skip
        dataset.save_episode()
    dataset.finalize()
    return root


@pytest.fixture
def installed(monkeypatch):
    """The cache installed for one test; LeRobot's reader is restored afterwards."""
    for name in ("try_load", "load_and_activate", "get_item"):
        monkeypatch.setattr(DatasetReader, name, getattr(DatasetReader, name))
    monkeypatch.setattr(DatasetReader, "_awm_frame_cache", False, raising=False)
    frame_cache.install()


DELTAS = {  # windows that run off both ends of an episode
    "observation.images.front": [-0.2, 0.0, 0.5],
    "observation.state": [0.0, 1.0],
    "observation.objects.pose": [-0.1, 0.0, 0.9],
    "action": [i / FPS for i in range(6)],
}


def assert_same_item(cached: dict, lerobot: dict):
    assert list(cached) == list(lerobot)
    for key, expected in lerobot.items():
        if isinstance(expected, torch.Tensor):
            assert cached[key].dtype == expected.dtype and cached[key].shape == expected.shape, key
            assert torch.equal(cached[key], expected), key
        else:
            assert cached[key] == expected, key


def items_both_ways(dataset: LeRobotDataset) -> list[tuple[dict, dict]]:
    table = dataset.reader.frame_table
    assert table is not None
    cached = [dataset[i] for i in range(len(dataset))]
    dataset.reader.frame_table = None  # LeRobot's own reader for the same dataset object
    lerobot = [dataset[i] for i in range(len(dataset))]
    dataset.reader.frame_table = table
    return list(zip(cached, lerobot, strict=True))


@pytest.mark.parametrize("episodes", [None, [0, 2]])
@pytest.mark.parametrize("delta_timestamps", [None, DELTAS])
def test_every_item_equals_lerobots_own(installed, dataset_root, episodes, delta_timestamps):
    dataset = LeRobotDataset(
        "local/frames", root=dataset_root, episodes=episodes, delta_timestamps=delta_timestamps
    )
    expected_frames = sum(EPISODE_LENGTHS[e] for e in episodes or range(len(EPISODE_LENGTHS)))
    assert len(dataset) == len(dataset.reader.frame_table) == expected_frames
    pairs = items_both_ways(dataset)
    for cached, lerobot in pairs:
        assert_same_item(cached, lerobot)
    if delta_timestamps:  # the windows did reach past episode ends
        assert any(item["action_is_pad"].any() for item, _ in pairs)
        assert any(item["observation.images.front_is_pad"][0] for item, _ in pairs)


def test_image_transforms_apply_as_in_lerobot(installed, dataset_root):
    def transform(image):  # deterministic, changes values and shape
        return image.flip(-1)[..., :8] * 0.5

    dataset = LeRobotDataset("local/frames", root=dataset_root, image_transforms=transform)
    for cached, lerobot in items_both_ways(dataset):
        assert cached["observation.images.top"].shape == (3, 12, 8)
        assert_same_item(cached, lerobot)


def test_items_do_not_alias_the_table(installed, dataset_root):
    dataset = LeRobotDataset("local/frames", root=dataset_root, delta_timestamps=DELTAS)
    before = dataset[3]
    for value in dataset[3].values():
        if isinstance(value, torch.Tensor):
            value.zero_()
    assert_same_item(dataset[3], before)


def test_dataloader_workers_get_the_same_batches(installed, dataset_root):
    dataset = LeRobotDataset("local/frames", root=dataset_root, delta_timestamps=DELTAS)

    def batches(num_workers):
        loader = torch.utils.data.DataLoader(dataset, batch_size=5, num_workers=num_workers)
        return list(loader)

    cached = batches(2)
    table, dataset.reader.frame_table = dataset.reader.frame_table, None
    lerobot = batches(0)
    dataset.reader.frame_table = table
    for cached_batch, lerobot_batch in zip(cached, lerobot, strict=True):
        assert_same_item(cached_batch, lerobot_batch)


def test_a_table_too_large_for_memory_keeps_lerobots_reader(installed, dataset_root, monkeypatch, caplog):
    monkeypatch.setattr(frame_cache, "MAX_MEMORY_FRACTION", 1e-12)
    with caplog.at_level("INFO", logger=frame_cache.__name__):
        dataset = LeRobotDataset("local/frames", root=dataset_root, delta_timestamps=DELTAS)
    assert dataset.reader.frame_table is None
    assert "keeps LeRobot's reader" in caplog.text and "memory" in caplog.text
    assert dataset[4]["action"].shape == (6, 4)


def test_install_is_idempotent_and_the_switch_reads_the_environment(installed, monkeypatch):
    patched = DatasetReader.get_item
    frame_cache.install()
    assert DatasetReader.get_item is patched
    for value, expected in [("1", True), ("true", True), ("0", False), ("", False)]:
        monkeypatch.setenv(frame_cache.ENV_VAR, value)
        assert frame_cache.enabled_by_environment() is expected
