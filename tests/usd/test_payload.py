"""The root's model structure: /Face a component model with assetInfo, heavy layers behind a payload in
``<stem>.payload.usda`` with the strength order and time offsets kept, an assembly that references the face
twice, and payload layers checked like sublayers (a corrupt one is a one-line error)."""

from __future__ import annotations

import pytest
from pxr import Kind, Sdf, Usd, UsdGeom

from composition import assert_same_composition
from conftest import octahedron, run_stage
from usdface.errors import UsdFaceError
from usdface.usd import stage as S
from usdface.usd import validate
from usdface.version import __version__


def _layer(path, build):
    stage = S.new_stage()
    build(stage)
    S.save_atomic(stage, path)
    return path


def _material(stage):
    UsdGeom.Scope.Define(stage, "/Face/Looks")
    stage.DefinePrim("/Face/Looks/Skin", "Material").CreateAttribute("who", Sdf.ValueTypeNames.String).Set("mat")
    stage.OverridePrim("/Face/Thing").CreateAttribute("who", Sdf.ValueTypeNames.String).Set("material")


def _geometry(stage):
    p, f = octahedron()
    mesh = UsdGeom.Mesh.Define(stage, "/Face/Skin/Mesh")
    mesh.CreatePointsAttr(p.tolist())
    mesh.CreateFaceVertexCountsAttr([3] * len(f))
    mesh.CreateFaceVertexIndicesAttr(f.ravel().tolist())
    thing = UsdGeom.Xform.Define(stage, "/Face/Thing").GetPrim()
    thing.CreateAttribute("who", Sdf.ValueTypeNames.String).Set("geometry")
    thing.CreateAttribute("depth", Sdf.ValueTypeNames.Double).Set(1.0)


def _motion(stage):  # time-sampled points of the mesh (its own take: 30 fps, frames 0..4)
    p, _ = octahedron()
    attr = UsdGeom.Mesh(stage.OverridePrim("/Face/Skin/Mesh")).CreatePointsAttr()
    for t in range(5):
        attr.Set((p * (1 + 0.1 * t)).tolist(), t)
    stage.GetRootLayer().timeCodesPerSecond = 30
    stage.GetRootLayer().startTimeCode, stage.GetRootLayer().endTimeCode = 0, 4


def _head(stage):  # light, with a prim outside /Face and an animated /Face transform (60 fps)
    op = UsdGeom.Xformable(stage.GetPrimAtPath("/Face")).AddTranslateOp()
    for t in range(3):
        op.Set((float(t), 0.0, 0.0), t)
    cam = UsdGeom.Camera.Define(stage, "/Capture/Camera")
    cam.CreateFocalLengthAttr(350.0)
    cam.AddTranslateOp().Set((0.0, 0.0, 500.0))
    stage.OverridePrim("/Face/Thing").CreateAttribute("depth", Sdf.ValueTypeNames.Double).Set(2.0)
    stage.GetRootLayer().timeCodesPerSecond = 60
    stage.GetRootLayer().startTimeCode, stage.GetRootLayer().endTimeCode = 0, 2


@pytest.fixture
def layers(tmp_path):
    d = tmp_path / "asset"
    d.mkdir()
    return [_layer(d / "material.usda", _material), _layer(d / "motion.usdc", _motion),
            _layer(d / "head.usda", _head), _layer(d / "geometry.usdc", _geometry)]


def test_heavy_layers_go_behind_a_payload_in_their_order(layers, tmp_path):
    d = layers[0].parent
    assert [S.is_heavy(Sdf.Layer.FindOrOpen(str(p))) for p in layers] == [False, True, False, True]
    # the head layer starts 0.5 s later: its offset must travel with it into the payload layer
    root_path = S.compose_root(d / "face.usda", layers, offsets={"head.usda": 0.5})
    root = Sdf.Layer.FindOrOpen(str(root_path))
    payload = Sdf.Layer.FindOrOpen(str(d / "face.payload.usda"))
    assert list(root.subLayerPaths) == ["./material.usda"]
    # the light head layer is weaker than the heavy motion layer: it goes into the payload too
    assert list(payload.subLayerPaths) == ["./motion.usdc", "./head.usda", "./geometry.usdc"]
    assert payload.subLayerOffsets[1].offset == pytest.approx(0.5 * 60)
    assert payload.timeCodesPerSecond == root.timeCodesPerSecond == 60
    face = root.GetPrimAtPath("/Face")
    assert face.specifier == Sdf.SpecifierDef and face.typeName == "Xform"
    assert face.GetInfo("kind") == Kind.Tokens.component
    assert dict(face.assetInfo) == {"name": "face", "version": __version__,
                                    "identifier": Sdf.AssetPath("./face.usda")}
    assert list(face.payloadList.explicitItems) == [Sdf.Payload("./face.payload.usda")]
    assert list(root.GetPrimAtPath("/Capture").payloadList.explicitItems) == \
        [Sdf.Payload("./face.payload.usda", "/Capture")]
    values = assert_same_composition(root_path, tmp_path)
    assert values["/Face/Thing.who"] == [(None, "material")] and values["/Face/Thing.depth"] == [(None, 2.0)]
    assert len(values["/Face/Skin/Mesh.points"]) == 5  # motion's 5 samples at 30 fps, now at 60 fps
    assert values["/Face/Skin/Mesh.points"][1][0] == pytest.approx(2.0)
    assert values["/Face.xformOp:translate"][0][0] == pytest.approx(30.0)  # the head's take, 0.5 s later
    assert "/Capture/Camera.focalLength" in values
    stage = S.open_stage(root_path)
    problems = validate.check_stage(stage)
    assert [p for p in problems if p.severity == validate.ERROR] == []
    assert not [p for p in problems if "head motion" in p.message]  # the face's own head motion is no override
    # unloaded: the model and the light layers' opinions; no mesh, no camera, no head motion
    stage = Usd.Stage.Open(str(root_path), Usd.Stage.LoadNone)
    assert Usd.ModelAPI(stage.GetPrimAtPath("/Face")).GetKind() == Kind.Tokens.component
    assert not [p for p in stage.Traverse() if p.IsA(UsdGeom.Mesh)] and not stage.GetPrimAtPath("/Capture/Camera")
    assert stage.GetPrimAtPath("/Face/Looks").IsA(UsdGeom.Scope)


def test_no_heavy_layer_no_payload_and_all_heavy_no_sublayer(layers, tmp_path):
    d = layers[0].parent
    r, p, m = S.root_layers(d / "light.usda", [layers[0], layers[2]], asset_name="alice", version="2.1")
    assert p is None and len(r.subLayerPaths) == 2 and not r.GetPrimAtPath("/Face").hasPayloads
    assert dict(r.GetPrimAtPath("/Face").assetInfo)["version"] == "2.1" and m["payload_layers"] == 0
    r, p, m = S.root_layers(d / "heavy.usda", [layers[3], layers[0]])
    assert len(r.subLayerPaths) == 0 and list(p.subLayerPaths) == ["./geometry.usdc", "./material.usda"]
    r, p, _ = S.root_layers(d / "old.usda", layers, payload=False)
    assert p is None and len(r.subLayerPaths) == 4
    old, _ = S.root_layer(d / "old.usda", layers)  # the old interface: every layer a sublayer
    assert len(old.subLayerPaths) == 4


def test_compose_stage_commits_the_payload_layer_and_validates(layers, tmp_path):
    d = layers[0].parent
    r = run_stage("compose", {"layers": layers}, d / "face.usda", version="3")
    assert r.products["payload"] == d / "face.payload.usda" and (d / "face.payload.usda").is_file()
    assert not list(d.glob("*.tmp*")) and r.metrics["payload_layers"] == 3
    stage = S.open_stage(d / "face.usda")
    assert stage.GetPrimAtPath("/Face").GetAssetInfo()["version"] == "3"
    assert stage.GetPrimAtPath("/Face/Skin/Mesh").IsA(UsdGeom.Mesh)
    # a second compose without a payload removes the old payload layer (it is this output's stale product)
    r = run_stage("compose", {"layers": layers}, d / "face.usda", no_payload=True)
    assert "payload" not in r.products and not (d / "face.payload.usda").exists()
    assert len(Sdf.Layer.OpenAsAnonymous(str(d / "face.usda")).subLayerPaths) == 4


def test_check_says_when_looks_is_not_a_scope(tmp_path, cli):
    for kind, want in (("Xform", "error"), ("", "warning")):
        stage = S.new_stage()
        stage.DefinePrim("/Face/Looks", kind)
        path = S.save_atomic(stage, tmp_path / f"looks{kind}.usda")
        found = [p for p in validate.check_file(path) if p.where == "/Face/Looks"]
        assert [(p.severity, "must be a Scope" in p.message) for p in found] == [(want, True)]
    r = cli("check", tmp_path / "looksXform.usda")
    assert r.returncode != 0 and "/Face/Looks" in r.stdout + r.stderr


def _scene(tmp_path, place_on_parent=True):
    """An assembly ``/World`` of two faces (the fixture's asset, whose head layer animates ``/Face``'s
    translate), placed through a parent Xform (``/World/<name>`` a translated group model, ``/World/<name>/Face``
    referencing face.usda), or (``place_on_parent=False``) with a translate op on the referencing prim."""
    path = tmp_path / ("scene.usda" if place_on_parent else "old_scene.usda")
    scene = Usd.Stage.CreateNew(str(path), Usd.Stage.LoadNone)
    UsdGeom.SetStageMetersPerUnit(scene, 0.001)
    scene.SetTimeCodesPerSecond(60)  # the asset's rate: a reference maps time codes by the ratio of the rates
    world = UsdGeom.Xform.Define(scene, "/World")
    Usd.ModelAPI(world.GetPrim()).SetKind(Kind.Tokens.assembly)
    for name, x in PLACES.items():
        parent = UsdGeom.Xform.Define(scene, f"/World/{name}")
        if place_on_parent:  # a group model: the model hierarchy stays contiguous down to the component
            Usd.ModelAPI(parent.GetPrim()).SetKind(Kind.Tokens.group)
        face = UsdGeom.Xform.Define(scene, f"/World/{name}/Face") if place_on_parent else parent
        face.GetPrim().GetReferences().AddReference("./asset/face.usda")
        (parent if place_on_parent else face).AddTranslateOp().Set((x, 0.0, 0.0))
    scene.GetRootLayer().Save()
    return path


PLACES = {"Alice": -200.0, "Bob": 200.0}


def test_assembly_of_two_faces_finds_two_component_models_and_loads_meshes_on_demand(layers, tmp_path):
    d = layers[0].parent
    S.compose_root(d / "face.usda", layers)
    stage = Usd.Stage.Open(str(_scene(tmp_path)), Usd.Stage.LoadNone)
    models = [p for p in stage.Traverse(Usd.PrimIsModel) if Usd.ModelAPI(p).GetKind() == Kind.Tokens.component]
    assert [str(p.GetPath()) for p in models] == ["/World/Alice/Face", "/World/Bob/Face"]
    assert all(p.GetAssetInfo()["name"] == "face" for p in models)
    meshes = lambda: [str(p.GetPath()) for p in stage.Traverse() if p.IsA(UsdGeom.Mesh)]  # noqa: E731
    assert meshes() == [] and all(p.HasPayload() for p in models)
    stage.Load("/World/Alice/Face")
    assert meshes() == ["/World/Alice/Face/Skin/Mesh"]
    stage.Load()
    assert meshes() == ["/World/Alice/Face/Skin/Mesh", "/World/Bob/Face/Skin/Mesh"]
    assert len(UsdGeom.Mesh(stage.GetPrimAtPath("/World/Bob/Face/Skin/Mesh")).GetPointsAttr().GetTimeSamples()) == 5


def test_an_assembly_keeps_each_faces_head_motion(layers, tmp_path):
    """World position of a skin vertex in each instance = placement + the head's translate (t, 0, 0) at root
    time t (the fixture's head layer) + the vertex (the asset's own points at t); the old placement (a
    translate op on the referencing prim) drops the head motion, and usdface check says so."""
    d = layers[0].parent
    S.compose_root(d / "face.usda", layers)
    asset = Usd.Stage.Open(str(d / "face.usda"))
    stage = Usd.Stage.Open(str(_scene(tmp_path)))
    cache = lambda t: UsdGeom.XformCache(t)  # noqa: E731
    for name, x in PLACES.items():
        mesh = UsdGeom.Mesh(stage.GetPrimAtPath(f"/World/{name}/Face/Skin/Mesh"))
        for t in (0.0, 2.0):
            local = asset.GetPrimAtPath("/Face/Skin/Mesh").GetAttribute("points").Get(t)[1]
            world = cache(t).GetLocalToWorldTransform(mesh.GetPrim()).Transform(mesh.GetPointsAttr().Get(t)[1])
            assert tuple(world) == pytest.approx((x + t + local[0], local[1], local[2]), abs=1e-5)
    assert not [p for p in validate.check_stage(stage) if "head motion" in p.message]
    # the defect this guards against: the referencing prim's own xformOpOrder hides /Face's head motion
    stage = Usd.Stage.Open(str(_scene(tmp_path, place_on_parent=False)))
    mesh = stage.GetPrimAtPath("/World/Alice/Skin/Mesh")
    world = UsdGeom.XformCache(2.0).GetLocalToWorldTransform(mesh)
    assert world.ExtractTranslation()[0] == pytest.approx(-200.0)  # no head motion: x + 0, not x + 2
    found = [p for p in validate.check_stage(stage) if "head motion" in p.message]
    assert [(p.severity, p.where) for p in found] == [(validate.WARNING, "/World/Alice"),
                                                       (validate.WARNING, "/World/Bob")]
    assert "xformOp:translate" in found[0].message and "parent prim" in found[0].message


def test_heavy_array_overs_go_behind_the_payload(tmp_path):
    """An over (inside a variant, as the albedo layer's displayColor) of an array longer than 4096 elements,
    as a default or a time sample, makes a layer heavy; 4096 elements do not."""
    import numpy as np
    from pxr import Vt

    held = []  # the stages, so that their layers stay alive

    def layer(n, sampled=False):
        stage = S.new_stage()
        held.append(stage)
        prim = stage.OverridePrim("/Face/Skin/Mesh")
        vs = prim.GetVariantSets().AddVariantSet("displayColor")
        vs.AddVariant("skin")
        vs.SetVariantSelection("skin")
        with vs.GetVariantEditContext():
            attr = prim.CreateAttribute("primvars:displayColor", Sdf.ValueTypeNames.Color3fArray)
            value = Vt.Vec3fArray.FromNumpy(np.full((n, 3), 0.5, np.float32))
            attr.Set(value, 1.0) if sampled else attr.Set(value)
            prim.CreateAttribute("note", Sdf.ValueTypeNames.String).Set("x" * 10000)  # not an array
        return stage.GetRootLayer()

    assert [S.is_heavy(layer(n)) for n in (4096, 4097)] == [False, True]
    assert [S.is_heavy(layer(n, sampled=True)) for n in (4096, 4097)] == [False, True]


@pytest.mark.parametrize("which", ["face.payload.usda", "geometry.usdc"])
def test_a_corrupt_payload_layer_is_a_one_line_error(layers, which, cli):
    d = layers[0].parent
    S.compose_root(d / "face.usda", layers)
    data = (d / which).read_bytes()
    (d / which).write_bytes(data[:len(data) // 2] + b"\0garbage(" * 8)
    with pytest.raises(UsdFaceError) as info:
        S.open_stage(d / "face.usda")
    assert which in str(info.value) and "\n" not in str(info.value)
    r = cli("check", d / "face.usda")  # usdface check reads the payload's layers too
    assert r.returncode == 1 and which in r.stdout + r.stderr and "Traceback" not in r.stderr
