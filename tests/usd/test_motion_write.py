"""usdface.usd.motion: the skin's motion inline and as value clips read back through USD's own composition."""

from __future__ import annotations

import numpy as np
import pytest
from pxr import Usd, UsdGeom

from usdface.usd import motion as usdmotion
from usdface.usd import validate


def _take(F, V=12, seed=0):
    rng = np.random.default_rng(np.random.SeedSequence(seed))
    P = rng.normal(0, 20, (F, V, 3)).astype(np.float32)
    N = P / np.linalg.norm(P, axis=2, keepdims=True)
    return P, N


def _chunks(P, N, size):
    return ((P[a:a + size], N[a:a + size]) for a in range(0, len(P), size))


@pytest.mark.parametrize("F,clip_frames,chunk", [(9, 10, 4), (10, 10, 3), (25, 10, 7), (31, 5, 64), (12, 1, 5)])
def test_every_frame_reads_back_through_usd(tmp_path, F, clip_frames, chunk):
    P, N = _take(F)
    times = 3.0 + 2.0 * np.arange(F)  # not starting at 0, stride 2: the clip times must follow the take's codes
    files = usdmotion.write_motion(tmp_path / "motion.usdc", times, _chunks(P, N, chunk), 48.0, clip_frames)
    n_clips = 0 if F <= clip_frames else -(-F // clip_frames)
    assert len([f for f in files if f.parent.name == "motion.clips"]) == n_clips
    assert all(f.is_file() for f in files) and (len(files) == 1) == (n_clips == 0)
    assert not [p for p in validate.check_file(tmp_path / "motion.usdc") if p.severity == validate.ERROR]
    stage = Usd.Stage.Open(str(tmp_path / "motion.usdc"))
    assert (stage.GetTimeCodesPerSecond(), stage.GetStartTimeCode(), stage.GetEndTimeCode()) == (48.0, 3.0, times[-1])
    assert UsdGeom.GetStageMetersPerUnit(stage) == 0.001 and UsdGeom.GetStageUpAxis(stage) == "Y"
    mesh = UsdGeom.Mesh(stage.GetPrimAtPath("/Face/Skin/Mesh"))
    assert mesh.GetNormalsInterpolation() == UsdGeom.Tokens.vertex
    for i, t in enumerate(times):
        np.testing.assert_array_equal(np.array(mesh.GetPointsAttr().Get(t)), P[i])
        np.testing.assert_array_equal(np.array(mesh.GetNormalsAttr().Get(t)), N[i])
        np.testing.assert_array_equal(np.array(mesh.GetExtentAttr().Get(t)), [P[i].min(0), P[i].max(0)])
    # between two frames USD interpolates linearly, across a clip boundary too (one-frame clips hold instead)
    if clip_frames > 1:
        k = min(clip_frames, F - 1) - 1
        mid = np.array(mesh.GetPointsAttr().Get(float(times[k] + 1.0)))
        np.testing.assert_allclose(mid, 0.5 * (P[k] + P[k + 1]), atol=1e-4)
    if n_clips:
        clips = Usd.ClipsAPI(mesh.GetPrim())
        assets = [a.path for a in clips.GetClipAssetPaths()]
        assert assets == [f"./motion.clips/clip_{i:04d}.usdc" for i in range(n_clips)]


def test_clip_layers_go_through_place_and_name_the_final_paths(tmp_path):
    P, N = _take(25)
    placed = {}

    def place(name, final):
        placed[name] = final.with_name("." + final.stem + ".tmp" + final.suffix)
        return placed[name]

    layer, files = usdmotion.build_motion(tmp_path / "m.usdc", np.arange(25.0), _chunks(P, N, 8), 30.0, 10, place)
    assert set(files) == {"topology", "manifest", "clip_0000", "clip_0001", "clip_0002"} == set(placed)
    assert all(p.is_file() for p in placed.values()) and not any(p.exists() for p in files.values())
    text = layer.ExportToString()
    assert "./m.clips/clip_0002.usdc" in text and "./m.topology.usdc" in text and ".tmp" not in text


def test_wrong_frame_counts_are_refused(tmp_path):
    P, N = _take(12)
    for F, clip_frames in [(11, 20), (13, 20), (11, 5), (13, 5)]:
        with pytest.raises(ValueError, match="frames"):
            usdmotion.build_motion(tmp_path / "m.usdc", np.arange(float(F)), _chunks(P, N, 5), 30.0, clip_frames)
    with pytest.raises(ValueError, match="increasing"):
        usdmotion.build_motion(tmp_path / "m.usdc", np.zeros(12), _chunks(P, N, 5), 30.0)


@pytest.mark.parametrize("F,clip_frames", [(9, 10), (25, 10)])
def test_two_meshes_inline_and_in_clips(tmp_path, F, clip_frames):
    """The render mesh and the proxy (another vertex count) animated together, inline and as value clips."""
    P, N = _take(F)
    Q, M = _take(F, V=5, seed=1)
    chunks = (((P[a:a + 4], N[a:a + 4]), (Q[a:a + 4], M[a:a + 4])) for a in range(0, F, 4))
    usdmotion.write_motion(tmp_path / "motion.usdc", np.arange(float(F)), chunks, 30.0, clip_frames,
                           meshes=("/Face/Skin/Mesh", "/Face/Skin/Proxy"))
    assert not [p for p in validate.check_file(tmp_path / "motion.usdc") if p.severity == validate.ERROR]
    stage = Usd.Stage.Open(str(tmp_path / "motion.usdc"))
    for path, want, want_n in (("/Face/Skin/Mesh", P, N), ("/Face/Skin/Proxy", Q, M)):
        mesh = UsdGeom.Mesh(stage.GetPrimAtPath(path))
        for i in range(F):
            np.testing.assert_array_equal(np.array(mesh.GetPointsAttr().Get(float(i))), want[i])
            np.testing.assert_array_equal(np.array(mesh.GetNormalsAttr().Get(float(i))), want_n[i])
            np.testing.assert_array_equal(np.array(mesh.GetExtentAttr().Get(float(i))),
                                          [want[i].min(0), want[i].max(0)])
