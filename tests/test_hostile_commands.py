"""Hostile inputs that used to escape as tracebacks (or to be accepted): each is one clear UsdFaceError now.

Parametrised over the readers and commands each class concerns: every JSON reader against deep nesting and
400-digit numbers, the recipe reader against deep TOML, ``compose`` against a layer given twice and a take
whose rate of time codes is zero, ``board`` against squares too small to print or too large to hold, a base
mesh whose features or lip pairs name vertices it does not have.
"""

from __future__ import annotations

import json
import re
import shutil

import numpy as np
import pytest

from usdface import cli
from usdface.errors import UsdFaceError
from usdface.files import resource_path
from usdface.io import capture, lights, markers

# a reader of each JSON kind, and a valid document of that kind to spoil
READERS = {
    "board": (capture.read_board, {"usdface": "board", "squares": [5, 4], "square_mm": 20, "marker_mm": 14}),
    "camera": (capture.read_camera, {"usdface": "camera", "image_size": [1280, 720], "focal_px": [1400, 1400],
                                     "principal_px": [640, 360]}),
    "lights": (lights.read_lights, {"usdface": "lights", "lights": []}),
    "hat": (capture.read_hat, {"usdface": "hat", "targets": []}),
    "clicks": (capture.read_clicks, {"usdface": "clicks", "frames": []}),
    "head_pose": (capture.read_head_pose, {"usdface": "head_pose"}),
    "marker map": (markers.read_marker_map, {"features": {}, "stabilise": []}),
}

SPOILED = {
    "100,000-deep arrays": lambda doc: "[" * 100_000 + "]" * 100_000,
    "100,000-deep objects": lambda doc: '{"a": ' * 100_000 + "1" + "}" * 100_000,
    "a 400-digit number": lambda doc: json.dumps({**doc, "x": 0}).replace('"x": 0', '"x": ' + "9" * 400),
    "a 400-digit number in every numeric field": lambda doc: json.dumps(doc).replace("20", "9" * 400)
    .replace("1400", "9" * 400).replace("1280", "7" * 400),
}


@pytest.mark.parametrize("kind", list(READERS))
@pytest.mark.parametrize("spoil", list(SPOILED))
def test_json_readers_refuse_deep_and_huge_documents_in_one_line(tmp_path, kind, spoil):
    read, doc = READERS[kind]
    path = tmp_path / "in.json"
    path.write_text(SPOILED[spoil](doc))
    try:
        read(path)
    except UsdFaceError as exc:
        assert "in.json" in str(exc) and "\n" not in str(exc) and len(str(exc)) < 400, str(exc)
    # a document that only grew an unknown huge field may be accepted; it must not raise anything else


def _main(capsys, *argv):
    capsys.readouterr()
    status = cli.main([str(a) for a in argv])
    err = [line for line in capsys.readouterr().err.splitlines() if line.startswith("usdface: error:")]
    return status, err


def test_a_deep_toml_recipe_is_one_line(tmp_path, capsys):
    recipe = tmp_path / "deep.toml"
    recipe.write_text("x = " + "[" * 100_000 + "]" * 100_000 + "\n")
    status, err = _main(capsys, "build", recipe, "-o", tmp_path / "b")
    assert status == 1 and len(err) == 1 and "nested too deeply" in err[0], err
    status, err = _main(capsys, "build", resource_path("pipelines", "sample.toml"), "-o", tmp_path / "c",
                        "--set", "fit.level=" + "[" * 100_000)
    assert status == 1 and len(err) == 1 and "Traceback" not in err[0], err


def _layers(tmp_path):
    from pxr import Sdf

    geo = tmp_path / "geometry.usda"
    shutil.copy(resource_path("base.usda"), geo)
    take = Sdf.Layer.CreateNew(str(tmp_path / "take.usda"))
    take.startTimeCode, take.endTimeCode, take.timeCodesPerSecond = 0, 10, 0
    take.Save()
    return geo, tmp_path / "take.usda"


@pytest.mark.parametrize("case", ["the same layer twice", "the same layer by two names", "a take at 0 codes a second"])
def test_compose_refuses_what_it_cannot_compose(tmp_path, capsys, case):
    geo, take = _layers(tmp_path)
    layers = {"the same layer twice": [geo, geo], "the same layer by two names": [geo, tmp_path / "." / geo.name],
              "a take at 0 codes a second": [take, geo]}[case]
    status, err = _main(capsys, "compose", *layers, "-o", tmp_path / "face.usda")
    assert status == 1 and len(err) == 1, err
    assert ("twice" if "twice" in case or "names" in case else "timeCodesPerSecond is 0") in err[0], err
    assert not (tmp_path / "face.usda").exists()


@pytest.mark.parametrize("square, marker, dpi, message", [
    (0.01, 0.007, 300, "between 0.1 and"),         # below any printable size
    (1e300, 7e299, 300, "between 0.1 and"),        # cv2 float overflow / a 4.6e18-byte image
    (1.0, 0.5, 300, "px wide at 300 dpi"),         # 5.9 px markers: too few for their 5 x 5 bits and border
    (20.0, 0.5, 300, "px wide at 300 dpi"),        # markers too small for their bits on large squares
    (1.0, 0.7, 300, None),                         # 8.3 px markers: printable
    (9000.0, 6300.0, 1200, "over the"),            # a board the size of a building at 1200 dpi
])
def test_board_refuses_boards_it_cannot_print(tmp_path, capsys, square, marker, dpi, message):
    desc = tmp_path / "b.json"
    desc.write_text(json.dumps({"usdface": "board", "squares": [13, 9], "square_mm": square, "marker_mm": marker}))
    status, err = _main(capsys, "board", "--board", desc, "--dpi", dpi, "-o", tmp_path / "board.png")
    if message is None:
        assert status == 0 and (tmp_path / "board.png").is_file(), err
        return
    assert status == 1 and len(err) == 1 and message in err[0], err
    assert not (tmp_path / "board.png").exists()


@pytest.mark.parametrize("attr, value, message", [
    ("usdface:featureIndices", 10_000, "names vertex 10000"),
    ("usdface:featureIndices", -1, "names vertex -1"),
    ("usdface:lipPairs", 10_000, "names a vertex"),
    ("usdface:lipPairs", -3, "names a vertex"),
])
def test_a_base_mesh_whose_structure_names_missing_vertices(tmp_path, capsys, attr, value, message):
    """A feature index or lip pair out of the mesh's range is the base mesh's error (a negative one used to
    wrap around, and the error blamed the landmarks)."""
    from pxr import Usd, Vt

    base = tmp_path / "base.usda"
    shutil.copy(resource_path("base.usda"), base)
    stage = Usd.Stage.Open(str(base))
    mesh = next(p for p in stage.Traverse() if p.HasAttribute(attr))
    a = mesh.GetAttribute(attr)
    arr = list(a.Get())
    if attr == "usdface:lipPairs":
        arr[0] = (value, arr[0][1])
        a.Set(Vt.Vec2iArray(arr))
    else:
        arr[0] = value
        a.Set(Vt.IntArray(arr))
    stage.Save()
    from usdface.usd import mesh as usdmesh
    from usdface.usd import stage as usdstage

    with pytest.raises(UsdFaceError, match=message):
        s = usdstage.open_stage(base)
        from pxr import UsdGeom

        usdmesh.read_loop_mesh(UsdGeom.Mesh(s.GetPrimAtPath(mesh.GetPath())), source=base)


def test_compose_refuses_layers_in_other_units_and_doubled_offsets(tmp_path, capsys):
    from pxr import Usd, UsdGeom

    geo, _ = _layers(tmp_path)
    metres = tmp_path / "metres.usda"
    s = Usd.Stage.CreateNew(str(metres))
    UsdGeom.SetStageMetersPerUnit(s, 1.0)
    s.GetRootLayer().Save()
    status, err = _main(capsys, "compose", metres, geo, "-o", tmp_path / "face.usda")
    assert status == 1 and len(err) == 1 and "metersPerUnit" in err[0] and "metres.usda" in err[0], err
    status, err = _main(capsys, "compose", geo, "--offsets", "geometry.usda=1,geometry.usda=2",
                        "-o", tmp_path / "face.usda")
    assert status == 1 and len(err) == 1 and "given twice" in err[0], err
    assert not (tmp_path / "face.usda").exists()


def test_switches_on_by_default_can_be_turned_off(tmp_path, capsys):
    import json as _json

    status, _ = _main(capsys, "hat", "--no-top", "--no-front-sides", "-o", tmp_path / "hat.json")
    assert status == 0
    names = {t["name"] for t in _json.loads((tmp_path / "hat.json").read_text())["targets"]}
    assert names and "top" not in names and not any("front_" in n or "front-" in n for n in names), names
    (tmp_path / "full").mkdir()  # its own folder: its PNGs would change the first hat's (refused)
    status, _ = _main(capsys, "hat", "-o", tmp_path / "full" / "hat2.json")
    assert status == 0 and len(_json.loads((tmp_path / "full" / "hat2.json").read_text())["targets"]) > len(names)


def test_an_unknown_stage_names_the_recipe_and_its_entry(tmp_path, capsys):
    recipe = tmp_path / "r.toml"
    recipe.write_text('[stages.x]\nstage = "nosuch"\n')
    status, err = _main(capsys, "build", recipe, "-o", tmp_path / "b")
    assert status == 1 and len(err) == 1 and "r.toml" in err[0] and "stages.x" in err[0] and "nosuch" in err[0], err


@pytest.mark.parametrize("focal", [1e300, 1e-3, 1e9])
def test_a_camera_with_no_lens_s_focal_length_is_refused(tmp_path, focal):
    path = tmp_path / "camera.json"
    path.write_text(json.dumps({"usdface": "camera", "image_size": [1280, 720], "focal_px": [focal, 1400],
                                "principal_px": [640, 360]}))
    with pytest.raises(UsdFaceError, match="no lens's"):
        capture.read_camera(path)


@pytest.mark.parametrize("quat", [(0.0, 0.0, 0.0, 0.0), (float("nan"), 0.0, 0.0, 1.0)])
def test_a_head_layer_whose_orientation_is_no_rotation_is_refused(tmp_path, quat):
    """A zero or NaN orientation quaternion in a head-motion layer (the albedo and motion stages read them)
    is the layer's error, not a scipy ValueError or a NaN pose."""
    from pxr import Gf, Usd

    from usdface.usd import capture as usdcapture
    from usdface.usd import stage as usdstage

    path = tmp_path / "head.usda"
    stage = usdstage.new_stage()
    usdcapture.write_head_motion(stage, np.arange(3.0), np.tile(np.eye(4), (3, 1, 1)),
                                 {"corners": np.full(3, 10), "rms_px": np.full(3, 0.2),
                                  "interpolated": np.zeros(3, bool)}, 30.0)
    usdstage.save_atomic(stage, path)
    s = Usd.Stage.Open(str(path))
    s.GetPrimAtPath("/Face").GetAttribute("xformOp:orient").Set(Gf.Quatd(quat[3], *quat[:3]), 1.0)
    s.Save()
    with pytest.raises(UsdFaceError, match="not a rigid motion"):
        usdcapture.read_head_motion(path)


EMPTY_MESH = """#usda 1.0
(
    defaultPrim = "Face"
    metersPerUnit = 0.001
    upAxis = "Y"
)
def Xform "Face" (kind = "component")
{
    def Mesh "Mesh"
    {
        point3f[] points = [POINTS]
        int[] faceVertexCounts = []
        int[] faceVertexIndices = []
        uniform token subdivisionScheme = "SCHEME"
    }
}
"""


@pytest.mark.parametrize("scheme, points, errors", [
    ("loop", "", 1),                                  # a control mesh with nothing: broken
    ("loop", "(0, 0, 0), (1, 0, 0), (0, 1, 0)", 1),   # a control mesh with points and no faces
    ("none", "(0, 0, 0), (1, 0, 0), (0, 1, 0)", 1),   # any defined mesh with points and no faces
    ("none", "", 0),                                  # an empty plain mesh: nothing to check
])
def test_check_refuses_empty_control_meshes(tmp_path, capsys, scheme, points, errors):
    path = tmp_path / "m.usda"
    path.write_text(EMPTY_MESH.replace("POINTS", points).replace("SCHEME", scheme))
    capsys.readouterr()
    status = cli.main(["check", str(path)])
    out = capsys.readouterr().out
    assert status == (1 if errors else 0) and f"{errors} errors" in out, out


@pytest.mark.parametrize("body", [
    'def Xform "Face" (kind = "component") {}',                                     # nothing to show
    EMPTY_MESH.split(")\n", 1)[1].replace("POINTS", "").replace("SCHEME", "none"),  # an empty mesh
])
def test_previews_errors_name_the_stage(tmp_path, capsys, body):
    path = tmp_path / "s.usda"
    path.write_text('#usda 1.0\n(\n    defaultPrim = "Face"\n    metersPerUnit = 0.001\n    upAxis = "Y"\n)\n' + body)
    status, err = _main(capsys, "preview", path, "-o", tmp_path / "p.png")
    assert status == 1 and len(err) == 1 and "s.usda" in err[0], err


@pytest.mark.parametrize("entry, message", [
    ({"position": [0, 0, 0], "intensity": 1e300}, "'intensity' 1e\\+300 is over"),
    ({"position": [1e30, 0, 0]}, "'position' is more than"),
])
def test_a_light_beyond_any_rig_is_the_lights_files_error(tmp_path, entry, message):
    path = tmp_path / "lights.json"
    path.write_text(json.dumps({"usdface": "lights", "lights": [{"name": "key", **entry}]}))
    with pytest.raises(UsdFaceError, match=message) as e:
        lights.read_lights(path)
    assert "lights.json" in str(e.value)


def test_calibrate_refuses_copies_of_one_photograph(tmp_path, capsys):
    """Five copies of one photograph are one view, not five: calibrate refuses them before detecting anything."""
    photos = []
    for k in range(5):
        photos.append(tmp_path / f"view_{k}.jpg")
        photos[-1].write_bytes(b"\xff\xd8 the same photograph")
    status, err = _main(capsys, "calibrate", *photos, "-o", tmp_path / "camera.json")
    assert status == 1 and len(err) == 1 and "view_1.jpg" in err[0] and "same bytes as" in err[0], err
    assert not (tmp_path / "camera.json").exists()


@pytest.mark.parametrize("suffix", [".c3d", ".trc"])
def test_a_wild_marker_position_is_a_gap_not_a_motion(tmp_path, suffix):
    """A marker 1e30 mm away in one frame (a capture glitch) is read as a gap in that frame, with a note;
    the head layer is never translated by 1e30 mm."""

    rng = np.random.default_rng(3)
    pos = rng.normal(0.0, 50.0, (6, 4, 3))
    pos[2, 1] = [1e30, 0.0, 0.0]
    path = tmp_path / f"take{suffix}"
    (markers.write_c3d if suffix == ".c3d" else markers.write_trc)(path, ["A", "B", "C", "D"], pos, 60.0)
    take = markers.read_markers(path)
    got = take.read_all()
    assert np.isnan(got[2, 1]).all() and np.isfinite(np.delete(got.reshape(-1, 3), 2 * 4 + 1, axis=0)).all()
    assert take.present.tolist() == [6, 5, 6, 6]
    assert any("from the origin read as gaps" in n for n in take.notes), take.notes
    assert all(np.isnan(p[2 - s, 1]).all() for s, p in take.chunks(2) if s <= 2 < s + len(p))


def test_edit_refuses_a_singular_export_transform(tmp_path, capsys):
    """An export whose face was scaled to zero in the DCC tool has no inverse transform: one line, not a
    LinAlgError."""
    from pxr import Usd, UsdGeom

    asset = tmp_path / "asset.usda"
    shutil.copy(resource_path("base.usda"), asset)
    export = tmp_path / "export.usda"
    shutil.copy(resource_path("base.usda"), export)
    stage = Usd.Stage.Open(str(export))
    UsdGeom.Xformable(stage.GetPrimAtPath("/Face")).AddScaleOp().Set((0.0, 0.0, 0.0))
    stage.Save()
    status, err = _main(capsys, "edit", export, "--asset", asset, "-o", tmp_path / "edit.usda")
    assert status == 1 and len(err) == 1 and "singular" in err[0] and "export.usda" in err[0], err
    assert not (tmp_path / "edit.usda").exists()


@pytest.mark.parametrize("key, value, message", [("metersPerUnit", 1.0, "metersPerUnit is 1, not 0.001"),
                                                 ("upAxis", "Z", "upAxis is Z, not Y")])
def test_eyes_refuses_a_geometry_layer_in_another_frame(tmp_path, capsys, key, value, message):
    from pxr import Usd, UsdGeom

    geo = tmp_path / "geometry.usda"
    shutil.copy(resource_path("base.usda"), geo)
    stage = Usd.Stage.Open(str(geo))
    (UsdGeom.SetStageMetersPerUnit if key == "metersPerUnit" else UsdGeom.SetStageUpAxis)(stage, value)
    stage.Save()
    status, err = _main(capsys, "eyes", geo, "-o", tmp_path / "eyes.usdc")
    assert status == 1 and len(err) == 1 and message in err[0] and "geometry.usda" in err[0], err


@pytest.mark.parametrize("spoil, message", [
    ("a text file called .exr", "is not an EXR image"),
    ("a texture that is a device", "is a device"),
    ("a NaN point", "does not pass usdface check"),
])
def test_package_refuses_an_asset_it_would_ship_broken(tmp_path, capsys, spoil, message):
    import os

    from pxr import Usd, UsdGeom

    from tests.test_no_overwrite import _asset

    d = tmp_path / "asset"
    root = _asset(d)
    if spoil == "a text file called .exr":
        (d / "tex.exr").write_text("not an image")
    elif spoil == "a texture that is a device":
        (d / "tex.exr").unlink()
        os.symlink("/dev/null", d / "tex.exr")
    else:
        stage = Usd.Stage.Open(str(d / "geo.usda"))
        mesh = UsdGeom.Mesh(stage.GetPrimAtPath("/Face/Skin/Mesh"))
        pts = list(mesh.GetPointsAttr().Get())
        pts[0] = (float("nan"), 0.0, 0.0)
        mesh.GetPointsAttr().Set(pts)
        stage.Save()
    status, err = _main(capsys, "package", root, "-o", tmp_path / "face.usdz")
    assert status == 1 and len(err) == 1 and message in err[0], err
    assert not (tmp_path / "face.usdz").exists()


@pytest.mark.parametrize("word, value, message", [(2, 7, "declares 7 points"), (8, 3, "declares 3 frames")])
def test_a_c3d_whose_header_contradicts_its_parameters(tmp_path, word, value, message):
    """The header's point count (word 2) or last frame (word 5) against POINT:USED and the data section."""

    path = tmp_path / "take.c3d"
    markers.write_c3d(path, ["A", "B", "C", "D"], np.random.default_rng(0).normal(0, 50, (6, 4, 3)), 60.0)
    raw = bytearray(path.read_bytes())
    raw[word:word + 2] = int(value).to_bytes(2, "little")
    path.write_bytes(bytes(raw))
    with pytest.raises(UsdFaceError, match=message) as e:
        markers.read_markers(path)
    assert "take.c3d" in str(e.value)


@pytest.mark.parametrize("command", ["build", "demo"])
@pytest.mark.parametrize("name, message", [("x" * 300, "name is too long (300 bytes in one part"),
                                           ("sub/" + "y" * 300 + "/z", "name is too long"),
                                           ("", "name is empty"), ("  ", "name is empty"),
                                           ("afile", "is a file"), (".usdface/x", "inside a .usdface/ folder"),
                                           ("//", "must not be the file system's root"),
                                           ("a\nb", "must be one line"),
                                           ("loop", "is a symbolic link to nothing (or a loop of links)"),
                                           ("dangling", "is a symbolic link to nothing"),
                                           ("afile/x", "cannot create the")])
def test_the_folders_build_and_demo_create_are_checked_first(tmp_path, capsys, monkeypatch, command, name, message):
    """A build folder whose name the file system cannot hold, an empty name, a file: one line, nothing made."""
    import os

    monkeypatch.chdir(tmp_path)
    (tmp_path / "afile").write_text("mine")
    os.symlink("loop", tmp_path / "loop")
    os.symlink(tmp_path / "nowhere" / "x", tmp_path / "dangling")
    argv = ["build", "sample", "-o", name] if command == "build" else ["demo", "-o", name]
    status, err = _main(capsys, *argv)
    assert status == 1 and len(err) == 1 and message in err[0], err
    if command == "demo":  # the demo's messages call its folder the demo folder
        assert "build folder" not in err[0], err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["afile", "dangling", "loop"]
    assert (tmp_path / "afile").read_text() == "mine"


@pytest.mark.parametrize("failure", ["a stage's error", "an interrupt"])
def test_a_build_that_commits_nothing_leaves_no_folder(tmp_path, capsys, monkeypatch, failure):
    """A build stopped before its first stage committed (a stage's error, Ctrl-C in the first seconds)
    leaves no build folder behind, neither the one named nor the parents it made; one that committed a
    stage keeps it."""
    from usdface import pipeline

    bad = tmp_path / "camera.json"
    bad.write_text("{ not json")
    recipe = tmp_path / "r.toml"
    recipe.write_text('[stages.material]\noutput = "m/material.usda"\n\n'
                      '[stages.camera]\noutput = "c/camera.usda"\ninputs = { camera = "camera.json" }\n')
    if failure == "an interrupt":
        import importlib

        builder = importlib.import_module("usdface.pipeline.build")  # the module (pipeline.build is the function)
        real = builder.run_stage

        def interrupted(stage, *a, **k):
            if getattr(stage, "name", stage) == "camera":
                raise KeyboardInterrupt
            return real(stage, *a, **k)
        monkeypatch.setattr(builder, "run_stage", interrupted)
    out = tmp_path / "new" / "build"
    with pytest.raises((UsdFaceError, KeyboardInterrupt)):
        pipeline.build(recipe, out, ["material.output=m/material.usda"], only=["camera"], log=lambda m: None)
    assert not (tmp_path / "new").exists()
    bad.write_text('{"usdface": "camera"}')  # JSON (the build's checks pass it), but no camera: its stage fails
    with pytest.raises((UsdFaceError, KeyboardInterrupt)):
        pipeline.build(recipe, out, log=lambda m: None)  # material commits first, then camera fails
    assert (out / "m" / "material.usda").is_file() and not (out / "c").exists()
    assert not [p for p in out.rglob("*") if ".tmp" in p.name]


FAR_COMMANDS = {
    "basemesh": ["basemesh", "-o", "{t}/o.usda", "--base", "{far}"],
    "subdivide": ["subdivide", "{far}", "-o", "{t}/o.usda", "--level", "1"],
    "shot": ["shot", "{far}", "-o", "{t}/o.usda"],
    "preview": ["preview", "{far}", "-o", "{t}/o.png", "--size", "16", "16"],
    "render": ["render", "{far}", "-o", "{t}/o.exr", "--spp", "1", "--resolution", "16", "16"],
    "edit": ["edit", "{far}", "--asset", "{base}", "-o", "{t}/o.usda"],
    "check": ["check", "{far}"],
}


#: (scale of every point, the layer's metersPerUnit, what the one line says; check's status): a 1e30 face
#: (finite in float32), metres read as millimetres (a 0.2 mm face), a millimetre face in a metre layer (200 m)
SPOILS = {"times 1e30": (1e30, 0.001, "from its origin", 1),
          "metres as millimetres": (1e-3, 0.001, r"spans 0\.2\d* mm", 0),
          "millimetres in a metre layer": (1.0, 1.0, r"metersPerUnit is 1|spans 2\.0\d*e\+05 mm", 1)}


#: edit compares the export with the asset in the asset's frame: an export of another size is a unit mismatch
EDIT_MESSAGES = {"metres as millimetres": r"is 0\.001 times the size of /Face/",
                 "millimetres in a metre layer": r"is 1e\+03 times the size of /Face/"}


@pytest.mark.parametrize("command, spoil", [(c, s) for c in FAR_COMMANDS for s in SPOILS])
def test_a_face_in_the_wrong_units_is_refused(tmp_path, capsys, command, spoil):
    """The base mesh scaled out of any face's size (a kilometre from its origin is the limit of any mesh; a
    face mesh spans 1 mm to 10 m): every command that reads it refuses it, naming the file, instead of
    writing a layer or a picture of it; check says so (an error for overflowed points, a warning else)."""
    from pxr import Usd, UsdGeom, Vt

    scale, mpu, message, check_status = SPOILS[spoil]
    far = tmp_path / "far.usda"
    shutil.copy(resource_path("base.usda"), far)
    stage = Usd.Stage.Open(str(far))
    for prim in stage.Traverse():
        if prim.IsA(UsdGeom.Mesh):
            attr = UsdGeom.Mesh(prim).GetPointsAttr()
            attr.Set(Vt.Vec3fArray.FromNumpy((np.asarray(attr.Get(), np.float64) * scale).astype(np.float32)))
    UsdGeom.SetStageMetersPerUnit(stage, mpu)
    stage.Save()
    argv = [a.format(t=tmp_path, far=far, base=resource_path("base.usda")) for a in FAR_COMMANDS[command]]
    capsys.readouterr()
    status = cli.main(argv)
    out = capsys.readouterr()
    if command == "check":  # check reports it among the file's problems
        assert status == check_status and re.search(message, out.out + out.err), out
        return
    err = [line for line in out.err.splitlines() if line.startswith("usdface: error:")]
    message = EDIT_MESSAGES.get(spoil, message) if command == "edit" else message
    assert status == 1 and len(err) == 1 and re.search(message, err[0]) and "far.usda" in err[0], out.err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["far.usda"]


@pytest.mark.parametrize("argv, message", [
    (["fit", "s.ply", "--landmarks", "l.json", "-o", "{t}/g.usda", "--level", "1", "--proxy-level", "5"],
     "--proxy-level 5 is not below --level 1"),
    (["fit", "s.ply", "--landmarks", "l.json", "-o", "{t}/g.usda", "--level", "3", "--proxy-level", "3"],
     "--proxy-level 3 is not below --level 3"),
    (["albedo", "p.jpg", "--face", "e.usdc", "--pose", "h.usda", "--camera", "c.json", "--lights", "l.json",
      "-o", "{t}/a.usda", "--light-rays", "6"],
     "--light-rays 6 is not a multiple of 4 (the 2 x 2 texel interleave shares them in quarters; use 4 or 8)"),
    (["capture-sample", "-o", "{t}/s/session.json", "--frame-count", "2", "--clicks", "3"],
     "--clicks 3 is more than the video's --frame-count 2"),
    (["albedo-sample", "{base}", "-o", "{t}/s/truth.json", "--photos", "1", "--clicks", "2"],
     "--clicks 2 is more than --photos 1"),
])
def test_contradictory_options_are_refused_not_quietly_changed(tmp_path, capsys, argv, message):
    """Options that contradict each other (a proxy finer than the render mesh, more clicked frames than
    frames) or that the method cannot honour (shadow points not in quarters) are one line before any work,
    not a quiet change of what was asked."""
    (tmp_path / "s").mkdir()
    status, err = _main(capsys, *[a.format(t=tmp_path, base=resource_path("base.usda")) for a in argv])
    assert status == 1 and len(err) == 1 and message in err[0], err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["s"] and not any((tmp_path / "s").iterdir())


@pytest.mark.parametrize("argv, message", [
    (["fit"], "usdface: error: fit: the following arguments are required: SCAN"),
    (["nosuch"], "usdface: error: argument COMMAND: invalid choice: 'nosuch'"),
    (["render", "s.usda", "-o", "f.exr", "--spp", "many"], "usdface: error: --spp must be an integer"),
    (["shot", "s.usda", "-o", "s.usda", "--bogus"], "usdface: error: shot: unrecognized arguments: --bogus"),
])
def test_usage_errors_are_one_line_like_every_error(capsys, argv, message):
    """argparse's own errors (a missing argument, an unknown command or option) are one ``usdface: error:``
    line naming the command and its --help, exit status 2; a wrong value is the stage's error, status 1."""
    capsys.readouterr()
    try:
        status = cli.main(argv)
    except SystemExit as exc:
        status = exc.code
    err = [line for line in capsys.readouterr().err.splitlines() if line.strip()]
    assert len(err) == 1 and err[0].startswith(message), err
    assert status == (1 if "must be" in message else 2)


@pytest.mark.parametrize("argv, message", [
    (["shot", "{t}/missing.usda", "-o", "{t}/s.usda", "--time", "-1e9"], "missing.usda: no such file"),
    (["shot", "{t}/missing.usda", "-o", "{t}/s.usda", "--time", "-.5"], "missing.usda: no such file"),
    (["shot", "{t}/missing.usda", "-o", "{t}/s.usda", "--time", ""], "--time: the value is empty"),
    (["motion", "{t}/missing.c3d", "--face", "{t}/f.usda", "--map", "{t}/m.json", "-o", "{t}/m.usdc", "--frames",
      "-5:3"], "missing.c3d: no such file"),
    (["albedo", "{t}/p.jpg", "--face", "e.usdc", "--pose", "h.usda", "--camera", "c.json", "--lights", "l.json",
      "-o", "{t}/a.usda", "--bracket-times", "-1,1"], "--bracket-times '-1,1': times must be positive seconds"),
    (["compose", "{t}/missing.usda", "-o", "{t}/c.usda", "--name", " "], "--name: the value is empty"),
    (["compose", "{t}/missing.usda", "-o", "{t}/c.usda", "--version", ""], "--version: the value is empty"),
    (["albedo", "p.jpg", "--face", "e.usdc", "--pose", "h.usda", "--camera", "c.json", "--lights", "l.json",
      "-o", "{t}/a.usda", "--bracket-times", ""], "--bracket-times: the value is empty"),
    (["eyes", "{t}/g.usda", "-o", "{t}/e.usdc", "--iris", "pink"],
     "--iris must be one of brown, hazel, green, blue, grey (or leave it out: the default), got 'pink'"),
    (["albedo-sample", "{t}/g.usda", "-o", "{t}/t.json", "--texture-size", "100"],
     "--texture-size 100 is not a power of two (use 64 or 128)"),
    (["build", "sample", "-o", "{t}/b", "--set", "basemesh.x=1"],
     "unknown parameter 'x' (this stage has no parameters)"),
    (["build", "sample", "-o", "{t}/b", "--set", "basemesh.output="], "output is empty: give a file name inside"),
    (["build", "sample", "-o", "{t}/b", "--set", "material.output=m.txt"], "output 'm.txt' must end in one of"),
    # the markers once: positionally, or with the unlisted --markers the command had before they were positional
    (["motion", "{t}/a.c3d", "--markers", "{t}/a.c3d", "--face", "{t}/f.usda", "--map", "{t}/m.json", "-o",
      "{t}/m.usdc"], "motion: give the markers once (positionally or with --markers)"),
    (["motion", "--markers", "{t}/missing.c3d", "--face", "{t}/f.usda", "--map", "{t}/m.json", "-o", "{t}/m.usdc"],
     "missing.c3d: no such file"),
    (["albedo", "p.jpg", "--face", "e.usdc", "--poses", "h.usda", "--camera", "c.json", "--lights", "l.json",
      "-o", "{t}/a.usda", "--c", ""], "--c: the value is empty"),
])
def test_values_typed_on_the_command_line(tmp_path, capsys, argv, message):
    """Negative numbers in any notation are values (``--time -1e9`` reached the stage's own check); an empty
    value is refused (no option means the default); messages list only real choices and name the stage's
    parameters, the option as typed; a build's wrong output names its entry before any stage runs."""
    status, err = _main(capsys, *[a.format(t=tmp_path) for a in argv])
    assert status == 1 and len(err) == 1 and message in err[0], err
    assert not list(tmp_path.iterdir())


@pytest.mark.parametrize("swallowed", [False, True])
def test_an_interrupt_while_the_command_starts_is_one_line(capsys, monkeypatch, swallowed):
    """Ctrl-C in the first second, while the stages' modules load, exits 130 with the one line, no traceback;
    also when the library loading a module catches the KeyboardInterrupt and goes on (USD's module loader
    does: 'Error loading lib gf's module'), since the handler remembers the signal."""
    import os
    import signal

    real = cli.build_parser

    def interrupted():
        parser = real()
        if swallowed:
            try:
                os.kill(os.getpid(), signal.SIGINT)
            except KeyboardInterrupt:
                pass  # what USD's loader does with it
        else:
            raise KeyboardInterrupt
        return parser
    monkeypatch.setattr(cli, "build_parser", interrupted)
    old = signal.getsignal(signal.SIGINT)
    try:
        capsys.readouterr()
        status = cli.main(["material", "-o", "/nonexistent/x.usda"])
    finally:
        signal.signal(signal.SIGINT, old)
    err = [line for line in capsys.readouterr().err.splitlines() if line.strip()]
    assert status == 130 and err == ["usdface: interrupted; the outputs are as they were"], err


def test_eyes_outside_the_face_are_refused(tmp_path, capsys):
    """A rest asset whose eye meshes are in other units than its skin (points x 1000) or placed away from
    it: albedo-sample (which renders them) and read_rest_skin (the albedo stage's occluders) refuse it,
    naming the file and the eye, instead of photographing a face behind a 24 m eyeball; check reports it."""
    from pxr import Usd, UsdGeom, Vt

    import shared
    from usdface.usd.mesh import read_rest_skin

    face = shared.rest_face(0, level=2, texture_size=64)["eyes"]  # shared with the albedo modules
    big = tmp_path / f"big{face.suffix}"
    shutil.copy(face, big)  # a copy: the shared layer stays as it is, in this process's layer registry too
    stage = Usd.Stage.Open(str(big))
    for prim in stage.Traverse():
        if prim.IsA(UsdGeom.Mesh) and str(prim.GetPath()).startswith("/Face/Eyes/"):
            attr = UsdGeom.Mesh(prim).GetPointsAttr()
            attr.Set(Vt.Vec3fArray.FromNumpy((np.asarray(attr.Get(), np.float64) * 1000).astype(np.float32)))
    stage.GetRootLayer().Save()
    with pytest.raises(UsdFaceError, match=r"/Face/Eyes/\w+/\w+ reaches .* outside the skin's bounding box"):
        read_rest_skin(big)
    (tmp_path / "s").mkdir()
    status, err = _main(capsys, "albedo-sample", big, "-o", tmp_path / "s" / "truth.json", "--photos", "1",
                        "--width", "64", "--height", "64", "--texture-size", "16", "--bracket", "0",
                        "--board-photos", "0")
    assert status == 1 and len(err) == 1 and "big.usda" in err[0] and "outside the skin's bounding box" in err[0], err
    assert list((tmp_path / "s").iterdir()) == []
    read_rest_skin(face)  # the asset as the eyes stage wrote it reads
    # check reports each such eye mesh as an error; the stage's own asset has none
    from usdface.usd import validate

    found = [p for p in validate.check_file(big) if "outside the skin's bounding box" in p.message]
    assert found and all(p.severity == validate.ERROR and p.where.startswith("/Face/Eyes/") for p in found), found
    assert not [p for p in validate.check_file(face) if "outside the skin's bounding box" in p.message]


@pytest.mark.parametrize("argv, blocked", [
    (["albedo-sample", "{base}", "-o", "{t}/o/truth.json", "--photos", "1"], "lights.json"),
    (["capture-sample", "-o", "{t}/o/truth.json", "--frame-count", "1"], "hat.json"),
])
def test_a_companion_that_cannot_be_written_leaves_no_folder(tmp_path, capsys, argv, blocked):
    """A companion whose name is taken by a folder fails the run before any work, and the folders made for
    the companions before it (``photos/``, ``board/``) go with it."""
    (tmp_path / "o" / blocked).mkdir(parents=True)
    status, err = _main(capsys, *[a.format(t=tmp_path, base=resource_path("base.usda")) for a in argv])
    assert status == 1 and len(err) == 1 and blocked in err[0] and "is a folder" in err[0], err
    assert [p.name for p in (tmp_path / "o").iterdir()] == [blocked]


@pytest.mark.parametrize("argv, name", [
    (["albedo-sample", "{base}", "-o", "{t}/o/clicks.json", "--photos", "1"], "clicks"),
    (["capture-sample", "-o", "{t}/o/hat.json", "--frame-count", "1"], "hat"),
])
def test_an_output_named_as_its_own_companion_is_refused(tmp_path, capsys, argv, name):
    """``-o`` naming the file a companion of the same run is written to (``albedo-sample -o clicks.json``
    would write the truth and the clicks into one file, the clicks lost): one line, nothing written."""
    (tmp_path / "o").mkdir()
    status, err = _main(capsys, *[a.format(t=tmp_path, base=resource_path("base.usda")) for a in argv])
    assert status == 1 and len(err) == 1 and f"the output and its {name} would be the same file" in err[0], err
    assert list((tmp_path / "o").iterdir()) == []


def test_an_interrupt_swallowed_mid_stage_commits_nothing_and_stops_the_build(tmp_path, capsys, monkeypatch):
    """USD's module loader catches a KeyboardInterrupt raised while it imports a module (pxr.UsdUtils, imported
    mid-stage) and goes on: the handler's record of it (errors.PENDING_INTERRUPTS) makes the runner commit
    nothing and the build stop before its next step, exit 130, instead of running the whole build."""
    import dataclasses

    from usdface import errors
    from usdface.material import stage as material_stage

    real = material_stage.STAGE.run

    def swallowed(inputs, output, params):
        errors.PENDING_INTERRUPTS.append(2)  # as cli.main's handler records it before raising
        return real(inputs, output, params)  # ... and the raise was caught inside pxr: the stage goes on
    monkeypatch.setattr(material_stage, "STAGE", dataclasses.replace(material_stage.STAGE, run=swallowed))
    recipe = tmp_path / "r.toml"
    recipe.write_text('[stages.material]\noutput = "material.usda"\n\n[stages.basemesh]\noutput = "base.usda"\n')
    capsys.readouterr()
    status = cli.main(["build", str(recipe), "-o", str(tmp_path / "b")])
    err = capsys.readouterr().err
    assert status == 130 and "interrupted" in err, err
    assert not (tmp_path / "b" / "material.usda").exists() and not (tmp_path / "b" / "base.usda").exists()
    assert errors.PENDING_INTERRUPTS == []  # main leaves none for an in-process caller's next run


@pytest.mark.parametrize("argv", [["hat", "-o", ""], ["material", "-o", " "], ["subdivide", "x.usda", "-o", ""],
                                  ["package", "x.usda", "-o", ""]])
def test_an_empty_output_is_named_as_such(capsys, argv):
    """``-o ""`` (an unset shell variable) says the value is empty, not that ``.`` is a folder (build's and
    demo's folder names: test_the_folders_build_and_demo_create_are_checked_first)."""
    status, err = _main(capsys, *argv)
    assert status == 1 and err == [f"usdface: error: {argv[0]}: -o: the value is empty (name the output)"], err


@pytest.mark.parametrize("damage", ["[1]", '"a string"', "[" * 100_000 + "]" * 100_000, "{not json"])
def test_a_damaged_state_file_counts_as_no_record(tmp_path, capsys, damage):
    """A build's state file that is not a JSON object (a list, a string, 100,000-deep nesting, garbage): the
    stage it records runs again and writes a new one; before, every later build of the folder (dry runs and
    --force too) and every stage run by hand there ended in a traceback."""
    out = tmp_path / "b"
    assert _main(capsys, "build", resource_path("pipelines", "sample.toml"), "-o", out, "--only", "material")[0] == 0
    states = sorted((out / ".usdface" / "state").glob("material.usda-*.json"))
    assert len(states) == 1
    states[0].write_text(damage)
    status, err = _main(capsys, "build", resource_path("pipelines", "sample.toml"), "-o", out, "--only", "material",
                        "--dry-run")
    assert status == 0 and not err
    status, err = _main(capsys, "build", resource_path("pipelines", "sample.toml"), "-o", out, "--only", "material")
    assert status == 0 and not err
    assert json.loads(states[0].read_text())["key"]  # a state again
    assert _main(capsys, "material", "-o", out / "other.usda")[0] == 0  # a stage by hand in the folder


def _spoil_mouth(src, dst, path, name, value):
    from pxr import Sdf, Usd

    layer = Sdf.Layer.CreateAnonymous("spoiled.usda")
    layer.TransferContent(Sdf.Layer.FindOrOpen(str(src)))
    stage = Usd.Stage.Open(layer)  # held: a prim of a stage already released is expired
    stage.GetPrimAtPath(path).GetAttribute(name).Set(value)
    layer.Export(str(dst))


NAN = float("nan")
MOUTH_SPOILS = {  # (prim, attribute, value, what check says)
    "NaN condyles": ("/Face/Mouth/Jaw", "usdface:jaw:condyles", [(NAN, NAN, NAN), (-50.0, -18.0, -75.0)],
                     "not finite numbers"),
    "a NaN glide": ("/Face/Mouth/Jaw", "usdface:jaw:glide", (NAN, NAN, NAN), "not finite numbers"),
    "no glide": ("/Face/Mouth/Jaw", "usdface:jaw:glide", (0.0, 0.0, 0.0), "glide runs along their axis"),
    "a NaN frame": ("/Face/Mouth", "usdface:mouth:frame", None, "not finite numbers"),
    "a NaN scale": ("/Face/Mouth", "usdface:mouth:scale", NAN, "or scale"),
    "a zero rotation": ("/Face/Mouth/Jaw", "xformOp:orient:jaw", (0.0, 0.0, 0.0, 0.0), "not a unit quaternion"),
    "a NaN rotation": ("/Face/Mouth/Jaw", "xformOp:orient:jaw", (NAN, NAN, NAN, NAN), "not a unit quaternion"),
    "an infinite pivot": ("/Face/Mouth/Jaw", "xformOp:translate:pivot", (np.inf, 0.0, 0.0), "is not finite"),
}


@pytest.mark.parametrize("spoil", list(MOUTH_SPOILS))
def test_a_mouth_whose_jaw_is_no_jaw_is_refused(tmp_path, capsys, spoil):
    """A mouth layer whose jaw cannot turn (NaN or coincident condyles, no glide, a NaN frame or scale, a rotation
    that is none, an infinite pivot): ``check`` reports it, and ``motion`` over it is one line (NaN condyles
    were an IndexError deep in the jaw's contact; the rotations composed silently into a NaN jaw)."""
    import shared
    from pxr import Gf

    demo = shared.demo()
    path, name, value, message = MOUTH_SPOILS[spoil]
    if value is None:
        value = Gf.Matrix4d(*([NAN] * 16))
    elif name.startswith("xformOp:orient"):
        value = Gf.Quatd(*value)
    elif name == "usdface:jaw:condyles":
        value = [Gf.Vec3d(*v) for v in value]
    elif isinstance(value, tuple):
        value = Gf.Vec3d(*value)
    spoiled = tmp_path / "mouth.usdc"
    _spoil_mouth(demo["mouth"], spoiled, path, name, value)
    capsys.readouterr()
    status = cli.main(["check", str(spoiled)])
    found = capsys.readouterr()
    assert status != 0 and message in found.out + found.err, found
    if name.startswith("xformOp:"):  # the motion stage writes the jaw's ops itself, over the rest's
        return
    status, err = _main(capsys, "motion", demo["mocap"], "--face", spoiled, demo["eyes"], "--map", demo["mocap.map"],
                        "-o", tmp_path / "motion.usdc")
    assert status == 1 and len(err) == 1 and message in err[0], err
    assert not (tmp_path / "motion.usdc").exists()


@pytest.mark.parametrize("command", ["mouth", "motion"])
@pytest.mark.parametrize("key, value, message", [("metersPerUnit", 1.0, "metersPerUnit is 1, not 0.001"),
                                                 ("metersPerUnit", 0.01, "metersPerUnit is 0.01, not 0.001"),
                                                 ("upAxis", "Z", "upAxis is Z, not Y")])
def test_a_rest_face_in_another_frame_is_refused(tmp_path, capsys, command, key, value, message):
    """The rest face's readers (the mouth stage, the motion stage) refuse a face that says it is in metres,
    centimetres or Z up, naming the file (the mouth called a face in metres 0.0 mm wide, without the file)."""
    import shared
    from pxr import Sdf, Usd, UsdGeom

    demo = shared.demo()
    face = tmp_path / "eyes.usdc"
    layer = Sdf.Layer.CreateAnonymous("face.usda")
    layer.TransferContent(Sdf.Layer.FindOrOpen(str(demo["eyes"])))
    stage = Usd.Stage.Open(layer)
    (UsdGeom.SetStageMetersPerUnit if key == "metersPerUnit" else UsdGeom.SetStageUpAxis)(stage, value)
    layer.Export(str(face))
    argv = (["mouth", face, "-o", tmp_path / "mouth.usdc"] if command == "mouth" else
            ["motion", "--eyes", face, "--gaze", demo["gaze"], "-o", tmp_path / "motion.usdc"])
    status, err = _main(capsys, *argv)
    assert status == 1 and len(err) == 1 and message in err[0] and "eyes.usdc" in err[0], err
    assert not list(tmp_path.glob(f"{command}*"))


@pytest.mark.parametrize("command", ["subdivide", "package"])
def test_a_killed_runs_temporaries_are_removed_by_the_next_run(tmp_path, capsys, command):
    """SIGKILL leaves a hand-written command's temporary (``.NAME.usdface~PID-RANDOM.SUFFIX``, tens of MB for a
    subdivision or a package) beside its output; the next run of the command removes those of dead processes,
    as the stages' runner does, and keeps a live process's."""
    import os
    import subprocess

    from usdface.files import TEMP_MARK

    dead = subprocess.Popen(["true"])
    dead.wait()
    out = tmp_path / ("o.usda" if command == "subdivide" else "o.usdz")
    left = tmp_path / f".o{TEMP_MARK}{dead.pid}-deadbeef{out.suffix}"
    usd_tmp = tmp_path / f".o{TEMP_MARK}{dead.pid}-deadbeef.Ld8pTZ"  # USD's own temporary of that one
    live = tmp_path / f".o{TEMP_MARK}{os.getppid()}-cafef00d{out.suffix}"
    for f in (left, usd_tmp, live):
        f.write_bytes(b"half a file")
    src = resource_path("base.usda")
    argv = ["subdivide", src, "-o", out, "--level", "1"] if command == "subdivide" else ["package", src, "-o", out]
    status, err = _main(capsys, *argv)
    assert status == 0 and not err and out.is_file()
    assert not left.exists() and not usd_tmp.exists() and live.exists()


@pytest.mark.parametrize("command", ["compose", "shot", "subdivide", "package", "basemesh"])
@pytest.mark.parametrize("kind", ["a symbolic link loop", "a FIFO"])
def test_an_output_that_is_no_file_is_refused(tmp_path, capsys, command, kind):
    """``-o`` naming a symbolic link that loops (was a RuntimeError traceback) or a FIFO (was replaced by a file
    without a word): one line, and the name is left as it was."""
    import os

    suffix = ".usdz" if command == "package" else ".usda"
    out = tmp_path / f"o{suffix}"
    if kind == "a FIFO":
        os.mkfifo(out)
    else:
        os.symlink(tmp_path / f"p{suffix}", out)
        os.symlink(out, tmp_path / f"p{suffix}")
    base = resource_path("base.usda")
    argv = {"compose": ["compose", base], "shot": ["shot", base], "subdivide": ["subdivide", base, "--level", "1"],
            "package": ["package", base], "basemesh": ["basemesh"]}[command]
    status, err = _main(capsys, *argv, "-o", out)
    message = "link that loops" if kind != "a FIFO" else "is a FIFO"
    assert status == 1 and len(err) == 1 and message in err[0], err
    assert (os.path.islink(out) if kind != "a FIFO" else out.is_fifo())


def test_a_shot_is_a_layer_not_a_package(tmp_path, capsys):
    """``shot -o shot.usdz`` (its help offered .usdz; USD cannot write a package as a layer: a Tf traceback) is
    refused as a suffix; ``package`` makes the .usdz."""
    status, err = _main(capsys, "shot", resource_path("base.usda"), "-o", tmp_path / "shot.usdz")
    assert status in (1, 2) and len(err) == 1 and ".usda/.usdc/.usd" in err[0], err
    assert not list(tmp_path.iterdir())


@pytest.mark.parametrize("output, message", [("a/" * 600 + "x.usda", "output is too long (1206 bytes"),
                                             ("b" * 300 + ".usda", "a name of 305")])
def test_a_recipe_output_too_long_for_the_file_system_is_refused_before_anything_runs(tmp_path, capsys, output,
                                                                                      message):
    """A recipe's output too long for the file system (a path of 600 folders: an OSError traceback after the
    earlier stages had run; a 305-byte name: refused only then) is the recipe's error, before any stage runs."""
    out = tmp_path / "b"
    status, err = _main(capsys, "build", resource_path("pipelines", "sample.toml"), "-o", out, "--only", "material",
                        "--set", f"material.output={output}")
    assert status == 1 and len(err) == 1 and message in err[0] and "stages.material" in err[0], err
    assert not out.exists()


def test_an_interrupt_inside_a_librarys_callback_is_an_interrupt(tmp_path, capsys, monkeypatch):
    """SIGINT while Mitsuba renders lands in usdface's BSDF callback; Dr.Jit re-raises it as its own RuntimeError
    ("error while performing a custom differentiable operation", the KeyboardInterrupt its cause): the command
    says it was interrupted and exits 130 (was a traceback and 1). Any other error still escapes."""
    from usdface.render import stage as render_stage

    def render_op(*args, **kwargs):
        try:
            raise KeyboardInterrupt
        except KeyboardInterrupt as exc:
            raise RuntimeError("drjit.custom(<mitsuba.python.util._RenderOp>): error while performing a custom "
                               "differentiable operation. (see above).") from exc

    monkeypatch.setattr(render_stage, "render_frame", render_op)
    shot = tmp_path / "shot.usda"
    assert cli.main(["shot", str(resource_path("base.usda")), "-o", str(shot)]) == 0
    capsys.readouterr()
    assert cli.main(["render", str(shot), "-o", str(tmp_path / "f.exr"), "--spp", "1", "--resolution", "8", "8"]) == 130
    assert "interrupted" in capsys.readouterr().err and not (tmp_path / "f.exr").exists()

    def plain_error(*args, **kwargs):
        raise RuntimeError("a bug")

    monkeypatch.setattr(render_stage, "render_frame", plain_error)
    with pytest.raises(RuntimeError, match="a bug"):
        cli.main(["render", str(shot), "-o", str(tmp_path / "f.exr"), "--spp", "1", "--resolution", "8", "8"])


@pytest.mark.parametrize("link, output", [("outside", "link/base.usda"), ("state", "st/state/x.usda")])
def test_a_recipe_output_through_a_link_out_of_the_build_is_refused(tmp_path, capsys, link, output):
    """A folder link inside the build folder that leads out of it, or into its .usdface/ state: an output
    through it is refused before anything runs (the build wrote there with exit 0)."""
    import os

    out = tmp_path / "b"
    assert _main(capsys, "build", resource_path("pipelines", "sample.toml"), "-o", out, "--only", "basemesh")[0] == 0
    away = tmp_path / "away"
    away.mkdir()
    os.symlink(away if link == "outside" else out / ".usdface", out / output.split("/")[0])
    status, err = _main(capsys, "build", resource_path("pipelines", "sample.toml"), "-o", out, "--only", "basemesh",
                        "--set", f"basemesh.output={output}")
    assert status == 1 and len(err) == 1 and "leads through a symbolic link" in err[0], err
    assert not list(away.iterdir()) and not (out / ".usdface" / "state" / "x.usda").exists()


@pytest.mark.parametrize("key, message", [("bogus = 1", "unknown key 'bogus'"),
                                          ("description = 5", "description must be a string")])
def test_a_recipe_table_with_unknown_or_wrong_keys_is_refused(tmp_path, capsys, key, message):
    recipe = tmp_path / "r.toml"
    recipe.write_text(f'[recipe]\n{key}\n\n[stages.basemesh]\noutput = "base.usda"\n')
    status, err = _main(capsys, "build", recipe, "-o", tmp_path / "b")
    assert status == 1 and len(err) == 1 and message in err[0] and "r.toml" in err[0], err


PREFLIGHT = {  # (the recipe's stages, the file to make and its content, what the error says)
    "an empty scan": ('[stages.fit]\noutput = "g.usdc"\ninputs = { scan = "scan.ply", landmarks = "l.json" }\n',
                      {"scan.ply": "", "l.json": "{}"}, "scan: "),
    "a scan that is no PLY": ('[stages.fit]\noutput = "g.usdc"\ninputs = { scan = "scan.ply", landmarks = "l.json" }\n',
                              {"scan.ply": "garbage\n", "l.json": "{}"}, "not a PLY file"),
    "landmarks that are no JSON": ('[stages.fit]\noutput = "g.usdc"\ninputs = { scan = "scan.ply", '
                                   'landmarks = "l.json" }\n', {"scan.ply": "ply\n", "l.json": "{ no"},
                                   "not valid JSON"),
    "a layer whose sublayer is missing": ('[stages.eyes]\noutput = "e.usdc"\ninputs = { geometry = "g.usda" }\n',
                                          {"g.usda": '#usda 1.0\n(\n    subLayers = [@./nothere.usda@]\n)\n'},
                                          "nothere.usda, which does not exist"),
    "a picture given as a layer": ('[stages.shot]\noutput = "s.usda"\ninputs = { asset = "@render" }\n'
                                   '[stages.render]\noutput = "f.exr"\ninputs = { shot = "x.usda" }\n',
                                   {"x.usda": "#usda 1.0\n"}, "@render is f.exr"),
}


@pytest.mark.parametrize("case", list(PREFLIGHT))
def test_a_recipe_input_a_stage_would_refuse_is_refused_before_anything_runs(tmp_path, capsys, case):
    """What a stage would find only when it runs, after the stages before it (an empty or garbled scan, landmarks
    that are no JSON, an input layer composing a layer that exists nowhere, a product of the wrong kind given by
    reference), the build finds before its first stage: one line, no folder made, a dry run says the same."""
    stages, made, message = PREFLIGHT[case]
    recipe = tmp_path / "r.toml"
    recipe.write_text('[stages.basemesh]\noutput = "base.usda"\n' + stages)
    for name, text in made.items():
        (tmp_path / name).write_text(text)
    for extra in (["--dry-run"], []):
        status, err = _main(capsys, "build", recipe, "-o", tmp_path / "b", *extra)
        assert status == 1 and len(err) == 1 and message in err[0], err
        assert not (tmp_path / "b").exists()


def test_two_stages_writing_one_file_are_refused_before_anything_runs(tmp_path, capsys):
    """A stage's companion on another stage's output (render -o f.exr writes f.png, the preview's output here)."""
    recipe = tmp_path / "r.toml"
    (tmp_path / "x.usda").write_text("#usda 1.0\n")
    recipe.write_text('[stages.basemesh]\noutput = "base.usda"\n\n[stages.render]\noutput = "f.exr"\n'
                      'inputs = { shot = "x.usda" }\n\n[stages.preview]\noutput = "f.png"\n'
                      'inputs = { asset = "x.usda" }\n')
    status, err = _main(capsys, "build", recipe, "-o", tmp_path / "b")
    assert status == 1 and len(err) == 1 and "would both write f.png" in err[0], err
    assert not (tmp_path / "b").exists()


def test_a_step_name_that_is_no_word_is_refused(tmp_path, capsys):
    """A recipe step named by 100,000 characters (echoed whole in every error of that step: 100,317 characters
    on one line) is refused as a name, in a line under 300 characters."""
    recipe = tmp_path / "r.toml"
    recipe.write_text(f'[stages.{"s" * 100_000}]\noutput = "x.usda"\n')
    status, err = _main(capsys, "build", recipe, "-o", tmp_path / "b")
    assert status == 1 and len(err) == 1 and "a step's name is a word" in err[0] and len(err[0]) < 300, err
