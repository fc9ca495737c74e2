"""``usdface build`` and ``usdface fit`` killed at random moments: a build resumes to the same bytes as one
that was never interrupted, a fit over earlier outputs leaves its layer and plot consistent. (Its own module,
beside tests/test_build.py, so that the two run on both workers; both read the session's small build.)"""

from __future__ import annotations

import signal
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

from usdface import files
import shared
from conftest import REPO



@pytest.fixture(scope="module")
def reference():
    """The small sample build (tests/shared.py), read only."""
    return shared.small_build()


def test_build_killed_at_random_moments_resumes_to_the_same_bytes(reference, tmp_path):
    """SIGKILL at random moments of the recipe's stages up to the motion stage (``--only motion``: subject,
    basemesh, fit, eyes, gaze, mocap, motion, which write every kind of product: PLY, JSON, crate layers, EXR
    textures, C3D, value clips); each run resumes the last, and after the first the kill falls at a random
    moment after the run's first stage that ran, so that the kills spread over the stages instead of all
    landing in the first (a fixed 0.5-5 s delay never got past the 10 s subject stage). The finished build is
    byte-identical to the session's uninterrupted build of the same stages, the installed wheel's
    (tests/shared.py): so these stages of the source tree are also the wheel's, byte for byte (the stages after
    motion: tests/test_wheel.py)."""
    out = tmp_path / "build"
    rng = np.random.default_rng(7)
    args = shared.build_args(f"{REPO}/pipelines/sample.toml", out) + ["--only", "motion"]
    env = {**shared.build_env(), "PYTHONUNBUFFERED": "1"}
    kills, ran_before_kills = 0, []
    for attempt in range(12):  # until a run finishes by itself
        err_file = tmp_path / f"stderr-{attempt}.txt"
        with open(err_file, "w") as err:  # a file, not a pipe: nothing blocks on a full stderr
            p = subprocess.Popen(args, stdout=subprocess.PIPE, stderr=err, text=True, env=env)
        watchdog = threading.Timer(600, p.kill)  # a run that hangs fails the test instead of hanging it
        watchdog.start()
        ran = []
        if attempt == 0:
            time.sleep(rng.uniform(0.5, 5.0))  # in the start-up or the first stage
        else:
            for line in p.stdout:  # blocks until the run's next stage has run (or the run ends)
                if ": ran " in line:
                    ran.append(line.split(":")[0].split("] ")[1])
                    break
            time.sleep(rng.uniform(0.0, 2.5))  # then a random moment of the next stage (or of its commit)
        if p.poll() is not None:
            p.communicate()
            watchdog.cancel()
            assert p.returncode == 0, err_file.read_text()
            break
        p.send_signal(signal.SIGKILL)
        p.communicate()
        watchdog.cancel()
        kills += 1
        ran_before_kills += ran
    assert kills >= 2
    assert len(set(ran_before_kills)) >= 2, ran_before_kills  # the kills fell in several stages, not one
    r = subprocess.run(args, capture_output=True, text=True, env=env, timeout=600)
    assert r.returncode == 0, r.stderr
    got = shared.products(out)
    want = shared.products(reference)
    # every product of the stages up to motion, as the build's state records them (all current: nothing runs,
    # and a product missing on disk would make its stage run again)
    from usdface import pipeline

    done = pipeline.build(f"{REPO}/pipelines/sample.toml", out, shared.SMALL_SETS, only=["motion"],
                          log=lambda m: None)
    assert not done.ran and len(done.results) == 8  # basemesh, subject, fit, eyes, mouth, gaze, mocap, motion
    names = {str(p.relative_to(out)) for r in done.results.values() for p in r.products.values()}
    assert {"subject/scan.ply", "geometry.usdc", "eyes.usdc", "mouth.usdc", "mocap/markers.c3d", "motion.usdc"} <= names
    assert names <= set(got) and set(got) <= set(want)
    assert [k for k in got if got[k] != want[k]] == []
    assert not [p for p in out.rglob(f"*{files.TEMP_MARK}*")]  # the resumed run cleaned the killed ones' temps
    assert not list((out / ".usdface").glob("journal-*"))
    print(f"{kills} kills; stages finished by the killed runs: {ran_before_kills}")


def test_fit_killed_over_existing_outputs_leaves_a_consistent_pair(reference, tmp_path):
    """SIGKILL at random moments of ``usdface fit`` over an earlier fit's outputs: after every kill the
    layer and its plot are either both the old ones or both the new ones (the layer records its plot's
    sha256), and the next run leaves no temporary files behind."""
    import json

    from usdface.usd import stage as usdstage

    sub = reference / "subject"
    out = tmp_path / "geometry.usda"
    base = [sys.executable, "-m", "usdface.cli", "fit", str(sub / "scan.ply"), "--landmarks",
            str(sub / "landmarks.json"), "-o", str(out), "--level", "2"]
    t0 = time.perf_counter()
    assert subprocess.run(base, capture_output=True, env=shared.build_env(), timeout=300).returncode == 0
    duration = time.perf_counter() - t0
    old = (out.read_bytes(), out.with_name("geometry.convergence.png").read_bytes())

    def consistent():
        prov = usdstage.get_provenance(usdstage.open_stage(out))
        plot = out.with_name("geometry.convergence.png")
        return prov["metrics"]["outputs"]["plot"]["sha256"] == files.file_sha256(plot)

    rng = np.random.default_rng(11)
    outcomes = set()
    # kills spread over the run (jittered), the later ones near its end where the commit is, the last after it
    for smooth, at in zip((2, 3, 4, 5, 6), (0.3, 0.7, 0.9, 1.0, 1.6)):
        p = subprocess.Popen(base + ["--smooth", str(smooth)], stdout=subprocess.DEVNULL,
                             stderr=subprocess.DEVNULL, env=shared.build_env())
        time.sleep(at * duration * rng.uniform(0.9, 1.1))
        p.send_signal(signal.SIGKILL)
        p.wait()
        state = "old" if (out.read_bytes(), out.with_name("geometry.convergence.png").read_bytes()) == old else "new"
        outcomes.add(state)
        assert consistent(), smooth
    r = subprocess.run(base + ["--smooth", "7"], capture_output=True, text=True, env=shared.build_env(), timeout=300)
    assert r.returncode == 0, r.stderr
    assert consistent()
    assert not [q for q in tmp_path.rglob(f"*{files.TEMP_MARK}*")] and not list((tmp_path / ".usdface").glob("journal-*"))
    (state_file,) = (tmp_path / ".usdface" / "state").glob("geometry.usda-*.json")
    state = json.loads(state_file.read_text())
    assert state["products"]["main"] == files.file_sha256(out)
    print(f"kill outcomes: {sorted(outcomes)}")
    assert "old" in outcomes  # a kill before the commit changed nothing
