"""A built wheel works without the source tree: its data ships as package data.

The wheel is built from this checkout and installed into a fresh virtual environment that sees the test
environment's dependencies (numpy, usd-core, ...) through a ``.pth`` file but not its (editable) usdface
(tests/shared.py, once per session); ``usdface`` then runs from a folder outside the repository. The session's
small sample build is the wheel's (tests/shared.py ``small_build``): the source tree's runs of the same stages
are compared with it here (the stages after motion) and in tests/test_build_resume.py (the stages up to motion).
"""

from __future__ import annotations

import os
import pathlib
import shutil
import subprocess

import numpy as np
import pytest

import shared
from conftest import REPO

pytestmark = pytest.mark.wheel


def run_installed(bin_dir: pathlib.Path, *args, cwd: pathlib.Path) -> subprocess.CompletedProcess:
    """Run the installed ``usdface ARGS`` in ``cwd`` (outside the repository), without PYTHONPATH."""
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV")}
    return subprocess.run([str(bin_dir / "usdface"), *map(str, args)], cwd=cwd, env=env, capture_output=True,
                          text=True, timeout=600)


@pytest.fixture(scope="module")
def installed() -> pathlib.Path:
    """The bin folder of the session's fresh virtual environment with the built wheel installed."""
    return shared.installed_wheel()


@pytest.fixture
def outside(tmp_path) -> pathlib.Path:
    """A working folder outside the repository."""
    assert not str(tmp_path.resolve()).startswith(str(pathlib.Path(REPO).resolve()))
    return tmp_path


def test_installed_package_is_the_wheel(installed, outside):
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    proc = subprocess.run([str(installed / "python"), "-c",
                           "import usdface, usdface.usd.basemesh as b, usdface.simulators.makehuman as m; "
                           "print(usdface.__file__); print(b.DEFAULT_PATH); print(m.DEFAULT_PATH)"],
                          cwd=outside, env=env, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    venv = installed.parent.resolve()
    for line in proc.stdout.split():
        assert pathlib.Path(line).resolve().is_relative_to(venv), (line, venv)
        assert pathlib.Path(line).is_file(), line
    # the licence notes travel with the data
    data = pathlib.Path(proc.stdout.split()[2]).parent
    assert (data / "NOTICE.md").is_file()


def test_installed_basemesh_command(installed, outside):
    from pxr import Usd, UsdGeom

    r = run_installed(installed, "basemesh", "-o", "x.usda", cwd=outside)
    assert r.returncode == 0, r.stderr
    written = Usd.Stage.Open(str(outside / "x.usda"))
    shipped = Usd.Stage.Open(str(pathlib.Path(REPO) / "usdface" / "resources" / "base.usda"))
    control = "/Face/Skin/Control"
    got = np.asarray(UsdGeom.Mesh(written.GetPrimAtPath(control)).GetPointsAttr().Get())
    want = np.asarray(UsdGeom.Mesh(shipped.GetPrimAtPath(control)).GetPointsAttr().Get())
    assert len(got) == len(want) == 227
    np.testing.assert_array_equal(got, want)


def _installed_package(installed: pathlib.Path) -> pathlib.Path:
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    proc = subprocess.run([str(installed / "python"), "-c", "import usdface; print(usdface.__file__)"],
                          capture_output=True, text=True, timeout=120, env=env, cwd=installed)
    assert proc.returncode == 0, proc.stderr
    return pathlib.Path(proc.stdout.strip()).parent


def test_the_wheel_holds_the_repository_package_file_for_file(installed):
    """Every file git tracks under usdface/ (modules, the base mesh, recipes, shaders, schemas, the simulators'
    data and their licence notes) is in the installed package with the same bytes, and the package holds no
    module the checkout lacks (a stale build/ folder's)."""
    if (pathlib.Path(REPO) / ".git").exists():
        listed = subprocess.run(["git", "ls-files", "-z", "usdface"], cwd=REPO, capture_output=True, check=True)
        tracked = [n for n in listed.stdout.decode().split("\0") if n]
    else:  # a source tree without git (an sdist): every file but the compiled caches
        tracked = [str(p.relative_to(REPO)) for p in sorted((pathlib.Path(REPO) / "usdface").rglob("*"))
                   if p.is_file() and "__pycache__" not in p.parts]
    assert len(tracked) > 100 and "usdface/resources/pipelines/sample.toml" in tracked
    package = _installed_package(installed)
    missing = [n for n in tracked if not (package.parent / n).is_file()]
    assert missing == []
    differ = [n for n in tracked if (package.parent / n).read_bytes() != (pathlib.Path(REPO) / n).read_bytes()]
    assert differ == []
    modules = {str(p.relative_to(package.parent)) for p in package.rglob("*.py")}
    assert modules <= {str(p.relative_to(pathlib.Path(REPO))) for p in (pathlib.Path(REPO) / "usdface").rglob("*.py")}
    # the recipes users name by path are the shipped ones
    for name in ("sample.toml", "scan.toml"):
        assert (pathlib.Path(REPO) / "pipelines" / name).read_bytes() == (package / "resources" / "pipelines"
                                                                          / name).read_bytes()


def test_installed_build_of_the_sample_recipe(installed, tmp_path):
    """The README's pipeline from the installed wheel alone, its shipped recipe by name (the session's small
    build, tests/shared.py): all 20 stages ran and wrote their products. The source tree's stages after motion,
    run again over a copy of it with the repository's pipelines/sample.toml by path, write the same bytes (the
    rendered pictures aside): the wheel's recipe, code and data are the repository's (the stages up to motion:
    tests/test_build_resume.py). And the repository's recipe given by its path, from the wheel: the same stages."""
    from usdface import pipeline

    wheel_build = shared.small_build()
    n = len(pipeline.load_recipe(pathlib.Path(REPO) / "pipelines" / "sample.toml").steps)
    record = shared.small_build_record()
    assert record["by"] == "wheel", record["by"]
    assert n == 20 and f"{n} ran, 0 unchanged" in record["stdout"], record["stdout"]  # pipelines/sample.toml's 20
    for name in ("face.usda", "shot.usda", "frame.exr", "frame.png", "geometry.usdc", "face.payload.usda",
                 "shaders/LafortuneSkin.usda"):
        assert (wheel_build / name).is_file(), name
    # the source tree over a copy: the stages after motion made again (their products removed), the stages up
    # to motion found current (the wheel's skip keys are the source tree's)
    out = tmp_path / "build"
    shutil.copytree(wheel_build, out)
    done = pipeline.build(pathlib.Path(REPO) / "pipelines" / "sample.toml", out, shared.SMALL_SETS,
                          log=lambda m: None)
    assert not done.ran and len(done.results) == n
    early = set(pipeline.build(pathlib.Path(REPO) / "pipelines" / "sample.toml", out, shared.SMALL_SETS,
                               only=["motion"], log=lambda m: None).results)
    late = [k for k in done.results if k not in early]
    assert len(late) == 12 and "albedo" in late and "render" in late, late
    for k in late:
        for p in done.results[k].products.values():
            p.unlink()
    r = shared.run_build(out)
    assert f"{len(late)} ran, {len(early)} unchanged" in r.stdout, r.stdout
    pictures = ("frame.exr", "frame.png")  # Mitsuba's parallel accumulation changes their last bits
    got, want = shared.products(out, pictures), shared.products(wheel_build, pictures)
    assert sorted(got) == sorted(want)
    assert [k for k in want if got[k] != want[k]] == []
    # the repository's recipe by its path, from the wheel too (README's `usdface build pipelines/...`): over the
    # copy, every stage current (its 20 skip keys, each stage's parameters, inputs and version, are the shipped
    # recipe's), and nothing written
    usdface = [str(installed / "usdface")]
    env = {k: v for k, v in shared.build_env().items() if k not in ("PYTHONPATH", "VIRTUAL_ENV")}
    r = subprocess.run(shared.build_args(pathlib.Path(REPO) / "pipelines" / "sample.toml", out, command=usdface),
                       cwd=tmp_path, env=env, capture_output=True, text=True, timeout=900)
    assert r.returncode == 0, r.stderr
    assert f"0 ran, {n} unchanged" in r.stdout, r.stdout
    assert shared.products(out, pictures) == got
