"""The canonical head frame: a scan in a scanner's coordinates (tilted, off-centre, in metres) fits to
the same upright, frontal face as the same scan in the base mesh's frame, and the shot frames it
from the front."""

from __future__ import annotations

import json

import numpy as np
import pytest
from pxr import Usd, UsdGeom

from usdface.io.ply import write_ply
from usdface.io.scan import read_scan
from usdface.simulators import subject
from conftest import run_fit, run_stage


def _rotation(axis, degrees):
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    a = np.radians(degrees)
    K = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + np.sin(a) * K + (1 - np.cos(a)) * K @ K


@pytest.fixture(scope="module")
def fits(tmp_path_factory):
    d = tmp_path_factory.mktemp("headframe")
    # its own: the same subject fitted upright, tilted and in metres
    paths = subject.make_subject(d / "subject", seed=31, noise_mm=0.2)
    scan = read_scan(paths["scan"])
    lm = json.loads(paths["landmarks"].read_text())["points"]
    # the scanner's frame: tilted 25 degrees, turned, 1.2 m away and off-centre, in metres
    R = _rotation([1.0, 0.4, 0.2], 25.0)
    t = np.array([310.0, -140.0, 1200.0])
    to_scanner = lambda p: (np.asarray(p, float) @ R.T + t) / 1000.0  # noqa: E731
    tilted = d / "scanner.ply"
    write_ply(tilted, to_scanner(scan.points), scan.faces, view_dirs=scan.view_dirs @ R.T, comments=("units m",))
    tilted_lm = d / "scanner_landmarks.json"
    tilted_lm.write_text(json.dumps({"units": "m", "points": {k: to_scanner(v).tolist() for k, v in lm.items()}}))
    head = run_fit(paths["scan"], paths["landmarks"], d / "upright.usda")
    moved = run_fit(tilted, tilted_lm, d / "tilted.usda")
    scanner = run_fit(tilted, tilted_lm, d / "scanner_frame.usda", frame="scan")
    return {"head": head, "moved": moved, "scanner": scanner, "R": R, "t": t, "dir": d}


def test_a_tilted_scan_in_metres_fits_to_the_same_upright_face(fits):
    a, b = fits["head"]["render_points"], fits["moved"]["render_points"]
    err = np.linalg.norm(a - b, axis=1)
    print(f"head frame, upright vs tilted scan: max {err.max():.4f} mm, RMS {np.sqrt(np.mean(err ** 2)):.4f} mm")
    assert err.max() < 0.05  # the head frame removes the scanner's pose; only rounding differs


def test_head_frame_is_upright_and_frontal(fits):
    f = fits["moved"]["fitted"]
    from usdface.geometry import loop

    limit = loop.limit_matrix(f.faces, len(f.points), f.sharp_edges) @ f.points
    p = {k: limit[i] for k, i in f.features.items()}
    from usdface.usd import basemesh

    base = basemesh.load_base_mesh()
    base_limit = loop.limit_matrix(base.faces, len(base.points), base.sharp_edges) @ base.points
    b = {k: base_limit[i] for k, i in base.features.items()}
    from usdface.fit.align import similarity_transform

    names = sorted(p)
    _, R, t = similarity_transform(np.array([b[k] for k in names]), np.array([p[k] for k in names]))
    turned = np.degrees(np.arccos(np.clip((np.trace(R) - 1) / 2, -1, 1)))
    print(f"fitted features vs the base's: turned {turned:.3f} deg, moved {np.linalg.norm(t):.3f} mm")
    assert turned < 0.5 and np.linalg.norm(t) < 1.0  # in the base's frame, whatever the scanner's pose
    right_to_left = p["exocanthion_l"] - p["exocanthion_r"]
    eyes_mid = (p["exocanthion_l"] + p["exocanthion_r"]) / 2
    angle = lambda u, v: np.degrees(np.arccos(u @ v / np.linalg.norm(u) / np.linalg.norm(v)))  # noqa: E731
    assert angle(right_to_left, [1, 0, 0]) < 3  # the subject's left on +X
    assert p["pronasale"][2] - eyes_mid[2] > 10  # looking down +Z: the nose in front of the eyes
    assert np.linalg.norm((p["endocanthion_l"] + p["endocanthion_r"]) / 2) < 15  # origin between the eyes
    # the subject keeps its own size: the scale of the landmark alignment is not applied
    assert fits["moved"]["metrics"]["alignment_scale"] == pytest.approx(fits["head"]["metrics"]["alignment_scale"],
                                                                        rel=1e-6)


def test_scan_to_head_transform_is_recorded_and_maps_the_scanner_frame(fits):
    M = np.array(fits["moved"]["metrics"]["scan_to_head"]).reshape(4, 4)
    assert np.allclose(M[:3, :3] @ M[:3, :3].T, np.eye(3), atol=1e-9) and np.linalg.det(M[:3, :3]) > 0
    assert fits["moved"]["metrics"]["frame"] == "head"
    # the scanner-frame fit, moved by the recorded transform (from scan millimetres), is the head-frame fit
    # the same fit up to rounding, and the fit's discrete choices (which points a_i rejects) that rounding
    # can flip: a few hundredths of a millimetre, against a fit accurate to tenths (the iterations use a
    # stratified subset of about 50k points, the same in both frames, so a flip weighs more: 0.27 mm at
    # the worst vertex measured, 0.2 with every point)
    for key, tol in (("limit_points", 0.35), ("render_points", None)):
        mapped = fits["scanner"][key] @ M[:3, :3].T + M[:3, 3]
        err = np.linalg.norm(mapped - fits["moved"][key], axis=1)
        print(f"{key}: scanner frame mapped vs head frame: median {np.median(err):.5f}, 99% "
              f"{np.percentile(err, 99):.4f}, max {err.max():.4f} mm")
        if tol:
            assert err.max() < tol and np.median(err) < 0.005
        else:  # the displacement's accept/reject decisions (spike filter) may flip for a few vertices
            assert np.median(err) < 0.005 and np.percentile(err, 99) < 0.1
    assert np.allclose(fits["scanner"]["metrics"]["scan_to_head"], np.eye(4).ravel())
    stage = Usd.Stage.Open(str(fits["dir"] / "tilted.usda"))
    assert not UsdGeom.Xformable(stage.GetPrimAtPath("/Face")).GetOrderedXformOps()  # /Face's xform is the head layer's


def test_the_shot_frames_the_head_frame_face_from_the_front(fits, tmp_path):
    d = fits["dir"]
    material = run_stage("material", {}, d / "material.usda")
    root = run_stage("compose", {"layers": [material.path, d / "tilted.usda"]}, d / "face.usda")
    shot = run_stage("shot", {"asset": root.path}, d / "shot.usda")
    stage = Usd.Stage.Open(str(shot.path))
    cam = UsdGeom.Xformable(stage.GetPrimAtPath("/Shot/Camera")).ComputeLocalToWorldTransform(0)
    eye = np.array(cam.ExtractTranslation())
    view = -np.array(cam.TransformDir((0, 0, 1)))  # a USD camera looks down its -Z
    assert eye[2] > 500 and view[2] < -0.9  # in front of the face (+Z), looking back at it
    assert abs(np.array(cam.TransformDir((0, 1, 0)))[1]) > 0.95  # upright
