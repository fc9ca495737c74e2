"""``usdface build``: a rebuild runs only what changed, a build killed at random moments resumes to
the same bytes as one that was never interrupted, and the Python example writes a valid asset."""

from __future__ import annotations

import os
import pathlib
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from usdface import files, pipeline
from usdface.usd import validate
from conftest import REPO

#: Small settings, so that a whole build takes seconds; SOURCE_DATE_EPOCH fixes the EXR's DateTime.
SETS = ["render.spp=2", "render.resolution=[48, 48]", "preview.size=[48, 48]", "fit.level=2", "gaze.frames=0:30",
        "capture.frames=8", "capture.board_photos=8", "mocap.frames=30", "mocap.truth_stride=30", "photos.photos=3",
        "photos.width=960", "photos.height=720", "photos.texture_size=64", "photos.board_photos=8", "photos.bracket=3",
        "albedo.size=64"]
ENV = {**os.environ, "SOURCE_DATE_EPOCH": "0"}


def _build(out, *extra, check=True):
    args = [sys.executable, "-m", "usdface.cli", "build", f"{REPO}/pipelines/sample.toml", "-o", str(out)]
    for s in SETS + list(extra):
        args += ["--set", s]
    r = subprocess.run(args, capture_output=True, text=True, env=ENV, timeout=600)
    if check:
        assert r.returncode == 0, r.stderr
    return r


def _products(folder: pathlib.Path) -> dict[str, bytes]:
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*"))
            if p.is_file() and ".usdface" not in p.relative_to(folder).parts}


def _mtimes(folder: pathlib.Path) -> dict[str, int]:
    return {str(p.relative_to(folder)): p.stat().st_mtime_ns for p in folder.rglob("*")
            if p.is_file() and ".usdface" not in p.relative_to(folder).parts}


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    out = tmp_path_factory.mktemp("reference") / "build"
    _build(out)
    return out


def test_reference_build_is_complete_and_valid(reference):
    names = set(_products(reference))
    for name in ("base.usda", "subject/truth.usda", "subject/scan.ply", "subject/landmarks.json", "geometry.usdc",
                 "geometry.convergence.png", "material.usda", "shaders/LafortuneSkin.usda", "face.usda",
                 "face.payload.usda", "shot.usda",
                 "frame.exr", "frame.png", "preview.png"):
        assert name in names, name
    for layer in ("base.usda", "geometry.usdc", "eyes.usdc", "material.usda", "face.usda", "shot.usda"):
        assert not [p for p in validate.check_file(reference / layer) if p.severity == validate.ERROR], layer
    from pxr import Sdf

    text = "".join(Sdf.Layer.FindOrOpen(str(reference / n)).ExportToString()
                   for n in ("geometry.usdc", "face.usda", "face.payload.usda", "shot.usda", "material.usda"))
    assert str(reference) not in text and REPO not in text  # provenance holds relative paths only


def test_the_root_with_its_payload_composes_as_every_layer_sublayered(reference, tmp_path):
    """The demo-like asset: every attribute value and time sample (the motion's skin, the head's transform,
    /Capture/Camera, the albedo's overs) with the payload loaded equals the composition of the same layers,
    in the same order and with the same offsets, all sublayers of the root; unloaded, no mesh is composed."""
    from pxr import Kind, Usd, UsdGeom

    from composition import assert_same_composition

    values = assert_same_composition(reference / "face.usda", tmp_path)
    assert len(values["/Face/Skin/Mesh.points"]) == 30 and "/Capture/Camera.focalLength" in values
    from pxr import Sdf

    # the albedo layer, the strongest, is heavy (its face-varying displayColor overs): every layer, in the
    # recipe's order, goes into the payload
    root, payload = (Sdf.Layer.FindOrOpen(str(reference / n)) for n in ("face.usda", "face.payload.usda"))
    assert list(root.subLayerPaths) == [] and list(payload.subLayerPaths)[:2] == ["./albedo.usda", "./material.usda"]
    stage = Usd.Stage.Open(str(reference / "face.usda"), Usd.Stage.LoadNone)
    assert [p.GetPath() for p in stage.Traverse(Usd.PrimIsModel)] == ["/Face"]
    assert Usd.ModelAPI(stage.GetPrimAtPath("/Face")).GetKind() == Kind.Tokens.component
    assert not [p for p in stage.Traverse() if p.IsA(UsdGeom.Mesh)]


def test_rebuild_skips_what_did_not_change(reference, tmp_path):
    out = tmp_path / "build"
    import shutil

    shutil.copytree(reference, out)
    before, times = _products(out), _mtimes(out)
    r = _build(out)
    n = len(pipeline.load_recipe(f"{REPO}/pipelines/sample.toml").steps)
    assert f"0 ran, {n} unchanged" in r.stdout, r.stdout
    assert _products(out) == before and _mtimes(out) == times
    # one parameter of the fit: the fit and what depends on it rerun; the stages that do not depend on it do not
    r = _build(out, "fit.smooth=2")
    # (the photographs are made again, of the new face; their board photographs are the same bytes, so the
    # stills camera's calibration is unchanged)
    unchanged = {"subject", "basemesh", "material", "mocap", "capture", "calibrate", "stills_camera"}
    assert f"{n - len(unchanged)} ran, {len(unchanged)} unchanged (" in r.stdout, r.stdout
    assert set(r.stdout.rsplit("unchanged (", 1)[1].split(")")[0].split(", ")) == unchanged, r.stdout
    after, times2 = _products(out), _mtimes(out)
    for name in ("base.usda", "subject/truth.usda", "subject/scan.ply", "subject/landmarks.json", "material.usda",
                 "shaders/LafortuneSkin.usda"):
        assert after[name] == before[name] and times2[name] == times[name], name
    assert after["geometry.usdc"] != before["geometry.usdc"]


def test_build_killed_at_random_moments_resumes_to_the_same_bytes(reference, tmp_path):
    out = tmp_path / "build"
    rng = np.random.default_rng(7)
    args = [sys.executable, "-m", "usdface.cli", "build", f"{REPO}/pipelines/sample.toml", "-o", str(out)]
    for s in SETS:
        args += ["--set", s]
    kills = 0
    for _ in range(8):  # each run resumes the last; kill it at a random moment until one finishes by itself
        p = subprocess.Popen(args, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, env=ENV)
        time.sleep(rng.uniform(0.5, 5.0))
        if p.poll() is not None:
            assert p.returncode == 0, p.stderr.read()
            break
        p.send_signal(signal.SIGKILL)
        p.wait()
        kills += 1
    assert kills >= 2
    _build(out)
    got, want = _products(out), _products(reference)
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


def test_sigint_during_a_build_exits_130_and_keeps_outputs(reference, tmp_path):
    import shutil

    out = tmp_path / "build"
    shutil.copytree(reference, out)
    before = _products(out)
    args = [sys.executable, "-m", "usdface.cli", "build", f"{REPO}/pipelines/sample.toml", "-o", str(out), "--force"]
    for s in SETS:
        args += ["--set", s]
    p = subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=ENV)
    time.sleep(4.0)
    p.send_signal(signal.SIGINT)
    _, err = p.communicate(timeout=120)
    assert p.returncode == 130, err
    assert "Traceback" not in err and "interrupted" in err
    # every product is either the old one or a complete new one: here all stages are deterministic, so the bytes match
    assert _products(out) == before
    assert not [q for q in out.rglob(f"*{files.TEMP_MARK}*")]


def test_python_example_builds_a_layered_asset(tmp_path):
    out = tmp_path / "pair"
    r = subprocess.run([sys.executable, f"{REPO}/pipelines/two_subjects.py", "-o", str(out), "--seeds", "3", "4",
                        "--spp", "1", "--resolution", "64", "36"], capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    from pxr import Usd, UsdGeom

    for layer in ("scene.usda", "shot.usda", "subject_3/face.usda", "subject_4/geometry.usdc"):
        assert not [p for p in validate.check_file(out / layer) if p.severity == validate.ERROR], layer
    stage = Usd.Stage.Open(str(out / "shot.usda"))
    meshes = [p for p in stage.Traverse() if p.IsA(UsdGeom.Mesh) and p.GetName() == "Mesh"]
    assert len(meshes) == 2  # both subjects' render meshes, composed through references
    models = [str(p.GetPath()) for p in stage.Traverse(Usd.PrimIsModel) if Usd.ModelAPI(p).GetKind() == "component"]
    assert models == ["/Face/Subject_0/Face", "/Face/Subject_1/Face"]  # the scene is an assembly of the two face models
    assert not [p for p in validate.check_file(out / "scene.usda") if "head motion" in p.message]
    assert (out / "pair.exr").is_file() and (out / "pair.png").is_file()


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
    assert subprocess.run(base, capture_output=True, env=ENV, timeout=300).returncode == 0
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
                             stderr=subprocess.DEVNULL, env=ENV)
        time.sleep(at * duration * rng.uniform(0.9, 1.1))
        p.send_signal(signal.SIGKILL)
        p.wait()
        state = "old" if (out.read_bytes(), out.with_name("geometry.convergence.png").read_bytes()) == old else "new"
        outcomes.add(state)
        assert consistent(), smooth
    r = subprocess.run(base + ["--smooth", "7"], capture_output=True, text=True, env=ENV, timeout=300)
    assert r.returncode == 0, r.stderr
    assert consistent()
    assert not [q for q in tmp_path.rglob(f"*{files.TEMP_MARK}*")] and not list((tmp_path / ".usdface").glob("journal-*"))
    (state_file,) = (tmp_path / ".usdface" / "state").glob("geometry.usda-*.json")
    state = json.loads(state_file.read_text())
    assert state["products"]["main"] == files.file_sha256(out)
    print(f"kill outcomes: {sorted(outcomes)}")
    assert "old" in outcomes  # a kill before the commit changed nothing
