"""The tests' command-line runs (tests/forkcli.py, forked from tests/cli_server.py) are what a fresh
``python -m usdface.cli`` gives: the same status, stdout and stderr, in the given folder, with this process's
environment, each run isolated from the last."""

from __future__ import annotations

import os
import subprocess

import pytest

import forkcli
import shared

CASES = {
    "success, relative output in cwd": ["basemesh", "-o", "base.usda"],
    "usage error (argparse, status 2)": ["fit"],
    "usdface error (one line, status 1)": ["check", "nothere.usda"],
    "help": ["--help"],
    "unknown command": ["no-such-command"],
    "stdout": ["env", "--shell", "fish"],
}


@pytest.mark.parametrize("name", sorted(CASES))
def test_forked_run_is_a_fresh_process(tmp_path, name):
    argv = CASES[name]
    (tmp_path / "a").mkdir()
    (tmp_path / "b").mkdir()
    want = forkcli.subprocess_run(argv, tmp_path / "a", 120)
    got = forkcli.run(argv, tmp_path / "b", 120, shared.folder_of("cli"))
    assert (got.returncode, got.stdout, got.stderr.replace(str(tmp_path / "b"), "DIR")) == (
        want.returncode, want.stdout, want.stderr.replace(str(tmp_path / "a"), "DIR"))
    assert sorted(p.name for p in (tmp_path / "b").iterdir()) == sorted(p.name for p in (tmp_path / "a").iterdir())


def test_environment_and_isolation(tmp_path, monkeypatch):
    """The child sees this process's environment at the call (not the server's at its start), and a run's
    changes to its own process (here a whole stage's) do not reach the next."""
    scratch = shared.folder_of("cli")
    first = forkcli.run(["basemesh", "-o", "base.usda"], tmp_path, 120, scratch)
    assert first.returncode == 0, first.stderr
    render = ["render", "base.usda", "-o", "f.png", "--resolution", "8", "8"]
    monkeypatch.setenv("USDFACE_MAX_PIXELS", "10")
    r = forkcli.run(render, tmp_path, 120, scratch)
    assert r.returncode == 1 and "more than the limit of 10 pixels" in r.stderr, r.stderr
    monkeypatch.setenv("USDFACE_MAX_PIXELS", "x")
    r = forkcli.run(render, tmp_path, 120, scratch)
    assert r.returncode == 1 and "USDFACE_MAX_PIXELS='x'" in r.stderr, r.stderr
    monkeypatch.delenv("USDFACE_MAX_PIXELS")
    again = forkcli.run(["basemesh", "-o", "base.usda"], tmp_path, 120, scratch)
    assert again.returncode == 0 and again.stdout == first.stdout, again.stderr
    assert not list(scratch.glob(f"{os.getpid()}-*"))  # the captured output is removed after each call


def test_timeout_kills_the_run(tmp_path):
    with pytest.raises(subprocess.TimeoutExpired):
        forkcli.run(["subject", "-o", str(tmp_path / "truth.usda")], tmp_path, 0.05, shared.folder_of("cli"))
    # the server serves the next call
    r = forkcli.run(["check", "nothere.usda"], tmp_path, 120, shared.folder_of("cli"))
    assert r.returncode == 1 and r.stderr.startswith("usdface: error: ")


def test_a_run_that_cannot_start_raises(tmp_path):
    """A missing folder: subprocess.run raises (FileNotFoundError); so does the fork, instead of a status."""
    with pytest.raises(FileNotFoundError):
        forkcli.subprocess_run(["--help"], tmp_path / "nothere", 60)
    with pytest.raises(RuntimeError, match="could not start"):
        forkcli.run(["--help"], tmp_path / "nothere", 60, shared.folder_of("cli"))
