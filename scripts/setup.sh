#!/usr/bin/env bash
# Idempotent set-up on a fresh machine: a Python 3.12 virtual environment in .venv with this package
# (editable), LeRobot 0.6.1, the simulators and the test tools. A second run with an unchanged
# pyproject.toml returns at once.
set -euo pipefail
cd "$(dirname "$0")/.."

find_python312() {
    for candidate in "${PYTHON:-}" python3.12 "$HOME/.pyenv/versions/3.12.1/bin/python3.12"; do
        [ -n "$candidate" ] || continue
        if command -v "$candidate" >/dev/null 2>&1 && "$candidate" -c 'import sys; assert sys.version_info[:2] == (3, 12)' 2>/dev/null; then
            echo "$candidate"; return 0
        fi
    done
    if command -v pyenv >/dev/null 2>&1; then
        local found; found="$(PYENV_VERSION=3.12.1 pyenv which python3.12 2>/dev/null || true)"
        [ -n "$found" ] && { echo "$found"; return 0; }
    fi
    return 1
}

if [ ! -x .venv/bin/python ]; then
    py="$(find_python312)" || { echo "setup: Python 3.12 not found (LeRobot 0.6.1 needs >= 3.12); set PYTHON=/path/to/python3.12" >&2; exit 1; }
    "$py" -m venv .venv
fi

stamp="$(cat pyproject.toml | sha256sum | cut -d' ' -f1)"
if [ "$(cat .venv/.setup-stamp 2>/dev/null || true)" != "$stamp" ]; then
    .venv/bin/python -m pip install -q --disable-pip-version-check uv
    .venv/bin/uv pip install --python .venv/bin/python -e ".[sim,test]"
    echo "$stamp" > .venv/.setup-stamp
fi
echo "setup: .venv ready ($(.venv/bin/python -c 'import lerobot, torch; print(f"lerobot {lerobot.__version__}, torch {torch.__version__}")'))"
