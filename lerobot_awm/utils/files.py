"""Writing reports so that a reader (or a crash) never sees half a file."""

from __future__ import annotations

import json
from pathlib import Path


def write_text_atomically(path: Path, text: str) -> str:
    """Write `text` to a sibling temporary file, then rename it over `path`; returns the text."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(text)
    tmp.replace(path)
    return text


def write_json_atomically(path: Path, data) -> str:
    """`data` as indented JSON, written with `write_text_atomically`; returns the text."""
    return write_text_atomically(path, json.dumps(data, indent=1))


def write_images_atomically(path: Path, frames: list, frame_ms: int = 800) -> None:
    """(H, W, 3) uint8 arrays as one picture (PNG, or any format PIL names by the suffix), or as an animation
    of `frame_ms` per frame when the suffix is .gif; written to a temporary file and renamed."""
    from PIL import Image

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    images = [Image.fromarray(frame) for frame in frames]
    fmt = Image.registered_extensions()[path.suffix.lower()]
    extra = {}
    if fmt == "GIF":
        extra = {"save_all": True, "append_images": images[1:], "duration": frame_ms, "loop": 0}
    tmp = path.with_name(path.name + ".tmp")
    with tmp.open("wb") as handle:
        images[0].save(handle, fmt, **extra)
    tmp.replace(path)
