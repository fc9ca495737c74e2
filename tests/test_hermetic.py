"""The hermetic guard (tests/hermetic.py, installed by tests/conftest.py) refuses what made main red on every
fresh clone: a test that reads or writes a file in the temporary folder outside its own temporary folders, by
Python's ``open`` or through USD; it lets a test use its ``tmp_path``, the repository and the environment, and
keeps the session's shared builds read only."""

import os
import pathlib
import uuid

import pytest

import conftest
import hermetic
import shared


@pytest.fixture
def guard():
    """The live guard (active while every test runs)."""
    g = conftest.GUARD
    assert g is not None and g.active
    return g


def taken(guard) -> list[str]:
    """What the guard recorded, cleared (else conftest's makereport would fail this test's phase, as it should
    fail any other test's)."""
    found = list(guard.violations)
    guard.violations.clear()
    return found


def _outside() -> pathlib.Path:
    """A path in the system's temporary folder, outside this run's temporary root (as /tmp/mdef_demo was)."""
    return pathlib.Path(conftest.GUARD.system_temp) / f"usdface-hermetic-{uuid.uuid4().hex}" / "eyes.usda"


def test_a_file_in_the_temp_folder_outside_tmp_path_is_refused(guard):
    outside = _outside()
    with pytest.raises(hermetic.OutsideError, match="outside the test's temporary folders"):
        open(outside.parent.with_suffix(".txt"), "w")
    with pytest.raises(hermetic.OutsideError):
        os.mkdir(outside.parent)
    assert not outside.parent.exists() and not outside.parent.with_suffix(".txt").exists()
    with pytest.raises(hermetic.OutsideError):
        open(outside)  # reading is refused as well: a leftover of an earlier run is no input
    assert len(taken(guard)) == 3


def test_usd_opens_outside_are_refused_before_usd_reads(guard):
    from pxr import Sdf, Usd

    with pytest.raises(hermetic.OutsideError):
        Usd.Stage.Open(str(_outside()))
    with pytest.raises(hermetic.OutsideError):
        Sdf.Layer.FindOrOpen(str(_outside()))
    assert len(taken(guard)) == 2


def test_a_swallowed_refusal_still_fails_the_test(guard):
    try:
        open(_outside())
    except Exception:  # code under test that catches everything
        pass
    # recorded all the same: conftest's makereport turns it into a failure of the phase
    assert len(taken(guard)) == 1


def test_tmp_path_repository_and_environment_are_allowed(guard, tmp_path):
    import tempfile

    from pxr import Usd

    (tmp_path / "a.txt").write_text("x")
    stage = Usd.Stage.CreateNew(str(tmp_path / "a.usda"))
    stage.GetRootLayer().Save()
    assert Usd.Stage.Open(str(tmp_path / "a.usda"))
    with tempfile.TemporaryDirectory() as d:  # tempfile is kept below this run's temporary root
        pathlib.Path(d, "b.txt").write_text("y")
    assert (pathlib.Path(conftest.REPO) / "pyproject.toml").read_text()
    assert pathlib.Path(os.__file__).read_text()
    assert not guard.violations


def test_a_symlink_out_of_tmp_path_is_judged_by_where_it_points(guard, tmp_path):
    outside = _outside().parent
    (tmp_path / "link").symlink_to(outside, target_is_directory=True)  # a dangling link: nothing is written
    with pytest.raises(hermetic.OutsideError):
        open(tmp_path / "link" / "x.txt", "w")
    with pytest.raises(hermetic.OutsideError):
        open(tmp_path / "sub" / ".." / "link" / "x.txt", "w")
    assert len(taken(guard)) == 2 and not outside.exists()


def test_relative_names_are_judged_through_their_dir_fd(guard, tmp_path, monkeypatch):
    """shutil.rmtree works by file descriptor (``os.remove(name, dir_fd=...)``): its removals inside tmp_path
    are allowed even from a current folder elsewhere (here /), and a makedirs over a folder that is there
    writes nothing."""
    import shutil

    tree = tmp_path / "tree" / "a"
    tree.mkdir(parents=True)
    (tree / "f.txt").write_text("x")
    monkeypatch.chdir("/")
    shutil.rmtree(tmp_path / "tree")
    os.makedirs("/usr", exist_ok=True)
    assert not (tmp_path / "tree").exists() and not taken(guard)


def test_shared_builds_are_read_only(guard, tmp_path):
    got = shared.shared("hermetic-probe", lambda d: (d / "x.txt").write_text("built") and {"file": str(d / "x.txt")})
    path = pathlib.Path(got["file"])
    assert path.read_text() == "built"  # reading is allowed
    with pytest.raises(hermetic.OutsideError, match="shared session build"):
        path.write_text("changed")
    (tmp_path / "into_shared").symlink_to(path.parent, target_is_directory=True)
    with pytest.raises(hermetic.OutsideError, match="shared session build"):
        (tmp_path / "into_shared" / "y.txt").write_text("through a link")
    assert path.read_text() == "built" and len(taken(guard)) == 2
    (tmp_path / "copy.txt").write_text(path.read_text())  # a test that must change it copies it first


PROBE = '''
import os, pathlib, tempfile, uuid

import conftest


def test_swallows_a_refusal():
    try:
        open(pathlib.Path(conftest.GUARD.system_temp) / f"usdface-hermetic-{uuid.uuid4().hex}.usda")
    except Exception:
        pass


def test_stays_inside(tmp_path):
    (tmp_path / "a.txt").write_text("x")
'''


def test_a_run_fails_the_test_that_touched_outside_and_passes_the_others(tmp_path):
    """A pytest run of its own with this conftest as a plugin: the test that swallowed the guard's refusal
    fails with the guard's message, the one that stayed in its tmp_path passes."""
    import subprocess
    import sys

    (tmp_path / "test_probe.py").write_text(PROBE)
    env = {**os.environ, "PYTHONPATH": os.path.join(conftest.REPO, "tests")}
    r = subprocess.run([sys.executable, "-m", "pytest", "-p", "conftest", "-p", "no:cacheprovider", "-q",
                        "--basetemp", str(tmp_path / "base"), str(tmp_path / "test_probe.py")],
                       capture_output=True, text=True, cwd=tmp_path, env=env, timeout=300)
    assert r.returncode == 1, r.stdout[-3000:] + r.stderr[-3000:]
    assert "1 failed, 1 passed" in r.stdout, r.stdout[-3000:]
    assert "FAILED test_probe.py::test_swallows_a_refusal" in r.stdout and "hermetic guard" in r.stdout


def test_a_shared_build_that_failed_is_not_built_again(guard):
    name, calls = f"hermetic-broken-{uuid.uuid4().hex[:8]}", []

    def broken(d):
        calls.append(d)
        raise ValueError("no scan")

    with pytest.raises(ValueError, match="no scan"):
        shared.shared(name, broken)
    with pytest.raises(RuntimeError, match="failed earlier in this run:\nValueError: no scan"):
        shared.shared(name, broken)  # a broken demo fails every test that needs it, but is built once
    assert len(calls) == 1 and not (calls[0] / shared.DONE).exists() and not taken(guard)
