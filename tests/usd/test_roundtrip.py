"""Interchange round trip: the schema without ``import usdface`` (``usdface env``), ``usdface check`` on a
Blender re-export, and an edit made in Blender layered back over usdface's layers (``usdface edit``).

Blender (bpy 5.0.1) runs in a subprocess, as in tests/render/test_cycles.py: factory-empty scene,
``usd_import`` of a small usdface asset (the base mesh, render level 1, the material layer), then
``usd_export`` untouched (what a DCC re-export strips) and after edits.
"""

import json
import os
import shutil
import subprocess
import sys
import textwrap

import numpy as np
import pytest
from pxr import Sdf, Usd, UsdGeom

from usdface.usd import basemesh
from usdface.usd import mesh as M
from usdface.usd import stage as S
from conftest import REPO, bpy_skip_reason, run_cli, run_stage

PLAIN_PXR = textwrap.dedent("""
    import json, sys
    from pxr import Usd
    assert "usdface" not in sys.modules
    stage = Usd.Stage.Open(sys.argv[1])
    out = {}
    for path in ("/Face/Skin/Control", "/Face/Skin/Mesh"):
        prim = stage.GetPrimAtPath(path)
        d = prim.GetPrimDefinition()
        out[path] = {"schemas": list(prim.GetAppliedSchemas()),
                     "defined": [n for n in ("usdface:featureNames", "usdface:lipPairs", "usdface:meshRole")
                                 if d.GetAttributeDefinition(n)]}
    assert "usdface" not in sys.modules
    print(json.dumps(out))
""")


@pytest.fixture(scope="module")
def asset(tmp_path_factory):
    """A small composed usdface asset: face.usda over material.usda and geometry.usda (227 / 870 vertices)."""
    d = tmp_path_factory.mktemp("asset")
    st = S.new_stage()
    M.write_skin(st, basemesh.load_base_mesh(), 1)
    S.save_atomic(st, d / "geometry.usda")
    run_stage("material", {}, d / "material.usda")
    S.compose_root(d / "face.usda", [d / "material.usda", d / "geometry.usda"])
    return d


def _plain_pxr(path, env):
    proc = subprocess.run([sys.executable, "-c", PLAIN_PXR, str(path)], capture_output=True, text=True, env=env,
                          cwd="/", timeout=120)
    assert proc.returncode == 0, proc.stderr
    return json.loads(proc.stdout)


def test_env_makes_schema_visible_to_plain_pxr(asset):
    r = run_cli("env")
    assert r.returncode == 0, r.stderr
    line = r.stdout.strip()
    assert line.startswith("export PXR_PLUGINPATH_NAME=") and len(r.stdout.strip().splitlines()) == 1
    # the shell evaluates the line as a user would, keeping what was set before
    sh = subprocess.run(["bash", "-c", f'PXR_PLUGINPATH_NAME=/elsewhere; {line}; printf %s "$PXR_PLUGINPATH_NAME"'],
                        capture_output=True, text=True, check=True)
    first, rest = sh.stdout.split(os.pathsep, 1)
    assert rest == "/elsewhere"
    assert os.path.isfile(os.path.join(first, "plugInfo.json"))
    env = {k: v for k, v in os.environ.items() if k not in ("PXR_PLUGINPATH_NAME", "PYTHONPATH")}
    without = _plain_pxr(asset / "face.usda", env)
    seen = _plain_pxr(asset / "face.usda", {**env, "PXR_PLUGINPATH_NAME": sh.stdout})
    for path in ("/Face/Skin/Control", "/Face/Skin/Mesh"):
        assert "FaceMeshAPI" not in without[path]["schemas"] and without[path]["defined"] == [], path
        assert "FaceMeshAPI" in seen[path]["schemas"], path
        assert seen[path]["defined"] == ["usdface:featureNames", "usdface:lipPairs", "usdface:meshRole"], path
    fish = run_cli("env", "--shell", "fish").stdout.strip()
    # --path: fish joins an exported list with ':' only for path variables (else with spaces, which USD
    # would read as one folder name)
    assert fish.startswith("set -gx --path PXR_PLUGINPATH_NAME ") and first in fish
    if shutil.which("fish"):
        got = subprocess.run(["fish", "-c", f"set -gx PXR_PLUGINPATH_NAME /elsewhere; {fish}; "
                                            "python3 -c 'import os; print(os.environ[\"PXR_PLUGINPATH_NAME\"])'"],
                             capture_output=True, text=True).stdout.strip()
        assert got.split(os.pathsep) == [first, "/elsewhere"], got


BLENDER = textwrap.dedent("""
    import sys, bpy, bmesh
    src, out = sys.argv[1], sys.argv[2]

    def load(guide=True):
        bpy.ops.wm.read_factory_settings(use_empty=True)
        bpy.ops.wm.usd_import(filepath=src, import_guide=guide)

    def export(name):
        bpy.ops.wm.usd_export(filepath=f"{out}/{name}.usda")

    load(guide=False); export("plain")           # Blender's defaults: no guide meshes
    load(); export("stripped")                   # untouched, with the control mesh
    load()                                       # vertices moved in the mesh (edit mode's data)
    data = bpy.data.objects["Mesh"].data
    for i in range(0, 870, 29):
        data.vertices[i].co.z += 1.5
        data.vertices[i].co.x -= 0.5
    data.update()
    export("moved")
    load()                                       # the object moved and renamed: baked, matched by its faces
    ob = bpy.data.objects["Mesh"]
    ob.name = "Edited skin"
    ob.location.y += 10.0
    export("object")
    load()                                       # a vertex deleted: refused
    data = bpy.data.objects["Mesh"].data
    bm = bmesh.new(); bm.from_mesh(data); bm.verts.ensure_lookup_table()
    bmesh.ops.delete(bm, geom=[bm.verts[5]], context="VERTS"); bm.to_mesh(data); bm.free()
    export("deleted")
""")


@pytest.fixture(scope="module")
def blender(asset):
    reason = bpy_skip_reason()
    if reason:
        pytest.skip(reason)
    out = asset / "blender"
    out.mkdir()
    script = out / "roundtrip.py"
    script.write_text(BLENDER)
    proc = subprocess.run([sys.executable, str(script), str(asset / "face.usda"), str(out)], capture_output=True,
                          text=True, timeout=300, cwd=str(out))
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    return out


def _warnings(result):
    return [l for l in result.stdout.splitlines() if ": warning: " in l]


def test_check_names_what_blender_strips(asset, blender):
    assert run_cli("check", asset / "face.usda").stdout.strip().endswith("0 errors, 0 warnings")
    r = run_cli("check", blender / "stripped.usda")
    warns = _warnings(r)
    control = [w for w in warns if "/root/Face/Skin/Control/Control:" in w]
    mesh = [w for w in warns if "/root/Face/Skin/Mesh/Mesh:" in w]
    assert any("lost FaceMeshAPI" in w for w in control) and any("lost FaceMeshAPI" in w for w in mesh)
    assert any("subdivisionScheme is none, not loop" in w for w in control)
    # the base mesh's 12 sharp edges: 4 chains in usdface's layer, 12 two-vertex creases in Blender's
    assert any("split into 12 2-vertex creases" in w and "4 crease chains" in w for w in control)
    assert any("purpose is default, not guide" in w for w in control)
    assert any("no LafortuneSkin shader in the 'usdface' render context" in w for w in mesh)
    assert len(warns) == 6, r.stdout
    # metres, Z up, defaultPrim root: errors as before, so check's exit status is 1
    assert r.returncode == 1 and "metersPerUnit is 1" in r.stdout
    plain = _warnings(run_cli("check", blender / "plain.usda"))
    assert any("no Loop control mesh beside it" in w for w in plain), plain


def _points(path, prim):
    stage = Usd.Stage.Open(str(path))  # held: a prim does not keep its stage alive
    return np.asarray(UsdGeom.Mesh(stage.GetPrimAtPath(prim)).GetPointsAttr().Get(), np.float64)


def test_blender_edit_layered_back(asset, blender, tmp_path):
    edit = tmp_path / "edit.usda"
    r = run_cli("edit", blender / "moved.usda", "--asset", asset / "face.usda", "-o", edit)
    assert r.returncode == 0, r.stderr
    layer = Sdf.Layer.FindOrOpen(str(edit))
    # sparse: typeless overs, only the render mesh, only points, extent and normals
    spec = layer.GetPrimAtPath(Sdf.Path(S.RENDER))
    assert spec.specifier == Sdf.SpecifierOver and not spec.typeName
    assert sorted(spec.properties.keys()) == ["extent", "normals", "points"]
    assert not layer.GetPrimAtPath(Sdf.Path(S.CONTROL))
    metrics = S.get_provenance(layer)["metrics"]["meshes"]
    assert metrics[S.RENDER]["vertices_moved"] == 30 and metrics[S.CONTROL]["vertices_moved"] == 0

    root = tmp_path / "face.usda"
    S.compose_root(root, [edit, asset / "material.usda", asset / "geometry.usda"])
    before = _points(asset / "face.usda", S.RENDER)
    after = _points(root, S.RENDER)
    blender_points = _points(blender / "moved.usda", "/root/Face/Skin/Mesh/Mesh")
    np.testing.assert_allclose(after, blender_points, atol=1e-5)  # Blender's local frame is usdface's mm, Y up
    moved = np.flatnonzero(np.abs(after - before).max(axis=1) > 0)
    np.testing.assert_array_equal(moved, np.arange(0, 870, 29))
    np.testing.assert_allclose(after[moved] - before[moved], np.tile([-0.5, 0.0, 1.5], (30, 1)), atol=1e-4)
    stage = Usd.Stage.Open(str(root))
    control = stage.GetPrimAtPath(S.CONTROL)
    assert control.HasAPI("FaceMeshAPI") and stage.GetPrimAtPath(S.RENDER).HasAPI("FaceMeshAPI")
    assert UsdGeom.Mesh(control).GetSubdivisionSchemeAttr().Get() == "loop"
    assert list(UsdGeom.Mesh(control).GetCreaseLengthsAttr().Get()) != [2] * 12
    c = run_cli("check", root)
    assert c.returncode == 0 and c.stdout.strip().endswith("0 errors, 0 warnings"), c.stdout


def test_blender_object_transform_baked_and_renamed_matched(asset, blender, tmp_path):
    edit = tmp_path / "edit.usda"
    r = run_cli("edit", blender / "object.usda", "--asset", asset / "face.usda", "-o", edit)
    assert r.returncode == 0, r.stderr
    root = S.compose_root(tmp_path / "face.usda", [edit, asset / "material.usda", asset / "geometry.usda"])
    shift = _points(root, S.RENDER) - _points(asset / "face.usda", S.RENDER)
    # the object's location in its parent (usdface's /Face/Skin: mm, Y up) goes into the points
    np.testing.assert_allclose(shift, np.tile([0.0, 10.0, 0.0], (870, 1)), atol=1e-4)


def test_blender_edit_refuses_changed_topology(asset, blender, tmp_path):
    edit = tmp_path / "edit.usda"
    r = run_cli("edit", blender / "deleted.usda", "--asset", asset / "face.usda", "-o", edit)
    assert r.returncode == 1 and len(r.stderr.strip().splitlines()) == 1, r.stderr
    assert "deleted.usda" in r.stderr and "869 vertices" in r.stderr and "870" in r.stderr
    assert not edit.exists()


def test_base_size_filter_matches_the_shipped_base_mesh():
    from usdface.usd import validate

    faces, n_vertices, n_sharp = validate._base_topology()
    assert (n_vertices, len(faces)) == (validate._BASE_VERTICES, validate._BASE_FACES) and n_sharp == 12


def test_path_candidates_and_merge():
    from usdface.edit import match

    assert match.path_candidates("/root/Face/Skin/Mesh/Mesh", "root") == ["/Face/Skin/Mesh", "/Face/Skin/Mesh/Mesh"]
    assert match.path_candidates("/Face/Skin/Control", None) == ["/Face/Skin/Control"]
    old = np.zeros((4, 3))
    new = old + [[0, 0, 1e-4], [0, 2, 0], [0, 0, 0], [-3, 0, 0]]
    values, changed = match.merge_changes(old, new, 1e-3)
    np.testing.assert_array_equal(changed, [1, 3])
    np.testing.assert_array_equal(values, [[0, 0, 0], [0, 2, 0], [0, 0, 0], [-3, 0, 0]])  # noise kept out


def _blender_like(path, points, faces, mpu=1.0):
    """A stage shaped like Blender's export without Blender: metres, Z up, /root, the conversion on /root/Face."""
    from pxr import Gf, Vt

    st = Usd.Stage.CreateInMemory()
    UsdGeom.SetStageMetersPerUnit(st, mpu)
    UsdGeom.SetStageUpAxis(st, UsdGeom.Tokens.z)
    st.SetDefaultPrim(UsdGeom.Xform.Define(st, "/root").GetPrim())
    face = UsdGeom.Xform.Define(st, "/root/Face")
    face.AddRotateXYZOp().Set(Gf.Vec3f(90, 0, 0))
    face.AddScaleOp().Set(Gf.Vec3f(0.001 / mpu))
    UsdGeom.Xform.Define(st, "/root/Face/Skin")
    UsdGeom.Xform.Define(st, "/root/Face/Skin/Mesh")
    m = UsdGeom.Mesh.Define(st, "/root/Face/Skin/Mesh/Mesh")
    m.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(np.asarray(points, np.float32)))
    m.CreateFaceVertexCountsAttr(Vt.IntArray([3] * len(faces)))
    m.CreateFaceVertexIndicesAttr(Vt.IntArray.FromNumpy(np.asarray(faces, np.int32).ravel()))
    st.GetRootLayer().Export(str(path))


def test_edit_unit_and_axis_conversion_without_blender(asset, tmp_path):
    stage = Usd.Stage.Open(str(asset / "geometry.usda"))
    mesh = UsdGeom.Mesh(stage.GetPrimAtPath(S.RENDER))
    points = np.asarray(mesh.GetPointsAttr().Get(), np.float64)
    faces = np.asarray(mesh.GetFaceVertexIndicesAttr().Get()).reshape(-1, 3)
    moved = points.copy()
    moved[[3, 400]] += [[1.0, 2.0, 3.0], [0.0, -4.0, 0.0]]
    _blender_like(tmp_path / "cm.usda", moved, faces, mpu=0.01)  # centimetres this time: the scale differs
    r = run_cli("edit", tmp_path / "cm.usda", "--asset", asset / "geometry.usda", "-o", tmp_path / "edit.usda")
    assert r.returncode == 0, r.stderr
    root = S.compose_root(tmp_path / "face.usda", [tmp_path / "edit.usda", asset / "geometry.usda"])
    after = _points(root, S.RENDER)
    np.testing.assert_allclose(after, moved, atol=2e-4)
    np.testing.assert_array_equal(np.flatnonzero(np.abs(after - points).max(axis=1) > 0), [3, 400])
    # the same vertex count with other faces: refused in one line, nothing written
    _blender_like(tmp_path / "flip.usda", moved, faces[:, [0, 2, 1]])
    r = run_cli("edit", tmp_path / "flip.usda", "--asset", asset / "geometry.usda", "-o", tmp_path / "e2.usda")
    assert r.returncode == 1 and len(r.stderr.strip().splitlines()) == 1 and "faces differ" in r.stderr, r.stderr
    assert not (tmp_path / "e2.usda").exists()


def test_edit_refuses_time_sampled_points(asset, tmp_path):
    from pxr import Vt

    stage = Usd.Stage.Open(str(asset / "geometry.usda"))
    points = np.asarray(UsdGeom.Mesh(stage.GetPrimAtPath(S.RENDER)).GetPointsAttr().Get(), np.float32)
    motion = Usd.Stage.CreateInMemory()
    S.set_stage_metadata(motion)
    attr = UsdGeom.Mesh(motion.OverridePrim(S.RENDER)).CreatePointsAttr()
    for t in (0.0, 1.0):
        attr.Set(Vt.Vec3fArray.FromNumpy(points + t), t)
    motion.GetRootLayer().Export(str(tmp_path / "motion.usda"))
    root = S.compose_root(tmp_path / "face.usda", [tmp_path / "motion.usda", asset / "geometry.usda"])
    r = run_cli("edit", asset / "geometry.usda", "--asset", root, "-o", tmp_path / "edit.usda")
    assert r.returncode == 1 and len(r.stderr.strip().splitlines()) == 1 and "time-sampled" in r.stderr, r.stderr


def test_round_trip_losses_are_warnings_exit_zero(asset, tmp_path):
    # usdface's own units and paths, but the schema and the guide purpose gone: warnings, exit status 0
    layer = Sdf.Layer.FindOrOpen(str(asset / "geometry.usda"))
    copy = Sdf.Layer.CreateNew(str(tmp_path / "g.usda"))
    copy.TransferContent(layer)
    for path in (S.CONTROL, S.RENDER):
        spec = copy.GetPrimAtPath(Sdf.Path(path))
        spec.ClearInfo("apiSchemas")
        for name in [n for n in spec.properties.keys() if n.startswith("usdface:") or n == "purpose"]:
            spec.RemoveProperty(spec.properties[name])
    copy.Save()
    r = run_cli("check", tmp_path / "g.usda")
    assert r.returncode == 0, r.stdout + r.stderr
    warns = _warnings(r)
    assert sum("lost FaceMeshAPI" in w for w in warns) == 2 and any("not guide" in w for w in warns), warns
    assert len(warns) == 3 and r.stdout.strip().endswith("0 errors, 3 warnings"), r.stdout
