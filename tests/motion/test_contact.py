"""The lips' contact step (usdface.motion.contact) on a synthetic mouth: two lips that meet along y = 0, the
lower one pushed up through the upper one, against lip_overlap (usdface.motion.quality) as the independent
measure."""

import numpy as np

from usdface.motion import quality
from usdface.motion.contact import LipContact
from usdface.motion.deform import MOUTH


def _mouth(step=1.0):
    """Upper lip y in [0, 12], lower lip y in [-12, 0], x in [-20, 20] (mm), the two rows at y = 0 distinct
    vertices (the mouth boundary): points (V, 3), faces, (upper, lower) pairs along |x| <= 15, codes."""
    x = np.arange(-20.0, 20.0 + step / 2, step)
    ys = np.arange(0.0, 12.0 + step / 2, step)
    parts, faces, codes, start = [], [], [], 0
    for sign in (1.0, -1.0):
        X, Y = np.meshgrid(x, sign * ys)
        P = np.c_[X.ravel(), Y.ravel(), np.zeros(X.size)]
        nx, ny = len(x), len(ys)
        i = np.arange(ny - 1)[:, None] * nx + np.arange(nx - 1)[None, :]
        a = i.ravel() + start
        tri = np.r_[np.c_[a, a + 1, a + nx], np.c_[a + 1, a + nx + 1, a + nx]]
        faces.append(tri if sign > 0 else tri[:, ::-1])
        parts.append(P)
        codes.append(np.full(len(P), MOUTH if sign > 0 else -MOUTH, np.int8))
        start += len(P)
    V = np.concatenate(parts)
    n_upper = len(parts[0])
    on_line = np.flatnonzero(np.abs(x) <= 15.0)
    pairs = np.c_[on_line, n_upper + on_line]  # row y = 0 of each lip
    return V, np.concatenate(faces), pairs, np.concatenate(codes)


def test_crossed_lips_are_pushed_back_to_touching_and_nothing_else_moves():
    V, F, pairs, codes = _mouth()
    lower = codes == -MOUTH
    frames = np.repeat(V[None], 3, axis=0).astype(np.float32)
    # frame 1: the lower lip's middle rises 3 mm through the upper lip (fading over 8 mm below the line);
    # frame 2: the mouth opens (no contact); frame 0: rest
    rise = 3.0 * np.exp(-(V[:, 0] / 6.0) ** 2) * np.clip(1 + V[:, 1] / 8.0, 0, 1)
    frames[1, lower, 1] += rise[lower]
    frames[2, lower, 1] -= 4.0 * np.clip(1 + V[lower, 1] / 8.0, 0, 1)
    before = quality.lip_overlap(frames, V, pairs)
    step = LipContact(V, pairs, codes, width=6.0)
    out = frames.copy()
    depth = step.apply(out)
    np.testing.assert_allclose(depth, before, atol=1e-6)  # the step's depths are the independent measure's
    assert before[1].max() > 2.9 and before[[0, 2]].max() == 0
    after = quality.lip_overlap(out, V, pairs)
    assert after.max() < 1e-5  # every pair touches, none passes through
    # the pair meets halfway: the upper vertex up by half the depth, the lower down by half
    mid = int(np.argmax(before[1]))
    np.testing.assert_allclose(out[1, pairs[mid], 1] - frames[1, pairs[mid], 1], [0.5 * before[1, mid],
                                                                                     -0.5 * before[1, mid]], atol=1e-5)
    # nothing moves in the frames without contact, nor farther than 6 mm from the lip line, nor off the up axis
    assert (out[[0, 2]] == frames[[0, 2]]).all()
    moved = np.abs(out[1] - frames[1]).max(axis=1) > 0
    assert np.abs(V[moved, 1]).max() < 6.0 and (out[1][:, [0, 2]] == frames[1][:, [0, 2]]).all()
    # and smoothly: no triangle folds
    assert quality.flipped_triangles(out, V, F).max() == 0


def test_the_proxy_takes_the_skins_correction_through_its_nearest_vertices():
    V, F, pairs, codes = _mouth()
    frames = np.repeat(V[None], 2, axis=0).astype(np.float32)
    frames[1, codes == -MOUTH, 1] += 2.0 * np.clip(1 + V[codes == -MOUTH, 1] / 8.0, 0, 1)
    step = LipContact(V, pairs, codes)
    skin = frames.copy()
    depth = step.apply(skin)
    nearest = np.arange(0, len(V), 3)  # a proxy of every third skin vertex, at the same points
    proxy = frames[:, nearest].copy()
    step.apply(proxy, depth, nearest)
    np.testing.assert_array_equal(proxy, skin[:, nearest])
