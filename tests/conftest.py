"""Shared fixtures: small meshes and a way to run the CLI in a fresh process."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import numpy as np
import pytest

import usdface  # noqa: F401  (registers the schemas before any test opens a stage)

import hermetic
import shared

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

#: The hermetic guard (tests/hermetic.py), installed at the session's start, active while a test runs.
GUARD: hermetic.Guard | None = None


def pytest_sessionstart(session):
    """Install the hermetic guard and name the shared builds' folder: pytest's temporary root of this run,
    which every xdist worker's ``tmp_path`` folders are below."""
    global GUARD
    config = session.config
    base = config._tmp_path_factory.getbasetemp()
    root = base.parent if hasattr(config, "workerinput") else base
    shared.ROOT = root
    GUARD = shared.GUARD = hermetic.install(root, REPO)


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_protocol(item, nextitem):
    """The guard is active from a test's setup (its fixtures, module-scoped ones included) to its teardown."""
    GUARD.violations.clear()
    GUARD.active = True
    try:
        yield
    finally:
        GUARD.active = False


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_makereport(item, call):
    """A phase that touched a path outside the allowed folders fails, even when the code under test swallowed
    the guard's exception."""
    outcome = yield
    report = outcome.get_result()
    if GUARD is not None and GUARD.violations:
        text = "\n".join(dict.fromkeys(GUARD.violations))
        GUARD.violations.clear()
        report.sections.append(("hermetic guard (tests/hermetic.py)", text))
        if report.outcome != "failed":  # a failure's own report (the refused call's traceback) is kept
            report.outcome = "failed"
            report.longrepr = "hermetic guard (tests/hermetic.py):\n" + text


def run_cli(*args, cwd=None):
    """Run ``python -m usdface.cli ARGS`` in a fresh process (forked from tests/cli_server.py, which has
    already imported what every run imports); returns the CompletedProcess."""
    import forkcli

    return forkcli.run(args, cwd or REPO, 300, shared.folder_of("cli"))


def octahedron():
    """A closed, outward-oriented octahedron: (6, 3) points, (8, 3) faces."""
    p = np.array([[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]], float)
    f = np.array([[0, 2, 4], [2, 1, 4], [1, 3, 4], [3, 0, 4], [2, 0, 5], [1, 2, 5], [3, 1, 5], [0, 3, 5]])
    return p, f


def grid_patch(n=4):
    """An open (n+1) x (n+1) grid of triangles in the XY plane, slightly bent, with per-vertex UVs."""
    u, v = np.meshgrid(np.linspace(0, 1, n + 1), np.linspace(0, 1, n + 1), indexing="ij")
    idx = np.arange((n + 1) ** 2).reshape(n + 1, n + 1)
    a, b, c, d = idx[:-1, :-1].ravel(), idx[1:, :-1].ravel(), idx[1:, 1:].ravel(), idx[:-1, 1:].ravel()
    faces = np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, d], 1)])
    points = np.stack([u.ravel() * 10, v.ravel() * 10, np.sin(u.ravel() * 2) * np.cos(v.ravel())], 1)
    uv = np.stack([u.ravel(), v.ravel()], 1)
    return points, faces, uv


def bpy_skip_reason():
    """Why Blender's bpy module cannot run here (imported in a subprocess: it is heavy), or None when it can."""
    try:
        proc = subprocess.run([sys.executable, "-c", "import bpy; print(bpy.app.version_string)"],
                              capture_output=True, text=True, timeout=120)
    except subprocess.TimeoutExpired:
        return "importing bpy timed out"
    if proc.returncode != 0:
        last = (proc.stderr.strip().splitlines() or ["?"])[-1]
        return f"bpy (Blender as a Python module) cannot be imported: {last}; pip install bpy==5.0.1"
    return None


def run_bpy(script: str, *args, timeout: float = 180, cwd=None) -> dict:
    """Run a bpy script in a subprocess (``python -c script ARGS``) and return the JSON it printed on its line
    ``RESULT {...}``; a missing line fails the test with Blender's output."""
    proc = subprocess.run([sys.executable, "-c", script, *map(str, args)], capture_output=True, text=True,
                          timeout=timeout, cwd=cwd)
    line = [ln for ln in proc.stdout.splitlines() if ln.startswith("RESULT ")]
    assert line, proc.stdout[-2000:] + proc.stderr[-2000:]
    return json.loads(line[0][len("RESULT "):])


def run_stage(name, inputs, output, **params):
    """Run a registered stage through the runner (as the CLI and build do); returns its StageResult."""
    from usdface import pipeline

    return pipeline.run_stage(name, inputs, output, params, log=lambda m: None)


def run_fit(scan, landmarks, output, **params):
    """The fit stage through the runner; returns a dict: the stage's in-memory results (``extra``),
    ``metrics``, ``notes``, ``geometry`` and ``plot`` (paths)."""
    r = run_stage("fit", {"scan": scan, "landmarks": landmarks}, output, **params)
    return {**r.extra, "metrics": r.metrics, "notes": r.notes, "geometry": r.path, "plot": r.products["plot"]}


@pytest.fixture
def cli():
    return run_cli


# Hypothesis profiles for the fuzzing suites (tests/io/test_fuzz_readers.py): "ci" by default, seeded
# and bounded in time; HYPOTHESIS_PROFILE=nightly for a long run with fresh random cases.
try:
    from hypothesis import HealthCheck, settings
except ImportError:  # the test extra is not installed: only the fuzzing suites need it, and they fail to import
    pass
else:
    _SLOW_OK = [HealthCheck.too_slow, HealthCheck.data_too_large, HealthCheck.filter_too_much,
                HealthCheck.large_base_example]
    settings.register_profile("ci", max_examples=600, derandomize=True, deadline=None, database=None,
                              suppress_health_check=_SLOW_OK, print_blob=True)
    settings.register_profile("nightly", max_examples=5000, deadline=None, suppress_health_check=_SLOW_OK,
                              print_blob=True)
    settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "ci"))


#: The longest test modules (minutes each on 2 cores), run first so that no worker is left with one of them
#: at the end while the other idles (scripts/test.sh runs ``--dist loadfile``: a module's tests on one worker,
#: so that each module-scoped fixture, a fitted face or a build, is made once, not once per worker).
LONG_FIRST = ("tests/test_demo.py", "tests/test_build.py", "tests/test_build_resume.py", "tests/test_wheel.py")


def pytest_collection_modifyitems(config, items):
    """The longest modules first (:data:`LONG_FIRST`); the rest keep their order."""
    def rank(item):
        path = item.nodeid.split("::", 1)[0]
        return LONG_FIRST.index(path) if path in LONG_FIRST else len(LONG_FIRST)

    items.sort(key=rank)
