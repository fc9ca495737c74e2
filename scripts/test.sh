#!/usr/bin/env bash
# The test suite: installs what is missing (scripts/install.sh), then runs pytest on both cores: a module's
# tests on one worker (--dist loadfile), the modules in collection order, the longest first (tests/conftest.py
# LONG_FIRST; xdist would otherwise reorder them by their number of tests), the slowest 15 tests listed at
# the end (the suite's time is a number to watch: benchmarks/RESULTS.md).
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/install.sh
exec .venv/bin/python -m pytest -n 2 --dist loadfile --no-loadscope-reorder --durations=15 -q "$@"
