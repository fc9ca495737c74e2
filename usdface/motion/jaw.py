"""The lower jaw and the oral cavity under the capture (the mouth issue): the jaw's hinge rotation and glide
solved per frame from the deformed chin, and the cavity's wall following the lips' rim and the jaw.

The jaw turns about the temporomandibular axis (through the condyles, the mouth layer's
``usdface:jaw:condyles``) by theta and the condyles glide by s along the articular eminence (``glide``):

    p' = c + s g + R_a(theta) (p - c),

theta >= 0 opening (the chin down and back), a the axis from the right condyle to the left. Per frame, theta and s
minimise sum_i |p_i' - q_i|^2 over the chin pad's skin vertices (rest p_i, deformed q_i: where the markers put
the chin), a Gauss-Newton iteration on all frames at once in the sagittal plane (the rotation and the glide both
lie in it), projected onto the physiological range (theta in [0, 35] degrees: the maximal opening's mandibular
rotation is 30-35 degrees, Travers et al. 2000, J Oral Maxillofac Surg; s in [0, 12] mm times the face's scale,
the condyle's forward glide at maximal opening, about 10-15 mm).

The cavity's wall (:class:`CavityWall`): a harmonic displacement field (the cotangent Laplacian's) between the rim,
which is the skin's rim at every frame, and, far from it, the floor riding the jaw rigidly and the palate staying
with the head, so the rings behind the lips never overtake them and the cheeks' wall turns smoothly from the
palate to the floor; the wall is then kept out of the teeth, gums and tongue (their convex hulls), pushed
vertices held while the field is solved again.
"""

from __future__ import annotations

import numpy as np

#: The jaw's largest rotation and glide (degrees; mm before the face's scale).
MAX_OPEN_DEG = 35.0
MAX_GLIDE_MM = 12.0
#: The room kept between the wall and the convex hulls of what it holds (mm, times the mouth's scale): the mouth
#: stage's own clearance (usdface.mouth.model.CLEARANCE_MM; the stages do not import each other, a test keeps the
#: two equal).
WALL_ROOM_MM = 1.5
#: How far from the rim the cavity's wall follows the lips (mm, times the mouth's scale): a lip's rim rises 14 mm
#: in a broad smile, and a field that fades faster than the rise folds the rings behind it.
WALL_DEPTH_MM = 45.0


def _sagittal(axis, glide):
    """Unit axis a, and the sagittal plane's basis (e1 along the glide made orthogonal to a, e2 = a x e1)."""
    a = np.asarray(axis, np.float64)
    a = a / np.linalg.norm(a)
    e1 = np.asarray(glide, np.float64) - a * (a @ glide)
    e1 /= np.linalg.norm(e1)
    return a, e1, np.cross(a, e1)


def solve_jaw(rest, frames, pivot, axis, glide, max_open_deg: float = MAX_OPEN_DEG, max_glide: float = MAX_GLIDE_MM,
              iterations: int = 12):
    """The jaw's rotation theta (F,) radians and glide s (F,) mm per frame, and the fit's RMS (F,) mm.

    ``rest`` (N, 3) the chin pad's rest points, ``frames`` (F, N, 3) the same points deformed (head frame),
    ``pivot`` (3,) a point of the axis, ``axis`` (3,) its direction (right condyle -> left), ``glide`` (3,) the
    condyles' glide direction. Gauss-Newton on (theta, s) for every frame at once within [0, max_open] x
    [0, max_glide] (a coordinate whose step would leave its bound stays at it and the other takes its own
    step)."""
    a, e1, e2 = _sagittal(axis, glide)
    p = (np.asarray(rest, np.float64) - pivot)
    q = (np.asarray(frames, np.float64) - pivot)
    P = np.stack([p @ e1, p @ e2], axis=-1)            # (N, 2)
    Q = np.stack([q @ e1, q @ e2], axis=-1)            # (F, N, 2)
    g = np.array([1.0, 0.0])                           # the glide in (e1, e2)
    F = len(Q)
    theta, s = np.zeros(F), np.zeros(F)
    lim = np.radians(max_open_deg)
    for _ in range(iterations):
        c, sn = np.cos(theta)[:, None], np.sin(theta)[:, None]
        # R(theta) turns e1 towards e2: (x, y) -> (c x - s y, s x + c y)
        RP = np.stack([c * P[:, 0] - sn * P[:, 1], sn * P[:, 0] + c * P[:, 1]], axis=-1)  # (F, N, 2)
        dR = np.stack([-sn * P[:, 0] - c * P[:, 1], c * P[:, 0] - sn * P[:, 1]], axis=-1)
        r = RP + s[:, None, None] * g - Q
        j_t, j_s = dR, np.broadcast_to(g, dR.shape)
        A = np.stack([np.stack([(j_t * j_t).sum((1, 2)), (j_t * j_s).sum((1, 2))], -1),
                      np.stack([(j_s * j_t).sum((1, 2)), (j_s * j_s).sum((1, 2))], -1)], -2)
        b = -np.stack([(j_t * r).sum((1, 2)), (j_s * r).sum((1, 2))], -1)
        step = np.linalg.solve(A + 1e-9 * np.eye(2), b[..., None])[..., 0]
        # an active set: a coordinate held at its bound (the step pushing it out), the other's 1-D step alone
        t_new, s_new = theta + step[:, 0], s + step[:, 1]
        t_out = ((t_new < 0) & (theta <= 0)) | ((t_new > lim) & (theta >= lim))
        s_out = ((s_new < 0) & (s <= 0)) | ((s_new > max_glide) & (s >= max_glide))
        only_s = b[:, 1] / np.maximum(A[:, 1, 1], 1e-12)
        only_t = b[:, 0] / np.maximum(A[:, 0, 0], 1e-12)
        t_new = np.where(t_out & ~s_out, theta, np.where(s_out & ~t_out, theta + only_t, t_new))
        s_new = np.where(t_out & ~s_out, s + only_s, np.where(s_out & ~t_out, s, s_new))
        theta = np.clip(np.where(t_out & s_out, theta, t_new), 0.0, lim)
        s = np.clip(np.where(t_out & s_out, s, s_new), 0.0, max_glide)
    c, sn = np.cos(theta)[:, None], np.sin(theta)[:, None]
    RP = np.stack([c * P[:, 0] - sn * P[:, 1], sn * P[:, 0] + c * P[:, 1]], axis=-1)
    out_of_plane = ((q - p) @ a)  # the axial part no rotation about a explains
    rms = np.sqrt(((RP + s[:, None, None] * g - Q) ** 2).sum(-1).mean(-1) + (out_of_plane ** 2).mean(-1))
    return theta, s, rms


def jaw_motion(theta, s, pivot, axis, glide):
    """The jaw's transforms: rotations (F, 3, 3) and translations (F, 3) with p' = R p + t (head frame), and its
    orientation quaternions (F, 4) as x, y, z, w and glide vectors (F, 3) (the Jaw Xform's ``orient:jaw`` and
    ``translate:slide``)."""
    from scipy.spatial.transform import Rotation

    a, e1, _ = _sagittal(axis, glide)
    rot = Rotation.from_rotvec(np.asarray(theta, np.float64)[:, None] * a)
    R = rot.as_matrix()
    slide = np.asarray(s, np.float64)[:, None] * e1
    t = np.asarray(pivot, np.float64) + slide - R @ np.asarray(pivot, np.float64)
    return R, t, rot.as_quat(), slide


class CavityWall:
    """The oral cavity's wall under the capture.

    Parameters
    ----------
    rest : (C, 3) the wall at rest (head frame), its first R points the rim; faces : (T, 3)
    rim_count : R; jaw_share : (C,) j, the share of the jaw's rigid motion each vertex takes
    upper, lower : (N, 3) points of what the wall holds, rigid with the head (the upper teeth and gums) and with
        the jaw (the lower teeth, gums and tongue); scale : the mouth's scale

    At each frame, with the jaw's transform J (p -> R p + t),

        p(t) = p + w (J p - p) + h,

    w the jaw's share as a field (the layer's share j on the held rows, harmonic between: L w = 0), h the harmonic
    field (L h = 0 on the free rows; L the intrinsic Delaunay cotangent Laplacian of the rest wall) equal on the rim
    to what the skin's rim does beyond w (J p - p) (so the rim is the skin's rim exactly) and zero on the held rows
    far from it. Held: the rim, and beyond :data:`WALL_DEPTH_MM` of it the floor (j = 1, riding the jaw rigidly)
    and the palate (j = 0); the cheeks' meridians between (0 < j < 1) and everything nearer the rim are free. A
    jaw's rigid motion is carried rigidly where w = 1 (it is not harmonic on a curved wall, so it is not left to
    h). Then the wall's vertices past the rim nearer than their room (:data:`WALL_ROOM_MM`, or the rest's own
    distance where that is less) to the convex hull of the upper or the lower contents (its planes' largest signed
    distance) are pushed out along the wall's outward normal until they have it, and held while h is solved again
    over the others (three rounds, not checked after the last): the wall stays smooth and keeps its room from the
    teeth and tongue in the takes measured (benchmarks/RESULTS.md)."""

    def __init__(self, rest, faces, rim_count: int, jaw_share, upper, lower, scale: float = 1.0):
        import igl
        from scipy.spatial import ConvexHull, cKDTree

        self.rest = np.asarray(rest, np.float64)
        self.faces = np.asarray(faces, np.int64)
        self.n = int(rim_count)
        self.j = np.asarray(jaw_share, np.float64)
        # the intrinsic Delaunay cotangent Laplacian: the wall's first rings have angles up to 172 degrees, whose
        # plain cotangent weights go negative (and let the field overshoot beside the rim)
        self.L = (-igl.intrinsic_delaunay_cotmatrix(self.rest, self.faces)[0]).tocsr()
        if not np.isfinite(self.L.data).all():
            from usdface.errors import UsdFaceError

            raise UsdFaceError("the mouth layer's cavity has degenerate triangles (its Laplacian is not finite)")
        d = cKDTree(self.rest[:self.n]).query(self.rest)[0]
        # held: the rim, and far from it the palate (share 0) and the floor (share 1); the cheeks' meridians
        # between them, where the share turns from 0 to 1, are solved too (a share blended by meridian folds the
        # cheeks' wall when the jaw opens wide)
        self.fixed = (d > WALL_DEPTH_MM * scale) & ((self.j <= 0.0) | (self.j >= 1.0))
        self.fixed[:self.n] = True
        self._factors = self._factor(self.fixed)
        # the jaw's share as a field: the layer's on the held rows, harmonic between (a share blended by meridian
        # folds the cheeks when the jaw opens wide)
        self.w = self._harmonic(self.j[:, None], self.fixed, self._factors)[:, 0]
        self.hulls = [ConvexHull(np.asarray(p, np.float64)).equations if len(p) >= 4 else np.zeros((0, 4))
                      for p in (upper, lower)]
        # the room each vertex keeps from each hull: WALL_ROOM_MM, or less where the rest has less (so that the rest
        # is never pushed)
        self.rest_depth = [(self.rest @ E[:, :3].T + E[:, 3]).max(axis=1) if len(E) else np.full(len(self.rest), np.inf)
                           for E in self.hulls]
        self.room = [np.minimum(WALL_ROOM_MM * scale, d) for d in self.rest_depth]
        self.pushed = 0

    def _factor(self, fixed):
        from scipy.sparse.linalg import splu

        free, held = np.flatnonzero(~fixed), np.flatnonzero(fixed)
        return splu(self.L[free][:, free].tocsc()), self.L[free][:, held].tocsr()

    def _harmonic(self, u, fixed, factors=None):
        """u (C, ...) with its ``fixed`` rows kept and the others solved (L u = 0 there), every column at once."""
        lu, lib = factors or self._factor(fixed)
        free, held = np.flatnonzero(~fixed), np.flatnonzero(fixed)
        u = np.array(u, np.float64)
        flat = u.reshape(len(u), -1)
        flat[free] = lu.solve(-(lib @ flat[held]))
        return u

    def _room(self, p, R, t):
        """The push (C, 3) that gives each wall point its room from the hulls, and which points need one: along the
        wall's own outward normal (the faces face into the cavity), as far as the first of the offset hull's planes
        it must cross (neighbours move alike, where the nearest planes' normals would scatter them). Only points
        that may lack room are measured: a hull's signed distance changes by no more than a point moves against
        it (its planes' normals are unit), so a point whose rest distance less that motion exceeds its room has it."""
        from usdface.geometry.query import vertex_normals

        push, hit = np.zeros_like(p), np.zeros(len(p), bool)
        normals = None
        for E, room, rest_depth, with_jaw in zip(self.hulls, self.room, self.rest_depth, (False, True)):
            if not len(E):
                continue
            q = (p - t) @ R if with_jaw else p             # the lower parts' rest frame: R^T (p - t)
            maybe = np.flatnonzero(rest_depth - np.linalg.norm(q - self.rest, axis=1) < room)
            maybe = maybe[maybe >= self.n]                 # the rim is the skin's
            if not len(maybe):
                continue
            dist = q[maybe] @ E[:, :3].T + E[:, 3]         # (M, K): outside a face's plane > 0
            need = dist.max(axis=1) < room[maybe] - 1e-9
            if not need.any():
                continue
            if normals is None:
                normals = -vertex_normals(p, self.faces)
            idx = maybe[need]
            d = normals[idx] @ R if with_jaw else normals[idx]
            nd = d @ E[:, :3].T                            # (N, K): how fast each plane is approached
            gap = room[idx][:, None] - dist[need]
            step = np.where(nd > 1e-6, gap / np.maximum(nd, 1e-6), np.inf).min(axis=1)
            step = np.where(np.isfinite(step), np.maximum(step, 0.0), 0.0)
            push[idx] += step[:, None] * normals[idx]
            hit[idx] = True
        return push, hit

    def at(self, rim_frames, R, t):
        """The wall (f, C, 3) for the rim's points ``rim_frames`` (f, R, 3) (the skin's mouth boundary) and the
        jaw's transforms R (f, 3, 3), t (f, 3)."""
        rim_frames = np.asarray(rim_frames, np.float64)
        R, t = np.asarray(R, np.float64), np.asarray(t, np.float64)
        f = len(rim_frames)
        # the jaw's share of its rigid motion, then the harmonic field of what the rim does beyond it (a rigid
        # motion is not harmonic on a curved wall: the field carries only the lips' own motion), for every frame
        # at once: one solve with 3 f right-hand sides
        prior = self.w[None, :, None] * (np.einsum("fij,cj->fci", R, self.rest) + t[:, None] - self.rest)
        H = np.zeros((len(self.rest), f, 3))
        H[:self.n] = (rim_frames - self.rest[:self.n] - prior[:, :self.n]).transpose(1, 0, 2)
        H = self._harmonic(H, self.fixed, self._factors).transpose(1, 0, 2)
        out = self.rest + prior + H
        for k in range(f):  # the room from the parts, frame by frame where the wall comes near them
            h, held_k = H[k], self.fixed.copy()
            for _ in range(3):
                push, hit = self._room(self.rest + prior[k] + h, R[k], t[k])
                if not hit.any():
                    break
                self.pushed += int(hit.sum())
                h = h + push
                held_k |= hit
                h = self._harmonic(h, held_k)
            out[k] = self.rest + prior[k] + h
        out[:, :self.n] = rim_frames
        return out
