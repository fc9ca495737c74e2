"""Markers drive the rest face (Marschner et al. 2000, section 4.1), as steps on arrays.

The motion stage reads a take and a rest face and calls these in order; each step is a pure function
(or a small object holding one fixed matrix), so that other writers (a UsdSkel layer: blend shapes from
the columns of W, their weights from q_t) use the same numbers:

1. :func:`rest_markers`: the markers at the rest frame, a marker missing there carried in from the
   nearest frame that shows it (Kabsch on the stabilisers both frames share);
2. :func:`register_rest`: the similarity S(m) = s R m + t from the mapped features, and each driving
   marker projected onto the rest surface: its sample point p_j, its triangle and barycentrics;
3. :func:`head_motion`: the rigid head motion T_t of every frame from the stabilising markers;
4. :func:`build_rig`: the fixed matrices, W (V, S) of the raised-cosine weights (side rule and taper
   included), A (S, S) and its clamped inverse, for the skin and, through the same controls, its proxy;
5. per frame: :func:`sample_displacements` p_t (the markers stabilised, in the face's frame),
   ``Rig.controls`` q_t = A^-1 p_t and ``Rig.displace`` W q_t; :func:`marker_distances` measures how far
   the deformed surface passes from each observed marker;
6. :func:`head_in_face_frame`: the head motion conjugated into the face's frame, for the head layer.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from usdface.errors import UsdFaceError
from usdface.motion import deform, register

#: Frames read at once while the take is scanned.
CHUNK = 64
#: Mapped features the similarity to the face needs at least (issue 11).
MIN_MAPPED = 6


def take_frame(take, index: int) -> np.ndarray:
    """One frame's marker positions (M, 3) float64 from a streamed take (``MarkerTake``)."""
    for start, pos in take.chunks(CHUNK):
        if start <= index < start + len(pos):
            return np.asarray(pos[index - start], np.float64)
    raise IndexError(index)


def fill_rest(take, rest_frame: int, rest, gone, stab):
    """Rest positions of markers missing in the rest frame: each from the nearest frame where it and at least
    3 stabilising markers also present in the rest frame are seen, moved by the rigid transform (Kabsch)
    from that frame's stabilisers to the rest frame's.

    Parameters
    ----------
    take : MarkerTake; rest_frame : its frame index
    rest : (M, 3) the rest frame's positions (NaN where missing)
    gone : marker indices missing in the rest frame; stab : the stabilising markers' indices

    Returns
    -------
    (positions (M, 3) float64, {marker: frame used}); a marker no frame can supply is absent from the dict.
    """
    out = np.array(rest, np.float64)
    rest_stab = [j for j in stab if np.isfinite(out[j]).all() and j not in gone]
    best = {i: (np.inf, None, None) for i in gone}  # marker -> (distance in frames, frame, its position there)
    if len(rest_stab) < 3:
        return out, {}
    for start, pos in take.chunks(CHUNK):  # one pass over the take
        frames = start + np.arange(len(pos))
        stab_ok = np.isfinite(pos[:, rest_stab]).all(axis=2).sum(axis=1) >= 3
        for i in gone:  # a loop over the few missing markers, each vectorised over the chunk's frames
            ok = np.flatnonzero(stab_ok & np.isfinite(pos[:, i]).all(axis=1))
            if not len(ok):
                continue
            k = ok[np.argmin(np.abs(frames[ok] - rest_frame))]
            if abs(frames[k] - rest_frame) < best[i][0]:
                best[i] = (abs(frames[k] - rest_frame), int(frames[k]), (pos[k, i].astype(np.float64),
                                                                         pos[k, rest_stab].astype(np.float64)))
    filled = {}
    for i, (_, k, found) in best.items():
        if k is None:
            continue
        x, there = found
        head, _ = register.stabilise(there[None], out[rest_stab])  # rest -> frame k
        inv = np.linalg.inv(head[0])
        out[i] = inv[:3, :3] @ x + inv[:3, 3]
        filled[i] = k
    return out, filled


def rest_markers(take, rest_frame: int, used, stab, source, notes: list):
    """The markers' rest positions (M, 3) float64 mm: the rest frame's, each marker of ``used`` or ``stab``
    missing there taken from the nearest frame showing it (:func:`fill_rest`, with a note); raises
    UsdFaceError naming the first marker no frame can supply."""
    rest = take_frame(take, rest_frame)
    gone = [i for i in [*used, *stab] if not np.isfinite(rest[i]).all()]
    if not gone:
        return rest
    rest, filled = fill_rest(take, rest_frame, rest, gone, stab)
    lost = [i for i in gone if i not in filled]
    if lost:
        raise UsdFaceError(f"marker {take.names[lost[0]]!r} is missing in the rest frame {rest_frame} and no "
                           f"frame shows it with 3 stabilising markers in common ({len(lost)} such markers): "
                           f"choose another --rest-frame", source)
    notes.append(f"{len(filled)} marker(s) missing in the rest frame {rest_frame} taken from the nearest frame "
                 f"showing them: " + ", ".join(f"{take.names[i]} (frame {k})" for i, k in list(filled.items())[:6]))
    return rest


def mapped_features(map_features: dict, face_features: dict, index: dict, source) -> list[tuple[int, int]]:
    """(marker index, face vertex) of every feature the map names (``map_features`` feature -> marker name,
    ``face_features`` feature -> vertex, ``index`` marker name -> index); raises UsdFaceError (naming the map
    ``source``) on a feature the face lacks or fewer than :data:`MIN_MAPPED` pairs."""
    unknown = sorted(set(map_features) - set(face_features))
    if unknown:  # a typo, or a map for another face: the marker would be aligned to nothing
        names = ", ".join(n[:30] for n in unknown[:4])
        known = ", ".join(sorted(face_features)[:8])
        raise UsdFaceError(f"the map names the feature{'s' if len(unknown) > 1 else ''} {names}, which the face "
                           f"does not have (its features: {known} ...)", source)
    mapped = [(index[m], face_features[f]) for f, m in map_features.items() if f in face_features]
    if len(mapped) < MIN_MAPPED:
        lacking = sorted(set(map_features) - set(face_features))
        raise UsdFaceError(f"{len(mapped)} of the map's features are on the rest face (at least {MIN_MAPPED} are "
                           f"needed; the face lacks {', '.join(lacking[:4])})", source)
    return mapped


@dataclass
class Registration:
    """The take registered to the rest face: what every frame's displacements are measured from.

    ``used`` (K,) the driving markers' indices in the take; ``rest`` (K, 3) their rest positions (capture
    frame, mm); ``scale``, ``rotation`` (3, 3), ``translation`` (3,): the similarity S(m) = s R m + t from
    the capture frame to the face's; ``samples`` (K, 3) their sample points p_j on the rest surface,
    ``distance`` (K,) how far each marker lay from it, ``corners`` (K, 3) the vertices of p_j's triangle and
    ``bary`` (K, 3) its barycentrics (which carry p_j to every deformed frame); ``feature_rms`` the RMS (mm)
    of the similarity at the mapped features.
    """

    used: np.ndarray
    rest: np.ndarray
    scale: float
    rotation: np.ndarray
    translation: np.ndarray
    samples: np.ndarray
    distance: np.ndarray
    corners: np.ndarray
    bary: np.ndarray
    feature_rms: float


#: What a marker too far from the face means, by the surface it was registered on (register_rest's ``limit``).
TOO_FAR = {
    "max-distance": "a wrong map or units, or a capture of another person than the face's: leave out --retarget "
                    "none to carry it from the performer's face (estimated from the markers, or given with "
                    "--source-face), or raise --max-distance to project the markers onto this face as captured",
    "max-offset": "too far for a face estimated from the markers: a wrong map or units, or give the performer's "
                  "own face with --source-face (or raise --max-offset)",
    "source": "a wrong map or units, or the source face is not the performer's (or raise --max-distance)",
    "estimated": "the face estimated from the markers does not reach it: a wrong map or units (or raise "
                 "--max-distance)",
}


def register_rest(rest, used, mapped, points, faces, *, max_distance: float, names, rest_frame: int,
                  source, limit: str = "max-distance") -> Registration:
    """Step 2: the similarity markers -> face from the ``mapped`` (marker, vertex) pairs
    (:func:`usdface.motion.register.align_to_face`), then each marker of ``used`` onto the rest surface
    (``points`` (V, 3), ``faces`` (T, 3)): its sample point. Raises UsdFaceError when the mapped markers
    span no plane or a marker lies more than ``max_distance`` mm off the face (``limit``: which option set
    it and what to do, a key of :data:`TOO_FAR`)."""
    m_idx = np.array([i for i, _ in mapped])
    spread = np.linalg.svd(rest[m_idx] - rest[m_idx].mean(axis=0), compute_uv=False)
    if not (spread[0] > 1e-3 and spread[1] > 1e-3 * spread[0]):  # the similarity needs a plane of markers
        shape = "at one point" if spread[0] <= 1e-3 else "on one line"
        raise UsdFaceError(f"the {len(mapped)} mapped markers are {shape} at the rest frame {rest_frame}: the face "
                           f"cannot be aligned to them (a broken take, or --rest-frame a frame before the capture "
                           f"started)", source)
    at = points[[v for _, v in mapped]]
    s, R, t = register.align_to_face(rest, (m_idx, at))
    aligned = s * rest[used] @ R.T + t
    feature_rms = float(np.sqrt(np.mean(np.sum((s * rest[m_idx] @ R.T + t - at) ** 2, axis=1))))
    samples, dist, tri, bary = register.project_to_surface(aligned, points, faces)
    far = np.flatnonzero(dist > max_distance)
    if len(far):
        worst = far[np.argmax(dist[far])]
        option = "max-offset" if limit == "max-offset" else "max-distance"
        face = {"source": "the source face", "estimated": "the estimated face"}.get(limit, "the face")
        raise UsdFaceError(f"marker {names[used[worst]]!r} is {dist[worst]:.1f} mm off {face} at the rest frame "
                           f"(more than --{option} {max_distance:g} mm; {len(far)} such): {TOO_FAR[limit]}", source)
    used = np.asarray(used)
    return Registration(used=used, rest=rest[used], scale=s, rotation=R, translation=t, samples=samples,
                        distance=dist, corners=faces[tri], bary=bary, feature_rms=feature_rms)


def estimate_source(reg: Registration, mapped, points, faces, lam: float = 1.0):
    """The performer's rest face estimated from the rest frame's markers (issue 23): this face's skin (``points``
    (V, 3), ``faces`` (T, 3)) fitted to the markers aligned by ``reg``'s similarity
    (:func:`usdface.geometry.fitting.fit_mesh`: the fit's functional on the skin's own vertices), the mapped
    features' vertices anchored to their markers (``mapped`` (marker, vertex) pairs), every other driving marker
    pulling its closest point, the smoothness keeping this face's shape where no marker says otherwise. A face
    of the performer's proportions where the markers measure them, with this face's topology, so that a place
    on it is a place on this face: :class:`usdface.geometry.fitting.MeshFit`."""
    from usdface.geometry.fitting import fit_mesh

    aligned = reg.scale * reg.rest @ reg.rotation.T + reg.translation  # (K, 3): the driving markers
    row = {int(m): k for k, m in enumerate(reg.used)}
    anchors = [(int(v), reg.scale * reg.rotation @ reg.rest[row[int(m)]] + reg.translation)
               for m, v in mapped if int(m) in row]
    anchored = {int(m) for m, _ in mapped}
    free = [k for k, m in enumerate(reg.used) if int(m) not in anchored]
    return fit_mesh(points, faces, aligned[free], anchors, lam=lam)


@dataclass
class Transfer:
    """The displacements carried from the performer's face to this one (:mod:`usdface.motion.retarget`):
    ``maps`` (K, 3, 3) the local linear maps J_j at the driving markers' sample points (d_t = J_j d_s),
    ``registration`` the markers' sample points on this face (the corresponding places of their sample points
    on the performer's face)."""

    maps: np.ndarray
    registration: Registration

    def carry(self, disp) -> np.ndarray:
        """d_t (F, K, 3) for the performer's displacements ``disp`` (F, K, 3) (NaN gaps stay NaN)."""
        from usdface.motion.retarget import apply_maps

        return apply_maps(self.maps, disp)


def transfer(reg_s: Registration, source_points, source_faces, to_target, points, faces, radius: float,
             names, source, local: bool = True) -> Transfer:
    """The markers registered on the performer's face (``reg_s`` on ``source_points`` (V_s, 3),
    ``source_faces``) carried onto this face (``points`` (V, 3), ``faces``): each sample point's barycentrics
    on the corresponding vertices (``to_target`` (V_s,), :func:`usdface.motion.retarget.correspondence`; a
    sample on a triangle without them, the eyes stage's orbit skin, carried by the similarity between the
    faces), projected onto this face's surface (a sub-millimetre step where the stitch re-triangulated); and
    the local maps of radius ``radius`` mm (:func:`usdface.motion.retarget.local_maps`) over the vertices both
    faces share (``local``), else one similarity s R between the faces over those vertices. Raises
    UsdFaceError when a marker carried by the similarity lands more than 5 mm off this face."""
    from dataclasses import replace

    from usdface.geometry.query import vertex_normals
    from usdface.motion import register
    from usdface.motion.retarget import local_maps

    to_target = np.asarray(to_target, np.int64)
    shared = np.flatnonzero(to_target >= 0)
    Xs, Xt = np.asarray(source_points, np.float64)[shared], np.asarray(points, np.float64)[to_target[shared]]
    if len(shared) < 3:
        raise UsdFaceError("the performer's face and this face share no fitted topology", source)
    s, R, t = register.align_to_face(Xs, (np.arange(len(Xs)), Xt))  # one similarity between the faces
    corners = to_target[reg_s.corners]  # (K, 3)
    whole = (corners >= 0).all(axis=1)
    at = np.einsum("kc,kcj->kj", reg_s.bary, np.asarray(points, np.float64)[np.maximum(corners, 0)])
    # a sample on a triangle this face lacks (the eyes stage's own orbit skin, whose vertices have no index in
    # the fitted topology): its point carried by the similarity, then onto this face
    at[~whole] = s * reg_s.samples[~whole] @ R.T + t
    samples, dist, tri, b = register.project_to_surface(at, points, faces)
    far = np.flatnonzero(~whole & (dist > 5.0))
    if len(far):
        worst = far[np.argmax(dist[far])]
        raise UsdFaceError(f"marker {names[reg_s.used[worst]]!r} lies on the performer's face where this face has "
                           f"no corresponding vertex, {dist[worst]:.1f} mm from it ({len(far)} such): the two faces "
                           f"do not share the fitted topology there", source)
    if local:
        n_s = vertex_normals(source_points, np.asarray(source_faces, np.int64))[shared]
        n_t = vertex_normals(points, np.asarray(faces, np.int64))[to_target[shared]]
        maps = local_maps(Xs, n_s, Xt, n_t, reg_s.samples, radius, fallback=s * R)
    else:
        maps = np.broadcast_to(s * R, (len(reg_s.samples), 3, 3)).copy()
    reg_t = replace(reg_s, samples=samples, corners=np.asarray(faces, np.int64)[tri], bary=b)
    return Transfer(maps=maps, registration=reg_t)


def lip_sides(reg: Registration, at_rest, map_features: dict, index: dict, tau: float = 1.5):
    """Which lip each driving marker is on, from the take's own mouth (not from where it lands on the face):
    ``(codes (K,) int8, strengths (K,))`` as :func:`usdface.motion.deform.side_tags` gives them (+-MOUTH above /
    below, 0 neither), or None when the map does not name both cheilia and both labiale points.

    The performer's mouth line runs through the cheilion_r, the midpoint of the labiale superius and
    inferius markers and the cheilion_l, in the face's frame (the similarity of ``reg``); a marker within the
    mouth region (:func:`usdface.motion.deform.curve_side`) is above or below it when more than ``tau`` mm
    off it (the corner markers sit on it: neither). On another person's face the nearest vertex can be on the
    other lip (a lower-lip marker of a fuller mouth lands on the target's upper lip), and its tag would drive
    the wrong lip: the upper lip then takes the lower lip's rise and the lips cross (measured on the hard take:
    all 7 lip pairs, by up to 4.4 mm, in a smile)."""
    from usdface.motion import deform

    need = ("cheilion_l", "cheilion_r", "labiale_superius", "labiale_inferius")
    if not all(f in map_features and map_features[f] in index for f in need):
        return None
    aligned = lambda i: reg.scale * np.asarray(at_rest[i], np.float64) @ reg.rotation.T + reg.translation  # noqa
    cl, cr, ls, li = (aligned(index[map_features[f]]) for f in need)
    if not all(np.isfinite(p).all() for p in (cl, cr, ls, li)) or np.linalg.norm(cl - cr) < 1e-6:
        return None  # a lip feature's marker not seen at rest (ignored by the map): the face's tags stand
    line = np.array([cl, cr, 0.5 * (ls + li)])
    up = np.array([0.0, 1.0, 0.0])
    pts = aligned(reg.used)
    side = deform.curve_side(pts, cl, cr, line, up, 2.0, 1.1, tau=tau)
    strength = np.where(side != 0, deform.region_strength(pts, cl, cr, up, 2.0, 1.1), 0.0)
    return (deform.MOUTH * side).astype(np.int8), strength


def onto_own_lip(reg: Registration, sides, points, faces, vertex_codes, max_distance: float, names,
                 source) -> Registration:
    """``reg`` with each lip marker of ``sides`` (:func:`lip_sides`) that landed on the other lip's vertices
    (``vertex_codes`` (V,), :func:`usdface.motion.deform.side_tags`' codes) projected again onto the surface
    without that lip (its triangles with a corner coded the other way left out), so that its sample point, its
    triangle and its side agree; the distance limit applies again."""
    from usdface.motion import register

    if sides is None:
        return reg
    codes = np.asarray(vertex_codes)
    faces = np.asarray(faces, np.int64)
    landed = codes[reg.corners]  # (K, 3)
    wrong = np.flatnonzero((sides[0] != 0) & (landed == -sides[0][:, None]).any(axis=1))
    if not len(wrong):
        return reg
    samples, dist = reg.samples.copy(), reg.distance.copy()
    corners, bary = reg.corners.copy(), reg.bary.copy()
    aligned = reg.scale * reg.rest @ reg.rotation.T + reg.translation
    for code in np.unique(sides[0][wrong]):  # at most the two lips
        sel = wrong[sides[0][wrong] == code]
        allowed = np.flatnonzero(~(codes[faces] == -code).any(axis=1))
        p, d, tri, b = register.project_to_surface(aligned[sel], points, faces[allowed])
        samples[sel], dist[sel], corners[sel], bary[sel] = p, d, faces[allowed][tri], b
    far = np.flatnonzero(dist > max_distance)
    if len(far):
        worst = far[np.argmax(dist[far])]
        raise UsdFaceError(f"marker {names[reg.used[worst]]!r} is {dist[worst]:.1f} mm off its lip at the rest frame "
                           f"(more than --max-distance {max_distance:g} mm)", source)
    from dataclasses import replace

    return replace(reg, samples=samples, distance=dist, corners=corners, bary=bary)


def head_motion(take, kept, stab, rest_stab, times, source):
    """Step 3: the rigid head motion of the ``kept`` frames (sorted frame indices), before anything is
    written: ``(T (F, 4, 4) rest -> frame, rms (F,) mm, markers kept (F,))``
    (:func:`usdface.motion.register.stabilise` on the ``stab`` markers against ``rest_stab`` (K, 3)). A
    frame without 3 stabilisers, or with them collapsed, raises UsdFaceError naming the take's own frame
    number (``times`` (N,), the take's time codes)."""
    stab_pos = np.concatenate([pos[:, stab] for _, pos in take.chunks(512)])[kept]
    try:
        return register.stabilise(stab_pos, rest_stab, return_used=True, source=source)
    except UsdFaceError as e:  # name the take's own frame number, not the index among the kept frames
        if hasattr(e, "shape"):  # markers collapsed to a point or a line
            raise UsdFaceError(f"frame {int(times[kept[e.frame]])}'s stabilising markers are {e.shape} ({e.count} "
                               f"such frames): the head's rotation there is unknown", source) from None
        few = np.flatnonzero(np.isfinite(stab_pos).all(axis=2).sum(axis=1) < 3)
        raise UsdFaceError(f"frame {int(times[kept[few[0]]]) if len(few) else '?'} has fewer than 3 of the "
                           f"{len(stab)} stabilising markers ({len(few)} such frames)", source) from e


@dataclass
class Rig:
    """The fixed matrices of one mesh's deformation D_t = W A^-1 p_t (section 4.1).

    ``W`` (V, S) csr float32, the raised-cosine weights of every vertex for every control (side rule and
    taper applied); ``A`` (S, S), the same weights at the sample points (p = A q); ``Ainv`` (S, S), its
    clamped inverse; ``deformer`` the batched kernel over them (:class:`usdface.motion.deform.Deformer`:
    ``controls(P)`` gives q_t, ``displace(P)`` W q_t, gaps re-solved per pattern).
    """

    W: object
    A: np.ndarray
    Ainv: np.ndarray
    deformer: deform.Deformer = field(repr=False)

    def displace(self, disp) -> np.ndarray:
        """(F, V, 3) float32 vertex displacements W A^-1 p_t for the samples' displacements ``disp`` (F, S, 3)
        (NaN in gaps)."""
        return self.deformer.displace(np.asarray(disp, np.float32))

    def controls(self, disp) -> np.ndarray:
        """q_t (S, F * 3) float32 (columns frame-major, xyz) for ``disp`` (F, S, 3)."""
        return self.deformer.controls(disp)


def build_rig(points, faces, features, lip_pairs, taper, samples, radius: float, clamp: float,
              proxy=None, reach: float = 0.0, lips=None, side_v=None) -> tuple[Rig, Rig | None]:
    """Step 4: the skin's rig and, for a ``proxy`` (``points`` (P, 3) and ``nearest`` (P,): each proxy vertex's
    nearest skin vertex), the proxy's: the same controls q_t = A^-1 p_t; the paper's weights (``reach`` 0)
    evaluated at its own rest points, side tags and taper taken from the nearest skin vertex, or with the
    extension the nearest skin vertex's row (so a vertex both meshes share moves alike in both).

    ``points`` (V, 3), ``faces`` (T, 3) the stitched rest skin; ``features`` name -> vertex, ``lip_pairs`` as
    :func:`usdface.motion.deform.side_tags` takes them; ``taper`` (V,) the eyes stage's taper; ``samples``
    (S, 3) the sample points; ``radius`` r (mm); ``clamp`` M, the largest singular value of A^-1; ``reach``
    (mm): 0 for the paper's weights, else the weights extended to the vertices beyond the controls' reach,
    fading to the rigid head motion ``reach`` mm from every sample (:func:`usdface.motion.deform.rig_weights`);
    ``lips`` the markers' own lip sides (:func:`lip_sides`), which replace their nearest vertex's mouth code
    (an eye's code stays); ``side_v`` the vertices' tags if already computed.
    """
    from scipy.spatial import cKDTree

    if side_v is None:
        side_v = deform.side_tags(points, features, lip_pairs, faces=faces, strength=True)
    nearest = cKDTree(points).query(samples)[1]
    side_s = (side_v[0][nearest], side_v[1][nearest])
    if lips is not None:
        mouth = np.abs(side_s[0]) <= deform.MOUTH  # not an eye's code
        side_s = (np.where(mouth, lips[0], side_s[0]).astype(np.int8), np.where(mouth, lips[1], side_s[1]))
    W = deform.rig_weights(points, faces, samples, radius, side_v, side_s, taper, reach)
    A = deform.sample_matrix(samples, radius, side_s)
    Ainv = deform.clamped_inverse(A, clamp)
    rig = Rig(W, A, Ainv, deform.Deformer(W, Ainv, A=A, M=clamp))
    if proxy is None:
        return rig, None
    nn = proxy["nearest"]
    if reach:
        # the extension depends on the mesh it runs over: the proxy takes the skin's rows at its nearest skin
        # vertices (exact where the stitch kept the face's vertex, which is the same point; the vertices the
        # stitch cut, inside the eye openings, follow their nearest skin vertex)
        W_p = W[nn]
        W_p.sort_indices()
    else:
        W_p = deform.rig_weights(proxy["points"], proxy["faces"], samples, radius, (side_v[0][nn], side_v[1][nn]),
                                 side_s, taper[nn], reach)
    return rig, Rig(W_p, A, Ainv, deform.Deformer(W_p, Ainv, A=A, M=clamp))


def sample_displacements(pos, inv_heads, reg: Registration) -> np.ndarray:
    """p_t (F, S, 3) float64: the driving markers' displacements from rest in the face's frame, each frame's
    markers ``pos`` (F, K, 3) (capture frame, NaN in gaps) stabilised by ``inv_heads`` (F, 4, 4) = T_t^-1 and
    carried by the similarity's linear part, s R (m_t - m_rest)."""
    local = np.einsum("fij,fmj->fmi", inv_heads[:, :3, :3], pos) + inv_heads[:, None, :3, 3]
    return reg.scale * (local - reg.rest) @ reg.rotation.T


def fill_gaps(disp, A, clamp: float) -> tuple[np.ndarray, int]:
    """The sample displacements ``disp`` (F, S, 3) with their gaps (NaN) filled, and the number of gaps (runs
    of missing frames of one marker) filled.

    A missing marker's displacement is what the present markers' surface gives at its sample point (the
    spatial fill of :meth:`usdface.motion.deform.Deformer.gap_inverse`: the present controls solved by the
    clamped SVD, their weights at the missing sample, renormalised) plus the marker's own offset from that
    prediction, interpolated linearly in time from the last frame before the gap to the first after it (held
    where the gap reaches the take's start or end). The spatial fill alone jumps where a marker drops out
    while it moves differently from its neighbours (a forehead marker under raised brows: 13.7 mm in one
    frame on the hard take); the offset carries its own motion across the gap, as a mocap system's pattern
    fill does, and joins both ends without a step. Every frame stays p_t -> q_t = A^-1 p_t, so the skin is
    still rest + W q_t."""
    from usdface.motion.deform import _renormalise, clamped_inverse

    P = np.array(disp, np.float64)
    F, S, _ = P.shape
    missing = ~np.isfinite(P).all(axis=2)  # (F, S)
    if not missing.any():
        return P, 0
    alpha = np.asarray(A, np.float64) / np.diag(A)[:, None]  # alpha_kj: A_kj = alpha_kj / beta_k, alpha_kk = 1
    cache: dict = {}

    def row(present: np.ndarray, m: int) -> np.ndarray:
        """(S,): sample m's displacement from the samples ``present`` (S,) bool (m itself left out)."""
        present = present.copy()
        present[m] = False
        key = (np.packbits(present).tobytes(), int(m))
        out = cache.get(key)
        if out is None:
            J = np.flatnonzero(present)
            out = np.zeros(S)
            if len(J):
                out[J] = _renormalise(alpha[[m]][:, J]) @ clamped_inverse(_renormalise(alpha[np.ix_(J, J)]), clamp)
            cache[key] = out
        return out

    def predict(frames: np.ndarray, m: int) -> np.ndarray:
        """(len(frames), 3): sample m's displacement at ``frames`` from the samples present at each."""
        patterns, inverse = np.unique(~missing[frames], axis=0, return_inverse=True)
        rows = np.stack([row(p, m) for p in patterns])[inverse.ravel()]  # a loop over the gap patterns
        return np.einsum("fs,fsk->fk", rows, np.nan_to_num(P[frames]))

    runs = 0
    for m in np.flatnonzero(missing.any(axis=0)):  # a loop over the markers with gaps
        gone = missing[:, m].astype(np.int8)
        edges = np.flatnonzero(np.diff(np.r_[0, gone, 0]))
        for s0, e0 in zip(edges[::2], edges[1::2]):  # a loop over this marker's gaps
            runs += 1
            ends = np.array([f for f in (s0 - 1, e0) if 0 <= f < F], np.int64)
            off = P[ends, m] - predict(ends, m) if len(ends) else np.zeros((1, 3))
            frames = np.arange(s0, e0)
            w = ((frames - s0 + 1) / (e0 - s0 + 1))[:, None]
            P[frames, m] = predict(frames, m) + (1.0 - w) * off[0] + w * off[-1]
    return P, runs


def marker_distances(frames, disp, reg: Registration) -> np.ndarray:
    """(F, S): how far each deformed frame's surface (``frames`` (F, V, 3)) passes from each observed marker,
    at the marker's sample point carried by its triangle's barycentrics; NaN where the marker is in a gap."""
    at = np.einsum("sk,fskj->fsj", reg.bary, frames[:, reg.corners])
    return np.linalg.norm(at - (reg.samples[None] + disp), axis=2)


@dataclass
class Residuals:
    """Running figures of :func:`marker_distances` over a take (its memory stays bounded): sum of squares,
    count and largest of the observed distances, and the gaps."""

    squares: float = 0.0
    count: int = 0
    largest: float = 0.0
    gaps: int = 0

    def add(self, r) -> None:
        ok = np.isfinite(r)
        self.squares += float((r[ok] ** 2).sum())
        self.count += int(ok.sum())
        self.largest = max(self.largest, float(r[ok].max(initial=0.0)))
        self.gaps += int((~ok).sum())

    @property
    def rms(self) -> float:
        return float(np.sqrt(self.squares / max(self.count, 1)))


def head_in_face_frame(heads, s: float, R, t) -> np.ndarray:
    """(F, 4, 4): the marker-space rigid motion T_f (rest frame -> frame f) conjugated by the similarity
    S(m) = s R m + t, S T_f S^-1 (rotation R R_f R^T, translation s R t_f + t - R R_f R^T t), so that the face
    is at the identity in the rest frame."""
    H = np.array(heads, np.float64)
    out = np.tile(np.eye(4), (len(H), 1, 1))
    out[:, :3, :3] = R @ H[:, :3, :3] @ R.T
    out[:, :3, 3] = s * H[:, :3, 3] @ R.T + t - np.einsum("fij,j->fi", out[:, :3, :3], t)
    return out
