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
# torchcodec (LeRobot's video decoder) needs FFmpeg's shared libraries; without them every command that opens
# a dataset prints a long traceback and LeRobot decodes videos with pyav instead. Debian's runtime packages
# are enough: bookworm ships FFmpeg 5.1, trixie 7.1.
torchcodec_loads() { .venv/bin/python -c 'import torchcodec' >/dev/null 2>&1; }
apt_has() { apt-cache policy "$1" 2>/dev/null | grep Candidate | grep -qv '(none)'; }
if ! torchcodec_loads && [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1; then
    apt_has libavutil59 || apt_has libavutil57 || apt-get update -qq >/dev/null 2>&1 || true
    for libs in "libavutil59 libavcodec61 libavformat61 libavdevice61 libavfilter10 libswscale8 libswresample5" \
                "libavutil57 libavcodec59 libavformat59 libavdevice59 libavfilter8 libswscale6 libswresample4"; do
        if apt_has "${libs%% *}"; then
            echo "setup: installing FFmpeg's shared libraries for torchcodec ($libs)"
            DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends $libs >/dev/null 2>&1 \
                || echo "setup: apt-get install failed; see apt-get install $libs"
            break
        fi
    done
fi
torchcodec_loads || echo "setup: torchcodec cannot load FFmpeg's libraries; LeRobot will decode videos with pyav" \
    "(install FFmpeg 4-7's shared libraries, e.g. Debian's libavutil57 libavcodec59 libavformat59 ...)"

echo "setup: .venv ready ($(.venv/bin/python -c 'import lerobot, torch; print(f"lerobot {lerobot.__version__}, torch {torch.__version__}")'))"
