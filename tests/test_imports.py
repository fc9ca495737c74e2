"""The import floors of DESIGN.md hold: ``lint-imports`` keeps the contract in pyproject.toml."""

from __future__ import annotations

import os
import pathlib
import subprocess
import sys

from conftest import REPO


def test_import_floors_contract_is_kept():
    lint = pathlib.Path(sys.executable).with_name("lint-imports")
    assert lint.is_file(), f"{lint} is missing: pip install -e .[test] (import-linter==2.16)"
    # The worktree's usdface, not whichever one the environment installed.
    env = dict(os.environ, PYTHONPATH=REPO)
    proc = subprocess.run([str(lint), "--no-cache"], cwd=REPO, env=env, capture_output=True, text=True,
                          timeout=120)
    assert proc.returncode == 0, proc.stdout[-4000:] + proc.stderr[-2000:]
    # the floors, and the simulators' own contract (no stage but the renderer)
    assert "2 kept, 0 broken" in proc.stdout


def test_test_modules_have_unique_basenames():
    # tests/ has no __init__.py files: pytest imports each test module by its basename, so two test files
    # of the same name in different folders stop the whole collection ("import file mismatch")
    import collections
    import pathlib

    names = collections.Counter(p.name for p in pathlib.Path(__file__).parent.rglob("test_*.py"))
    assert not [n for n, c in names.items() if c > 1]
