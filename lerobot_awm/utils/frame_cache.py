"""An in-memory frame table behind LeRobotDataset, so that data loading hides behind compute.

LeRobot 0.6.1 reads every sample through Hugging Face `datasets`: one query per key with a delta window (7 for
awm_vla with objects), each one copying the feature schema and decoding PNGs again. On 2 CPU cores that costs
~25-40 ms a sample, more than the model's step for a batch of 32 (issue 10). This module decodes every
non-video column once, when the dataset loads, into tensors (images as uint8), and answers `get_item` by
indexing them: the same items, bit for bit (tests/test_frame_cache.py compares every index with LeRobot's
own reader), with LeRobot's dataset, sampler and trainer unchanged.

It is opt-in for any policy trained in a process that imports this plugin (ACT and diffusion too, so
comparisons stay fair): set `LEROBOT_AWM_FRAME_CACHE=1`. The table is built in the main process before the
DataLoader forks its workers, which then share its memory. Datasets with depth maps or language columns,
and tables larger than half of the machine's memory, keep LeRobot's own path (logged).
"""

from __future__ import annotations

import io
import logging
import os
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
import torch
from lerobot.datasets.dataset_reader import DatasetReader
from lerobot.datasets.io_utils import hf_transform_to_torch
from PIL import Image

ENV_VAR = "LEROBOT_AWM_FRAME_CACHE"
MAX_MEMORY_FRACTION = 0.5  # of physical memory; larger tables keep LeRobot's path
_BUILD_CHUNK = 1024  # rows decoded per Hugging Face read while building

logger = logging.getLogger(__name__)


def enabled_by_environment(environ: Mapping[str, str] = os.environ) -> bool:
    """True when `LEROBOT_AWM_FRAME_CACHE` asks for the cache ("1"/"true"/"yes")."""
    return environ.get(ENV_VAR, "").strip().lower() in {"1", "true", "yes"}


@dataclass
class FrameTable:
    """Every non-video column of a loaded dataset, one tensor per column (row = relative index)."""

    columns: dict[str, torch.Tensor]  # numeric columns, (N, ...) with the dtype LeRobot's reader returns
    images: dict[str, torch.Tensor]  # RGB image columns, (N, C, H, W) uint8
    passthrough: dict[str, list]  # columns LeRobot returns untouched (strings), as stored
    column_order: list[str]  # the Hugging Face column order, which LeRobot's items keep
    episode_bounds: dict[int, tuple[int, int]]  # episode -> absolute [from, to) frame indices

    def __len__(self) -> int:
        return len(next(iter(self.columns.values())))

    @property
    def nbytes(self) -> int:
        tensors = [*self.columns.values(), *self.images.values()]
        return sum(t.numel() * t.element_size() for t in tensors)

    def row(self, idx: int) -> dict:
        """Row `idx` as LeRobot's `hf_dataset[idx]` returns it (images float in [0, 1])."""
        item: dict = {}
        for key in self.column_order:
            if key in self.images:
                item[key] = image_as_float(self.images[key][idx])
            elif key in self.columns:
                item[key] = self.columns[key][idx].clone()
            else:
                item[key] = self.passthrough[key][idx]
        return item

    def rows(self, key: str, indices: list[int]) -> torch.Tensor:
        """Column `key` at `indices`, stacked: `torch.stack(hf_dataset[key][indices])`."""
        if key in self.images:
            return image_as_float(self.images[key][indices])
        return self.columns[key][indices]


def image_as_float(frames: torch.Tensor) -> torch.Tensor:
    """uint8 (..., C, H, W) -> float32 in [0, 1], the same operations as torchvision's ToTensor."""
    return frames.to(dtype=torch.get_default_dtype()).div(255)


def why_not_cacheable(reader: DatasetReader) -> str | None:
    """The reason this dataset keeps LeRobot's reader, or None when the table can be built."""
    meta = reader._meta
    if meta.depth_keys:
        return f"it has depth maps ({', '.join(meta.depth_keys)})"
    if meta.has_language_columns:
        return "it has language columns"
    frames = reader.num_frames
    image_bytes = sum(int(np.prod(meta.features[key]["shape"])) for key in meta.image_keys)
    needed = frames * (image_bytes + 8 * 64)  # images plus a generous allowance for the numeric columns
    available = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES") * MAX_MEMORY_FRACTION
    if needed > available:
        return f"its decoded frames need ~{needed / 2**30:.1f} GiB, over half of this machine's memory"
    return None


def build_frame_table(reader: DatasetReader) -> FrameTable:
    """Decode every non-video column of `reader.hf_dataset` once."""
    hf_dataset = reader.hf_dataset
    meta = reader._meta
    image_keys = [key for key in meta.image_keys if key in hf_dataset.column_names]
    other_keys = [key for key in hf_dataset.column_names if key not in image_keys]
    raw = hf_dataset.with_format("arrow")
    images: dict[str, list[torch.Tensor]] = {key: [] for key in image_keys}
    values: dict[str, list] = {key: [] for key in other_keys}
    for start in range(0, len(hf_dataset), _BUILD_CHUNK):
        chunk = raw[start : start + _BUILD_CHUNK]
        for key in image_keys:
            images[key].extend(decode_rgb(cell) for cell in chunk.column(key).to_pylist())
        converted = hf_transform_to_torch({key: chunk.column(key).to_pylist() for key in other_keys})
        for key in other_keys:
            values[key].extend(converted[key])
    columns = {key: torch.stack(v) for key, v in values.items() if v and isinstance(v[0], torch.Tensor)}
    passthrough = {key: v for key, v in values.items() if key not in columns}
    episodes = meta.episodes
    bounds = zip(episodes["dataset_from_index"], episodes["dataset_to_index"], strict=True)
    return FrameTable(
        columns=columns,
        images={key: torch.stack(frames) for key, frames in images.items()},
        passthrough=passthrough,
        column_order=list(hf_dataset.column_names),
        episode_bounds={
            int(ep_idx): (int(start), int(end))
            for ep_idx, (start, end) in zip(episodes["episode_index"], bounds, strict=True)
        },
    )


def decode_rgb(cell: dict) -> torch.Tensor:
    """One stored image (Hugging Face Image struct: bytes or path) -> uint8 (C, H, W)."""
    with Image.open(io.BytesIO(cell["bytes"]) if cell.get("bytes") else cell["path"]) as image:
        if image.mode != "RGB":
            raise ValueError(f"frame cache: expected RGB frames, got mode {image.mode!r}")
        return torch.from_numpy(np.array(image)).permute(2, 0, 1).contiguous()


def attach(reader: DatasetReader) -> None:
    """Build `reader`'s table (or log why not); called whenever LeRobot (re)loads its Hugging Face data."""
    reader.frame_table = None
    if reader.hf_dataset is None:
        return
    reason = why_not_cacheable(reader)
    if reason is not None:
        logger.info("%s: %s keeps LeRobot's reader: %s", ENV_VAR, reader.root, reason)
        return
    reader.frame_table = build_frame_table(reader)
    logger.info(
        "%s: %d frames of %s decoded into memory (%.0f MiB)",
        ENV_VAR,
        len(reader.frame_table),
        reader.root,
        reader.frame_table.nbytes / 2**20,
    )


def get_item(reader: DatasetReader, idx: int) -> dict:
    """LeRobot's `DatasetReader.get_item`, reading the frame table instead of Hugging Face `datasets`."""
    table: FrameTable = reader.frame_table
    meta = reader._meta
    item = table.row(idx)
    ep_idx = item["episode_index"].item()
    abs_idx = item["index"].item()

    query_indices = None
    if reader.delta_indices is not None:
        query_indices, padding = query_window(reader.delta_indices, abs_idx, *table.episode_bounds[ep_idx])
        item = {**item, **padding}
        for key, absolute in query_indices.items():
            if key not in meta.video_keys:
                item[key] = table.rows(key, relative_indices(reader, absolute))

    if meta.video_keys:
        current_ts = item["timestamp"].item()
        query_timestamps = {
            key: table.rows("timestamp", relative_indices(reader, query_indices[key])).tolist()
            if query_indices is not None and key in query_indices
            else [current_ts]
            for key in meta.video_keys
        }
        item = {**reader._query_videos(query_timestamps, ep_idx), **item}

    if reader._image_transforms is not None:
        for camera in meta.camera_keys:
            item[camera] = reader._image_transforms(item[camera])

    item["task"] = meta.tasks.iloc[item["task_index"].item()].name
    return item


def query_window(
    delta_indices: dict[str, list[int]], abs_idx: int, ep_start: int, ep_end: int
) -> tuple[dict[str, list[int]], dict[str, torch.Tensor]]:
    """LeRobot's delta window: indices clamped to the episode, `<key>_is_pad` where they were clamped."""
    query_indices = {
        key: [max(ep_start, min(ep_end - 1, abs_idx + delta)) for delta in deltas]
        for key, deltas in delta_indices.items()
    }
    padding = {
        f"{key}_is_pad": torch.BoolTensor([not ep_start <= abs_idx + delta < ep_end for delta in deltas])
        for key, deltas in delta_indices.items()
    }
    return query_indices, padding


def relative_indices(reader: DatasetReader, absolute: list[int]) -> list[int]:
    mapping = reader._absolute_to_relative_idx
    return absolute if mapping is None else [mapping[i] for i in absolute]


def install() -> None:
    """Route LeRobot's DatasetReader through the frame table (idempotent)."""
    if getattr(DatasetReader, "_awm_frame_cache", False):
        return
    lerobot_try_load = DatasetReader.try_load
    lerobot_load_and_activate = DatasetReader.load_and_activate
    lerobot_get_item = DatasetReader.get_item

    def try_load(self: DatasetReader) -> bool:
        loaded = lerobot_try_load(self)
        attach(self)
        return loaded

    def load_and_activate(self: DatasetReader) -> None:
        lerobot_load_and_activate(self)
        attach(self)

    def get_item_via_table(self: DatasetReader, idx) -> dict:
        if getattr(self, "frame_table", None) is None:
            return lerobot_get_item(self, idx)
        return get_item(self, int(idx))

    DatasetReader.try_load = try_load
    DatasetReader.load_and_activate = load_and_activate
    DatasetReader.get_item = get_item_via_table
    DatasetReader._awm_frame_cache = True
