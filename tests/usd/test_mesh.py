"""Loop meshes with creases and FaceMeshAPI through USD and back."""

import warnings

import numpy as np
import pytest
from pxr import Usd, UsdGeom, Vt

from usdface.errors import UsdFaceError
from usdface.geometry.facemesh import FaceMesh
from usdface.usd import mesh as M
from usdface.usd import stage as S
from conftest import grid_patch


def test_round_trip_face_mesh(tmp_path):
    p, f, uv = grid_patch(4)
    sharp = np.array([[6, 7], [7, 8], [8, 13], [16, 17]])
    face = FaceMesh(p, f, sharp, uv, features={"nasion": 3, "pronasale": 12}, lip_pairs=[[1, 2], [5, 9]])
    st = S.new_stage()
    mesh = M.write_loop_mesh(st, S.CONTROL, p, f, sharp, uv)
    M.apply_face_api(mesh, face)
    path = S.save_atomic(st, tmp_path / "m.usda")
    stage = Usd.Stage.Open(str(path))
    data = M.read_loop_mesh(UsdGeom.Mesh(stage.GetPrimAtPath(S.CONTROL)), source=path)
    np.testing.assert_array_equal(data.faces, f)
    np.testing.assert_array_equal(data.sharp_edges, np.unique(np.sort(sharp, axis=1), axis=0))
    np.testing.assert_allclose(data.points, p, atol=1e-5)
    assert data.face.features == face.features
    np.testing.assert_array_equal(data.face.lip_pairs, face.lip_pairs)
    np.testing.assert_allclose(data.face.uv, uv, atol=1e-6)
    # chains: 6-7-8-13 is one crease, 16-17 another
    assert sorted(len(c) for c in M.sharp_chains(sharp)) == [2, 4]


def test_per_edge_and_semi_sharp_creases(tmp_path):
    p, f, _ = grid_patch(4)
    st = S.new_stage()
    mesh = M.write_loop_mesh(st, S.CONTROL, p, f)
    mesh.CreateCreaseIndicesAttr(Vt.IntArray([6, 7, 8, 13, 16, 17]))
    mesh.CreateCreaseLengthsAttr(Vt.IntArray([4, 2]))
    # per-edge sharpness: 6-7 and 7-8 infinitely sharp, 8-13 semi-sharp, 16-17 infinitely sharp (>= 10)
    mesh.CreateCreaseSharpnessesAttr(Vt.FloatArray([10, 12, 2.5, 10]))
    with pytest.warns(UserWarning, match="1 semi-sharp crease edges"):
        sharp = M.read_sharp_edges(mesh, "x.usda")
    np.testing.assert_array_equal(sharp, [[6, 7], [7, 8], [16, 17]])
    mesh.GetCreaseSharpnessesAttr().Set(Vt.FloatArray([10, 10, 10]))
    with pytest.raises(UsdFaceError, match="3 creaseSharpnesses for 2 creases"):
        M.read_sharp_edges(mesh, "x.usda")
    mesh.GetCreaseLengthsAttr().Set(Vt.IntArray([4, 3]))
    with pytest.raises(UsdFaceError, match="do not add up"):
        M.read_sharp_edges(mesh, "x.usda")


def test_left_handed_meshes_are_flipped():
    p, f, _ = grid_patch(2)
    st = S.new_stage()
    mesh = M.write_loop_mesh(st, S.CONTROL, p, f[:, ::-1])
    mesh.GetOrientationAttr().Set(UsdGeom.Tokens.leftHanded)
    points, faces, _, _ = M.read_mesh_arrays(mesh)
    np.testing.assert_array_equal(faces, f)


def test_nan_points_rejected():
    p, f, _ = grid_patch(2)
    p[3] = np.nan
    st = S.new_stage()
    mesh = M.write_loop_mesh(st, S.CONTROL, p, f)
    with pytest.raises(UsdFaceError, match="NaN"):
        M.read_mesh_arrays(mesh, source="n.usda")
