"""The albedo photo-capture simulator (``albedo-sample``): its products, and that its truth is exact.

The key check: a pixel of the linear pinhole render equals the true albedo times the analytic
irradiance of the true lights over pi, at texel points of ``texel_positions`` projected into the
pinhole, on lit, unoccluded, front-facing texels; with the texture flipped (the wrong orientation)
it does not. The JPEG photographs, inverted with the truth's response, flat field and exposure,
give the reference sample's known reflectance.
"""

import json

import numpy as np
import pytest

from usdface.errors import UsdFaceError
from usdface.geometry.query import RayCaster
from usdface.geometry.texels import texel_positions
from usdface.simulators import photos

SIZE = 512  # texture size of the fixture (1024 in the stage's default)


@pytest.fixture(scope="module")
def asset(tmp_path_factory):
    """The sample subject fitted (level 2) and stitched by the eyes stage: a rest asset (shared with the other
    modules that need it, read only), and a folder of this module's own."""
    import shared

    return tmp_path_factory.mktemp("albedo_sim"), shared.rest_face(0, level=2, texture_size=64)["eyes"]


@pytest.fixture(scope="module")
def session(asset):
    from usdface import pipeline

    d, face = asset
    # its own workspace: a build state in a folder above the temporary one (another run's) is not ours
    return pipeline.run_stage("albedo-sample", {"face": face}, d / "albedo_sample" / "truth.json",
                              dict(seed=4, photos=3, width=480, height=360, texture_size=SIZE, spp=2, bracket=3,
                                   board_photos=2, clicks=2), log=lambda m: None, workspace=d, create_folder=True)


def test_products_and_truth(session):
    import OpenImageIO as oiio

    from usdface.io.image import read_exr
    from usdface.io.lights import read_lights

    p = session.products
    expected = {"photo_00", "photo_01", "photo_02", "board", "board_00", "board_01", "bracket_0", "bracket_1",
                "bracket_2", "card", "lights", "hat", "clicks", "camera_truth", "albedo_truth", "flat_truth"}
    assert expected <= set(p)
    assert p["photo_01"].name == "photo_01.jpg" and p["photo_01"].parent.name == "photos"
    assert p["bracket_2"].as_posix().endswith("bracket/exposure_2.jpg")
    assert p["board_01"].as_posix().endswith("board/view_01.jpg")
    truth = json.loads(session.path.read_text())
    for key in ("head_to_cam", "hat_to_head", "camera", "response_inverse", "drift", "bracket_times", "lights",
                "files", "exposure_time", "card_exposure_time", "exposure_scale", "reference_sample", "white_card"):
        assert key in truth
    assert np.asarray(truth["head_to_cam"]).shape == (3, 4, 4)
    inv = np.asarray(truth["response_inverse"])
    assert inv.shape == (256, 3) and np.allclose(inv[128], 1.0) and (np.diff(inv, axis=0) >= 0).all()
    assert all(abs(d - 1) <= 0.03 for d in truth["drift"])
    # JPEGs: 8-bit RGB with EXIF ExposureTime as truth.json says
    times = {**{f"photo_{k:02d}": truth["exposure_time"] for k in range(3)}, "card": truth["card_exposure_time"],
             **{f"bracket_{k}": t for k, t in enumerate(truth["bracket_times"])}}
    for name, t in times.items():
        inp = oiio.ImageInput.open(str(p[name]))
        spec = inp.spec()
        inp.close()
        assert (spec.width, spec.height, spec.nchannels, spec.format) == (480, 360, 3, oiio.UINT8)
        assert spec.getattribute("ExposureTime") == pytest.approx(t, rel=1e-6)
    assert np.allclose(np.diff(np.log2(truth["bracket_times"])), 2.0)
    # the measured rig: sizes stated 15 % large, positions within a few mm, the reference patch named
    rig = read_lights(p["lights"])
    true = {lt["name"]: lt for lt in truth["lights"]}
    assert 2 <= len(rig.lights) <= 3
    for lt in rig.lights:
        assert lt.radius == pytest.approx(1.15 * true[lt.name]["radius"], rel=1e-6)
        assert np.linalg.norm(lt.position - true[lt.name]["position"]) < 6.0
        assert np.linalg.norm(lt.position) < 320.0  # within about 300 mm of the lens
    assert rig.reference.name == "neutral 6.5 (.44 D)" and rig.card is not None
    albedo, _ = read_exr(p["albedo_truth"])
    assert albedo.shape == (SIZE, SIZE, 3) and np.array_equal(albedo, session.extra["albedo"])
    flat, _ = read_exr(p["flat_truth"])
    assert flat.shape == (360, 480, 3)
    centre = flat[:, :, 0]
    assert centre.max() <= 1.0 and 0.7 <= centre[0, 0] <= 0.85
    clicks = json.loads(p["clicks"].read_text())
    assert [f["file"] for f in clicks["frames"]] and all(f["file"] in truth["files"] for f in clicks["frames"])
    assert all(len(f["points"]) >= 6 for f in clicks["frames"])


def _occluders(sim):
    skin = sim["skin"]
    from usdface.simulators.capture import hat_mesh_head

    parts = [(skin.points, skin.faces), *sim["eyes"], hat_mesh_head(sim["hat"], sim["hat_to_head"])]
    V, F, n = [], [], 0
    for pts, faces in parts:
        V.append(pts)
        F.append(np.asarray(faces) + n)
        n += len(pts)
    return RayCaster(np.concatenate(V), np.concatenate(F))


def _visible_lit(sim, k, pos, nrm):
    """Texels of photograph ``k`` (face frame ``pos``, ``nrm`` (M, 3)) that see the camera and every light
    fully (rays to the camera and to 9 points over each sphere light's disc), all facing them well."""
    M = sim["head_to_cam"][k]
    inv = np.linalg.inv(M)
    caster = _occluders(sim)
    eye = inv[:3, 3]
    ok = np.ones(len(pos), bool)
    to_eye = eye - pos
    d_eye = np.linalg.norm(to_eye, axis=1)
    ok &= np.einsum("ij,ij->i", nrm, to_eye) / d_eye > 0.5
    org = pos + nrm * 0.05
    t, _, _ = caster.intersect(org, to_eye / d_eye[:, None])
    ok &= t >= d_eye - 0.5
    ring = [(0.0, 0.0)] + [(np.cos(a), np.sin(a)) for a in np.linspace(0, 2 * np.pi, 8, endpoint=False)]
    for lt in sim["lights"]:
        c = lt.position @ inv[:3, :3].T + inv[:3, 3]
        d = c - pos
        dist = np.linalg.norm(d, axis=1)
        ok &= np.einsum("ij,ij->i", nrm, d) / dist > 0.3
        u = np.cross(d, [0.0, 1.0, 0.0])
        u /= np.linalg.norm(u, axis=1, keepdims=True)
        v = np.cross(d / dist[:, None], u)
        for a, b in ring:  # points over the light's disc (1.2 x its radius)
            q = c + 1.2 * lt.radius * (a * u + b * v)
            dq = q - org
            lq = np.linalg.norm(dq, axis=1)
            t, _, _ = caster.intersect(org, dq / lq[:, None])
            ok &= t >= lq - lt.radius * 1.5
    return ok


def _bilinear(img, u, v):
    """(M, 3) bilinear samples of ``img`` (H, W, 3) at pixel coordinates (u, v) (pixel centres at integers)."""
    from scipy.ndimage import map_coordinates

    return np.stack([map_coordinates(img[..., c], [v, u], order=1) for c in range(3)], axis=1)


def test_render_matches_albedo_times_irradiance(session):
    """The linear pinhole render = albedo E / pi at texel points (and the flipped texture does not match)."""
    sim = session.extra
    skin = sim["skin"]
    tm = texel_positions(skin.uv, skin.uv_indices, skin.points, skin.faces, SIZE)
    rows, cols = np.nonzero(tm.mask)
    pos, nrm = tm.positions[rows, cols], tm.normals[rows, cols]
    K = sim["K"]
    results = []
    for k in range(len(sim["head_to_cam"])):  # the 3 photographs
        M = sim["head_to_cam"][k]
        ok = _visible_lit(sim, k, pos, nrm)
        pc = pos[ok] @ M[:3, :3].T + M[:3, 3]
        ncam = nrm[ok] @ M[:3, :3].T
        E = photos.irradiance(pc, ncam, sim["lights"])
        u = K[0, 0] * pc[:, 0] / pc[:, 2] + K[0, 2]
        v = K[1, 1] * pc[:, 1] / pc[:, 2] + K[1, 2]
        rendered = _bilinear(sim["linear"][k], u, v)
        a = sim["albedo"][rows[ok], cols[ok]]
        rel = np.abs(rendered / (a * E / np.pi) - 1.0)
        # the texture upside down (row 0 read as v = 0) is a much worse explanation of the render
        flipped = sim["albedo"][SIZE - 1 - rows[ok], cols[ok]]
        rel_flip = np.abs(rendered / np.maximum(flipped * E / np.pi, 1e-9) - 1.0)
        results.append((int(ok.sum()), float(np.median(rel)), float(np.median(rel_flip))))
    for n, med, med_flip in results:  # measured: median 0.2-0.6 %, flipped 2-4 %
        assert n > 2000, results
        assert med < 0.02, results
        assert med_flip > max(4.0 * med, 0.01), results


def test_reference_sample_gives_the_gain(session):
    """The JPEGs inverted with the true response and flat field: the reference sample's pixels give
    ``exposure_scale * time * drift`` = linear / (rho E / pi) within a few per cent."""
    import cv2

    sim = session.extra
    truth = json.loads(session.path.read_text())
    inv = sim["response"].inverse()  # (256, 3), absolute
    ref = sim["reference"]
    E = photos.irradiance(ref.centre[None], ref.normal[None], sim["lights"])[0]
    cam = sim["camera"]
    corners = cam.project(ref.centre + 0.6 * (ref.corners - ref.centre))  # the patch's inner part
    mask = np.zeros((360, 480), np.uint8)
    cv2.fillConvexPoly(mask, np.round(corners).astype(np.int32), 1)
    assert mask.sum() > 50
    for k, img in enumerate(sim["photos"]):
        lin = inv[img, np.arange(3)] / sim["flat"][..., None]
        measured = lin[mask > 0].mean(axis=0)
        expected = truth["exposure_scale"] * truth["exposure_time"] * truth["drift"][k] * ref.reflectance * E / np.pi
        np.testing.assert_allclose(measured, expected, rtol=0.03)
        assert img[mask > 0].max() < 0.9 * 255


def test_bad_inputs(asset, tmp_path):
    d, face = asset
    from usdface import pipeline

    def run(face, out, **params):
        return pipeline.run_stage("albedo-sample", {"face": face}, out, params, log=lambda m: None,
                                  workspace=tmp_path, create_folder=True)

    with pytest.raises(UsdFaceError, match="power of two"):
        run(face, tmp_path / "a" / "truth.json", texture_size=100, photos=1)
    bare = tmp_path / "bare.usda"
    bare.write_text('#usda 1.0\n(\n    defaultPrim = "Face"\n    metersPerUnit = 0.001\n    upAxis = "Y"\n)\n\n'
                    'def Xform "Face"\n{\n}\n')
    with pytest.raises(UsdFaceError, match="Skin/Mesh"):
        run(bare, tmp_path / "b" / "truth.json", photos=1)
    for out in ("a", "b"):  # nothing written (the runner may leave the products' empty folders)
        assert not [f for f in (tmp_path / out).rglob("*") if f.is_file()]


def test_photograph_response_and_vignetting():
    """sensor.photograph with a CameraResponse and a vignetting map (no noise, no JPEG) is the formula;
    without them it is the old gamma curve."""
    from usdface.io.capture import Camera
    from usdface.simulators import sensor
    from usdface.simulators.photometry import CameraResponse

    cam = Camera((64, 48), (80.0, 80.0), (31.5, 23.5), np.zeros(5))
    K, (w, h) = sensor.pinhole_camera_for(cam, 1)
    lin = np.full((h, w, 3), 0.3, np.float32) * np.array([1.0, 0.8, 0.6], np.float32)
    resp = CameraResponse.random(np.random.default_rng(3))
    vig = photos.flat_field((64, 48), 0.75)
    img = sensor.photograph(lin, cam, K, np.random.default_rng(0), noise=0.0, full_well=1e12, jpeg_quality=None,
                            gain=1.5, response=resp, vignetting=vig)
    expected = np.round(255 * resp.forward(1.5 * vig[..., None] * lin[0, 0]))
    assert np.abs(img[4:-4, 4:-4].astype(float) - expected[4:-4, 4:-4]).max() <= 1
    old = sensor.photograph(lin, cam, K, np.random.default_rng(0), noise=0.0, full_well=1e12, jpeg_quality=None)
    assert np.abs(old[8:-8, 8:-8].astype(float) - np.round(255 * (lin[0, 0] ** (1 / 2.2)))).max() <= 1
    assert vig[23, 31] == pytest.approx(1.0, abs=1e-3) and vig[0, 0] == pytest.approx(0.75)
