"""What a training sample costs to read when cameras are stored as video (as on the hub) vs as PNG frames.

Records the same expert episodes twice (PNG frames, and MP4 with `--use-videos`), then times `dataset[i]` with
awm_vla's delta window (the current and the future frame, a 16-step action chunk) over the same random
indices, one process, one thread (as inside a DataLoader worker):

  png, LeRobot's reader          png, frame cache (LEROBOT_AWM_FRAME_CACHE)
  video, torchcodec              video, pyav            (LeRobot's two decoders; the frame cache keeps
                                                          video columns with LeRobot's decoder)

and prints milliseconds per sample and per batch of 32. Usage:

    .venv/bin/python benchmarks/bench_video_decoding.py [--episodes 10] [--samples 200] [--size 96]
"""

from __future__ import annotations

import argparse
import os
import random
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import torch
from lerobot.datasets.lerobot_dataset import LeRobotDataset

from lerobot_awm.utils import frame_cache

TASK = "metaworld:button-press-topdown"


def record(root: Path, episodes: int, size: int, videos: bool) -> None:
    command = [
        sys.executable, "-m", "lerobot_awm.envs.recording", "--suite", TASK, "--episodes-per-task",
        str(episodes), "--root", str(root), "--repo-id", "local/bench_video", "--render-size", str(size),
    ]  # fmt: skip
    subprocess.run(command + (["--use-videos"] if videos else []), check=True, capture_output=True)


def time_reads(dataset: LeRobotDataset, indices: list[int]) -> float:
    """Milliseconds per sample, after two warm-up reads."""
    for i in indices[:2]:
        dataset[i]
    start = time.perf_counter()
    for i in indices:
        dataset[i]
    return (time.perf_counter() - start) / len(indices) * 1000


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--episodes", type=int, default=10)
    parser.add_argument("--samples", type=int, default=200)
    parser.add_argument("--size", type=int, default=96)
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    frame_cache.install()
    print(f"machine: {os.cpu_count()} CPUs, load {os.getloadavg()[0]:.2f}; {args.episodes} episodes of "
          f"{TASK} at {args.size} px; {args.samples} samples, 1 thread")  # fmt: skip
    with tempfile.TemporaryDirectory() as tmp:
        roots = {kind: Path(tmp) / kind for kind in ("png", "video")}
        for kind, root in roots.items():
            record(root, args.episodes, args.size, videos=kind == "video")
        probe = LeRobotDataset("local/bench_video", root=roots["png"])
        fps = probe.meta.fps
        window = {key: [0.0, 16 / fps] for key in probe.meta.features if key.startswith("observation.")}
        window["action"] = [i / fps for i in range(16)]
        indices = random.Random(0).sample(range(len(probe)), min(args.samples, len(probe)))
        results = {}
        png = LeRobotDataset("local/bench_video", root=roots["png"], delta_timestamps=window)
        results["png, frame cache"] = time_reads(png, indices)
        png.reader.frame_table = None
        results["png, LeRobot's reader"] = time_reads(png, indices)
        for backend in ("torchcodec", "pyav"):
            try:
                video = LeRobotDataset(
                    "local/bench_video", root=roots["video"], delta_timestamps=window, video_backend=backend
                )
                results[f"video, {backend} (+ frame cache)"] = time_reads(video, indices)
                video.reader.frame_table = None
                results[f"video, {backend}"] = time_reads(video, indices)
            except (ImportError, OSError, RuntimeError) as error:
                print(f"  video, {backend}: unavailable ({type(error).__name__}: {str(error)[:120]})")
    for name, ms in results.items():
        print(f"  {name:34s} {ms:7.2f} ms/sample  {ms * 32 / 1000:6.3f} s per batch of 32")


if __name__ == "__main__":
    main()
