"""Camera calibration against the simulator's truth, its robustness, and its bad inputs (through the CLI)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from usdface.capture import boards
from usdface.capture import calibrate as cal
from usdface.errors import UsdFaceError
from usdface.io.capture import read_camera
from usdface.simulators import calibration as simcal

SEED = 2024  # not one of the seeds the thresholds were tuned on (11, 12, 13, 14, 15)


@pytest.fixture(scope="module")
def photos(tmp_path_factory):
    """16 simulated board photographs with the hard cases (partly out of frame, steep, motion blur, uneven
    light, JPEG, one without a board) and one outlier view (view04: the zoom moved), written as PNG files."""
    import cv2

    sim = simcal.simulate_board_photos(SEED, 16, outlier=True)
    d = tmp_path_factory.mktemp("board_photos")
    paths = []
    for name, img in zip(sim["names"], sim["images"]):
        p = d / name.replace(".jpg", ".png")
        cv2.imwrite(str(p), img)
        paths.append(p)
    return {"sim": sim, "paths": paths, "dir": d}


def _grid(camera, n=(41, 31)):
    w, h = camera.image_size
    u, v = np.meshgrid(np.linspace(0, w - 1, n[0]), np.linspace(0, h - 1, n[1]))
    return np.stack([u.ravel(), v.ravel()], axis=1)


def _errors(true, est):
    """(projection error, distortion error) over a grid covering the whole image, px.

    projection: where the estimated camera projects the ray of each pixel of the true camera
    (Camera.project of the same camera-frame points; intrinsics and distortion together).
    distortion: each camera's own distortion displacement (pixel minus its ideal pinhole position
    with that camera's own fx fy cx cy), compared.
    """
    px = _grid(true)
    xy = true.undistort_pixels(px)
    proj = np.linalg.norm(est.distort_normalized(xy) - px, axis=1)

    def displacement(c):
        return px - (c.undistort_pixels(px) * np.array(c.focal_px) + np.array(c.principal_px))

    return proj, np.linalg.norm(displacement(true) - displacement(est), axis=1)


def test_calibration_against_truth(cli, photos, tmp_path):
    """`usdface calibrate` on the simulated photographs: focal length within 0.5 %, principal point within
    2 px, the distortion within 0.3 px over 95 % of the image (measured: 0.21 px; its max at the extreme
    corners, where no board was seen, 0.52 px), the outlier view rejected and named, the view without a
    board skipped and named, the per-view RMS reported."""
    out = tmp_path / "camera.json"
    r = cli("calibrate", *photos["paths"], "-o", out)
    assert r.returncode == 0, r.stderr
    cam = read_camera(out)
    true = photos["sim"]["truth"]["camera"]
    assert abs(cam.focal_px[0] / true.focal_px[0] - 1) < 0.005
    assert abs(cam.focal_px[1] / true.focal_px[1] - 1) < 0.005
    assert np.abs(np.subtract(cam.principal_px, true.principal_px)).max() < 2.0
    proj, dist = _errors(true, cam)
    assert np.percentile(dist, 95) < 0.3, np.percentile(dist, 95)
    assert dist.max() < 1.0 and proj.max() < 2.0, (dist.max(), proj.max())
    assert 0.02 < cam.rms_px < 0.5
    views = {v["file"]: v for v in cam.views}
    assert not views["view04.png"]["used"] and views["view04.png"]["why"].startswith("outlier")
    assert any(n.startswith("rejected view04.png") for n in cam.notes)
    assert not views["view15.png"]["used"] and any(n.startswith("skipped view15.png") for n in cam.notes)
    used = [v for v in cam.views if v["used"]]
    assert len(used) >= 8 and all(0 < v["rms_px"] < 0.5 for v in used)
    data = json.loads(out.read_text())
    assert set(data["std"]) == {"fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2", "k3"} and data["std"]["fx"] > 0
    assert "calibrate: rejected view04.png" in r.stdout


def test_truth_of_the_simulator(photos):
    """The simulator's photographs show the board where its truth puts it (detected corners within 0.5 px of
    the true camera's projection on the ordinary views): the calibration test compares against real truth."""
    sim = photos["sim"]
    true, board = sim["truth"]["camera"], simcal.DEFAULT_BOARD
    checked = 0
    for i, view in enumerate(sim["truth"]["views"]):
        if view["kind"] != "normal" or i == sim["truth"]["outlier"]:
            continue
        ids, corners = boards.detect_board(sim["images"][i], board)
        if len(ids) < 30:
            continue
        M = sim["truth"]["board_to_cam"][i]
        p = board.corners_3d()[ids] @ M[:3, :3].T + M[:3, 3]
        assert np.median(np.linalg.norm(true.project(p) - corners, axis=1)) < 0.3
        checked += 1
    assert checked >= 5


def test_too_few_views_and_degenerate_views():
    board = simcal.DEFAULT_BOARD
    rng = np.random.default_rng(0)
    line = np.arange(12)  # one row of corners: collinear
    few = np.arange(5)
    dets = [(line, rng.uniform(0, 500, (12, 2))), (few, rng.uniform(0, 500, (5, 2))),
            (np.zeros(0, np.int64), np.zeros((0, 2)))]
    with pytest.raises(UsdFaceError) as e:
        cal.calibrate(dets, board, (1280, 960), ["a.jpg", "b.jpg", "c.jpg"], board_path="board.json")
    msg = str(e.value)
    assert "only 0 of 3 photographs" in msg and "a.jpg" in msg and "board.json" in msg
    assert cal.usable_view(line, None, board).endswith("on one line")
    assert "only 5 board corners" in cal.usable_view(few, None, board)


# --------------------------------------------------------------------------- bad input through the CLI

def _fails(r, out, *words):
    assert r.returncode == 1, (r.returncode, r.stdout, r.stderr)
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("usdface: error:"), r.stderr
    for w in words:
        assert w in lines[0], (w, lines[0])
    assert not out.exists()
    assert not list(out.parent.glob("*usdface~*"))
    return lines[0]


def _board_json(path, **changes):
    d = {"usdface": "board", **simcal.DEFAULT_BOARD.to_dict(), **changes}
    path.write_text(json.dumps(d))
    return path


def test_photographs_without_a_board(cli, tmp_path):
    import cv2

    rng = np.random.default_rng(1)
    paths = []
    for i in range(5):
        p = tmp_path / f"empty{i}.png"
        cv2.imwrite(str(p), cv2.GaussianBlur(rng.integers(0, 255, (480, 640)).astype(np.uint8), (0, 0), 3))
        paths.append(p)
    out = tmp_path / "camera.json"
    _fails(cli("calibrate", *paths, "-o", out), out, "no board found in any of the 5 photographs")


@pytest.mark.parametrize("change, words", [
    ({"dictionary": "DICT_4X4_250"}, ("DICT_4X4_250", "DICT_5X5", "dictionary")),
    ({"squares": [11, 8]}, ("does not match the photographs", "11 x 8 squares")),
    ({"first_id": 100}, ("does not match", "first_id")),
])
def test_board_json_that_does_not_match(cli, photos, tmp_path, change, words):
    board = _board_json(tmp_path / "board.json", **change)
    out = tmp_path / "camera.json"
    line = _fails(cli("calibrate", *photos["paths"][:6], "--board", board, "-o", out), out, *words)
    assert "board.json" in line


def test_too_few_views(cli, photos, tmp_path):
    out = tmp_path / "camera.json"
    _fails(cli("calibrate", *photos["paths"][8:11], "-o", out), out, "only 3 of 3 photographs", "at least 4")


def test_corrupt_photograph(cli, photos, tmp_path):
    bad = tmp_path / "broken.jpg"
    bad.write_bytes(photos["paths"][0].read_bytes()[:100])  # a PNG's first bytes under a .jpg name
    out = tmp_path / "camera.json"
    _fails(cli("calibrate", *photos["paths"][8:13], bad, "-o", out), out, "broken.jpg")


def test_camera_layer_from_camera_json(cli, tmp_path):
    """`usdface camera`: camera.json -> a validated layer with /Capture/Camera projecting like the camera."""
    from pxr import Usd, UsdGeom

    from usdface.io.capture import Camera, write_json
    from usdface.usd import capture as usdcap

    cam = Camera((1280, 960), (1100.0, 1102.0), (650.0, 470.0), np.array([-0.1, 0.02, 0.0, 0.0, 0.0]), 0.1)
    write_json(cam.to_dict(), tmp_path / "camera.json")
    out = tmp_path / "camera.usda"
    r = cli("camera", tmp_path / "camera.json", "-o", out)
    assert r.returncode == 0, r.stderr
    stage = Usd.Stage.Open(str(out))
    ucam = UsdGeom.Camera(stage.GetPrimAtPath("/Capture/Camera"))
    back = usdcap.camera_from_usd(ucam, cam.image_size)
    np.testing.assert_allclose(back.focal_px, cam.focal_px, rtol=1e-6)
    np.testing.assert_allclose(back.principal_px, cam.principal_px, atol=1e-3)


def test_photographs_of_different_sizes(cli, photos, tmp_path):
    """Too few photographs of one size: the error names the odd one and says why, before any detection."""
    import cv2

    small = tmp_path / "small.png"
    cv2.imwrite(str(small), cv2.resize(cv2.imread(str(photos["paths"][0])), (320, 240)))
    out = tmp_path / "camera.json"
    out.write_text("kept")
    r = cli("calibrate", *photos["paths"][8:11], small, "-o", out)
    assert r.returncode == 1 and len(r.stderr.strip().splitlines()) == 1, r.stderr
    assert "small.png" in r.stderr and "320 x 240" in r.stderr and "one image size" in r.stderr, r.stderr
    assert out.read_text() == "kept"


def test_a_photograph_saved_again_is_the_same_view(cli, photos, tmp_path):
    """A copy of a photograph saved again (JPEG at quality 85: other bytes, so not refused as a repeated file)
    is skipped as the same view, named with its twin, and the camera is the one calibrated without it; a view
    of another pose is never taken for a copy."""
    import cv2

    out, ref = tmp_path / "camera.json", tmp_path / "ref.json"
    assert cli("calibrate", *photos["paths"], "-o", ref).returncode == 0
    want = read_camera(ref)
    name = next(v["file"] for v in want.views if v["used"])
    src = photos["dir"] / name
    copy = tmp_path / "again.jpg"
    cv2.imwrite(str(copy), cv2.imread(str(src)), [cv2.IMWRITE_JPEG_QUALITY, 85])
    assert copy.read_bytes() != src.read_bytes()
    r = cli("calibrate", *photos["paths"], copy, "-o", out)
    assert r.returncode == 0, r.stderr
    cam = read_camera(out)
    views = {v["file"]: v for v in cam.views}
    assert not views["again.jpg"]["used"] and views["again.jpg"]["corners"] >= 8
    assert views["again.jpg"]["why"].startswith(f"the same view as {name}"), views["again.jpg"]
    assert f"skipped again.jpg: the same view as {name}" in r.stdout
    np.testing.assert_allclose(cam.focal_px, want.focal_px, rtol=1e-9)
    assert sum(v["why"].startswith("the same view") for v in cam.views) == 1
