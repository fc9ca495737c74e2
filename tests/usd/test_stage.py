"""Layer conventions: metadata, atomic saves, provenance, root composition."""

import os
import pathlib

import numpy as np
import pytest
from pxr import Sdf, Usd, UsdGeom

from usdface.errors import UsdFaceError
from usdface.usd import stage as S
from usdface.usd import validate


def test_new_stage_metadata_and_validation(tmp_path):
    st = S.new_stage()
    path = S.save_atomic(st, tmp_path / "a.usda")
    opened = Usd.Stage.Open(str(path))
    assert UsdGeom.GetStageMetersPerUnit(opened) == pytest.approx(0.001)
    assert UsdGeom.GetStageUpAxis(opened) == UsdGeom.Tokens.y
    assert opened.GetDefaultPrim().GetPath() == Sdf.Path("/Face")
    assert [p for p in validate.check_stage(opened) if p.severity == validate.ERROR] == []


def test_save_atomic_keeps_old_layer_on_failure(tmp_path, monkeypatch):
    path = tmp_path / "layer.usda"
    first = S.new_stage()
    UsdGeom.Xform.Define(first, "/Face/Old")
    S.save_atomic(first, path)
    before = path.read_bytes()

    second = S.new_stage()
    UsdGeom.Xform.Define(second, "/Face/New")
    layer = second.GetRootLayer()

    def export_then_fail(name, *a, **k):
        pathlib.Path(name).write_text("#usda 1.0\n(half")  # a half-written file...
        raise KeyboardInterrupt  # ...and the run is interrupted

    class Proxy:
        def Export(self, name, *a, **k):
            return export_then_fail(name)

    with pytest.raises(KeyboardInterrupt):
        S.save_atomic(Proxy(), path)
    assert path.read_bytes() == before
    assert sorted(os.listdir(tmp_path)) == ["layer.usda"]  # no temporary file left behind
    S.save_atomic(layer, path)
    assert Usd.Stage.Open(str(path)).GetPrimAtPath("/Face/New")


def test_save_atomic_rejects_bad_paths(tmp_path):
    st = S.new_stage()
    with pytest.raises(UsdFaceError, match="not a USD file name"):
        S.save_atomic(st, tmp_path / "a.txt")
    with pytest.raises(UsdFaceError, match="folder does not exist"):
        S.save_atomic(st, tmp_path / "missing" / "a.usda")


def test_usdc_extension_writes_crate(tmp_path):
    path = S.save_atomic(S.new_stage(), tmp_path / "a.usdc")
    assert path.read_bytes()[:8] == b"PXR-USDC"


def test_provenance_round_trip(tmp_path):
    src = tmp_path / "scan.ply"
    src.write_bytes(b"ply\nformat ascii 1.0\n")
    st = S.new_stage()
    S.set_provenance(st, "fit", {"level": 3, "schedule": [1.0, 0.5], "nested": {"d0": 5.0}},
                     {"scan": src}, {"rms_mm": 0.21})
    path = S.save_atomic(st, tmp_path / "g.usda")
    prov = S.get_provenance(Sdf.Layer.FindOrOpen(str(path)))
    assert prov["stage"] == "fit" and prov["tool"] == "usdface"
    assert prov["parameters"]["level"] == 3
    assert list(prov["parameters"]["schedule"]) == [1.0, 0.5]
    assert prov["parameters"]["nested"]["d0"] == 5.0
    import hashlib

    assert prov["inputs"]["scan"]["sha256"] == hashlib.sha256(src.read_bytes()).hexdigest()
    assert prov["metrics"]["rms_mm"] == pytest.approx(0.21)


def test_compose_root_sublayers_strongest_first(tmp_path):
    weak, strong = S.new_stage(), S.new_stage()
    for st, value in ((weak, "weak"), (strong, "strong")):
        prim = UsdGeom.Xform.Define(st, "/Face/Thing").GetPrim()
        prim.CreateAttribute("who", Sdf.ValueTypeNames.String).Set(value)
    (tmp_path / "layers").mkdir()
    w = S.save_atomic(weak, tmp_path / "layers" / "geometry.usda")
    s = S.save_atomic(strong, tmp_path / "layers" / "material.usda")
    root = S.compose_root(tmp_path / "face.usda", [s, w])
    layer = Sdf.Layer.FindOrOpen(str(root))
    assert list(layer.subLayerPaths) == ["./layers/material.usda", "./layers/geometry.usda"]
    stage = Usd.Stage.Open(str(root))
    assert stage.GetPrimAtPath("/Face/Thing").GetAttribute("who").Get() == "strong"
    assert [p for p in validate.check_stage(stage) if p.severity == validate.ERROR] == []
    with pytest.raises(UsdFaceError, match="does not exist"):
        S.compose_root(tmp_path / "face2.usda", [tmp_path / "nope.usda"])
    assert not (tmp_path / "face2.usda").exists()


def _layer(path, who: str, **metadata):
    """A layer of /Face/Thing with ``who`` = ``who`` and the given stage metadata."""
    st = S.new_stage()
    UsdGeom.Xform.Define(st, "/Face/Thing").GetPrim().CreateAttribute("who", Sdf.ValueTypeNames.String).Set(who)
    layer = st.GetRootLayer()
    for key, value in metadata.items():
        layer.pseudoRoot.SetInfo(key, value)
    return S.save_atomic(st, path)


def test_several_layers_open_as_one_stage_strongest_first(tmp_path):
    """An input of several layers (``layers=True``): their composition, the first the strongest, the stage's
    metadata from the strongest layer that authors it; a layer in another frame is refused, naming it."""
    strong = _layer(tmp_path / "mouth.usda", "strong", timeCodesPerSecond=30.0)
    weak = _layer(tmp_path / "eyes.usda", "weak", timeCodesPerSecond=60.0, startTimeCode=5.0)
    stage = S.open_stage([strong, weak])
    assert stage.GetPrimAtPath("/Face/Thing").GetAttribute("who").Get() == "strong"
    assert S.open_stage([weak, strong]).GetPrimAtPath("/Face/Thing").GetAttribute("who").Get() == "weak"
    assert stage.GetTimeCodesPerSecond() == 30.0 and stage.GetStartTimeCode() == 5.0
    assert UsdGeom.GetStageMetersPerUnit(stage) == pytest.approx(0.001) and stage.GetDefaultPrim().GetName() == "Face"
    used = {pathlib.Path(layer.realPath).name for layer in stage.GetUsedLayers() if not layer.anonymous}
    assert used == {"mouth.usda", "eyes.usda"}
    assert S.source_name([strong, weak]) == f"{strong} + {weak}" and S.source_name(strong) == str(strong)
    zup = _layer(tmp_path / "zup.usda", "z", upAxis="Z")
    with pytest.raises(UsdFaceError, match=r"zup\.usda: its upAxis is Z, but mouth\.usda's is Y") as info:
        S.open_stage([strong, zup])
    assert "\n" not in str(info.value)
    cm = _layer(tmp_path / "cm.usda", "cm", metersPerUnit=0.01)
    with pytest.raises(UsdFaceError, match=r"eyes\.usda: its metersPerUnit is 0.001, but cm\.usda's is 0.01"):
        S.open_stage([cm, weak])
    with pytest.raises(UsdFaceError, match=r"missing\.usda: no such file"):
        S.open_stage([strong, tmp_path / "missing.usda"])
    with pytest.raises(UsdFaceError, match=r"mouth\.usda: is given twice among the layers"):
        S.open_stage([strong, weak, strong])
    bad = tmp_path / "bad.usda"
    bad.write_text("#usda 1.0\n(\n  this is not usda\n")
    with pytest.raises(UsdFaceError, match=r"bad\.usda: .*cannot"):
        S.open_stage([strong, bad])


def test_open_stage_errors(tmp_path):
    with pytest.raises(UsdFaceError, match="no such file"):
        S.open_stage(tmp_path / "missing.usda")
    bad = tmp_path / "bad.usda"
    bad.write_text("#usda 1.0\n(\n  this is not usda\n")
    with pytest.raises(UsdFaceError, match="cannot open as USD") as info:
        S.open_stage(bad)
    assert "\n" not in str(info.value)
