"""``usdface mouth`` on the demo's stitched face: the layer's structure (the upper arch, the jaw's Xform about the
temporomandibular axis, the cavity and their materials), its validity and composition over the eyes layer (the
cavity's rim on the skin's mouth boundary), what the renderer makes of its materials, and bad input."""

from __future__ import annotations

import numpy as np
import pytest
from pxr import Gf, Usd, UsdGeom, UsdShade

import shared
from conftest import run_stage
from usdface.usd import mouth as usdmouth
from usdface.usd import validate


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    d = tmp_path_factory.mktemp("mouth")
    # its own run on the demo's eyes layer (1-2 s): the stage's result (metrics, products) is what these tests read
    res = run_stage("mouth", {"face": shared.demo()["eyes"]}, d / "mouth.usdc")
    return {"dir": d, "res": res, "eyes": shared.demo()["eyes"]}


def test_the_demo_builds_the_same_mouth(built):
    """The demo's recipe runs the stage on the same eyes layer: the same layer, byte for byte (but its provenance's
    paths)."""
    from pxr import Usd

    ours, demo = (Usd.Stage.Open(str(p)) for p in (built["res"].path, shared.demo()["mouth"]))
    for path in ("/Face/Mouth/Cavity", "/Face/Mouth/Jaw/Teeth", "/Face/Mouth/Upper/Gums"):
        a, b = (np.array(UsdGeom.Mesh(s.GetPrimAtPath(path)).GetPointsAttr().Get()) for s in (ours, demo))
        np.testing.assert_array_equal(a, b)


def test_the_layer_has_the_upper_arch_the_jaw_and_the_cavity(built):
    path = built["res"].path
    assert path.name == "mouth.usdc" and built["res"].products["shader"].is_file()
    assert not [p for p in validate.check_file(path) if p.severity == validate.ERROR]
    stage = Usd.Stage.Open(str(path))
    assert stage.GetDefaultPrim().GetName() == "Face" and UsdGeom.GetStageMetersPerUnit(stage) == 0.001
    types = {str(p.GetPath()): p.GetTypeName() for p in stage.Traverse()}
    for p in ("Upper/Teeth", "Upper/Gums", "Jaw/Teeth", "Jaw/Gums", "Jaw/Tongue", "Cavity"):
        assert types[f"{usdmouth.MOUTH}/{p}"] == "Mesh", p
    assert types[usdmouth.JAW] == "Xform" and types[usdmouth.UPPER] == "Xform"
    jaw = UsdGeom.Xform(stage.GetPrimAtPath(usdmouth.JAW))
    ops = [op.GetOpName() for op in jaw.GetOrderedXformOps()]
    assert ops == ["xformOp:translate:pivot", usdmouth.SLIDE_OP, usdmouth.JAW_OP, "!invert!xformOp:translate:pivot"]
    # identity at rest: the lower teeth's points are the head frame's
    assert Gf.IsClose(jaw.ComputeLocalToWorldTransform(Usd.TimeCode.Default()), Gf.Matrix4d(1.0), 1e-9)
    condyles = np.array(jaw.GetPrim().GetAttribute(usdmouth.CONDYLES).Get())
    pivot = np.array(jaw.GetPrim().GetAttribute("xformOp:translate:pivot").Get())
    np.testing.assert_allclose(pivot, condyles.mean(axis=0))
    # the condyles: behind the mouth, one each side, about a head's width apart at the level of the ears
    assert condyles[0, 0] > 30 and condyles[1, 0] < -30 and 80 < built["res"].metrics["hinge_width_mm"] < 130
    # each mesh bound to its tissue's material, which has both surfaces
    for p, tissue in (("Upper/Teeth", "Enamel"), ("Jaw/Gums", "Gums"), ("Jaw/Tongue", "Tongue"), ("Cavity", "Cavity")):
        mat = UsdShade.MaterialBindingAPI(stage.GetPrimAtPath(f"{usdmouth.MOUTH}/{p}")).ComputeBoundMaterial()[0]
        assert mat.GetPath().name == f"Mouth{tissue}"
        assert mat.GetSurfaceOutput().HasConnectedSource() and mat.GetSurfaceOutput("usdface").HasConnectedSource()


def test_the_cavity_joins_the_skins_mouth_boundary_in_the_composition(built, tmp_path):
    root = tmp_path / "face.usda"
    res = run_stage("compose", {"layers": [built["res"].path, built["eyes"]]}, root)
    stage = Usd.Stage.Open(str(res.path))
    cavity = UsdGeom.Mesh(stage.GetPrimAtPath(usdmouth.CAVITY))
    skin = UsdGeom.Mesh(stage.GetPrimAtPath("/Face/Skin/Mesh"))
    n = cavity.GetPrim().GetAttribute(usdmouth.RIM_COUNT).Get()
    from_skin = np.array(UsdGeom.PrimvarsAPI(cavity).GetPrimvar("fromSkin").Get())
    pts, skin_pts = np.array(cavity.GetPointsAttr().Get()), np.array(skin.GetPointsAttr().Get())
    assert n == built["res"].metrics["rim_vertices"] and (from_skin[:n] >= 0).all() and (from_skin[n:] == -1).all()
    np.testing.assert_array_equal(pts[:n], skin_pts[from_skin[:n]])  # the same points: no seam to see through
    # and those skin vertices are the skin's boundary around the stomion
    from usdface.geometry.boundary import boundary_loops

    faces = np.array(skin.GetFaceVertexIndicesAttr().Get()).reshape(-1, 3)
    loops = [set(lp.tolist()) for lp in boundary_loops(faces, len(skin_pts))]
    assert set(from_skin[:n].tolist()) in loops
    assert not [p for p in validate.check_file(res.path) if p.severity == validate.ERROR]


def test_the_renderer_takes_the_mouths_lafortune_materials(built):
    from usdface.render.materials import MaterialResolver

    stage = Usd.Stage.Open(str(built["res"].path))
    resolver = MaterialResolver(Usd.TimeCode.Default())
    kinds = {p: resolver.for_prim(stage.GetPrimAtPath(f"{usdmouth.MOUTH}/{p}")).kind
             for p in ("Upper/Teeth", "Jaw/Gums", "Jaw/Tongue", "Cavity")}
    assert set(kinds.values()) == {"lafortune"}, kinds


def test_bad_input_is_one_line(built, tmp_path, cli):
    out = tmp_path / "mouth.usdc"
    # the fit's geometry layer (no stitched skin yet)
    geometry = shared.demo()["fit"]
    r = cli("mouth", geometry, "-o", out)
    assert r.returncode != 0 and len(r.stderr.strip().splitlines()) == 1 and "Traceback" not in r.stderr
    assert "eyes stage" in r.stderr and not out.exists()
    r = cli("mouth", tmp_path / "missing.usdc", "-o", out)
    assert r.returncode != 0 and "no such file" in r.stderr and not out.exists()
