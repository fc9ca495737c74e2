"""The capture simulator: motion ranges and spectrum, hat placement, rendered corners against the
truth projection (OpenCV's ChArUco detector), stills, clicks, determinism."""

from __future__ import annotations

import numpy as np
import pytest

from usdface.simulators import capture as C


def test_facing_the_camera():
    M = C.head_trajectory(0, 1, 30.0, yaw_deg=0, pitch_deg=0, roll_deg=0, shift_mm=0)[0]
    R = M[:3, :3]
    # the face's front (+Z) points back at the camera, head up is image up, subject's left is image right
    assert np.allclose(R @ [0, 0, 1], [0, 0, -1]) and np.allclose(R @ [0, 1, 0], [0, -1, 0])
    assert np.allclose(R @ [1, 0, 0], [1, 0, 0]) and np.isclose(np.linalg.det(R), 1.0)
    # a positive yaw turns the face towards the subject's left: the image's right
    M2 = C.head_trajectory(0, 1, 30.0, yaw_deg=0, pitch_deg=0, roll_deg=0, shift_mm=0)
    R2 = C.FACING @ C.rotation(np.radians(30), 0, 0)
    assert (R2 @ [0, 0, 1])[0] > 0.4 and M2.shape == (1, 4, 4)


def test_trajectory_ranges_and_spectrum():
    fps, F = 30.0, 900
    M = C.head_trajectory(3, F, fps)
    R = np.einsum("ij,fjk->fik", C.FACING.T, M[:, :3, :3])  # head rotations Ry Rx Rz
    yaw = np.degrees(np.arctan2(R[:, 0, 2], R[:, 2, 2]))
    pitch = np.degrees(np.arcsin(np.clip(-R[:, 1, 2], -1, 1)))
    roll = np.degrees(np.arctan2(R[:, 1, 0], R[:, 1, 1]))
    assert 30 < np.abs(yaw).max() <= 45.5 and 8 < np.abs(pitch).max() <= 15.5 and np.abs(roll).max() <= 8.5
    z = M[:, 2, 3]
    assert 450 < z.min() and z.max() < 950
    for sig in (yaw, pitch, roll):
        spec = np.abs(np.fft.rfft((sig - sig.mean()) * np.hanning(F))) ** 2  # Hann: little leakage
        freq = np.fft.rfftfreq(F, 1 / fps)
        assert spec[freq > 2.5].sum() < 1e-4 * spec.sum()  # band-limited below 2 Hz
        assert spec[(freq >= 0.07) & (freq <= 2.1)].sum() > 0.8 * spec.sum()
    # the motion is smooth: no frame-to-frame jump over 3 degrees
    assert np.abs(np.diff(yaw)).max() < 3.0


@pytest.fixture(scope="module")
def small_take():
    from usdface.simulators.sensor import pinhole_camera_for  # noqa: F401 (present)

    take = C.simulate_take(1, n_frames=4, fps=30, size=(960, 540), occlusions=False,
                           trajectory=dict(yaw_deg=10, pitch_deg=5, roll_deg=3, distance_mm=(400, 460)))
    return take["truth"], list(take["frames"])


def test_hat_outside_the_head(small_take):
    from usdface.geometry.query import closest_points

    truth, _ = small_take
    s = truth["subject"]
    hp, _ = C.hat_mesh_head(truth["hat"], truth["hat_to_head"])
    d, face, _, cp = closest_points(hp, s.points, s.faces)
    from usdface.geometry.query import face_normals

    n = face_normals(s.points, s.faces[face])
    outside = np.einsum("ij,ij->i", hp - cp, n)
    assert (outside > -0.5).all(), outside.min()  # nothing of the hat inside the head
    # the band rests on the forehead: its inner surface touches within a millimetre or two
    bp, _ = C.hat_band(truth["hat"])
    M = truth["hat_to_head"]
    d, *_ = closest_points(bp @ M[:3, :3].T + M[:3, 3], s.points, s.faces)
    assert d.min() < 2.0


def test_band_contact_by_intervals_is_the_brute_force_test():
    """place_hat's interval count (each point's bad candidates as two intervals of z) counts the points
    poking through at each candidate exactly as the test of every point at every candidate does."""
    rng = np.random.default_rng(5)
    a, b, h = 80.0, 95.0, 12.0
    for trial in range(6):
        R = C.rotation(*rng.normal(0.0, 0.2, 3))
        u = rng.normal(size=(3000, 3))  # a head-like ellipsoid, a little smaller than the band
        p = u / np.linalg.norm(u, axis=1, keepdims=True) * [0.9 * a, 2.0 * h, 0.9 * b]
        zs = np.linspace(-b, b, 257)
        local = (p[None] - zs[:, None, None] * np.array([0.0, 0.0, 1.0])) @ R
        brute = np.sum((np.abs(local[..., 1]) < h)
                       & ((local[..., 0] / a) ** 2 + (local[..., 2] / b) ** 2 > 1.0), axis=1)
        fast = C._poking_points(p, R, zs, a, b, h)
        assert (brute == 0).any() and brute.max() > 100  # the band fits somewhere, and not everywhere
        np.testing.assert_array_equal(fast, brute)


def test_render_head_is_the_truth_within_0_1_mm(small_take):
    """The rasteriser's decimated head (render_head) against the truth skin it decimates: a two-sided
    distance (every decimated vertex to the truth, every truth vertex to the decimated surface) under 0.1 mm
    above the cut's rim, a fifth of a pixel at a take's nearest distance (0.068 mm measured at 40,000
    triangles; 0.013 mm at 120,000, 0.095 mm at 30,000)."""
    from usdface.geometry.query import closest_points

    truth, _ = small_take
    s = truth["subject"]
    pts, faces = C.render_head(1)
    assert 35_000 < len(faces) <= 40_000
    keep = np.all(s.points[s.faces][..., 1] > -170.0, axis=1)
    used = np.unique(s.faces[keep])
    to_truth = closest_points(pts, s.points, s.faces[keep])[0]
    above = s.points[used][:, 1] > -160.0
    to_head = closest_points(s.points[used][above], pts, faces)[0]
    assert to_truth.max() < 0.1 and to_head.max() < 0.1, (to_truth.max(), to_head.max())
    assert pts[:, 1].min() > -170.5  # nothing hangs below the cut


def test_rendered_corners_match_the_truth(small_take):
    import cv2

    truth, frames = small_take
    hat, cam = truth["hat"], truth["camera"]
    d = cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_4X4_250)
    errs = []
    for k in (0, 3):
        gray = cv2.cvtColor(frames[k], cv2.COLOR_RGB2GRAY)
        M = truth["head_to_cam"][k] @ truth["hat_to_head"]
        for t in hat.targets:
            b = t.board
            cb = cv2.aruco.CharucoBoard(tuple(b.squares), b.square_mm, b.marker_mm, d, np.asarray(b.ids, np.int32))
            det = cv2.aruco.CharucoDetector(cb)
            cc, ci, _, _ = det.detectBoard(gray)
            if ci is None or len(ci) < 4:
                continue
            ci = ci.ravel()
            pts = t.corners_hat()[ci]
            uv = cam.project(pts @ M[:3, :3].T + M[:3, 3])
            errs.append(np.linalg.norm(cc.reshape(-1, 2) - uv, axis=1))
    errs = np.concatenate(errs)
    assert len(errs) >= 20
    assert np.median(errs) < 0.3, np.median(errs)
    assert np.percentile(errs, 90) < 0.8


def test_determinism(small_take):
    truth, frames = small_take
    again = C.simulate_take(1, n_frames=2, fps=30, size=(960, 540), occlusions=False,
                            trajectory=dict(yaw_deg=10, pitch_deg=5, roll_deg=3, distance_mm=(400, 460)))
    assert np.allclose(again["truth"]["head_to_cam"], truth["head_to_cam"][:2])
    assert all(np.array_equal(a, b) for a, b in zip(again["frames"], frames[:2]))


def test_clicks_are_visible_features(small_take):
    truth, _ = small_take
    clicks = C.click_features(truth, [0], np.random.default_rng(0))
    pts = clicks["frames"][0]["points"]
    assert clicks["units"] == "px" and {"pronasale", "nasion", "stomion"} <= set(pts)
    assert "gonion_r" not in pts and "gonion_l" not in pts  # behind the jaw's edge, from the front
    M = truth["head_to_cam"][0]
    s = truth["subject"]
    for name, uv in pts.items():
        p = s.features[name] @ M[:3, :3].T + M[:3, 3]
        assert np.linalg.norm(truth["camera"].project(p[None])[0] - uv) <= 2.0 + 1e-6
    # a head turned 70 degrees to its left shows the camera its right side and hides its left
    R = C.FACING @ C.rotation(np.radians(70), 0, 0)
    M = C._rigid(R, [0, 20, 600] - R @ [0, 0, -60])
    names, _ = C.visible_features(s, truth["hat"], truth["hat_to_head"], M, truth["camera"])
    assert "exocanthion_r" in names and "exocanthion_l" not in names and "zygion_l" not in names


def test_stills_cover_the_yaw_range():
    poses = C.chair_poses(0, 15)
    yaw = np.degrees(np.arctan2(poses[:, 0, 2], -poses[:, 2, 2]))
    assert yaw.min() < -65 and yaw.max() > 65 and len(yaw) == 15 and np.all(np.diff(yaw) > 0)
    st = C.simulate_stills(2, n=3, size=(400, 300))
    assert len(st["images"]) == 3 and st["images"][0].shape == (300, 400, 3)
    assert st["images"][0].mean() > 3  # something is in the picture


def test_capture_sample_stage(tmp_path, cli):
    import json

    out = tmp_path / "capture" / "truth.json"
    out.parent.mkdir()
    r = cli("capture-sample", "--seed", "2", "--frame-count", "3", "--width", "320", "--height", "180", "--stills", "2",
        "--stills-width", "320", "--stills-height", "240", "-o", str(out))
    assert r.returncode == 0, r.stderr
    truth = json.loads(out.read_text())
    assert np.array(truth["head_to_cam"]).shape == (3, 4, 4) and truth["files"] == ["take.mp4"]
    for name in ("take.mp4", "clicks.json", "camera_truth.json", "hat.json", "stills_truth.json",
                 "stills/photo_00.jpg", "stills/photo_01.jpg"):
        assert (out.parent / name).stat().st_size > 0, name
    import cv2

    cap = cv2.VideoCapture(str(out.parent / "take.mp4"))
    n = 0
    while cap.read()[0]:
        n += 1
    assert n == 3
    clicks = json.loads((out.parent / "clicks.json").read_text())
    assert clicks["units"] == "px" and clicks["frames"][0]["points"]


def test_the_stills_camera_has_its_own_board_photographs(tmp_path, cli):
    # the albedo stage's stills come from another camera than the video: it is calibrated from its own board
    import json

    out = tmp_path / "session" / "truth.json"
    out.parent.mkdir()
    r = cli("capture-sample", "--seed", "4", "--frame-count", "1", "--width", "320", "--height", "180", "--stills", "1",
            "--stills-width", "800", "--stills-height", "600", "--board-photos", "12", "-o", str(out))
    assert r.returncode == 0, r.stderr
    photos = sorted((out.parent / "stills_board").glob("view_*.jpg"))
    assert len(photos) == 12 and len(list((out.parent / "board").glob("view_*.jpg"))) == 12
    r = cli("calibrate", *map(str, photos), "--board", str(out.parent / "board.json"), "-o",
            str(tmp_path / "stills_camera.json"))
    assert r.returncode == 0, r.stderr
    got = json.loads((tmp_path / "stills_camera.json").read_text())
    true = json.loads((out.parent / "stills_camera_truth.json").read_text())
    assert got["image_size"] == true["image_size"] == [800, 600]
    assert abs(got["focal_px"][0] / true["focal_px"][0] - 1) < 0.01
    assert np.hypot(*np.subtract(got["principal_px"], true["principal_px"])) < 4.0


@pytest.mark.parametrize("legacy", [False, True])
def test_simulated_boards_are_the_boards_detected(legacy):
    """The simulator's one board drawing (board photographs and hat targets) is the detector's board
    (usdface.capture.boards.cv_board: same ids, same pattern) to the pixel."""
    from usdface.capture.boards import cv_board
    from usdface.io.capture import Board
    from usdface.simulators import calibration

    board = Board((6, 4), 20.0, 15.0, "DICT_4X4_250", first_id=30, legacy=legacy)
    want = cv_board(board).generateImage((240, 160), marginSize=0, borderBits=1)
    np.testing.assert_array_equal(calibration.charuco_image(board, (240, 160)), want)
    tex = C.board_texture(board, 2.0, 5.0)
    np.testing.assert_array_equal(tex[10:-10, 10:-10], cv_board(board).generateImage((240, 160), marginSize=0,
                                                                                        borderBits=1))
    assert tex.shape == (180, 260) and (tex[:10] == 255).all()


def test_the_photo_rig_seats_the_hat_on_the_hair():
    """place_hat(seat="hair"): the hat's lowest point in front (boards, band, strap) clears the mask's hairline
    by its clearance, and the band still rests on the head (the mask's rim carried up: not the most posterior
    candidate); seat="forehead" puts the boards just above the brows, across the forehead; others are refused."""
    rng = np.random.default_rng(np.random.SeedSequence(27))
    u = rng.normal(size=(20000, 3))
    p = u / np.linalg.norm(u, axis=1, keepdims=True) * [75.0, 110.0, 90.0]  # a head-like ellipsoid
    mask = p[(p[:, 2] > -20.0) & (p[:, 1] < 80.0) & (p[:, 1] > -100.0)]  # the face's mask, hairline at y 80
    features = {"brow_inner_l": np.array([15.0, 40.0, 80.0]), "brow_outer_r": np.array([-45.0, 38.0, 60.0])}
    hat = C.default_hat()
    for seed in range(3):
        hair = C.place_hat(seed, mask, features, hat, seat="hair")
        fore = C.place_hat(seed, mask, features, hat, seat="forehead")
        R = hair[:3, :3]
        lowest_hair = C._lowest_front(hat, R) + hair[1, 3]
        lowest_fore = C._lowest_front(hat, fore[:3, :3]) + fore[1, 3]
        # the hairline: the mask's highest point near the midline in front (what a rig sees as the hair's edge)
        front = mask[(np.abs(mask[:, 0]) < 25.0) & (mask[:, 2] > mask[:, 2].max() - 60.0)]
        hairline = front[:, 1].max()
        assert 79.0 < hairline < 80.0
        assert hairline + 3.0 - 1e-9 <= lowest_hair <= hairline + 6.0 + 1e-9, (lowest_hair, hairline)
        assert lowest_fore < 60.0  # boards a few mm above the brows (y 40): the forehead under them
        to_hats, sizes = C.hat_arrays(hat)
        from usdface.geometry.hat import band_ellipse

        _, b = band_ellipse(to_hats, sizes, C.BAND_GAP_MM, C.BAND_THICKNESS_MM)
        assert hair[2, 3] > mask[:, 2].max() - 2.0 * b + 1.0  # it rests on the head, not at the last candidate
    with pytest.raises(ValueError, match="seat"):
        C.place_hat(0, mask, features, hat, seat="chin")
