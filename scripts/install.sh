#!/usr/bin/env bash
# Install everything usdface needs into ./.venv (and, when run as root on
# Debian, the system libraries: EGL/Mesa for pyrender previews, LLVM 19 for
# Mitsuba's JIT). Idempotent: a second run only checks.
set -euo pipefail
cd "$(dirname "$0")/.."

APT_PACKAGES="libegl1 libegl-mesa0 libgl1 libopengl0 libgl1-mesa-dri libgbm1 libosmesa6 libllvm19"
if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1; then
    missing=""
    for p in $APT_PACKAGES; do
        dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing="$missing $p"
    done
    if [ -n "$missing" ]; then
        echo "install.sh: apt-get install$missing"
        apt-get update -qq
        DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends $missing >/dev/null
    fi
else
    echo "install.sh: not root (or no apt-get): make sure these are installed: $APT_PACKAGES" >&2
fi

PYTHON=${PYTHON:-python3.11}
command -v "$PYTHON" >/dev/null 2>&1 || PYTHON=python3
if [ ! -x .venv/bin/python ]; then
    "$PYTHON" -m venv .venv
fi
stamp=.venv/.usdface-installed
if [ ! -f "$stamp" ] || [ pyproject.toml -nt "$stamp" ] || [ scripts/install.sh -nt "$stamp" ]; then
    .venv/bin/python -m pip install -q --upgrade pip
    .venv/bin/python -m pip install -q -e ".[test]"
    # Blender as a Python module: the independent renderer and DCC client of the interchange
    # tests. Its metadata pins numpy<2, but it runs with the project's numpy 2 (measured), so
    # it is installed without its dependencies, which are then installed one by one.
    .venv/bin/python -m pip install -q --no-deps "bpy==5.0.1"
    .venv/bin/python -m pip install -q "requests==2.34.2" "zstandard==0.26.0" "cython==3.3.2"
    touch "$stamp"
fi
# pip check, less bpy's own complaints (numpy<2 in its metadata, its platform tag).
problems=$(.venv/bin/python -m pip check 2>&1 | grep -v "^bpy " | grep -v "^No broken requirements" || true)
if [ -n "$problems" ]; then
    echo "install.sh: pip check found problems:" >&2
    echo "$problems" >&2
    exit 1
fi
echo "install.sh: ready (.venv/bin/usdface)"
