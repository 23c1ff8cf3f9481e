"""Writing reports so that a reader (or a crash) never sees half a file."""

from __future__ import annotations

import json
from pathlib import Path


def write_json_atomically(path: Path, data) -> str:
    """Write `data` as indented JSON to a sibling temporary file, then rename it over `path`; returns the
    text."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    text = json.dumps(data, indent=1)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(text)
    tmp.replace(path)
    return text
