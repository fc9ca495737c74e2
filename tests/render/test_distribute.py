"""Frame ranges on Dask (``usdface render --workers / --scheduler``): the same pictures as a serial render,
every frame even when a worker dies mid-run, one-line errors, and no Dask in a serial render.

Serial determinism, checked first (Mitsuba 3.9.1, llvm_ad_rgb, 2 cores): two renders of a frame with the
same seed differ only by float rounding (up to 7e-8 of a 0.77 pixel: the Gaussian film's atomic splats add
in thread order) since the adapter loads scenes with ``optimize=False``; with Mitsuba's default about 1
load in 10 ordered the area lights differently and rendered another picture (0.13 at a pixel, 2 % of the
mean), with any BSDF. So the frames are compared to 1e-5.
"""

from __future__ import annotations

import os
import pathlib
import subprocess
import sys

from conftest import run_stage

import numpy as np
import pytest

from usdface.errors import UsdFaceError

pytest.importorskip("mitsuba")
distributed = pytest.importorskip("distributed")

FRAMES = "1:24"
N = 24
RES = (24, 24)
SPP = 2


def _animated_head(path):
    """The octahedron head of test_shot (skin material), turning 180 degrees about Y and moving 60 mm over
    frames 1..24."""
    from pxr import UsdGeom

    from tests.conftest import octahedron
    from usdface.usd import material, mesh as usdmesh, stage as st

    p, f = octahedron()
    s = st.new_stage()
    UsdGeom.Scope.Define(s, "/Face/Skin")
    m = usdmesh.write_loop_mesh(s, "/Face/Skin/Head", p * [90.0, 120.0, 60.0], f)
    s.SetStartTimeCode(1)
    s.SetEndTimeCode(N)
    xf = UsdGeom.Xformable(s.GetPrimAtPath("/Face"))
    move, turn = xf.AddTranslateOp(), xf.AddRotateYOp()
    move.Set((-30.0, 0.0, 0.0), 1)
    move.Set((30.0, 0.0, 0.0), N)
    turn.Set(0.0, 1)
    turn.Set(180.0, N)
    material.bind_material(m, material.write_skin_material(s))
    st.save_atomic(s, path)
    return path


def _frames(folder, stem):
    from usdface.io import image

    return [image.read_exr(folder / f"{stem}.{t:04d}.exr")[0][..., :3] for t in range(1, N + 1)]


@pytest.fixture(scope="module")
def shot(tmp_path_factory):
    """(shot layer, its serial render's frames)."""
    from usdface.render import shot as shotmod

    tmp = tmp_path_factory.mktemp("dask")
    out = shotmod.make_shot(_animated_head(tmp / "head.usda"), tmp / "shot.usda")
    run_stage("render", {"shot": out}, tmp / "serial.exr", frames=FRAMES, spp=SPP, resolution=RES)
    return out, _frames(tmp, "serial")


def _assert_same(frames, serial):
    """Each frame equals its serial frame to float rounding (module doc), and the frames differ from each other."""
    assert len(frames) == len(serial) == N
    worst = [float(np.abs(a - b).max()) for a, b in zip(frames, serial)]
    assert max(worst) < 1e-5, f"frames {[i + 1 for i, w in enumerate(worst) if w >= 1e-5]} differ: {max(worst):.3g}"
    step = min(float(np.abs(a - b).max()) for a, b in zip(serial, serial[1:]))
    assert step > 1e-2  # a frame in the wrong place would show


def test_local_cluster_equals_serial(shot, tmp_path):
    out, serial = shot
    logs = []
    from usdface import pipeline

    pipeline.run_stage("render", {"shot": out}, tmp_path / "d.exr", dict(frames=FRAMES, spp=SPP, resolution=RES,
                                                                          workers=2), log=logs.append)
    _assert_same(_frames(tmp_path, "d"), serial)
    done = [line for line in logs if " done (" in line]
    assert len(done) == N  # one progress line per finished frame
    assert len({line.rsplit(", ", 1)[1] for line in done}) == 2  # both workers rendered frames
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".d")]  # no temporary file left


class KillOnce(distributed.WorkerPlugin):
    """A Dask worker plugin: the first worker to start the task ``*suffix`` dies as it starts it (once: a marker
    file); every start of that task is logged to ``marker.attempts``."""

    name = "usdface-test-kill-once"

    def __init__(self, suffix, marker):
        self.suffix, self.marker = suffix, marker

    def setup(self, worker):
        self.worker = worker

    def transition(self, key, start, finish, **kwargs):
        if finish == "executing" and str(key).endswith(self.suffix):
            with open(self.marker + ".attempts", "a") as f:
                f.write(f"{os.getpid()}\n")
            if not os.path.exists(self.marker):
                pathlib.Path(self.marker).write_text(str(os.getpid()))
                # at once, in the transition to executing: always mid-task (a timer could fire after a small
                # frame had finished and its result been fetched, and the frame would never run again)
                os._exit(1)


def test_worker_killed_mid_run_still_completes(shot, tmp_path):
    import cloudpickle
    from distributed import Client, LocalCluster

    out, serial = shot
    cloudpickle.register_pickle_by_value(sys.modules[__name__])  # the workers cannot import this test module
    marker = tmp_path / "killed"
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None) as cluster, \
            Client(cluster) as client:
        client.register_plugin(KillOnce("-12", str(marker)))
        pids = set(client.run(os.getpid).values())
        run_stage("render", {"shot": out}, tmp_path / "k.exr", frames=FRAMES, spp=SPP, resolution=RES,
                  scheduler=cluster.scheduler_address)
        killed = int(marker.read_text())
        assert killed in pids  # a worker of the cluster really died on frame 13 ...
        assert killed not in set(client.run(os.getpid).values())  # ... and its nanny started a new process
    attempts = (tmp_path / "killed.attempts").read_text().split()
    assert len(attempts) == 2 and attempts[0] == str(killed) != attempts[1]  # frame 13 ran again, elsewhere
    _assert_same(_frames(tmp_path, "k"), serial)  # ... and every frame is there, the same


def test_worker_deaths_beyond_allowed_failures_are_one_line(shot, tmp_path):
    import cloudpickle
    import dask
    from distributed import Client, LocalCluster

    out, _ = shot
    cloudpickle.register_pickle_by_value(sys.modules[__name__])
    with dask.config.set({"distributed.scheduler.allowed-failures": 0}), \
            LocalCluster(n_workers=1, threads_per_worker=1, processes=True, dashboard_address=None) as cluster, \
            Client(cluster) as client:
        client.register_plugin(KillOnce("-1", str(tmp_path / "killed")))
        # the worker dies as frame 2 starts; frame 1's result may not have reached the scheduler yet, so the
        # scheduler may blame frame 1 as well (both were on the dead worker)
        with pytest.raises(UsdFaceError, match=r"frame [12]: its Dask workers died while rendering it") as e:
            run_stage("render", {"shot": out}, tmp_path / "y.exr", frames="1:3", spp=1, resolution=(8, 8),
                      scheduler=cluster.scheduler_address)
    assert "\n" not in str(e.value)
    assert not [p for p in tmp_path.iterdir() if p.name.startswith((".y", "y"))]  # nothing written


def test_errors_are_one_line(shot, tmp_path, monkeypatch):
    from usdface.render import distribute

    out, _ = shot
    monkeypatch.setattr(distribute, "CONNECT_TIMEOUT", 1)
    with pytest.raises(UsdFaceError, match=r"--scheduler tcp://127.0.0.1:9: no Dask scheduler answered") as e:
        run_stage("render", {"shot": out}, tmp_path / "x.exr", frames="1:2", spp=1, resolution=(8, 8),
                  scheduler="tcp://127.0.0.1:9")
    assert "\n" not in str(e.value)
    with pytest.raises(UsdFaceError, match="not both"):
        run_stage("render", {"shot": out}, tmp_path / "x.exr", frames="1:2", workers=2, scheduler="tcp://h:1")
    with pytest.raises(UsdFaceError, match="scheduler's address"):
        run_stage("render", {"shot": out}, tmp_path / "x.exr", frames="1:2", scheduler="nowhere")
    with pytest.raises(UsdFaceError, match="workers"):
        run_stage("render", {"shot": out}, tmp_path / "x.exr", frames="1:2", workers=-1)
    with pytest.raises(UsdFaceError, match="workers"):
        run_stage("render", {"shot": out}, tmp_path / "x.exr", frames="1:2", workers=100000)
    assert not list(tmp_path.glob("x*"))


def test_serial_render_imports_no_dask(shot, tmp_path):
    out, _ = shot
    code = ("import sys; sys.path.insert(0, 'tests'); from conftest import run_stage; "
            f"run_stage('render', {{'stage': {str(out)!r}}}, {str(tmp_path / 's.exr')!r}, frames='1:2', spp=1, "
            "resolution=(8, 8)); "
            "assert not [m for m in sys.modules if m.split('.')[0] in ('dask', 'distributed')], 'dask imported'")
    root = pathlib.Path(__file__).resolve().parents[2]
    subprocess.run([sys.executable, "-c", code], check=True, cwd=root, env={**os.environ, "PYTHONPATH": str(root)},
                   timeout=120)
    assert (tmp_path / "s.0002.exr").exists()


def test_how_frames_are_distributed_is_not_part_of_the_key(shot, tmp_path):
    """--workers and --scheduler change how a range runs, not what it makes (``param(output=False)``): the
    runner's key and the provenance leave them out, so a build does not re-render when only they change,
    while a parameter that does change the pictures (spp) changes the key."""
    from usdface import pipeline

    out, _ = shot
    render = pipeline.get_stage("render")
    base = dict(frames=FRAMES, spp=SPP, resolution=RES)
    keys = {name: pipeline.prepare(render, {"shot": out}, tmp_path / "f.exr", {**base, **extra}).key
            for name, extra in {"serial": {}, "workers": {"workers": 2},
                                "scheduler": {"scheduler": "tcp://127.0.0.1:8786"},
                                "spp": {"spp": SPP + 1}}.items()}
    assert keys["serial"] == keys["workers"] == keys["scheduler"]
    assert keys["spp"] != keys["serial"]


def test_a_changed_weaker_layer_is_rendered_not_a_cached_stage(tmp_path):
    """Found in review: a process kept the stage it opened keyed by the shot file's time stamp, so a long-lived
    worker of a --scheduler cluster rendering again after the head layer under an unchanged shot layer
    changed reused the old stage. The stage is now kept for one render (its FrameJob.run) only."""
    from pxr import UsdGeom

    from usdface.render import shot as shotmod
    from usdface.render import stage as render_stage

    head = _animated_head(tmp_path / "head.usda")
    out = str(shotmod.make_shot(head, tmp_path / "shot.usda"))

    def points(run):
        usd = render_stage._opened(out, run)[0]
        return np.asarray(UsdGeom.Mesh(usd.GetPrimAtPath("/Face/Skin/Head")).GetPointsAttr().Get())

    first = points("render-1")
    assert render_stage._opened(out, "render-1")[0] is render_stage._opened(out, "render-1")[0]  # one open a render
    # the head layer changed by another process, as by the next build step on a shared filesystem
    subprocess.run([sys.executable, "-c", "import sys, numpy as np; from pxr import Usd, UsdGeom; "
                    "st = Usd.Stage.Open(sys.argv[1]); a = UsdGeom.Mesh(st.GetPrimAtPath('/Face/Skin/Head'))"
                    ".GetPointsAttr(); a.Set(np.asarray(a.Get()) * 0.5); st.Save()", str(head)], check=True)
    np.testing.assert_allclose(points("render-2"), first * 0.5, rtol=1e-6)
    render_stage._OPENED.clear()
