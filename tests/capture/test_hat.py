"""The default hat: layout, band mesh, printable targets and their detection."""

import numpy as np

from usdface.capture.hat import HatDetector, default_hat, hat_band_geometry, target_images
from usdface.io.capture import hat_from_dict


def test_default_hat_layout():
    hat = default_hat()
    names = [t.name for t in hat.targets]
    assert names == ["front", "front_left", "left", "right", "front_right", "top"]
    assert hat.dictionary == "DICT_4X4_250"
    ids = np.concatenate([t.board.ids for t in hat.targets])
    assert len(ids) == len(np.unique(ids)) and ids.max() < 250
    normals = {t.name: t.normal_hat() for t in hat.targets}
    np.testing.assert_allclose(normals["front"], [0, 0, 1], atol=1e-12)
    np.testing.assert_allclose(normals["left"], [1, 0, 0], atol=1e-12)  # X is the subject's left
    np.testing.assert_allclose(normals["right"], [-1, 0, 0], atol=1e-12)
    assert normals["top"][1] > 0.7 and normals["top"][2] > 0  # up, tilted to the front
    for t in hat.targets:
        # rigid, and its printed face looks outwards from the band's centre
        r = t.to_hat[:3, :3]
        np.testing.assert_allclose(r.T @ r, np.eye(3), atol=1e-12)
        assert np.linalg.det(r) > 0
        assert t.corners_hat().mean(0) @ t.normal_hat() > 60
        # upright to a viewer facing it: the board's rows run down the hat's -Y (or towards the back on the top)
        assert t.to_hat[:3, 1] @ [0, -1, 0] > 0.5
    # the JSON round trip reads back the same hat
    again = hat_from_dict(hat.to_dict())
    np.testing.assert_allclose(again.corners_hat(), hat.corners_hat(), atol=1e-6)


def test_band_geometry_encloses_targets_behind_plates():
    hat = default_hat()
    p, f = hat_band_geometry(hat)
    assert p.ndim == 2 and p.shape[1] == 3 and f.min() >= 0 and f.max() < len(p)
    # no degenerate triangles
    area = np.linalg.norm(np.cross(p[f[:, 1]] - p[f[:, 0]], p[f[:, 2]] - p[f[:, 0]]), axis=1)
    assert area.min() > 1e-6
    # the band lies behind the plates: no band point is further out than a band plate's back
    # (the ellipse through the plates' centres) nor more than 12 mm inside it
    band = np.abs(p[:, 1]) < 10
    c = np.array([t.corners_hat().mean(0) for t in hat.targets if t.name != "top"])
    from usdface.capture.hat import BAND_A_MM, BAND_B_MM, BAND_THICK_MM
    a, b = BAND_A_MM + BAND_THICK_MM, BAND_B_MM + BAND_THICK_MM
    assert np.abs(np.hypot(c[:, 0] / a, c[:, 2] / b) - 1).max() < 0.03
    r = np.hypot(p[band, 0] / a, p[band, 2] / b)
    assert r.max() < 1.0 and r.min() > 0.85


def test_target_images_detect_with_hat_wide_ids():
    hat = default_hat()
    images = target_images(hat, 6.0)
    det = HatDetector(hat)
    for k, t in enumerate(hat.targets):
        img = images[t.name]
        w, h = t.board.size_mm
        assert abs(img.shape[1] - (w + t.board.square_mm) * 6.0) <= 1
        assert abs(img.shape[0] - (h + t.board.square_mm) * 6.0) <= 1
        ids, px = det.detect(img)
        np.testing.assert_array_equal(ids, np.arange(hat.offsets[k], hat.offsets[k + 1]))
        # corner i sits at its board position (margin half a square), to a tenth of a pixel
        c = t.board.corners_3d()[:, :2] + 0.5 * t.board.square_mm
        np.testing.assert_allclose(px, c * 6.0 - 0.5, atol=0.15)


def test_the_shipped_hat_is_the_default_hat():
    # the simulator reads the resource (it may not import capture); `usdface hat` writes default_hat()
    from usdface.files import resource_path
    from usdface.io.capture import read_hat

    shipped = read_hat(resource_path("capture", "hat.json"))
    assert shipped.to_dict() == hat_from_dict(default_hat().to_dict()).to_dict()


def test_plate_quads_cover_every_corner_with_its_margin():
    from usdface.geometry.hat import plate_quads

    hat = default_hat()
    to_hats = np.array([t.to_hat for t in hat.targets])
    sizes = np.array([t.board.size_mm for t in hat.targets])
    p, f = plate_quads(to_hats, sizes, margin_mm=5.0)
    assert p.shape == (4 * len(hat.targets), 3) and f.shape == (2 * len(hat.targets), 3)
    for k, t in enumerate(hat.targets):
        quad = p[4 * k:4 * k + 4]
        # in the board's plane, and its corners the chessboard's grown by the margin
        local = (quad - t.to_hat[:3, 3]) @ t.to_hat[:3, :3]
        np.testing.assert_allclose(local[:, 2], 0, atol=1e-9)
        w, h = t.board.size_mm
        np.testing.assert_allclose(local[:, :2], [[-5, -5], [w + 5, -5], [w + 5, h + 5], [-5, h + 5]], atol=1e-9)
        # the two triangles cover the quad exactly once: their areas add up to it
        tri = p[f[[k, k + len(hat.targets)]]]
        area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1).sum()
        np.testing.assert_allclose(area, (w + 10) * (h + 10), rtol=1e-9)
        # every printed corner of the target lies inside its quad's chessboard rectangle
        c = (t.corners_hat() - t.to_hat[:3, 3]) @ t.to_hat[:3, :3]
        assert (c[:, 0] > -5).all() and (c[:, 0] < w + 5).all() and (c[:, 1] > -5).all() and (c[:, 1] < h + 5).all()
