"""The mouth's geometry (usdface.mouth.model) on the demo's stitched face, measured from the meshes themselves:
the arches' anatomy (Wheeler's crowns along Braun's arch), the occlusion (overjet, overbite), everything held
inside the cavity, the cavity's rim the skin's mouth boundary, and a mouth that follows the face's features
wherever they are (no fixed coordinate)."""

from __future__ import annotations

import re

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

import shared
from usdface.errors import UsdFaceError
from usdface.geometry.boundary import boundary_loops
from usdface.mouth import model
from usdface.mouth.stage import mouth_rim

PARTS = ("upper_teeth", "upper_gums", "lower_teeth", "lower_gums", "tongue")


@pytest.fixture(scope="module")
def face():
    """The demo's stitched rest face: points, faces, features (name -> point), the mouth rim and its lips."""
    from usdface.usd import restface
    from usdface.usd import stage as usdstage

    path = shared.demo()["eyes"]
    rest = restface.read_rest_face(usdstage.open_stage(path), str(path), stitched=True, structure=True)
    points, faces = np.asarray(rest.points, np.float64), np.asarray(rest.faces, np.int64)
    rim, side = mouth_rim(points, faces, rest.features)
    return {"points": points, "faces": faces, "features": {k: points[v] for k, v in rest.features.items()},
            "rim": rim, "side": side}


@pytest.fixture(scope="module")
def mouth(face):
    return model.build_mouth(face["features"], face["points"][face["rim"]], face["side"], face["points"])


def test_the_rim_is_the_skins_mouth_boundary_split_into_its_lips(face):
    rim, side = face["rim"], face["side"]
    frame = model.mouth_frame(face["features"])
    local = frame.to_local(face["points"][rim])
    assert len(rim) >= 32 and (side == 0).sum() == 2
    # the corners are the loop's extremes in x, and the two lips are the loop's two halves between them
    corners = np.flatnonzero(side == 0)
    assert set(local[corners, 0].round(6)) == {local[:, 0].min().round(6), local[:, 0].max().round(6)}
    halves = np.split(np.roll(side, -corners[0]), [corners[1] - corners[0]])
    assert {int(np.sign(h[1:].sum())) for h in halves} == {1, -1}
    assert all(len(set(h[1:].tolist())) == 1 for h in halves)


def test_the_arches_have_wheelers_teeth_along_braun_s_arch(face, mouth):
    s = mouth["frame"].scale
    assert mouth["frame"].width == pytest.approx(np.linalg.norm(face["features"]["cheilion_l"]
                                                                - face["features"]["cheilion_r"]))
    frame = mouth["frame"]
    for name, table, parts in (("upper", model.UPPER_TEETH, "upper_teeth"), ("lower", model.LOWER_TEETH,
                                                                          "lower_teeth")):
        arch = mouth["layout"].arches[name]
        # the half arch is as long as its seven crowns side by side
        a = np.linspace(0.0, arch["length"], 4001)
        p2 = arch["at"](a)[0]
        assert np.hypot(*np.diff(p2, axis=0).T).sum() == pytest.approx(table[:, 0].sum() * s, rel=2e-3)
        # each tooth as wide, high and thick as the table says (the mesh's extent in its own frame)
        pts = frame.to_local(mouth[parts][0]).reshape(14, -1, 3)
        heights = np.ptp(pts[:, :, 1], axis=1)
        np.testing.assert_allclose(heights, np.r_[table[::-1, 1], table[:, 1]] * s, rtol=1e-6)
        # the arch's width at the second molars' centres and its depth: an adult's, scaled
        molars = pts[[0, 13]].mean(axis=1)
        assert np.linalg.norm(molars[0] - molars[1]) == pytest.approx(
            (model.UPPER_WIDTH_MM if name == "upper" else model.LOWER_WIDTH_MM) * s, rel=0.05)
        assert 30.0 * s < arch["depth"] < 55.0 * s
    up = frame.to_local(mouth["upper_teeth"][0]).reshape(14, -1, 3)  # 7 a side, the second molars at 0 and 13
    lo = frame.to_local(mouth["lower_teeth"][0]).reshape(14, -1, 3)
    # the occlusion: the upper central incisors' edges below the stomion by the incisal display, the lower
    # ones overlapping them (overbite) from behind (overjet)
    arch = mouth["layout"].arches["upper"]
    assert up[7, :, 1].min() == pytest.approx(model._edge_y(arch, arch["centres"][0]), abs=1e-6)
    assert model._edge_y(arch, 0.0) == pytest.approx(-model.INCISAL_DISPLAY_MM * s)
    overbite = lo[7, :, 1].max() - up[7, :, 1].min()
    overjet = up[7, :, 2].max() - lo[7, :, 2].max()
    print(f"overbite {overbite:.2f} mm, overjet {overjet:.2f} mm (s = {s:.3f})")
    lower = mouth["layout"].arches["lower"]
    edges = model._edge_y(lower, lower["centres"][0]) - model._edge_y(arch, arch["centres"][0])
    assert overbite == pytest.approx(edges, abs=1e-6)
    assert model._edge_y(lower, 0.0) - model._edge_y(arch, 0.0) == pytest.approx(model.OVERBITE_MM * s)
    assert 0.7 * model.OVERBITE_MM * s < overbite < model.OVERBITE_MM * s
    # the overjet: 2.5 mm x s between the incisors' labial faces at the midline, the meshes' foremost points
    # within 0.1 mm of it (the two arches curve back over incisors of other widths)
    midline = (arch["z0"] + 0.5 * arch["teeth"][0, 2]) - (lower["z0"] + 0.5 * lower["teeth"][0, 2])
    assert midline == pytest.approx(model.OVERJET_MM * s)
    assert abs(overjet - model.OVERJET_MM * s) < 0.1
    # the upper incisors' labial faces 12 mm behind the labiale superius at the midline (the arch curves back
    # over the incisor's width: its foremost point 0.3 mm further)
    ls = frame.to_local(face["features"]["labiale_superius"])
    assert ls[2] - (arch["z0"] + 0.5 * arch["teeth"][0, 2]) == pytest.approx(model.UPPER_LIP_MM * s)
    assert 0.0 < ls[2] - up[7, :, 2].max() - model.UPPER_LIP_MM * s < 0.5


def test_everything_sits_inside_the_cavity_and_behind_the_skin(face, mouth):
    import igl

    from usdface.geometry.query import closest_points

    wall, faces = mouth["cavity"]
    R = len(face["rim"])
    # closed with a fan over the lips' opening, the cavity holds every tooth, gum and the tongue
    centre = np.r_[wall, wall[:R].mean(axis=0, keepdims=True)]
    cap = np.c_[np.arange(R), np.roll(np.arange(R), -1), np.full(R, len(wall))]
    closed = np.r_[faces, cap[:, [0, 2, 1]] if _faces_inward(wall, faces) else cap]
    inside = np.concatenate([mouth[k][0] for k in PARTS])
    wn = igl.winding_number(centre, closed, inside)
    outside = igl.winding_number(centre, closed, face["features"]["pronasale"][None])
    assert np.abs(wn).min() > 0.99 and np.abs(outside).max() < 0.01
    # and the skin in front of them: the cavity's wall beyond the lips' inner band (its first three rings) and
    # the mouth's parts keep behind it
    skin_p, skin_f = face["points"], face["faces"]
    for pts in (wall[3 * R:], inside):
        near = closest_points(pts, skin_p, skin_f)[3]
        assert np.linalg.norm(pts - near, axis=1).min() > 1.0


def _faces_inward(points, faces):
    p = points[faces]
    n = np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])
    return ((n * (points.mean(axis=0) - p.mean(axis=1))).sum(axis=1) > 0).mean() > 0.5


def test_the_cavity_is_one_sheet_whose_only_boundary_is_the_lips(face, mouth):
    wall, faces = mouth["cavity"]
    R = len(face["rim"])
    np.testing.assert_array_equal(wall[:R], face["points"][face["rim"]])  # the same points, exactly
    loops = boundary_loops(faces, len(wall))
    assert len(loops) == 1 and sorted(loops[0].tolist()) == list(range(R))
    edges = np.sort(faces[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2), axis=1)
    _, counts = np.unique(edges, axis=0, return_counts=True)
    assert counts.max() == 2  # manifold
    assert _faces_inward(wall, faces)  # seen from inside, through the lips
    # the closed parts face outwards
    for k in PARTS:
        p, f = mouth[k]
        q = p[f]
        vol = np.einsum("ij,ij->i", q[:, 0], np.cross(q[:, 1], q[:, 2])).sum() / 6.0
        assert vol > 0, k


def test_the_mouth_follows_the_features_wherever_they_are(face, mouth):
    """Moved, turned and scaled by 1.15, the face's features and rim give the same mouth moved, turned and scaled
    alike: nothing is placed at a fixed coordinate."""
    R = Rotation.from_euler("xyz", [20.0, -35.0, 10.0], degrees=True).as_matrix()
    t = np.array([120.0, -40.0, 300.0])
    k = 1.15
    move = lambda p: k * np.asarray(p) @ R.T + t  # noqa: E731
    feats = {n: move(p) for n, p in face["features"].items()}
    other = model.build_mouth(feats, move(face["points"][face["rim"]]), face["side"], move(face["points"]))
    assert other["frame"].scale == pytest.approx(k * mouth["frame"].scale)
    for name in (*PARTS, "cavity"):
        np.testing.assert_allclose(other[name][0], move(mouth[name][0]), atol=1e-6 * k * 100)
        np.testing.assert_array_equal(other[name][1], mouth[name][1])
    np.testing.assert_allclose(other["hinge"], move(np.asarray(mouth["hinge"])), atol=1e-6)


def test_a_face_without_the_mouths_features_is_refused(face):
    feats = {k: v for k, v in face["features"].items() if k != "pogonion"}
    with pytest.raises(UsdFaceError, match="pogonion"):
        model.mouth_frame(feats)
    swapped = {**face["features"], "cheilion_l": face["features"]["cheilion_r"],
               "cheilion_r": face["features"]["cheilion_l"]}
    with pytest.raises(UsdFaceError, match="mirrored"):
        model.mouth_frame(swapped)


def test_the_tissues_lobes_reflect_what_they_are_given():
    """A Phong-equivalent Lafortune lobe reflects rho_s at normal incidence (the white furnace, within 3 %),
    and each tissue's BRDF (its albedo and lobe) conserves energy at every incidence."""
    from usdface.shading.lafortune import LafortuneParams, directional_albedo, phong_lobe
    from usdface.usd.mouth import TISSUES

    for name, t in TISSUES.items():
        lobe = phong_lobe(t["rho_s"], t["alpha"])
        params = LafortuneParams(rho_d=np.zeros(3), cx=lobe["cxy"], cy=lobe["cxy"], cz=lobe["cz"], n=lobe["n"])
        a0 = directional_albedo(params, np.array([[0.0, 0.0, 1.0]]))[0]
        np.testing.assert_allclose(a0, t["rho_s"], rtol=0.03, err_msg=name)
        full = LafortuneParams(rho_d=t["albedo"], cx=lobe["cxy"], cy=lobe["cxy"], cz=lobe["cz"], n=lobe["n"])
        th = np.radians(np.linspace(0.0, 85.0, 18))
        wi = np.c_[np.sin(th), np.zeros_like(th), np.cos(th)]
        assert directional_albedo(full, wi).max() <= 1.0, name
    with pytest.raises(UsdFaceError, match="roughness"):
        phong_lobe(0.02, 1.5)


def _swap(f, a, b):
    return {**f, a: f[b], b: f[a]}


ANATOMY = {  # a spoiled face's features -> what the mouth stage says
    "the gonia swapped": (lambda f: _swap(f, "gonion_l", "gonion_r"), "wrong sides of the mouth"),
    "the gonia at one point": (lambda f: {**f, "gonion_r": f["gonion_l"]}, "wrong sides of the mouth"),
    "the lips' labialia swapped": (lambda f: _swap(f, "labiale_superius", "labiale_inferius"), "a face's order"),
    "the menton on the forehead": (lambda f: {**f, "menton": f["menton"] + [0.0, 115.0, 0.0]}, "a face's order"),
    "a face ten times too large": (lambda f: {k: 10.0 * v for k, v in f.items()}, "436 mm wide"),
    "a face in centimetres": (lambda f: {k: 0.1 * v for k, v in f.items()}, "mm wide (cheilion to cheilion)"),
}


@pytest.mark.parametrize("case", list(ANATOMY))
def test_features_no_face_has_are_refused(face, case):
    """Features arranged as no face is (they placed a mouth whose jaw could not open: swapped gonia turned the
    hinge's axis over and the motion stage kept the jaw at 0 degrees; a menton above the lips put the condyles
    below them) are refused with what is wrong; the demo's own features pass."""
    model.mouth_frame(face["features"])
    spoil, message = ANATOMY[case]
    features = spoil({k: np.asarray(v, np.float64) for k, v in face["features"].items()})
    with pytest.raises(UsdFaceError, match=re.escape(message)):
        model.mouth_frame(features)
