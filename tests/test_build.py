"""``usdface build``: the small sample build is complete and valid, a rebuild runs only what changed, SIGINT
keeps the outputs, and the Python example writes a valid asset (builds killed at random moments:
tests/test_build_resume.py)."""

from __future__ import annotations

import pathlib
import signal
import subprocess
import sys
import time

import pytest

from usdface import files, pipeline
from usdface.usd import validate
import shared
from conftest import REPO

_build = shared.run_build


def _mtimes(folder: pathlib.Path) -> dict[str, int]:
    return {str(p.relative_to(folder)): p.stat().st_mtime_ns for p in folder.rglob("*")
            if p.is_file() and ".usdface" not in p.relative_to(folder).parts}


@pytest.fixture(scope="module")
def reference():
    """The small sample build, the installed wheel's (tests/shared.py; read only: tests that rebuild copy it)."""
    return shared.small_build()


def test_reference_build_is_complete_and_valid(reference):
    names = set(shared.products(reference))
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
    before, times = shared.products(out), _mtimes(out)
    r = _build(out)
    n = len(pipeline.load_recipe(f"{REPO}/pipelines/sample.toml").steps)
    assert f"0 ran, {n} unchanged" in r.stdout, r.stdout
    assert shared.products(out) == before and _mtimes(out) == times
    # one parameter of the fit: the fit and what depends on it rerun; the stages that do not depend on it do not
    r = _build(out, "fit.smooth=2")
    # (the photographs are made again, of the new face; their board photographs are the same bytes, so the
    # stills camera's calibration is unchanged)
    unchanged = {"subject", "basemesh", "material", "mocap", "capture", "calibrate", "stills_camera"}
    assert f"{n - len(unchanged)} ran, {len(unchanged)} unchanged (" in r.stdout, r.stdout
    assert set(r.stdout.rsplit("unchanged (", 1)[1].split(")")[0].split(", ")) == unchanged, r.stdout
    after, times2 = shared.products(out), _mtimes(out)
    for name in ("base.usda", "subject/truth.usda", "subject/scan.ply", "subject/landmarks.json", "material.usda",
                 "shaders/LafortuneSkin.usda"):
        assert after[name] == before[name] and times2[name] == times[name], name
    assert after["geometry.usdc"] != before["geometry.usdc"]


def test_sigint_during_a_build_exits_130_and_keeps_outputs(reference, tmp_path):
    import shutil

    out = tmp_path / "build"
    shutil.copytree(reference, out)
    before = shared.products(out)
    args = shared.build_args(f"{REPO}/pipelines/sample.toml", out) + ["--force"]
    # The interrupt comes once the first stage has finished: a SIGINT during the process's start-up can land
    # in pxr's module loader, which reports the KeyboardInterrupt as a warning and carries on (seen under load
    # with the old fixed 4 s delay: the build then ran on).
    p = subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                         env={**shared.build_env(), "PYTHONUNBUFFERED": "1"})
    for line in p.stdout:
        if line.startswith("[1/"):
            break
    time.sleep(0.5)
    p.send_signal(signal.SIGINT)
    _, err = p.communicate(timeout=120)
    assert p.returncode == 130, err
    assert "Traceback" not in err and "interrupted" in err
    # every product is either the old one or a complete new one: here all stages are deterministic, so the bytes match
    assert shared.products(out) == before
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
