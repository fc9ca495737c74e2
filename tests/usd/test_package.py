"""``usdface package``: a usdz with every dependency once at its place (the root with a payload arc), USD's usdz
validators, atomic writes and one-line errors, the same picture as the unpackaged asset, the ARKit profile and
Blender's import."""

from __future__ import annotations

import os
import zipfile

import numpy as np
import pytest

import usdface  # noqa: F401
from tests.albedo import test_albedo_layer as albedo_fixture
from tests.conftest import bpy_skip_reason, run_bpy, run_cli, run_stage

RES, SPP = 64, 8


def _asset(folder):
    """A small face asset in ``folder``: face.usda sublayers albedo.usda (textureFormat exr/tx variants) and
    material.usda (whose shader definition is shaders/LafortuneSkin.usda) and loads geometry.usda through
    ``payload = @./face.payload.usda@`` on /Face; shot.usda (camera and a light) beside it."""
    from pxr import Sdf

    from usdface.usd import albedo as usdalbedo
    from usdface.usd import stage as usdstage

    (folder / ".usdface").mkdir()
    (folder / ".usdface" / "lock").touch()
    run_stage("material", {}, folder / "material.usda")
    albedo_fixture._geometry_layer(folder / "geometry.usda")
    albedo_fixture._shot_layer(folder / "shot.usda")
    rng = np.random.default_rng(np.random.SeedSequence(5))
    colours = rng.uniform(0.1, 0.9, (4, 4, 3)).astype(np.float32)
    checker = ((np.add.outer(np.arange(4), np.arange(4)) % 2) == 0).astype(np.float32)
    s = usdstage.new_stage()
    usdalbedo.write_albedo_layer(s, albedo_fixture._textures(folder, colours, checker, "c"))
    usdstage.save_atomic(s, folder / "albedo.usda")
    payload = Sdf.Layer.CreateNew(str(folder / "face.payload.usda"))
    payload.subLayerPaths.append("./geometry.usda")
    payload.defaultPrim = "Face"
    payload.Save()
    root = Sdf.Layer.CreateNew(str(folder / "face.usda"))
    root.subLayerPaths = ["./albedo.usda", "./material.usda"]
    root.defaultPrim = "Face"
    root.pseudoRoot.SetInfo("metersPerUnit", 0.001)
    root.pseudoRoot.SetInfo("upAxis", "Y")
    face = Sdf.CreatePrimInLayer(root, "/Face")
    face.specifier, face.typeName = Sdf.SpecifierDef, "Xform"
    face.payloadList.Prepend(Sdf.Payload("./face.payload.usda"))
    root.Save()
    return folder / "face.usda"


@pytest.fixture(scope="module")
def asset(tmp_path_factory):
    from usdface.usd import package

    folder = tmp_path_factory.mktemp("package")
    root = _asset(folder)
    result = package.package(root, folder / "face.usdz")
    return {"folder": folder, "root": root, "usdz": folder / "face.usdz", "result": result}


def test_every_dependency_once_at_its_place_root_first(asset):
    names = zipfile.ZipFile(asset["usdz"]).namelist()
    assert names[0] == "face.usda"
    assert sorted(names) == sorted(
        ["face.usda", "face.payload.usda", "albedo.usda", "material.usda", "geometry.usda",
         "shaders/LafortuneSkin.usda"]
        + [f"textures/{n}" for n in ("albedo_c.exr", "albedo_c.png", "specular_c.exr", "specular_c.png",
                                     "confidence_c.exr")])
    assert len(set(names)) == len(names)
    for n in names:  # no folder twice in a path (CreateNewUsdzPackage's shaders/shaders/ in earlier releases)
        parts = n.split("/")[:-1]
        assert len(set(parts)) == len(parts), n
    # the .tx files are not a usdz file type: their variant is left out, said so
    assert any("textureFormat=tx" in n for n in asset["result"]["notes"])
    # every dependency of the package resolves inside the package
    from pxr import Sdf, UsdUtils

    layers, assets, unresolved = UsdUtils.ComputeAllDependencies(Sdf.AssetPath(str(asset["usdz"])))
    assert not unresolved
    inside = [x.identifier for x in layers] + list(assets)
    assert all(p.startswith(str(asset["usdz"]) + "[") for p in inside[1:]), inside
    assert len(inside) == len(names)
    # the shader definition's own path stays ./LafortuneSkin.usda next to it (not shaders/shaders/)
    shader = Sdf.Layer.FindOrOpen(f"{asset['usdz']}[shaders/LafortuneSkin.usda]")
    from pxr import Ar

    own = shader.GetAttributeAtPath("/LafortuneSkin.info:usdface:sourceAsset").default.path
    assert own == "./LafortuneSkin.usda"
    assert str(Ar.GetResolver().Resolve(shader.ComputeAbsolutePath(own))) == \
        f"{asset['usdz']}[shaders/LafortuneSkin.usda]"


def test_package_validates_and_loads_its_payload(asset):
    from pxr import Usd, UsdGeom

    from usdface.usd import package, validate

    assert package.usdz_problems(asset["usdz"]) == []
    problems = validate.check_file(asset["usdz"])
    assert not [p for p in problems if p.severity == validate.ERROR], problems
    assert not [p for p in problems if "usdUtilsValidators" in str(p)], problems
    unloaded = Usd.Stage.Open(str(asset["usdz"]), Usd.Stage.LoadNone)
    assert not unloaded.GetPrimAtPath("/Face/Skin/Mesh").IsA(UsdGeom.Mesh)  # (the material layer's over only)
    st = Usd.Stage.Open(str(asset["usdz"]))
    assert UsdGeom.Mesh(st.GetPrimAtPath("/Face/Skin/Mesh")).GetPointsAttr().Get() is not None


def test_atomic_write_and_one_line_errors(asset, tmp_path):
    import shutil

    folder = tmp_path / "broken"
    shutil.copytree(asset["folder"], folder, ignore=shutil.ignore_patterns(".usdface", "*.usdz"))
    out = folder / "face.usdz"
    out.write_bytes(b"the old package")
    os.unlink(folder / "textures" / "albedo_c.png")
    r = run_cli("package", folder / "face.usda", "-o", out)
    assert r.returncode == 1 and "Traceback" not in r.stderr, r.stderr
    assert len(r.stderr.strip().splitlines()) == 1 and "missing dependency" in r.stderr \
        and "albedo_c.png" in r.stderr, r.stderr
    assert out.read_bytes() == b"the old package"
    assert not [p for p in folder.iterdir() if "usdface~" in p.name]   # no temporary file left
    os.unlink(folder / "geometry.usda")  # behind the payload
    r = run_cli("package", folder / "face.usda", "-o", out)
    assert r.returncode == 1 and "geometry.usda" in r.stderr, r.stderr
    r = run_cli("package", folder / "shot.usda", "-o", folder / "x.zip")
    assert r.returncode == 1 and len(r.stderr.strip().splitlines()) == 1, r.stderr
    (folder / "garbage.usda").write_text("not a layer")
    r = run_cli("package", folder / "garbage.usda", "-o", out)
    assert r.returncode == 1 and len(r.stderr.strip().splitlines()) == 1 and "garbage.usda" in r.stderr, r.stderr
    r = run_cli("package", folder / "nothere.usda", "-o", out)
    assert r.returncode == 1 and "nothere.usda" in r.stderr, r.stderr
    assert out.read_bytes() == b"the old package"


def _view(folder, name, asset_file):
    from pxr import Sdf

    layer = Sdf.Layer.CreateNew(str(folder / name))
    layer.subLayerPaths = ["./shot.usda", f"./{asset_file}"]
    layer.Save()
    return folder / name


def test_package_renders_the_same_picture(asset):
    pytest.importorskip("mitsuba")
    from pxr import Usd

    from usdface.render.adapter import render_stage

    def render(path, seed=0):
        st = Usd.Stage.Open(str(path))
        img, build, _ = render_stage(st, camera="/Shot/Camera", resolution=(RES, RES), spp=SPP, seed=seed)
        return img.astype(np.float64), build

    packed, build = render(_view(asset["folder"], "view_usdz.usda", "face.usdz"))
    plain, _ = render(_view(asset["folder"], "view_usda.usda", "face.usda"))
    again, _ = render(_view(asset["folder"], "view_usda.usda", "face.usda"))
    assert plain.mean() > 0.01  # the face is lit and seen
    # the texture came from inside the package (and it is the Lafortune skin with both maps)
    assert build.scene and packed.shape == plain.shape
    noise = np.abs(again - plain).max()
    diff = np.abs(packed - plain)
    # same seed, same scene: as close as two renders of the unpackaged asset are (identical when they are)
    assert diff.max() <= max(noise, 1e-6), (diff.max(), noise)


def test_arkit_profile(asset, tmp_path):
    from pxr import Usd, UsdShade

    from usdface.usd import package

    out = tmp_path / "face_arkit.usdz"
    result = package.package(asset["root"], out, arkit=True)
    names = zipfile.ZipFile(out).namelist()
    # the preview's specular map feeds nothing (the metallic workflow has no per-texel F0): not packed
    assert names == ["face.usdc", "textures/albedo_c.png"], names
    assert package.usdz_problems(out) == [] and package.arkit_problems(out) == []
    from usdface.usd import validate

    assert not [p for p in validate.check_file(out) if p.severity == validate.ERROR]
    st = Usd.Stage.Open(str(out))
    assert st.GetPrimAtPath("/Face/Skin/Mesh")    # the payload's geometry is flattened in
    mat = UsdShade.Material(st.GetPrimAtPath("/Face/Looks/Skin"))
    assert mat.ComputeSurfaceSource()[0].GetPath().name == "Preview"
    assert not st.GetPrimAtPath("/Face/Looks/Skin/Lafortune") and result["notes"]
    # the full package is not ARKit's profile: the checks say why
    assert package.arkit_problems(asset["usdz"])


def test_blender_imports_the_package(asset):
    reason = bpy_skip_reason()
    if reason:
        pytest.skip(reason)
    script = r"""
import json, sys, bpy
bpy.ops.wm.read_factory_settings(use_empty=True)
bpy.ops.wm.usd_import(filepath=sys.argv[-1])
out = {"meshes": [o.name for o in bpy.data.objects if o.type == "MESH"], "images": {}}
for o in bpy.data.objects:
    if o.type == "MESH":
        out["vertices"] = len(o.data.vertices)
        out["uv"] = len(o.data.uv_layers)
for img in bpy.data.images:
    out["images"][img.name] = {"size": list(img.size), "packed": img.packed_file is not None}
for mat in bpy.data.materials:
    if mat.use_nodes:
        for node in mat.node_tree.nodes:
            if node.type == "BSDF_PRINCIPLED":
                links = node.inputs["Base Color"].links
                out["base"] = links[0].from_node.type if links else None
print("RESULT " + json.dumps(out))
"""
    got = run_bpy(script, asset["usdz"], cwd=asset["folder"].parent)
    assert len(got["meshes"]) == 1 and got["vertices"] == 25 and got["uv"] == 1, got
    assert got["base"] == "TEX_IMAGE", got
    png = [v for k, v in got["images"].items() if "albedo_c" in k]
    assert png and png[0]["size"] == [4, 4], got


def test_absolute_paths_inside_become_relative_outside_is_refused(asset, tmp_path):
    import shutil

    from pxr import Sdf

    from usdface.errors import UsdFaceError
    from usdface.usd import material, package

    folder = tmp_path / "abs"
    shutil.copytree(asset["folder"], folder, ignore=shutil.ignore_patterns(".usdface", "*.usdz"))
    text = (folder / "material.usda").read_text()
    (folder / "material.usda").write_text(text.replace("@./shaders/", f"@{folder}/shaders/"))
    package.package(folder / "face.usda", folder / "face.usdz")
    packed = Sdf.Layer.FindOrOpen(f"{folder / 'face.usdz'}[material.usda]")
    assert packed.GetAttributeAtPath("/Face/Looks/Skin/Lafortune.info:usdface:sourceAsset").default.path == \
        "./shaders/LafortuneSkin.usda"
    assert f"@{folder}/shaders/" in (folder / "material.usda").read_text()  # the source layer is left as it was
    # the installed package's shader definition (write_skin_material's default) is outside the asset's folder
    (folder / "material.usda").write_text(text.replace("@./shaders/LafortuneSkin.usda@",
                                                       f"@{material.shader_definition_path()}@"))
    before = (folder / "face.usdz").read_bytes()
    with pytest.raises(UsdFaceError, match="outside the asset's folder"):
        package.package(folder / "face.usda", folder / "face.usdz")
    assert (folder / "face.usdz").read_bytes() == before


def test_cli_package_check_shot_render(asset, tmp_path):
    import shutil

    folder = tmp_path / "cli"
    shutil.copytree(asset["folder"], folder, ignore=shutil.ignore_patterns("*.usdz"))
    r = run_cli("package", "face.usda", "-o", "face.usdz", cwd=folder)
    assert r.returncode == 0 and "wrote face.usdz: 11 files" in r.stdout and "textureFormat=tx" in r.stdout, r
    # the package adds no finding of its own: check says of it what it says of the folder (the hand-made
    # test mesh has no FaceMeshAPI and no control mesh, which check warns about in both)
    r = run_cli("check", "face.usdz", cwd=folder)
    plain = run_cli("check", "face.usda", cwd=folder)
    assert r.returncode == 0 and "0 errors" in r.stdout, r.stdout + r.stderr

    def findings(text, name):
        return sorted(line.replace(name, "ROOT", 1) for line in text.splitlines() if line.startswith(name + ":"))

    packed = findings(r.stdout + r.stderr, "face.usdz")
    assert packed and packed == findings(plain.stdout + plain.stderr, "face.usda"), (packed, plain.stdout)
    pytest.importorskip("mitsuba")
    r = run_cli("shot", "face.usdz", "-o", "shot_of_usdz.usda", cwd=folder)
    assert r.returncode == 0, r.stderr
    r = run_cli("render", "shot_of_usdz.usda", "-o", "frame.png", "--spp", "2", "--resolution", "32", "32", cwd=folder)
    assert r.returncode == 0 and (folder / "frame.png").is_file(), r.stderr


def test_value_clips_behind_the_payload_are_packed(asset, tmp_path):
    import shutil

    from pxr import Sdf, Usd, UsdGeom

    from usdface.usd import motion as usdmotion
    from usdface.usd import package
    from usdface.usd import stage as usdstage

    folder = tmp_path / "clips"
    shutil.copytree(asset["folder"], folder, ignore=shutil.ignore_patterns("*.usdz"))
    geometry = Usd.Stage.Open(str(folder / "geometry.usda"))
    pts = np.asarray(UsdGeom.Mesh(geometry.GetPrimAtPath("/Face/Skin/Mesh")).GetPointsAttr().Get(), np.float32)
    F = 25
    wave = pts[None] + np.arange(F, dtype=np.float32)[:, None, None] * np.float32([0, 0, 0.5])
    normals = np.broadcast_to(np.float32([0, 0, 1]), wave.shape).copy()
    layer, made = usdmotion.build_motion(folder / "motion.usdc", np.arange(float(F)), [(wave, normals)], 24.0, 10)
    usdstage.save_atomic(layer, folder / "motion.usdc")
    payload = Sdf.Layer.FindOrOpen(str(folder / "face.payload.usda"))
    payload.subLayerPaths.insert(0, "./motion.usdc")
    payload.Save()
    result = package.package(folder / "face.usda", folder / "face.usdz")
    for p in made.values():
        assert p.relative_to(folder).as_posix() in result["entries"], (p, result["entries"])
    plain, packed = (Usd.Stage.Open(str(folder / n)) for n in ("face.usda", "face.usdz"))
    for t in (3.0, 15.0, 24.0):
        a, b = (np.asarray(UsdGeom.Mesh(s.GetPrimAtPath("/Face/Skin/Mesh")).GetPointsAttr().Get(t)) for s in
                (plain, packed))
        assert np.array_equal(a, b) and np.allclose(a[:, 2], pts[:, 2] + 0.5 * t), t
