"""A built wheel works without the source tree: its data ships as package data.

The wheel is built from this checkout and installed into a fresh virtual
environment that sees the test environment's dependencies (numpy, usd-core, ...)
through a ``.pth`` file but not its (editable) usdface; ``usdface`` then runs
from a folder outside the repository.
"""

from __future__ import annotations

import os
import pathlib
import shutil
import site
import subprocess
import sys
import sysconfig

import numpy as np
import pytest

from conftest import REPO

pytestmark = pytest.mark.wheel


def _has_setuptools_77() -> bool:
    try:
        import setuptools
    except ImportError:
        return False
    return int(setuptools.__version__.split(".")[0]) >= 77


def build_wheel(folder: pathlib.Path) -> pathlib.Path:
    """Build usdface's wheel from this checkout into ``folder``; returns the ``.whl``.

    The sources are copied first (setuptools builds in the source folder, and a
    stale ``build/`` there would put deleted modules into the wheel). Without
    build isolation when this environment has setuptools >= 77 (offline);
    otherwise pip's isolated build, which fetches setuptools from the package
    index (or pip's cache).
    """
    src = folder / "src"
    shutil.copytree(pathlib.Path(REPO) / "usdface", src / "usdface",
                    ignore=shutil.ignore_patterns("__pycache__", "*.pyc"))
    for name in ("pyproject.toml", "README.md"):
        shutil.copy2(pathlib.Path(REPO) / name, src / name)
    cmd = [sys.executable, "-m", "pip", "wheel", "--no-deps", "--quiet", "-w", str(folder), str(src)]
    if _has_setuptools_77():
        cmd.insert(4, "--no-build-isolation")
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=300, cwd=folder)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    wheels = sorted(folder.glob("usdface-*.whl"))
    assert len(wheels) == 1, wheels
    return wheels[0]


def fresh_venv(folder: pathlib.Path, wheel: pathlib.Path) -> pathlib.Path:
    """A new virtual environment in ``folder`` with ``wheel`` installed and this environment's
    site-packages (the dependencies, without their usdface) appended to its path; returns its bin folder."""
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(folder)], check=True, timeout=120)
    py = folder / "bin" / "python"
    purelib = subprocess.run([str(py), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
                             capture_output=True, text=True, check=True).stdout.strip()
    # A plain path line: the folder is appended to sys.path, but its own .pth files (the editable
    # usdface's finder among them) are not run, and the venv's own site-packages comes first.
    deps = [p for p in {sysconfig.get_paths()["purelib"], sysconfig.get_paths()["platlib"], *site.getsitepackages()}
            if os.path.isdir(p)]
    pathlib.Path(purelib, "test-environment.pth").write_text("\n".join(sorted(deps)) + "\n")
    proc = subprocess.run([sys.executable, "-m", "pip", "--python", str(py), "install", "--quiet", "--no-deps",
                           "--ignore-installed", "--no-compile", str(wheel)], capture_output=True, text=True,
                          timeout=300)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    return folder / "bin"


def run_installed(bin_dir: pathlib.Path, *args, cwd: pathlib.Path) -> subprocess.CompletedProcess:
    """Run the installed ``usdface ARGS`` in ``cwd`` (outside the repository), without PYTHONPATH."""
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV")}
    return subprocess.run([str(bin_dir / "usdface"), *map(str, args)], cwd=cwd, env=env, capture_output=True,
                          text=True, timeout=600)


@pytest.fixture(scope="module")
def installed(tmp_path_factory) -> pathlib.Path:
    """The bin folder of a fresh virtual environment with the built wheel installed (built once per module)."""
    root = tmp_path_factory.mktemp("wheel")
    wheel = build_wheel(root)
    return fresh_venv(root / "venv", wheel)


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


def test_installed_build_of_the_sample_recipe(installed, outside):
    """The README's pipeline from the installed wheel alone, its shipped recipe by name: every layer and
    texture (the rendered pictures aside) byte-identical to the session's build of the repository's
    pipelines/sample.toml from the source tree (tests/shared.py, the same settings), so the wheel's recipe and
    data are the repository's; and the repository's recipe given by its path, up to the fit."""
    import shared

    usdface = [str(installed / "usdface")]
    env = {k: v for k, v in shared.build_env().items() if k not in ("PYTHONPATH", "VIRTUAL_ENV")}
    r = subprocess.run(shared.build_args("sample", "b", command=usdface), cwd=outside, env=env,
                       capture_output=True, text=True, timeout=900)
    assert r.returncode == 0, r.stderr
    from usdface.pipeline import load_recipe

    n = len(load_recipe(pathlib.Path(REPO) / "pipelines" / "sample.toml").steps)
    assert n == 20 and f"{n} ran, 0 unchanged" in r.stdout, r.stdout  # the 20 stages of pipelines/sample.toml
    for name in ("face.usda", "shot.usda", "frame.exr", "frame.png", "geometry.usdc", "face.payload.usda",
                 "shaders/LafortuneSkin.usda"):
        assert (outside / "b" / name).is_file(), name
    # the pictures aside: Mitsuba's parallel accumulation changes their last bits from run to run
    pictures = ("frame.exr", "frame.png")
    got, want = shared.products(outside / "b", pictures), shared.products(shared.small_build(), pictures)
    assert sorted(got) == sorted(want)
    assert [k for k in want if got[k] != want[k]] == []
    # the repository's recipe by its path, from the wheel too (README's `usdface build pipelines/...`): the
    # stages up to the fit, the same bytes as the shipped recipe's
    r = subprocess.run(shared.build_args(pathlib.Path(REPO) / "pipelines" / "sample.toml", "a", command=usdface)
                       + ["--only", "fit"], cwd=outside, env=env, capture_output=True, text=True, timeout=900)
    assert r.returncode == 0, r.stderr
    assert "3 ran, 0 unchanged" in r.stdout, r.stdout  # subject, basemesh, fit
    by_path = shared.products(outside / "a")
    assert {"geometry.usdc", "base.usda", "subject/scan.ply"} <= set(by_path)
    assert by_path == {k: got[k] for k in by_path}
