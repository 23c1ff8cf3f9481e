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
