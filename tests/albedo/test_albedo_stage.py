"""The albedo stage end to end on the simulator's photographs, against their truth, and its bad inputs.

The chain is the shipped recipe's (``usdface build sample.toml`` up to ``albedo``): subject, fit,
eyes, ``albedo-sample`` (an unseen seed), ``calibrate`` on its board photographs, ``track --fps 0``
with its clicks, ``albedo`` with the bracket and the white card. Small sizes keep it to about a minute.
"""

import json
import shutil

import numpy as np
import pytest

from usdface import pipeline
from usdface.errors import UsdFaceError
from usdface.files import resource_path

SEED = 6
SIZE = 256
SETS = [f"subject.seed={SEED}", f"photos.seed={SEED}", "fit.level=2", "eyes.texture_size=64", "photos.photos=8",
        "photos.width=1280", "photos.height=960", f"photos.texture_size={SIZE}", "photos.board_photos=10",
        "photos.bracket=3", f"albedo.size={SIZE}"]


@pytest.fixture(scope="module")
def build(tmp_path_factory):
    # its own build (not shared): an unseen seed, and the photographs and map sizes its accuracy bounds need
    out = tmp_path_factory.mktemp("albedo_stage") / "build"
    pipeline.build(resource_path("pipelines", "sample.toml"), out, SETS, only=["albedo"], log=lambda m: None)
    return out


def _inputs(d):
    p = d / "photos"
    return {"photos": sorted((p / "photos").glob("photo_*.jpg")), "face": d / "eyes.usdc",
            "camera": p / "camera.json", "lights": p / "lights.json", "poses": p / "poses.usda",
            "hat": p / "hat.json", "bracket": sorted((p / "bracket").glob("exposure_*.jpg")), "card": p / "card.jpg"}


def test_products_layer_and_accuracy(build):
    from pxr import Usd, UsdShade

    from usdface.io.image import read_exr, texture_levels
    from usdface.simulators.evaluate import albedo_errors

    tex = build / "albedo.textures"
    for name in ("albedo.exr", "albedo.png", "albedo.tx", "specular.exr", "specular.png", "specular.tx",
                 "confidence.exr"):
        assert (tex / name).is_file(), name
    assert len(texture_levels(tex / "albedo.tx")) == int(np.log2(SIZE)) + 1
    est, _ = read_exr(tex / "albedo.exr")
    conf, _ = read_exr(tex / "confidence.exr")
    truth, _ = read_exr(build / "photos" / "truth_albedo.exr")
    e = albedo_errors(est, truth, conf[..., 1])
    assert e["texels"] > 0.3 * (truth[..., 0] > 0).sum()  # most of the chart is seen twice or more
    # accurate per channel at this small size (benchmarks/albedo.py measures 1024^2 and 2048^2)
    assert (e["mean_rel"] < 0.05).all(), e
    # the absolute scale (reference sample): within 3.5 % (benchmarks/albedo.py: 1.4-4.4 % at full size, the
    # response's mid-tone error and the flat field's at the frame's edge, where the sample stands)
    assert (np.abs(e["median_ratio"] - 1) < 0.035).all(), e
    # the layer binds the maps to both shaders, over the material layer
    stage = Usd.Stage.Open(str(build / "albedo.usda"))
    lafortune = UsdShade.Shader(stage.GetPrimAtPath("/Face/Looks/Skin/Lafortune"))
    src = lafortune.GetInput("albedo").GetConnectedSource()
    assert src and src[0].GetPath().name == "AlbedoTexture"
    # filled texels are flagged and no texel of the chart is black or NaN
    chart = truth[..., 0] > 0
    assert np.isfinite(est).all() and (est[chart] > 0.05).all()
    filled = conf[..., 2] > 0.5
    assert not (filled & (conf[..., 1] > 0)).any()


def test_per_photograph_gains_follow_the_lights_drift(build):
    """The reference sample's gain per photograph undoes the flash's drift: gain x drift is constant."""
    from usdface.usd.capture import read_head_motion

    state = json.loads(next((build / ".usdface" / "state").glob("*albedo.usda*.json")).read_text())
    truth = json.loads((build / "photos" / "truth.json").read_text())
    gains = np.asarray(state["metrics"]["gains"])
    # the photographs the albedo stage used: those the track stage found the hat in (in the pose layer's order)
    used = [truth["files"].index(f) for f in read_head_motion(build / "photos" / "poses.usda")["files"]]
    assert len(used) == len(gains) == 8 - state["metrics"]["photos_left_out"]
    drift = np.asarray(truth["drift"], np.float64)[used].reshape(len(gains), -1)[:, :1]
    product = gains * drift
    assert np.ptp(product, axis=0).max() / product.mean() < 0.01, (gains, drift)


def _run(inputs, out, **params):
    return pipeline.run_stage("albedo", inputs, out, {"size": 64, "tx": False, **params}, log=lambda m: None)


def _fails(inputs, out, match, **params):
    with pytest.raises(UsdFaceError, match=match) as err:
        _run(inputs, out, **params)
    assert not out.exists() and not (out.parent / f"{out.stem}.textures").exists()
    return str(err.value)


def test_bad_inputs_name_the_file_and_write_nothing(build, tmp_path):
    from usdface.io.image import read_photo_rgb, write_jpeg
    from usdface.io.lights import read_lights, write_lights

    good = _inputs(build)
    out = tmp_path / "albedo.usda"
    # a photograph the camera file does not match (size)
    small = tmp_path / "photo_00.jpg"
    write_jpeg(read_photo_rgb(good["photos"][0])[::2, ::2].copy(), small)
    msg = _fails({**good, "photos": [small, *good["photos"][1:]]}, out, "calibrated at 1280 x 960")
    assert "photo_00.jpg" in msg
    # a pose layer missing a photograph's time
    other = tmp_path / "IMG_9999.jpg"
    shutil.copy(good["photos"][1], other)
    msg = _fails({**good, "photos": [other]}, out, "has no time code for this photograph")
    assert "IMG_9999.jpg" in msg
    # lights behind the face
    rig = read_lights(good["lights"])
    import dataclasses

    back = dataclasses.replace(rig.lights[0], position=rig.lights[0].position + [0, 0, 2500.0])
    lights = write_lights(dataclasses.replace(rig, lights=(back, *rig.lights[1:])), tmp_path / "lights.json")
    msg = _fails({**good, "lights": lights}, out, "is behind the face")
    assert "lights.json" in msg
    # a texture size that is not a power of two, or over 16384
    _fails(good, out, "not a power of two", size=1000)
    with pytest.raises(UsdFaceError, match="16384"):
        _run(good, out, size=32768)
    assert not out.exists()


def test_overexposed_reference_sample(build, tmp_path):
    """Saturating the reference sample in one photograph stops the stage, naming that photograph."""
    from usdface.albedo.lighting import patch_mask
    from usdface.io.capture import read_camera
    from usdface.io.image import read_photo_rgb, write_jpeg
    from usdface.io.lights import read_lights

    good = _inputs(build)
    rig = read_lights(good["lights"])
    mask = patch_mask(read_camera(good["camera"]), rig.reference)
    folder = tmp_path / "photos"
    folder.mkdir()
    photos = []
    for k, p in enumerate(good["photos"]):
        img = read_photo_rgb(p)
        if k == 3:
            img[mask] = 255
        write_jpeg(img, folder / p.name, quality=98)
        photos.append(folder / p.name)
    out = tmp_path / "albedo.usda"
    msg = _fails({**good, "photos": photos}, out, "overexposed")
    assert photos[3].name in msg


def test_display_color_skin_variant_holds_the_albedo_at_the_skin_and_proxy_uvs(build):
    """Over the rest asset, the albedo layer's displayColor (variant ``skin``) is the measured map at each mesh's
    UVs, close to the true albedo there; the ``fitError`` variant still shows the heat map."""
    from pxr import Sdf, Usd, UsdGeom

    from usdface.io.image import read_exr
    from usdface.usd.albedo import sample_map

    truth, _ = read_exr(build / "photos" / "truth_albedo.exr")
    root = Sdf.Layer.CreateAnonymous(".usda")
    root.subLayerPaths = [str(build / "albedo.usda"), str(build / "eyes.usdc")]
    stage = Usd.Stage.Open(root)
    for path in ("/Face/Skin/Mesh", "/Face/Skin/Proxy"):
        prim = stage.GetPrimAtPath(path)
        st = UsdGeom.PrimvarsAPI(prim).GetPrimvar("st")
        dc = UsdGeom.PrimvarsAPI(prim).GetPrimvar("displayColor")
        assert dc.GetInterpolation() == UsdGeom.Tokens.faceVarying
        colours = np.array(dc.ComputeFlattened())
        uv = np.array(st.ComputeFlattened())
        assert colours.shape == (len(uv), 3)
        want = sample_map(truth, uv)
        inside = (want > 0.05).all(axis=1)  # away from the chart's edge (the truth is 0 outside it)
        rel = np.abs(colours[inside] - want[inside]) / want[inside]
        print(f"{path}: displayColor vs the true albedo, median relative error {np.median(rel):.4f}")
        assert inside.mean() > 0.8 and np.median(rel) < 0.05
        prim.GetVariantSet("displayColor").SetVariantSelection("fitError")
        assert UsdGeom.PrimvarsAPI(prim).GetPrimvar("displayColor").GetInterpolation() == UsdGeom.Tokens.vertex


def test_the_parameters_interleave_is_the_reverse_maps():
    """AlbedoParams checks --light-rays against its own copy of the interleave (so that the parameters load
    without the ray tracer); the two must agree, and the points used are at least the samples, in quarters."""
    from usdface.albedo import reverse
    from usdface.albedo.stage import LIGHT_RAY_STRIDE, AlbedoParams

    assert LIGHT_RAY_STRIDE == reverse.STRIDE
    assert [AlbedoParams(texel_samples=s, light_rays=r).shadow_points() for s, r in [(4, 4), (9, 4), (1, 8), (16, 12)]] \
        == [4, 12, 8, 16]


def test_photographs_the_track_stage_left_out_are_skipped(tmp_path):
    """A photograph the track stage found no hat in (named in the pose layer's usdface:capture:untracked) is
    left out with a note; a photograph the pose layer does not know at all is still an error naming it."""
    from usdface.albedo.stage import _match_photos

    a, b, c, d = (tmp_path / f"photo_0{k}.jpg" for k in range(4))
    head = {"files": ["photo_00.jpg", "photo_01.jpg"], "times": [0.0, 1.0], "untracked": ["photo_02.jpg"]}
    index, kept, skipped = _match_photos([a, b, c], head, tmp_path / "poses.usda")
    assert index == [0, 1] and kept == [a, b] and skipped == [c]
    with pytest.raises(UsdFaceError, match="photo_03.jpg: the pose layer poses.usda has no time code"):
        _match_photos([a, d], head, tmp_path / "poses.usda")
    with pytest.raises(UsdFaceError, match="found the hat in none"):
        _match_photos([c], head, tmp_path / "poses.usda")


def test_the_track_stage_names_the_stills_it_left_out(tmp_path):
    """write_head_motion's untracked names round-trip through read_head_motion (empty when none)."""
    from usdface.usd import capture as usdcap
    from usdface.usd import stage as usdstage

    for lost in (["photo_04.jpg"], None):
        stage = usdstage.new_stage()
        usdcap.write_head_motion(stage, np.arange(2.0), np.stack([np.eye(4)] * 2), {}, 0.0,
                                 files=["photo_00.jpg", "photo_01.jpg"], untracked=lost)
        path = usdstage.save_atomic(stage.GetRootLayer(), tmp_path / "poses.usda")
        assert usdcap.read_head_motion(path)["untracked"] == (lost or [])
