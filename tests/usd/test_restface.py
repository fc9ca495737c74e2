"""The one reader of the rest face (usdface.usd.restface): a geometry layer written here read back exactly,
and every wrong kind of layer refused in one line naming it."""

from __future__ import annotations

import numpy as np
import pytest
from pxr import Sdf, UsdGeom, Vt

from usdface.errors import UsdFaceError
from usdface.usd import basemesh
from usdface.usd import mesh as M
from usdface.usd import restface
from usdface.usd import stage as S


def _geometry(level=2, proxy_level=1, taper=None, stitched=False):
    """A geometry layer of the shipped base mesh (render level ``level``), optionally marked stitched with a
    ``taper`` map per vertex: (stage, the base FaceMesh)."""
    base = basemesh.load_base_mesh()
    st = S.new_stage()
    M.write_skin(st, base, level, proxy_level=proxy_level)
    prim = st.GetPrimAtPath(S.RENDER)
    n = len(prim.GetAttribute("points").Get())
    pv = UsdGeom.PrimvarsAPI(prim).CreatePrimvar("displacement", Sdf.ValueTypeNames.FloatArray, UsdGeom.Tokens.vertex)
    pv.Set(Vt.FloatArray.FromNumpy(np.linspace(-1.0, 1.0, n).astype(np.float32)))
    if taper is not None:
        pv = UsdGeom.PrimvarsAPI(prim).CreatePrimvar("taper", Sdf.ValueTypeNames.FloatArray, UsdGeom.Tokens.vertex)
        pv.Set(Vt.FloatArray.FromNumpy(np.asarray(taper, np.float32)))
    if stitched:
        prim.CreateAttribute(restface.STITCHED, Sdf.ValueTypeNames.Bool, custom=True).Set(True)
    return st, base


def test_a_geometry_layer_reads_back_as_written():
    st, base = _geometry()
    face = restface.read_rest_face(st, "g.usda")
    mesh = UsdGeom.Mesh(st.GetPrimAtPath(S.RENDER))
    points, faces, uv, uvi = M.read_mesh_arrays(mesh)
    np.testing.assert_array_equal(face.points, points)
    np.testing.assert_array_equal(face.faces, faces)
    assert face.faces.dtype == np.int64 and face.faces.shape == (len(faces), 3)
    np.testing.assert_array_equal(face.uv, uv)
    features, pairs = M.read_face_structure(mesh.GetPrim())
    assert face.features == features and set(features) == set(base.features) and len(features) == 29
    np.testing.assert_array_equal(face.lip_pairs, pairs)
    np.testing.assert_allclose(face.primvars["displacement"], np.linspace(-1.0, 1.0, len(points)), atol=1e-6)
    assert "st" not in face.primvars and face.level == 2 and not face.stitched
    assert face.proxy is not None and len(face.proxy.points) < len(points)
    fp = face.feature_points()
    assert all(np.array_equal(fp[n], points[i]) for n, i in features.items())


def test_the_wrong_kind_of_layer_is_one_line_naming_it():
    st, _ = _geometry()
    with pytest.raises(UsdFaceError, match=r"g\.usda: has no stitched skin at /Face/Skin/Mesh: give the eyes"):
        restface.read_rest_face(st, "g.usda", stitched=True, hint="give the eyes stage's layer")
    st, _ = _geometry(stitched=True)
    with pytest.raises(UsdFaceError, match="is stitched already: give the geometry layer"):
        restface.read_rest_face(st, "g.usda", stitched=False, hint="give the geometry layer")
    face = restface.read_rest_face(st, "g.usda", stitched=True)
    with pytest.raises(UsdFaceError, match="has no finite primvars:taper per vertex: give the eyes stage's layer"):
        face.vertex_map("taper", "g.usda", "give the eyes stage's layer")
    n = len(face.points)
    st, _ = _geometry(taper=np.r_[np.full(n - 1, 0.5), np.nan], stitched=True)
    with pytest.raises(UsdFaceError, match="no finite primvars:taper"):
        restface.read_rest_face(st, "g.usda").vertex_map("taper", "g.usda")
    st, _ = _geometry(taper=np.full(n, 0.5), stitched=True)
    assert restface.read_rest_face(st, "g.usda").vertex_map("taper").shape == (n,)
    # a feature past the points, and no FaceMeshAPI at all
    st, _ = _geometry()
    prim = st.GetPrimAtPath(S.RENDER)
    idx = np.asarray(prim.GetAttribute("usdface:featureIndices").Get(), np.int64)
    idx[0] = 10 ** 7
    prim.GetAttribute("usdface:featureIndices").Set(Vt.IntArray.FromNumpy(idx.astype(np.int32)))
    with pytest.raises(UsdFaceError, match="names vertex 10000000, past its"):
        restface.read_rest_face(st, "g.usda")
    st = S.new_stage()
    mesh = UsdGeom.Mesh.Define(st, S.RENDER)
    mesh.CreatePointsAttr([(0, 0, 0), (1, 0, 0), (0, 1, 0)])
    mesh.CreateFaceVertexCountsAttr([3])
    mesh.CreateFaceVertexIndicesAttr([0, 1, 2])
    with pytest.raises(UsdFaceError, match="has no FaceMeshAPI"):
        restface.read_rest_face(st, "plain.usda")
    face = restface.read_rest_face(st, "plain.usda", structure=False)
    assert face.features == {} and face.lip_pairs.shape == (0, 2) and face.proxy is None
