"""Authoring an eyeball into USD: the transform ops, the meshes and materials, validation, and a render
through the adapter that shows the iris and the pupil through the cornea."""

from __future__ import annotations

import math

import numpy as np
import pytest

import usdface  # noqa: F401
from conftest import run_stage
from usdface.errors import UsdFaceError
from usdface.eyes import model as em
from usdface.eyes import textures

CAMERA_Z, FOCAL, APERTURE = 80.0, 100.0, 40.0  # tenths of a millimetre, USD's camera units


def _rot(axis, deg):
    a = np.asarray(axis, float) / np.linalg.norm(axis)
    k = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    t = math.radians(deg)
    return np.eye(3) + math.sin(t) * k + (1 - math.cos(t)) * k @ k


class _Pose:  # the shape of usdface.eyes.place.EyePose
    def __init__(self, center, rotation):
        self.center, self.rotation, self.radius = np.asarray(center, float), rotation, 12.0


def _eye_stage(tmp_path, family="blue", seed=3, pose=None, lights=True):
    """A stage with one eyeball at the origin looking at a camera on +Z, a key light and a dim dome."""
    from pxr import UsdGeom, UsdLux

    from usdface.io import image
    from usdface.render.camera import look_at
    from usdface.usd.stage import gf_matrix
    from usdface.usd import eyes, stage as st

    m = em.EyeModel()
    rng = np.random.default_rng(seed)
    (tmp_path / "textures").mkdir(exist_ok=True)
    image.write_exr(textures.iris_texture(rng, 256, family, m), tmp_path / "textures" / "iris.exr")
    image.write_exr(textures.sclera_texture(rng, 256, m), tmp_path / "textures" / "sclera.exr")
    s = st.new_stage()
    UsdGeom.Scope.Define(s, "/Face/Eyes")
    eyes.write_eyeball(s, "/Face/Eyes/Left", em.eyeball_parts(m), np.eye(4) if pose is None else pose,
                       {"sclera": "./textures/sclera.exr", "iris": "./textures/iris.exr"})
    if lights:
        cam = UsdGeom.Camera.Define(s, "/Face/Camera")
        UsdGeom.Xformable(cam).AddTranslateOp().Set((0.0, 0.0, CAMERA_Z))
        cam.CreateFocalLengthAttr(FOCAL)
        cam.CreateHorizontalApertureAttr(APERTURE)
        cam.CreateVerticalApertureAttr(APERTURE)
        key = UsdLux.RectLight.Define(s, "/Face/Key")
        key.CreateWidthAttr(20.0)
        key.CreateHeightAttr(20.0)
        key.CreateIntensityAttr(30.0)
        UsdGeom.Xformable(key).AddTransformOp().Set(gf_matrix(look_at((-35.0, 35.0, 60.0), (0.0, 0.0, 0.0))))
        UsdLux.DomeLight.Define(s, "/Face/Dome").CreateIntensityAttr(0.05)
    path = tmp_path / "eye.usda"
    st.save_atomic(s, path)
    return path, m


@pytest.mark.filterwarnings("ignore:the stage has no lights")
def test_eyeball_prims_ops_and_materials(tmp_path):
    from pxr import Gf, Usd, UsdGeom, UsdShade

    from usdface.render import adapter
    from usdface.usd import eyes, stage as st, validate

    rot = _rot((0.3, 1.0, 0.2), 17.0)
    centre = (31.5, 2.0, -14.0)
    path, m = _eye_stage(tmp_path, pose=_Pose(centre, rot), lights=False)
    assert not [p for p in validate.check_file(path) if p.severity in (validate.ERROR, validate.WARNING)]
    s = st.open_stage(path)
    xf = UsdGeom.Xformable(s.GetPrimAtPath("/Face/Eyes/Left"))
    assert [op.GetOpName() for op in xf.GetOrderedXformOps()] == \
        ["xformOp:translate", eyes.GAZE_OP, eyes.POSE_OP]
    assert xf.GetOrderedXformOps()[1].GetPrecision() == UsdGeom.XformOp.PrecisionFloat
    # the pose: p_head = R p_local + c (USD's matrices act on row vectors)
    local = np.array([[0.0, 0.0, m.apex_z], [m.limbus_radius, 0.0, m.limbus_z], [0.0, -12.0, 0.0]])

    def world(time=Usd.TimeCode.Default()):
        mat = np.array(xf.ComputeLocalToWorldTransform(time), float)
        return local @ mat[:3, :3] + mat[3, :3]

    np.testing.assert_allclose(world(), local @ rot.T + centre, atol=1e-5)
    # gaze: a head-frame rotation about the globe's centre, applied after the pose, time-sampled
    g = _rot((1.0, 0.0, 0.0), -20.0)
    q = Gf.Matrix4d().SetRotate(Gf.Matrix3d(*g.T.ravel().tolist())).ExtractRotationQuat()
    eyes.gaze_op(s, "/Face/Eyes/Left").Set(Gf.Quatf(q.GetReal(), *q.GetImaginary()), 10.0)
    np.testing.assert_allclose(world(Usd.TimeCode(10.0)), local @ (g @ rot).T + centre, atol=1e-5)
    np.testing.assert_allclose(np.linalg.norm(world(Usd.TimeCode(10.0)) - centre, axis=1),
                               np.linalg.norm(local, axis=1), rtol=1e-6)  # the pivot is the globe's centre
    # meshes, bindings and what the adapter makes of the materials
    parts = em.eyeball_parts(m)
    for key, name in eyes.PART_NAMES.items():
        mesh = UsdGeom.Mesh(s.GetPrimAtPath(f"/Face/Eyes/Left/{name}"))
        np.testing.assert_allclose(np.asarray(mesh.GetPointsAttr().Get()), parts[key].points, atol=1e-5)
        assert len(mesh.GetFaceVertexCountsAttr().Get()) == len(parts[key].faces)
        mat, _ = UsdShade.MaterialBindingAPI(mesh.GetPrim()).ComputeBoundMaterial()
        assert str(mat.GetPath()) == f"/Face/Looks/EyeLeft{name}"
    assert s.GetPrimAtPath("/Face/Looks/EyeLeftCornea").GetAttribute("usdface:cornea").Get() is True
    with pytest.warns(UserWarning, match="no camera"):  # (and no lights: only the materials matter here)
        build = adapter.build_scene(s, resolution=(8, 8), spp=1)
    assert build.materials == {"/Face/Looks/EyeLeftSclera": "preview", "/Face/Looks/EyeLeftIris": "diffuse",
                               "/Face/Looks/EyeLeftPupil": "diffuse", "/Face/Looks/EyeLeftCornea": "cornea"}
    assert build.scene["integrator"]["type"] == "volpath"


def test_bad_poses_and_parts(tmp_path):
    from usdface.usd import eyes, stage as st

    s = st.new_stage()
    parts = em.eyeball_parts(em.EyeModel(segments=8))
    with pytest.raises(UsdFaceError, match="not a proper rotation"):
        eyes.write_eyeball(s, "/Face/Eyes/Left", parts, _Pose((0, 0, 0), np.diag([1.0, 1.0, -1.0])))
    with pytest.raises(UsdFaceError, match="missing parts cornea"):
        eyes.write_eyeball(s, "/Face/Eyes/Left", {k: v for k, v in parts.items() if k != "cornea"}, np.eye(4))
    with pytest.raises(UsdFaceError, match="center must be 3 finite"):
        eyes.write_eyeball(s, "/Face/Eyes/Left", parts, _Pose((0, np.nan, 0), np.eye(3)))


def test_check_command_accepts_the_eye_layer(tmp_path, cli):
    path, _ = _eye_stage(tmp_path, lights=False)
    r = cli("check", path)
    assert r.returncode == 0, r.stdout + r.stderr


def _project(points, size):
    """Pixel (column, row) of eye-local points seen by the test camera (pinhole at z = CAMERA_Z)."""
    f_px = size / 2 / (APERTURE / 2 / FOCAL)
    depth = CAMERA_Z - points[..., 2]
    return size / 2 + f_px * points[..., 0] / depth, size / 2 - f_px * points[..., 1] / depth


@pytest.mark.parametrize("family", ["blue", "brown"])
def test_render_shows_iris_and_pupil_through_the_cornea(tmp_path, family):
    pytest.importorskip("mitsuba")
    from usdface.io import image

    path, m = _eye_stage(tmp_path, family)
    size = 96
    files = run_stage("render", {"shot": path}, tmp_path / "eye.exr", spp=32, resolution=(size, size)).products
    assert files["png"].is_file()
    img, meta = image.read_exr(files["main"])
    img = img[..., :3].astype(np.float64)
    assert meta["integrator"] == "direct"
    # the cornea refracts nothing (thin dielectric): the iris plane projects straight
    cx, cy = _project(np.array([0.0, 0.0, m.iris_z]), size)
    px_per_mm = size / 2 / (APERTURE / 2 / FOCAL) / (CAMERA_Z - m.iris_z)
    yy, xx = np.mgrid[0:size, 0:size] + 0.5
    r = np.hypot(xx - cx, yy - cy) / px_per_mm  # mm in the iris plane
    lum = img.mean(axis=2)
    pupil = r < 0.7 * m.pupil_radius
    iris = (r > m.pupil_radius + 0.4) & (r < m.limbus_radius - 0.6)
    sclera = (r > m.limbus_radius + 1.5) & (r < m.limbus_radius + 3.5)
    assert np.median(lum[pupil]) < 0.25 * np.median(lum[iris])  # the pupil is dark, the iris lit through the cornea
    assert np.median(lum[iris]) > 0.02
    assert np.median(lum[sclera]) > 1.5 * np.median(lum[iris])  # the (shaded) white of the eye around it
    rgb = np.median(img[iris], axis=0)
    tex = image.read_image(tmp_path / "textures" / "iris.exr", "raw")[..., :3].astype(np.float64)
    if family == "blue":
        assert rgb[2] > 1.3 * rgb[0] and tex[..., 2].mean() > tex[..., 0].mean()
    else:
        assert rgb[0] > 1.8 * rgb[2]
    # the corneal highlight: the key light mirrored in the cornea, far brighter than the iris behind it
    assert lum[r < m.limbus_radius].max() > 5 * np.median(lum[iris])
    print(f"{family}: pupil {np.median(lum[pupil]):.4f} iris {np.median(lum[iris]):.4f} rgb {np.round(rgb, 4)} "
          f"sclera {np.median(lum[sclera]):.4f} highlight {lum[r < m.limbus_radius].max():.3f}")
