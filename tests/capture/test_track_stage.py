"""The hat and track stages end to end: image sequences, video, stills, registration, bad input."""

import json

import numpy as np
import pytest
from usdface.pipeline import run_stage as _run_stage
from hatsim import FACE_FEATURES, rotation_error_deg, take  # noqa: F401 (fixture)

from usdface.io.capture import write_json
from usdface.usd.capture import read_head_motion


@pytest.fixture(scope="module")
def setup(take, tmp_path_factory):
    import cv2

    d = tmp_path_factory.mktemp("track")
    write_json(take["camera"].to_dict(), d / "camera.json")
    write_json(take["hat"].to_dict(), d / "hat.json")
    frames = []
    for i in range(0, 45):
        p = d / f"frame_{i:04d}.png"
        cv2.imwrite(str(p), take["frames"][i])
        frames.append(p)
    return d, frames


def _rest_asset(path):
    """A minimal rest asset: a render mesh whose vertices are the face features (FaceMeshAPI)."""
    from types import SimpleNamespace

    from usdface.usd import mesh as usdmesh
    from usdface.usd import stage as usdstage

    names = list(FACE_FEATURES)
    pts = np.array([FACE_FEATURES[n] for n in names], float)
    faces = np.array([[0, i, i + 1] for i in range(1, len(pts) - 1)])
    st = usdstage.new_stage()
    mesh = usdmesh.write_render_mesh(st, usdstage.RENDER, pts, faces)
    usdmesh.apply_face_api(mesh, SimpleNamespace(features={n: i for i, n in enumerate(names)},
                                                 lip_pairs=np.zeros((0, 2), np.int64)), role="render", level=0)
    st.GetRootLayer().Export(str(path))
    return path


def test_track_image_sequence_with_clicks(take, setup):
    d, frames = setup
    rest = _rest_asset(d / "rest.usda")
    rng = np.random.default_rng(7)
    names = list(FACE_FEATURES)
    F = np.array([FACE_FEATURES[n] for n in names], float)
    entries = []
    for k in (5, 20, 40):
        head = take["head_to_cam"][k]
        p = F @ head[:3, :3].T + head[:3, 3]
        uv = take["camera"].distort_normalized(p[:, :2] / p[:, 2:]) + rng.normal(0, 1.0, (len(F), 2))
        entries.append({"frame": k, "points": {n: [float(a), float(b)] for n, (a, b) in zip(names, uv)}})
    (d / "clicks.json").write_text(json.dumps({"units": "px", "frames": entries}))
    r = run_stage("track", {"footage": frames, "camera": d / "camera.json", "hat": d / "hat.json", "face": rest,
                            "clicks": d / "clicks.json"}, d / "head.usda")
    assert r.metrics["tracked"] == 45 and r.metrics["registration"]["method"] == "clicks"
    h = read_head_motion(d / "head.usda")
    assert h["rate"] == 30.0 and len(h["times"]) == 45 and h["files"][0] == "frame_0000.png"
    # world = the head frame at the first clicked frame: /Face is the identity there
    np.testing.assert_allclose(h["head_to_world"][5], np.eye(4), atol=1e-9)
    # the written motion is the head's: relative to frame 5, as the truth's
    truth = take["head_to_cam"][:45]
    rel_true = np.linalg.inv(truth[5]) @ truth
    err_r = rotation_error_deg(h["head_to_world"][:, :3, :3], rel_true[:, :3, :3])
    assert np.median(err_r) < 0.3
    # features land within ~1 mm of the truth in the camera frame
    est = np.linalg.inv(h["cam_to_world"])[None] @ h["head_to_world"]
    fe = np.linalg.norm(np.einsum("fij,nj->fni", est[:, :3, :3], F) + est[:, None, :3, 3]
                        - (np.einsum("fij,nj->fni", truth[:, :3, :3], F) + truth[:, None, :3, 3]), axis=2)
    assert np.median(fe) < 1.5, np.median(fe)
    # the registration is kept in the layer (the albedo stage places the hat's geometry with it)
    np.testing.assert_allclose(h["head_to_hat"], r.extra["head_to_hat"], atol=1e-9)
    assert np.abs(h["head_to_hat"] - np.eye(4)).max() > 1.0


def test_track_stills_keyed_by_file(take, setup):
    d, frames = setup
    stills = [frames[i] for i in (3, 17, 30, 44)]
    # an independent photograph with no hat in view: left out, with a note
    import cv2

    cv2.imwrite(str(d / "empty.png"), np.full((540, 960), 110, np.uint8))
    r = run_stage("track", {"footage": stills + [d / "empty.png"], "camera": d / "camera.json",
                            "hat": d / "hat.json"}, d / "stills.usda", fps=0)
    assert r.metrics["stills"] and r.metrics["tracked"] == 4
    assert any("empty.png" in n for n in r.notes)
    h = read_head_motion(d / "stills.usda")
    assert h["files"] == [p.name for p in stills]
    assert not h["interpolated"].any()
    # each still has its own (unsmoothed) pose: the hat's, relative to the first still's
    T = take["hat_to_cam"][[3, 17, 30, 44]]
    rel = np.linalg.inv(T[0]) @ T
    assert rotation_error_deg(h["head_to_world"][:, :3, :3], rel[:, :3, :3]).max() < 0.6


def test_track_video(take, setup, tmp_path):
    import cv2

    d, _ = setup
    path = tmp_path / "take.avi"
    w = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 25.0, (960, 540), isColor=False)
    for i in range(20):
        w.write(take["frames"][i])
    w.release()
    r = run_stage("track", {"footage": [path], "camera": d / "camera.json", "hat": d / "hat.json"},
                  tmp_path / "head.usdc", smooth="rts")
    assert r.metrics["frames"] == 20 and r.metrics["fps"] == 25.0 and r.metrics["tracked"] == 20
    assert read_head_motion(tmp_path / "head.usdc")["rate"] == 25.0


def test_hat_stage(cli, tmp_path):
    (tmp_path / "hat").mkdir()
    res = cli("hat", "-o", tmp_path / "hat" / "hat.json", "--dpi", "200")
    assert res.returncode == 0, res.stderr
    from usdface.io.capture import read_hat
    from usdface.io.video import read_gray

    hat = read_hat(tmp_path / "hat" / "hat.json")
    assert len(hat.targets) == 6
    img = read_gray(tmp_path / "hat" / "front.png")
    # 200 dpi rounds to 142 px a square (200.36 dpi): the PNG's pHYs says so, and prints 18 mm squares
    assert img.shape[1] == 7 * 142
    import OpenImageIO as oiio

    inp = oiio.ImageInput.open(str(tmp_path / "hat" / "front.png"))
    dpi = inp.spec().get_float_attribute("XResolution")
    inp.close()
    assert abs(142 / dpi * 25.4 - 18.0) < 0.002


def _bad(cli, tmp_path, setup, *extra, frames=None):
    d, fr = setup
    out = tmp_path / "bad.usda"
    args = ["track", *(frames or fr[:3]), "--camera", d / "camera.json", "--hat", d / "hat.json", "-o", out, *extra]
    res = cli(*args)
    assert res.returncode != 0
    assert not out.exists() and not [p for p in tmp_path.iterdir() if "usdface~" in p.name]
    lines = [ln for ln in res.stderr.strip().splitlines() if ln.strip()]
    assert len(lines) == 1 and "Traceback" not in res.stderr, res.stderr
    return lines[0]


def test_bad_inputs(cli, tmp_path, setup, take):
    d, fr = setup
    hat = take["hat"].to_dict()
    hat["targets"][1]["board"]["first_id"] = 0
    (tmp_path / "dup.json").write_text(json.dumps(hat))
    msg = _bad(cli, tmp_path, setup, "--hat", tmp_path / "dup.json")
    assert "dup.json" in msg and "duplicate" in msg
    (tmp_path / "broken.mp4").write_bytes(b"\x00\x00\x00\x18ftypmp42" + bytes(range(256)) * 8)
    msg = _bad(cli, tmp_path, setup, frames=[tmp_path / "broken.mp4"])
    assert "broken.mp4" in msg and "cannot read the video" in msg
    cam = take["camera"].scaled_to(1280, 720).to_dict()
    write_json(cam, tmp_path / "cam720.json")
    msg = _bad(cli, tmp_path, setup, "--camera", tmp_path / "cam720.json")
    assert "frame_0000.png" in msg and "1280 x 720" in msg
    import cv2

    for i in range(3):
        cv2.imwrite(str(tmp_path / f"blank{i}.png"), np.full((540, 960), 120, np.uint8))
    msg = _bad(cli, tmp_path, setup, frames=[tmp_path / f"blank{i}.png" for i in range(3)])
    assert "blank0.png" in msg and "no hat targets" in msg
    cv2.imwrite(str(tmp_path / "small.png"), np.full((270, 480), 120, np.uint8))
    msg = _bad(cli, tmp_path, setup, frames=[fr[0], tmp_path / "small.png"])
    assert "small.png" in msg and "same size" in msg
    # stills: the same photograph twice; clicks: a click far outside the frame (another image's, other units)
    import shutil

    shutil.copy(fr[1], tmp_path / "copy.png")
    msg = _bad(cli, tmp_path, setup, "--fps", "0", frames=[fr[0], fr[1], tmp_path / "copy.png"])
    assert "copy.png" in msg and "same bytes as" in msg
    rest = _rest_asset(tmp_path / "rest.usda")
    name = next(iter(FACE_FEATURES))
    (tmp_path / "far.json").write_text(json.dumps({"units": "px", "frames": [
        {"frame": 0, "points": {name: [1e5, 10.0]}}]}))
    msg = _bad(cli, tmp_path, setup, "--clicks", tmp_path / "far.json", "--face", rest)
    assert "far.json" in msg and "outside the" in msg and name in msg
    # --face: a root layer that includes the output
    (tmp_path / "bad.usda").write_text('#usda 1.0\n(\n    defaultPrim = "Face"\n)\ndef Xform "Face" {}\n')
    root = tmp_path / "face.usda"
    root.write_text('#usda 1.0\n(\n    subLayers = [@./bad.usda@, @./rest.usda@]\n)\n')
    res = cli("track", *fr[:3], "--camera", d / "camera.json", "--hat", d / "hat.json", "-o", tmp_path / "bad.usda",
              "--face", root)
    # the runner's check: bad.usda is read through face.usda's sublayers
    assert res.returncode != 0 and "would overwrite the input" in res.stderr and "bad.usda" in res.stderr, res.stderr
    assert (tmp_path / "bad.usda").read_text().count("Face") == 2  # untouched
    assert rest.exists()


def run_stage(name, inputs, output, **params):
    return _run_stage(name, inputs, output, params, log=lambda m: None)


def test_stills_with_a_known_head_pose(take, setup):
    d, frames = setup
    stills = [frames[i] for i in (8, 21, 36)]
    write_json({"file": stills[1].name, "head_to_camera": take["head_to_cam"][21].tolist()}, d / "pose.json")
    r = run_stage("track", {"footage": stills, "camera": d / "camera.json", "hat": d / "hat.json",
                            "head_pose": d / "pose.json"}, d / "posed.usda", fps=0)
    assert r.metrics["registration"]["method"] == "head pose" and r.metrics["reference_frame"] == 1
    h = read_head_motion(d / "posed.usda")
    np.testing.assert_allclose(h["head_to_world"][1], np.eye(4), atol=1e-9)
    # the camera sits where the truth puts it in the head frame of the reference photograph
    np.testing.assert_allclose(h["cam_to_world"], np.linalg.inv(take["head_to_cam"][21]), atol=1e-9)
    truth = np.linalg.inv(take["head_to_cam"][21]) @ take["head_to_cam"][[8, 21, 36]]
    assert rotation_error_deg(h["head_to_world"][:, :3, :3], truth[:, :3, :3]).max() < 0.5
    assert np.linalg.norm(h["head_to_world"][:, :3, 3] - truth[:, :3, 3], axis=1).max() < 2.0


def test_bad_frames_and_clicks(cli, tmp_path, setup):
    """A still named .mp4, a truncated PNG (no libpng line on stderr), a landmark the face lacks (found before
    any tracking: the frames here have no hat at all)."""
    import cv2

    d, fr = setup
    (tmp_path / "still.mp4").write_bytes(fr[0].read_bytes())
    msg = _bad(cli, tmp_path, setup, frames=[tmp_path / "still.mp4"])
    assert "still.mp4" in msg and "is a PNG image, not a video" in msg
    data = fr[1].read_bytes()
    (tmp_path / "cut.png").write_bytes(data[: len(data) // 2])
    msg = _bad(cli, tmp_path, setup, frames=[tmp_path / "cut.png", *fr[2:4]])
    assert "cut.png" in msg and "cannot read the image" in msg
    rest = _rest_asset(tmp_path / "rest.usda")
    (tmp_path / "clicks.json").write_text(json.dumps({"frames": [{"frame": 0, "points": {
        "pronasale": [1, 2], "no_such_feature": [3, 4]}}]}))
    for i in range(3):
        cv2.imwrite(str(tmp_path / f"blank{i}.png"), np.full((540, 960), 120, np.uint8))
    msg = _bad(cli, tmp_path, setup, "--face", rest, "--clicks", tmp_path / "clicks.json",
               frames=[tmp_path / f"blank{i}.png" for i in range(3)])
    assert "clicks.json" in msg and "'no_such_feature' is not a feature of the face rest.usda" in msg


def test_frame_size_follows_exif_orientation(tmp_path):
    """A JPEG stored landscape with EXIF Orientation 6 is a portrait frame: open_frames' size (checked against
    the camera, which calibrate measures as displayed) is the decoded frames' size."""
    import OpenImageIO as oiio

    from usdface.io import image, video

    stored = np.kron(np.random.default_rng(3).integers(0, 255, (6, 8)), np.ones((16, 16))).astype(np.uint8)
    path = tmp_path / "rotated.jpg"
    spec = oiio.ImageSpec(128, 96, 1, oiio.UINT8)
    spec.attribute("Orientation", 6)
    out = oiio.ImageOutput.create(str(path))
    assert out.open(str(path), spec) and out.write_image(stored[..., None])
    out.close()
    src = video.open_frames([path], 0)
    frame = next(iter(src))
    assert src.size == image.photo_size(path) == (96, 128) and frame.shape == (128, 96)
    assert np.abs(frame.astype(int) - np.rot90(stored, -1)).mean() < 3.0


def test_file_keys_stay_apart_and_resolve(tmp_path):
    """Stills keyed by file: unique file names as they are; two cameras' IMG_0001.jpg by their folders; a key
    given as a path ending (the simulator's truth says ``stills/photo_01.jpg``) finds its photograph."""
    from usdface.io.video import file_keys, frame_index

    a = [tmp_path / "stills" / "photo_00.jpg", tmp_path / "stills" / "photo_01.jpg"]
    assert file_keys(a) == ["photo_00.jpg", "photo_01.jpg"]
    assert frame_index("stills/photo_01.jpg", file_keys(a), a) == 1 and frame_index("photo_02.jpg", file_keys(a), a) is None
    b = [tmp_path / "dcim" / "100" / "IMG_0001.jpg", tmp_path / "dcim" / "101" / "IMG_0001.jpg"]
    keys = file_keys(b)
    assert keys == ["100/IMG_0001.jpg", "101/IMG_0001.jpg"]
    assert frame_index("101/IMG_0001.jpg", keys, b) == 1 and frame_index("dcim/100/IMG_0001.jpg", keys, b) == 0
    assert frame_index("IMG_0001.jpg", keys, b) is None  # ambiguous: refused, not the first one


def test_clicks_in_a_frame_without_a_hat_pose(take, setup, tmp_path):
    import cv2

    from usdface.errors import UsdFaceError

    d, frames = setup
    rest = _rest_asset(tmp_path / "rest.usda")
    frames = list(frames[:30])
    blank = tmp_path / "frame_0010.png"  # the hat out of view (a black frame)
    cv2.imwrite(str(blank), np.zeros_like(take["frames"][10]))
    frames[10] = blank
    names = list(FACE_FEATURES)
    F = np.array([FACE_FEATURES[n] for n in names], float)

    def clicks(ks):
        entries = []
        for k in ks:
            head = take["head_to_cam"][k]
            p = F @ head[:3, :3].T + head[:3, 3]
            uv = take["camera"].distort_normalized(p[:, :2] / p[:, 2:])
            entries.append({"frame": k, "points": {n: [float(a), float(b)] for n, (a, b) in zip(names, uv)}})
        path = tmp_path / f"clicks_{'_'.join(map(str, ks))}.json"
        path.write_text(json.dumps({"units": "px", "frames": entries}))
        return path

    inputs = {"frames": frames, "camera": d / "camera.json", "hat": d / "hat.json", "face": rest}
    # the frame without a pose is left out with a note; the other clicked frame registers the head
    r = run_stage("track", {**inputs, "clicks": clicks([10, 20])}, tmp_path / "head.usda")
    assert r.metrics["registration"]["frames"] == 1
    assert any("clicked frame(s) 10 have no hat pose" in n for n in r.notes)
    h = read_head_motion(tmp_path / "head.usda")
    np.testing.assert_allclose(h["head_to_world"][20], np.eye(4), atol=1e-9)  # the reference: frame 20
    # only that frame: an error naming the clicks file, nothing written
    with pytest.raises(UsdFaceError, match="no clicked frame has a hat pose"):
        run_stage("track", {**inputs, "clicks": clicks([10])}, tmp_path / "head2.usda")
    assert not (tmp_path / "head2.usda").exists()
