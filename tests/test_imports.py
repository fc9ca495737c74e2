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
    # the floors, the simulators' own contract (no stage but the renderer) and USD at the edges
    assert "3 kept, 0 broken" in proc.stdout


def test_a_stage_importing_pxr_breaks_the_usd_contract(tmp_path):
    """The forbidden-pxr contract can fail: the same contracts over a copy of the package where one step
    module (pure arrays by design) imports pxr report it, naming the module."""
    import shutil

    lint = pathlib.Path(sys.executable).with_name("lint-imports")
    shutil.copytree(pathlib.Path(REPO) / "usdface", tmp_path / "usdface",
                    ignore=shutil.ignore_patterns("__pycache__", "resources"))
    step = tmp_path / "usdface" / "motion" / "drive.py"
    step.write_text(step.read_text() + "\n\ndef _leak():\n    from pxr import Sdf\n\n    return Sdf\n")
    shutil.copy(pathlib.Path(REPO) / "pyproject.toml", tmp_path / "pyproject.toml")
    proc = subprocess.run([str(lint), "--no-cache"], cwd=tmp_path, env=dict(os.environ, PYTHONPATH=str(tmp_path)),
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode != 0, proc.stdout[-3000:]
    assert "usdface.motion.drive -> pxr" in proc.stdout, proc.stdout[-3000:]


def test_test_modules_have_unique_basenames():
    # tests/ has no __init__.py files: pytest imports each test module by its basename, so two test files
    # of the same name in different folders stop the whole collection ("import file mismatch")
    import collections
    import pathlib

    names = collections.Counter(p.name for p in pathlib.Path(__file__).parent.rglob("test_*.py"))
    assert not [n for n, c in names.items() if c > 1]


def test_the_usd_contract_covers_every_module_but_usd():
    """The forbidden-pxr contract names every top-level module of usdface but ``usd`` (the one allowed to import
    pxr): a new module is held to it from the start."""
    import tomllib

    doc = tomllib.loads((pathlib.Path(REPO) / "pyproject.toml").read_text())
    contract = next(c for c in doc["tool"]["importlinter"]["contracts"] if c.get("forbidden_modules") == ["pxr"])
    package = pathlib.Path(REPO) / "usdface"
    modules = {f"usdface.{p.stem}" for p in package.glob("*.py") if p.stem != "__init__"}
    modules |= {f"usdface.{p.parent.name}" for p in package.glob("*/__init__.py")}
    assert set(contract["source_modules"]) == modules - {"usdface.usd"}
    assert "pxr" not in (package / "__init__.py").read_text()  # the root package: import-linter's is a container
