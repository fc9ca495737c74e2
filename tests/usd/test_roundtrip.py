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
from usdface.usd import edit as usdedit
from usdface.usd import mesh as M
from usdface.usd import stage as S
from conftest import bpy_skip_reason, run_cli, run_stage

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
    # Blender writes metersPerUnit 1 over the millimetre numbers it read: the control mesh spans 206 m
    assert any("spans 2.064e+05 mm" in w for w in control)
    assert len(warns) == 7, r.stdout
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

    assert usdedit.path_candidates("/root/Face/Skin/Mesh/Mesh", "root") == ["/Face/Skin/Mesh", "/Face/Skin/Mesh/Mesh"]
    assert usdedit.path_candidates("/Face/Skin/Control", None) == ["/Face/Skin/Control"]
    old = np.zeros((4, 3))
    new = old + [[0, 0, 1e-4], [0, 2, 0], [0, 0, 0], [-3, 0, 0]]
    values, changed = match.merge_changes(old, new, 1e-3)
    np.testing.assert_array_equal(changed, [1, 3])
    np.testing.assert_array_equal(values, [[0, 0, 0], [0, 2, 0], [0, 0, 0], [-3, 0, 0]])  # noise kept out


def _blender_like(path, points, faces, mpu=1.0, face_matrix=None):
    """A stage shaped like Blender's export without Blender: metres, Z up, /root, the conversion on /root/Face
    (or ``face_matrix``, a 4x4 row-vector matrix, there: the conversion times a pose of /Face)."""
    from pxr import Gf, Vt

    st = Usd.Stage.CreateInMemory()
    UsdGeom.SetStageMetersPerUnit(st, mpu)
    UsdGeom.SetStageUpAxis(st, UsdGeom.Tokens.z)
    st.SetDefaultPrim(UsdGeom.Xform.Define(st, "/root").GetPrim())
    face = UsdGeom.Xform.Define(st, "/root/Face")
    if face_matrix is None:
        face.AddRotateXYZOp().Set(Gf.Vec3f(90, 0, 0))
        face.AddScaleOp().Set(Gf.Vec3f(0.001 / mpu))
    else:
        face.AddTransformOp().Set(Gf.Matrix4d(*np.asarray(face_matrix, np.float64).tolist()))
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


def _geometry(path, level, proxy_level=None, proxy_normals=False):
    """A geometry layer of the base mesh at ``level`` (with the proxy at ``proxy_level``, its vertex normals
    authored when ``proxy_normals``): the rest render points (V, 3) and faces (T, 3)."""
    from pxr import Vt

    from usdface.geometry.query import vertex_normals

    st = S.new_stage()
    M.write_skin(st, basemesh.load_base_mesh(), level, proxy_level=proxy_level)
    if proxy_normals:
        proxy = UsdGeom.Mesh(st.GetPrimAtPath(S.PROXY))
        pp = np.asarray(proxy.GetPointsAttr().Get(), np.float64)
        pf = np.asarray(proxy.GetFaceVertexIndicesAttr().Get()).reshape(-1, 3)
        proxy.CreateNormalsAttr(Vt.Vec3fArray.FromNumpy(vertex_normals(pp, pf).astype(np.float32)))
        proxy.SetNormalsInterpolation(UsdGeom.Tokens.vertex)
    S.save_atomic(st, path)
    mesh = UsdGeom.Mesh(st.GetPrimAtPath(S.RENDER))
    return (np.asarray(mesh.GetPointsAttr().Get(), np.float64),
            np.asarray(mesh.GetFaceVertexIndicesAttr().Get()).reshape(-1, 3))


def test_edit_moves_the_proxy_with_the_render_mesh(tmp_path):
    from usdface.geometry.query import vertex_normals

    points, faces = _geometry(tmp_path / "geometry.usda", 2, proxy_level=1, proxy_normals=True)
    before = _points(tmp_path / "geometry.usda", S.PROXY)
    n_proxy = len(before)
    assert n_proxy == 870 and len(points) > n_proxy
    np.testing.assert_array_equal(before, points[:n_proxy].astype(np.float32))  # the shared vertices
    moved = points.copy()
    shared, fine_only = [3, 400, 869], [870, len(points) - 1]
    delta = np.array([[1.0, 2.0, 3.0], [0.0, -4.0, 0.0], [0.5, 0.0, -0.25], [2.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    moved[shared + fine_only] += delta
    _blender_like(tmp_path / "export.usda", moved, faces)  # Blender's default: no proxy in the export
    r = run_cli("edit", tmp_path / "export.usda", "--asset", tmp_path / "geometry.usda", "-o", tmp_path / "edit.usda")
    assert r.returncode == 0, r.stderr
    layer = Sdf.Layer.FindOrOpen(str(tmp_path / "edit.usda"))
    spec = layer.GetPrimAtPath(Sdf.Path(S.PROXY))
    assert spec.specifier == Sdf.SpecifierOver and sorted(spec.properties.keys()) == ["extent", "normals", "points"]
    metrics = S.get_provenance(layer)["metrics"]["meshes"]
    assert metrics[S.RENDER]["vertices_moved"] == 5 and metrics[S.PROXY]["vertices_moved"] == 3
    root = S.compose_root(tmp_path / "face.usda", [tmp_path / "edit.usda", tmp_path / "geometry.usda"])
    after = _points(root, S.PROXY)
    # the shared vertices move exactly as the render mesh's; a move of a finer vertex alone leaves the proxy
    np.testing.assert_array_equal(np.flatnonzero(np.abs(after - before).max(axis=1) > 0), shared)
    np.testing.assert_allclose(after[shared] - before[shared], delta[:3], atol=1e-4)
    np.testing.assert_allclose(after, _points(root, S.RENDER)[:n_proxy], atol=0)
    stage = Usd.Stage.Open(str(root))
    proxy = UsdGeom.Mesh(stage.GetPrimAtPath(S.PROXY))
    extent = np.asarray(proxy.GetExtentAttr().Get(), np.float64)
    np.testing.assert_allclose(extent, [after.min(axis=0), after.max(axis=0)], atol=1e-6)
    # normals: recomputed around the moved vertices (area-weighted, as authored), kept elsewhere
    pf = np.asarray(proxy.GetFaceVertexIndicesAttr().Get()).reshape(-1, 3)
    normals = np.asarray(proxy.GetNormalsAttr().Get(), np.float64)
    np.testing.assert_allclose(normals, vertex_normals(after, pf), atol=1e-5)
    near = np.unique(pf[np.isin(pf, shared).any(axis=1)])
    rest_normals = vertex_normals(before, pf)
    assert np.abs(normals[near] - rest_normals[near]).max() > 1e-2
    far = np.setdiff1d(np.arange(n_proxy), near)
    np.testing.assert_allclose(normals[far], rest_normals[far], atol=1e-6)
    assert metrics[S.PROXY]["normals_changed"] == len(near)


def _quat(angle_deg, axis):
    from pxr import Gf

    a = np.radians(angle_deg) / 2
    axis = np.asarray(axis, np.float64) / np.linalg.norm(axis)
    return Gf.Quatd(float(np.cos(a)), *map(float, np.sin(a) * axis))


def test_edit_of_an_animated_face_compares_at_no_frame(tmp_path):
    """/Face's pose time-sampled (as the head layer does), the export made at frame 3: only moved vertices."""
    from pxr import Gf

    points, faces = _geometry(tmp_path / "geometry.usda", 1)
    head = Usd.Stage.CreateInMemory()
    S.set_stage_metadata(head)
    face = UsdGeom.Xformable(head.OverridePrim(S.FACE))
    translate = face.AddTranslateOp(UsdGeom.XformOp.PrecisionDouble)
    orient = face.AddOrientOp(UsdGeom.XformOp.PrecisionDouble)
    for t, shift, angle in ((0.0, (0.0, 0.0, 0.0), 0.0), (5.0, (20.0, -10.0, 40.0), 30.0)):
        translate.Set(Gf.Vec3d(*shift), t)
        orient.Set(_quat(angle, (0.3, 1.0, 0.2)), t)
    head.GetRootLayer().Export(str(tmp_path / "head.usda"))
    root = S.compose_root(tmp_path / "face.usda", [tmp_path / "head.usda", tmp_path / "geometry.usda"])
    stage = Usd.Stage.Open(str(root))
    pose = {t: np.array(UsdGeom.Xformable(stage.GetPrimAtPath(S.FACE)).ComputeLocalToWorldTransform(t))
            for t in (0.0, 3.0)}
    assert np.abs(pose[3.0] - pose[0.0]).max() > 1.0
    # Blender at frame 3: /root/Face = /Face's pose there times the import conversion (mm, Y up -> m, Z up)
    to_asset = np.eye(4)
    to_asset[:3, :3] = 1000.0 * usdedit.Z_UP_TO_Y_UP
    moved = points.copy()
    moved[[3, 400]] += [[1.0, 2.0, 3.0], [0.0, -4.0, 0.0]]
    _blender_like(tmp_path / "f3.usda", moved, faces, face_matrix=pose[3.0] @ np.linalg.inv(to_asset))
    r = run_cli("edit", tmp_path / "f3.usda", "--asset", root, "-o", tmp_path / "edit.usda")
    assert r.returncode == 0, r.stderr
    metrics = S.get_provenance(Sdf.Layer.FindOrOpen(str(tmp_path / "edit.usda")))["metrics"]["meshes"]
    assert metrics[S.RENDER]["vertices_moved"] == 2 and set(metrics) == {S.RENDER}
    after = _points(S.compose_root(tmp_path / "e.usda", [tmp_path / "edit.usda", root]), S.RENDER)
    np.testing.assert_array_equal(np.flatnonzero(np.abs(after - points).max(axis=1) > 0), [3, 400])
    np.testing.assert_allclose(after, moved, atol=2e-4)
    # an animated transform below /Face (here the mesh's own; /Face/Skin is a Scope) cannot be compared: refused
    skin = Usd.Stage.CreateInMemory()
    S.set_stage_metadata(skin)
    op = UsdGeom.Xformable(skin.OverridePrim(S.RENDER)).AddTranslateOp()
    for t in (0.0, 5.0):
        op.Set(Gf.Vec3d(t, 0.0, 0.0), t)
    skin.GetRootLayer().Export(str(tmp_path / "skin.usda"))
    root2 = S.compose_root(tmp_path / "face2.usda", [tmp_path / "skin.usda", tmp_path / "geometry.usda"])
    r = run_cli("edit", tmp_path / "f3.usda", "--asset", root2, "-o", tmp_path / "e2.usda")
    assert r.returncode == 1 and len(r.stderr.strip().splitlines()) == 1, r.stderr
    assert "/Face/Skin/Mesh's transform is time-sampled below /Face" in r.stderr and not (tmp_path / "e2.usda").exists()
