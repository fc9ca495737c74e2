"""The proxy mesh, the ``lod`` and ``displayColor`` variant sets (issue 13): the proxy against an independent
evaluation of the level-k limit surface, purposes and visibility only inside the variants, the adapter's choice
of mesh following them, and the albedo layer's colours inside the ``skin`` variant."""

from __future__ import annotations

import numpy as np
import pytest
from pxr import Sdf, Usd, UsdGeom

from usdface.geometry import loop
from usdface.shading.skin import SKIN_RHO_D
from usdface.usd import albedo as usdalbedo
from usdface.usd import basemesh
from usdface.usd import mesh as usdmesh
from usdface.usd import stage as usdstage

LEVEL, PROXY_LEVEL = 2, 1


@pytest.fixture(scope="module")
def skin():
    """The base mesh written as a skin at level 2 with a proxy at level 1, displaced along its limit normals."""
    face = basemesh.load_base_mesh(usdmesh.os.path.join(usdmesh.os.path.dirname(usdmesh.__file__), "..",
                                                        "resources", "base.usda"))
    levels = loop.subdivision_levels(face.faces, len(face.points), face.sharp_edges, LEVEL, uv=face.uv)
    fine = levels[-1]
    q = fine.matrix @ face.points
    limit = loop.limit_matrix(fine.faces, fine.n_vertices, fine.sharp_edges) @ q
    normals = loop.limit_normals(fine.faces, q, fine.sharp_edges)
    rng = np.random.default_rng(np.random.SeedSequence(13))
    disp = rng.uniform(-1.0, 1.0, fine.n_vertices)
    err = rng.uniform(0.0, 3.0, fine.n_vertices)
    stage = usdstage.new_stage()
    usdmesh.write_skin(stage, face, LEVEL, points_fine=limit + disp[:, None] * normals,
                       primvars={"displacement": disp, "fitError": err},
                       display_color=usdmesh.error_colors(err), proxy_level=PROXY_LEVEL)
    return {"stage": stage, "face": face, "disp": disp, "err": err, "n_render": fine.n_vertices}


def _select(stage, path, vset, name):
    stage.GetPrimAtPath(path).GetVariantSet(vset).SetVariantSelection(name)


def test_the_proxy_is_the_level_k_limit_surface_displaced_at_its_vertices(skin):
    face, stage = skin["face"], skin["stage"]
    # independent: level 1 refined on its own, its own limit operator and limit normals
    lv = loop.subdivision_levels(face.faces, len(face.points), face.sharp_edges, PROXY_LEVEL, uv=face.uv)[-1]
    q1 = lv.matrix @ face.points
    limit1 = loop.limit_matrix(lv.faces, lv.n_vertices, lv.sharp_edges) @ q1
    n1 = loop.limit_normals(lv.faces, q1, lv.sharp_edges)
    want = limit1 + skin["disp"][:lv.n_vertices, None] * n1
    proxy = UsdGeom.Mesh(stage.GetPrimAtPath(usdstage.PROXY))
    got = np.array(proxy.GetPointsAttr().Get())
    assert got.shape == (lv.n_vertices, 3) and lv.n_vertices < skin["n_render"]
    np.testing.assert_allclose(got, want, atol=2e-4)  # float32 points, ~100 mm face
    np.testing.assert_array_equal(np.array(proxy.GetFaceVertexIndicesAttr().Get()).reshape(-1, 3), lv.faces)
    pv = UsdGeom.PrimvarsAPI(proxy)
    np.testing.assert_allclose(np.array(pv.GetPrimvar("fitError").Get()), skin["err"][:lv.n_vertices], rtol=1e-6)
    st = pv.GetPrimvar("st")
    assert st.GetInterpolation() == UsdGeom.Tokens.faceVarying
    np.testing.assert_allclose(np.array(st.Get()), lv.uv, atol=1e-6)
    nrm = np.array(proxy.GetNormalsAttr().Get())
    np.testing.assert_allclose(np.linalg.norm(nrm, axis=1), 1.0, atol=1e-5)
    assert np.median(np.einsum("ij,ij->i", nrm, n1)) > 0.99  # the displaced surface's normals, near the limit's
    assert proxy.GetPrim().GetAttribute("usdface:subdivisionLevel").Get() == PROXY_LEVEL
    targets = UsdGeom.Imageable(stage.GetPrimAtPath(usdstage.RENDER)).GetProxyPrimRel().GetTargets()
    assert targets == [Sdf.Path(usdstage.PROXY)]


def test_lod_variants_own_the_purposes_and_visibility(skin):
    stage = skin["stage"]
    layer = stage.GetRootLayer()
    for path in (usdstage.RENDER, usdstage.PROXY):  # no local opinion: it would beat every variant (LIVRPS)
        for name in ("purpose", "visibility"):
            assert layer.GetPropertyAtPath(f"{path}.{name}") is None
    want = {"full": {usdstage.RENDER: ("render", "inherited"), usdstage.PROXY: ("proxy", "inherited")},
            "proxy": {usdstage.RENDER: ("default", "invisible"), usdstage.PROXY: ("default", "inherited")}}
    assert stage.GetPrimAtPath(usdstage.SKIN).GetVariantSet("lod").GetVariantSelection() == "full"
    for sel, meshes in want.items():
        _select(stage, usdstage.SKIN, "lod", sel)
        for path, (purpose, vis) in meshes.items():
            img = UsdGeom.Imageable(stage.GetPrimAtPath(path))
            assert (img.ComputePurpose(), img.ComputeVisibility()) == (purpose, vis), (sel, path)
    _select(stage, usdstage.SKIN, "lod", "full")


def test_display_color_variants_switch(skin):
    stage = skin["stage"]
    for path in (usdstage.RENDER, usdstage.PROXY):
        n = len(UsdGeom.Mesh(stage.GetPrimAtPath(path)).GetPointsAttr().Get())
        vset = stage.GetPrimAtPath(path).GetVariantSet("displayColor")
        assert vset.GetVariantNames() == ["fitError", "skin"] and vset.GetVariantSelection() == "skin"
        assert stage.GetRootLayer().GetPropertyAtPath(f"{path}.primvars:displayColor") is None
        pv = UsdGeom.PrimvarsAPI(stage.GetPrimAtPath(path))
        dc = pv.GetPrimvar("displayColor")
        assert dc.GetInterpolation() == UsdGeom.Tokens.constant
        np.testing.assert_allclose(np.array(dc.Get()), [SKIN_RHO_D], atol=1e-6)
        vset.SetVariantSelection("fitError")
        dc = pv.GetPrimvar("displayColor")
        assert dc.GetInterpolation() == UsdGeom.Tokens.vertex
        np.testing.assert_allclose(np.array(dc.Get()), usdmesh.error_colors(skin["err"][:n]), atol=1e-6)
        assert pv.GetPrimvar("fitError")  # its own primvar, whatever the variant
        vset.SetVariantSelection("skin")


def test_albedo_colours_go_inside_the_skin_variant(skin, tmp_path):
    geometry = tmp_path / "geometry.usda"
    skin["stage"].GetRootLayer().Export(str(geometry))
    H = W = 64
    rng = np.random.default_rng(np.random.SeedSequence(5))
    albedo = rng.uniform(0.1, 0.9, (H, W, 3))
    uv_sets = usdalbedo.skin_uv_sets(geometry)
    assert set(uv_sets) == {usdstage.RENDER, usdstage.PROXY}
    over = usdstage.new_stage()
    usdalbedo.write_display_colors(over, albedo, uv_sets)
    over.GetRootLayer().Export(str(tmp_path / "albedo.usda"))
    root = Sdf.Layer.CreateNew(str(tmp_path / "root.usda"))
    root.subLayerPaths = ["./albedo.usda", "./geometry.usda"]
    root.Save()
    stage = Usd.Stage.Open(str(tmp_path / "root.usda"))
    for path, (uv, uv_idx) in uv_sets.items():
        dc = UsdGeom.PrimvarsAPI(stage.GetPrimAtPath(path)).GetPrimvar("displayColor")
        assert dc.GetInterpolation() == UsdGeom.Tokens.faceVarying
        corners = uv[uv_idx.ravel()]
        # independent: the texel grid's bilinear interpolation through scipy
        from scipy.interpolate import RegularGridInterpolator

        rows, cols = (np.arange(H) + 0.5) / H, (np.arange(W) + 0.5) / W
        want = np.stack([RegularGridInterpolator((rows, cols), albedo[..., c], bounds_error=False, fill_value=None)(
            np.stack([np.clip(1 - corners[:, 1], rows[0], rows[-1]), np.clip(corners[:, 0], cols[0], cols[-1])],
                     axis=1)) for c in range(3)], axis=1)
        np.testing.assert_allclose(np.array(dc.ComputeFlattened()), want, atol=1e-5)
        stage.GetPrimAtPath(path).GetVariantSet("displayColor").SetVariantSelection("fitError")
        dc = UsdGeom.PrimvarsAPI(stage.GetPrimAtPath(path)).GetPrimvar("displayColor")
        assert dc.GetInterpolation() == UsdGeom.Tokens.vertex  # the geometry layer's heat map, untouched


def test_the_adapter_renders_the_mesh_the_lod_selects(skin):
    from usdface.render import adapter

    stage = skin["stage"]
    counts = {}
    for sel in ("full", "proxy"):
        _select(stage, usdstage.SKIN, "lod", sel)
        prims, _ = adapter.renderable_prims(stage, Usd.TimeCode.Default())
        counts[sel] = [str(p.GetPath()) for p in prims]
        with pytest.warns(UserWarning):  # no camera, no light: a default framing
            build = adapter.build_scene(stage, resolution=(8, 8), spp=1)
        assert [m[0] for m in build.meshes] == counts[sel]  # (path, points, triangles, material kind)
        mesh = UsdGeom.Mesh(stage.GetPrimAtPath(counts[sel][0]))
        assert build.meshes[0][2] == len(mesh.GetFaceVertexCountsAttr().Get())
    assert counts == {"full": [usdstage.RENDER], "proxy": [usdstage.PROXY]}  # never both, never the guide
    _select(stage, usdstage.SKIN, "lod", "full")


def test_the_material_layer_binds_the_skin_to_both_meshes(skin, tmp_path):
    """Found in review: only the Mesh was bound, so usdview (which shows proxy purpose by default) showed an
    unshaded proxy and ``lod=proxy`` rendered it with the fallback diffuse."""
    from pxr import UsdShade

    from conftest import run_stage
    from usdface.render import adapter

    skin["stage"].GetRootLayer().Export(str(tmp_path / "geometry.usda"))
    run_stage("material", {}, tmp_path / "material.usda")
    root = usdstage.compose_root(tmp_path / "face.usda", [tmp_path / "material.usda", tmp_path / "geometry.usda"])
    stage = Usd.Stage.Open(str(root))
    for path in (usdstage.RENDER, usdstage.PROXY):
        bound, _ = UsdShade.MaterialBindingAPI(stage.GetPrimAtPath(path)).ComputeBoundMaterial()
        assert bound and str(bound.GetPath()) == "/Face/Looks/Skin", path
    _select(stage, usdstage.SKIN, "lod", "proxy")
    with pytest.warns(UserWarning):  # no camera, no light
        build = adapter.build_scene(stage, resolution=(8, 8), spp=1)
    assert [(m[0], m[3]) for m in build.meshes] == [(usdstage.PROXY, "lafortune")]
