#!/usr/bin/env bash
# The test suite: installs what is missing (scripts/install.sh), then runs pytest on both cores.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/install.sh
exec .venv/bin/python -m pytest -n 2 --dist loadfile -q "$@"
