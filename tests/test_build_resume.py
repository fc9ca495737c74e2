"""``usdface build`` and ``usdface fit`` killed at random moments: a build resumes to the same bytes as one
that was never interrupted, a fit over earlier outputs leaves its layer and plot consistent. (Its own module,
beside tests/test_build.py, so that the two run on both workers; both read the session's small build.)"""

from __future__ import annotations

import signal
import subprocess
import sys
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


_build = shared.run_build


def test_build_killed_at_random_moments_resumes_to_the_same_bytes(reference, tmp_path):
    out = tmp_path / "build"
    rng = np.random.default_rng(7)
    args = shared.build_args(f"{REPO}/pipelines/sample.toml", out)
    kills = 0
    for _ in range(8):  # each run resumes the last; kill it at a random moment until one finishes by itself
        p = subprocess.Popen(args, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, env=shared.build_env())
        time.sleep(rng.uniform(0.5, 5.0))
        if p.poll() is not None:
            assert p.returncode == 0, p.stderr.read()
            break
        p.send_signal(signal.SIGKILL)
        p.wait()
        kills += 1
    assert kills >= 2
    _build(out)
    got, want = shared.products(out), shared.products(reference)
    # Every layer and texture is byte-identical. The picture is not: Mitsuba accumulates samples with parallel
    # atomic adds (the last bits differ between any two renders: up to 4e-7 measured with `direct`), and a scene
    # with a cornea renders with `volpath`, whose llvm wavefront draws its random numbers in an order that varies
    # from run to run (measured: differences of the size of the Monte Carlo noise at 2 spp). So the picture is
    # compared as a picture: same metadata and size, the same mean radiance within the noise.
    pictures = [k for k in want if k in ("frame.exr", "frame.png")]
    assert {k: v for k, v in got.items() if k not in pictures} == {k: v for k, v in want.items() if k not in pictures}
    from usdface.io import image

    (a, meta_a), (b, meta_b) = image.read_exr(out / "frame.exr"), image.read_exr(reference / "frame.exr")
    assert meta_a == meta_b and a.shape == b.shape
    assert abs(float(a.mean()) - float(b.mean())) < 0.03 * float(b.mean())
    assert not [p for p in out.rglob(f"*{files.TEMP_MARK}*")]  # the resumed run cleaned the killed ones' temps
    assert not list((out / ".usdface").glob("journal-*"))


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
