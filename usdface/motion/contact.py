"""The lips' contact: where the deformed lips pass through each other, they are pushed back until they touch.

The paper's deformation (section 4.1) is linear in the markers' displacements and has no contact: on another
person's face, or in a pucker whose lower-lip markers rise past the upper lip's, the lips pass through each
other (measured on the hard take: all 7 lip pairs of the demo's mouth, up to 4.5 mm). The mouth boundary's lip
pairs (``usdface:lipPairs``: an upper and a lower vertex that meet when the mouth is closed) say where: pair p
has passed through by

    delta_p = max(min(s0_p, 0) - s_p, 0),   s_p = (x_upper - x_lower) . up,

(:func:`usdface.motion.quality.lip_overlap`; s0_p its rest separation). The step moves each side back by half
of it along ``up``, so that the pair touches, and the lip around it with it, fading to nothing ``width`` mm
from the lip line:

    x_i += side_i (up / 2) sum_p G_ip delta_p,

G (V, P) fixed and sparse: a pair vertex takes its own pair's depth (the mean of its pairs'), another vertex of
that lip within ``width`` mm of its pair vertices a Gaussian-weighted mean of theirs (sigma ``spread`` mm) times
a smoothstep fall-off in its distance from the nearest. The correction is a fixed basis (G's columns) times
per-frame amplitudes (delta_p), so a UsdSkel writer can write it as blend shapes with time-sampled weights, as
it writes W q_t; it runs after W q_t and before the lids are turned (the lip pairs are not lid vertices).
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp


def nearest_rows(vertices, n: int, nearest):
    """Where another mesh takes a correction of some of this mesh's vertices: ``vertices`` (R,) the corrected
    vertices among this mesh's ``n``, ``nearest`` (V',) each other vertex's nearest vertex here. Returns the other
    vertices whose nearest is corrected (W,) and the row of ``vertices`` each takes (W,)."""
    slot = np.full(int(n), -1, np.int64)
    slot[np.asarray(vertices, np.int64)] = np.arange(len(vertices))
    rows = slot[np.asarray(nearest, np.int64)]
    where = np.flatnonzero(rows >= 0)
    return where, rows[where]


class LipContact:
    """The lips' contact step for one mesh.

    Parameters
    ----------
    rest : (V, 3) the rest points; lip_pairs : (P, 2) (upper, lower) vertex pairs
    codes : (V,) int8 the side codes of :func:`usdface.motion.deform.side_tags` (+MOUTH above the mouth,
        -MOUTH below): which lip each vertex belongs to
    up : the face's up axis; width : mm, how far from the lip line the correction reaches; spread : mm, the
        Gaussian's sigma along the lip
    """

    def __init__(self, rest, lip_pairs, codes, up=(0.0, 1.0, 0.0), width: float = 6.0, spread: float = 2.0):
        from scipy.spatial import cKDTree

        from usdface.motion.deform import MOUTH, smoothstep

        self.rest = np.asarray(rest, np.float64)
        self.pairs = np.asarray(lip_pairs, np.int64).reshape(-1, 2)
        self.up = np.asarray(up, np.float64) / np.linalg.norm(up)
        codes = np.asarray(codes)
        n, P = len(self.rest), len(self.pairs)
        blocks = []
        for col, sign in ((0, MOUTH), (1, -MOUTH)):  # the upper lip's vertices, then the lower lip's
            own = self.pairs[:, col]
            side = np.flatnonzero(codes == sign)
            side = np.union1d(side, own)
            if not P or not len(side):
                blocks.append(sp.csr_matrix((n, P)))
                continue
            d, _ = cKDTree(self.rest[own]).query(self.rest[side])
            near = side[d < width]
            dist = np.linalg.norm(self.rest[near][:, None] - self.rest[own][None], axis=2)  # (N, P), N small
            k = np.exp(-(dist / spread) ** 2)
            fall = 1.0 - smoothstep(dist.min(axis=1) / width)
            rows = k / np.maximum(k.sum(axis=1, keepdims=True), 1e-300) * fall[:, None]
            # a pair vertex takes its own pairs' depth exactly (so that the pair touches), not its neighbours'
            mine = own[None, :] == near[:, None]  # (N, P)
            is_pair = mine.any(axis=1)
            rows[is_pair] = mine[is_pair] / mine[is_pair].sum(axis=1, keepdims=True)
            G = sp.coo_matrix(rows)
            blocks.append(sp.csr_matrix((G.data, (near[G.row], G.col)), shape=(n, P)))
        G = (blocks[0] - blocks[1]).tocsr()  # + for the upper lip's vertices, - for the lower's
        #: the vertices the step can move (R,) and their rows of G (R, P), small and dense
        self.vertices = np.flatnonzero(np.diff(G.indptr) > 0)
        self.G = G[self.vertices].toarray()
        self.n_vertices = int(len(self.vertices))

    def depth(self, frames) -> np.ndarray:
        """(F, P) mm: how far each pair passed through (``frames`` (F, V, 3); :func:`usdface.motion.quality.
        lip_overlap`)."""
        from usdface.motion.quality import lip_overlap

        return lip_overlap(frames, self.rest, self.pairs, self.up)

    def apply(self, frames, depth=None, nearest=None) -> np.ndarray:
        """Push the lips of ``frames`` (F, V, 3), in place, back to touching; returns the depths (F, P) it undid
        (measured on ``frames``, or ``depth`` given: the skin's, for its proxy). ``nearest`` (V',): for another
        mesh (a proxy), each of its vertices' nearest vertex of this step's mesh, whose correction it takes."""
        if depth is None:
            depth = self.depth(frames)
        if not depth.any():
            return depth
        if nearest is None:
            where, rows = self.vertices, np.arange(len(self.vertices))
        else:
            where, rows = nearest_rows(self.vertices, len(self.rest), nearest)
        amount = 0.5 * depth @ self.G[rows].T  # (F, R)
        frames[:, where] += (amount[..., None] * self.up).astype(frames.dtype)
        return depth
