"""Reverse mapping (paper section 5.1): each texel of the skin's UV chart, in each photograph, to a
Lambertian reflectance and the visibility classes that say whether it may be used.

The outer loop is over the texels, in blocks. Each texel carries J jittered samples over its
footprint (:func:`texel_samples`). For one photograph (:func:`photo_reflectance`), every sample:

1. is culled before any ray when it faces away from the camera or falls outside the image
   (its normalised image coordinates outside the image's, so a lens polynomial folding back far
   off-axis cannot bring it in);
2. traces one ray to the camera's centre: the **visibility class** of the texel is full when all
   its samples see the camera, partial when some do, none otherwise (the hat and its strap are in
   the occluder mesh, so texels they cover are not visible);
3. for texels fully visible and inside the image, traces rays to each light's fixed sample points
   (:mod:`usdface.albedo.lighting`). A texel's ``light_rays`` points per light are shared round-robin
   among its valid samples (sample r of n gets points r, r + n, ...), so each light point is tested
   once per texel, from a different place in the footprint: the texel is far smaller than any
   penumbra, so this classifies it as well as every sample to every point would at 1/J the rays.
   A light point below a sample's tangent plane, or a sample behind a one-sided light, counts as
   blocked without a ray. The **lighting class** per light is full when every ray reaches the
   light, none when every ray is blocked, partial otherwise. With an uncertain occluder (the hat,
   registered to a millimetre or two) both err on the safe side: full past the occluders grown,
   none only where they block even shrunk (``shadow_scene``), partial in between;
4. gets its image value (bilinear, in the linearised, flat-fielded photograph) and the irradiance
   of each light (inverse-square law and the light's size, :func:`lighting.vector_irradiance`).
   The lights are hundreds of millimetres away, so over one texel ``E = n . V`` is linear in the
   normal and the vector irradiance V constant to ~(texel / distance)^2 (1e-6): ``mean_j E_j`` is
   computed exactly as ``|mean_j n_j| E(centroid, unit mean normal)``, one evaluation per texel.

A texel is **usable** when it is fully visible, inside the image, fully lit by at least one light
and partially lit by none (the paper's classes); its reflectance is then
``gain * mean_j(value_j) / mean_j(E_j)``, E the sum over its fully lit lights. A sphere light's
ray targets are its silhouette seen from the texel's centroid.

theta_i with several lights: ``cos_i`` is the cosine between the texel's normal and the summed
vector irradiance of its fully lit lights (``V = sum_l integral L w dw``; a point or sphere light
contributes ``I / d^2`` along its direction). For a Lambertian surface ``E = n . V``: the lights
together act exactly as one directional light along V, so the angle to V is the one whose cosine
scales the irradiance and whose tangent scales the relative error a normal error makes
(``dE / E = tan(theta_V) dtheta``). The worst lit light's angle would discard texels that a grazing
but weak second light barely affects; a plain average of the cosines would not weigh the lights.

Rays: origins are offset along the (interpolated) normal by ``offset_mm`` (0.02 mm by default:
about a thousand float32 steps at a face's 200 mm coordinates, so a ray never re-hits the triangle
it starts on, yet a fraction of a texel and far below any feature's thickness, so it cannot leak
through the lids or the nostrils); rays to the camera stop ``stop_mm`` short of its centre, shadow
rays the same short of the light sample (so geometry at a light or at the lens, if any is in the
scene, does not count). Rays per texel and photograph: J to the camera (for front-facing,
in-image samples only); for texels fully visible, in a first pass n/4 per light (n =
``max(light_rays, J)`` rounded up to a multiple of 4), the texels of each 2 x 2 block taking
interleaved quarters of the n points, and in a second pass all n per light only for the texels
within ``SPARSE_RADIUS`` texels of a sparse ray that failed (or of an untraced texel): a shadow's
penumbra spans many texels, so the neighbourhood's sparse rays find every (texel, light) pair that
needs the full test; point lights: one per sample; rays culled by the horizon are not traced.
benchmarks/albedo_rays.py: 1024^2, 15 photographs, 3 lights, J = 4, n = 8: 6.8 rays per chart texel
and photograph, 10.6 per fully visible one.
"""

from __future__ import annotations

import os
from concurrent.futures import ThreadPoolExecutor
from dataclasses import replace
from typing import NamedTuple

import numpy as np

from usdface.albedo import lighting
from usdface.geometry.query import RayCaster, vertex_normals
from usdface.geometry.texels import texel_positions
from usdface.io.capture import Camera
from usdface.io.lights import Light

#: Default texels per block (bounds the working memory to some tens of MB per worker).
BLOCK = 16384
#: Pass 1 traces every STRIDE-th light point per texel, interleaved over 2 x 2 texels.
STRIDE = 4
#: Texels around a blocked sparse ray (or an untraced texel) that trace all points in pass 2.
SPARSE_RADIUS = 2


class TexelSamples(NamedTuple):
    """The chart's texels, each with J jittered samples over its footprint.

    size : int, texels per side
    index : (M,) int64, flat texel index ``row * size + col`` (row 0 is v = 1)
    positions : (J, M, 3) float32, mm, the surface point of each sample (0 where not valid)
    normals : (J, M, 3) float32, unit interpolated vertex normals (0 where not valid)
    valid : (J, M) bool, the jittered sample fell inside the chart
    offsets : (J, 2) float64, each sample's position inside its texel in texel units (ox, oy)
    """

    size: int
    index: np.ndarray
    positions: np.ndarray
    normals: np.ndarray
    valid: np.ndarray
    offsets: np.ndarray | None = None


def sample_offsets(n_samples: int, seed: int = 0) -> np.ndarray:
    """(J, 2) stratified jittered offsets in a texel: a k x k grid of strata (k = ceil(sqrt(J))), J of
    them drawn, one uniform point in each; the centre (0.5, 0.5) for J = 1."""
    if n_samples < 1:
        raise ValueError("n_samples must be at least 1")
    if n_samples == 1:
        return np.array([[0.5, 0.5]])
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), 5001]))
    k = int(np.ceil(np.sqrt(n_samples)))
    cells = rng.permutation(k * k)[:n_samples]
    cells.sort()
    return (np.stack([cells % k, cells // k], axis=1) + rng.uniform(0.0, 1.0, (n_samples, 2))) / k


def texel_samples(uv, uv_indices, points, faces, size: int, n_samples: int = 4, seed: int = 0) -> TexelSamples:
    """J = ``n_samples`` stratified jittered samples over each texel's footprint.

    Sample j of every texel sits at the same offset inside its texel (:func:`sample_offsets`,
    seeded), found by :func:`usdface.geometry.texels.texel_positions` (``offset=``); a texel is kept
    when at least one of its samples lies in the chart. uv (N, 2), uv_indices (F, 3) or None,
    points (V, 3) mm, faces (F, 3). Returns :class:`TexelSamples`.
    """
    offsets = sample_offsets(n_samples, seed)
    points = np.asarray(points, np.float64).reshape(-1, 3)
    faces = np.asarray(faces, np.int64).reshape(-1, 3)
    vn = vertex_normals(points, faces)
    maps = [texel_positions(uv, uv_indices, points, faces, size, offset=tuple(o), normals=vn) for o in offsets]
    valid_all = np.stack([m.mask.ravel() for m in maps])              # (J, S^2)
    index = np.flatnonzero(valid_all.any(axis=0)).astype(np.int64)
    positions = np.stack([m.positions.reshape(-1, 3)[index] for m in maps]).astype(np.float32)
    normals = np.stack([m.normals.reshape(-1, 3)[index] for m in maps]).astype(np.float32)
    return TexelSamples(int(size), index, positions, normals, valid_all[:, index], offsets)


class PhotoMap(NamedTuple):
    """One photograph's reverse map over the chart's M texels (see the module).

    reflectance : (M, 3) float32, NaN where not usable
    cos_i : (M,) float32, cosine to the fully lit lights' summed vector irradiance (0 where not usable)
    cos_e : (M,) float32, mean cosine between the normal and the direction to the camera (>= 0)
    visible : (M,) uint8, 0 none / 1 partial / 2 full (samples seeing the camera)
    lit : (M, L) uint8, per light likewise (0 for texels not fully visible: not traced)
    usable : (M,) bool
    rays : int, rays traced
    inside : (M,) bool, every valid sample inside the image
    """

    reflectance: np.ndarray
    cos_i: np.ndarray
    cos_e: np.ndarray
    visible: np.ndarray
    lit: np.ndarray
    usable: np.ndarray
    rays: int
    inside: np.ndarray | None = None


def _to_frame(light: Light, rot: np.ndarray, trans: np.ndarray) -> Light:
    """A light moved by ``x -> rot x + trans``."""
    kw = {"position": rot @ np.asarray(light.position, np.float64) + trans}
    if light.normal is not None:
        kw["normal"] = rot @ light.normal
    if light.up is not None:
        kw["up"] = rot @ light.up
    return replace(light, **kw)


def _bilinear(image: np.ndarray, px: np.ndarray) -> np.ndarray:
    """(N, C) bilinear samples of image (H, W, C) at pixel positions (N, 2) (x, y), edge-clamped."""
    h, w = image.shape[:2]
    x = np.clip(px[:, 0], 0.0, w - 1.0)
    y = np.clip(px[:, 1], 0.0, h - 1.0)
    x0 = np.minimum(np.floor(x).astype(np.int64), w - 2) if w > 1 else np.zeros(len(x), np.int64)
    y0 = np.minimum(np.floor(y).astype(np.int64), h - 2) if h > 1 else np.zeros(len(y), np.int64)
    fx = (x - x0)[:, None]
    fy = (y - y0)[:, None]
    x1 = np.minimum(x0 + 1, w - 1)
    y1 = np.minimum(y0 + 1, h - 1)
    top = image[y0, x0] * (1 - fx) + image[y0, x1] * fx
    bottom = image[y1, x0] * (1 - fx) + image[y1, x1] * fx
    return top * (1 - fy) + bottom * fy


def _normalised_bounds(camera: Camera, margin: float = 0.02) -> np.ndarray:
    """(4,) x_min, x_max, y_min, y_max of the normalised coordinates of the image's border pixels
    (undistorted), widened by ``margin`` of the extent: where the lens model is trusted."""
    w, h = camera.image_size
    t = np.linspace(0.0, 1.0, 65)
    zero, xs, ys = np.zeros_like(t), t * (w - 1), t * (h - 1)
    border = np.concatenate([np.stack([xs, zero], 1), np.stack([xs, zero + h - 1], 1),
                             np.stack([zero, ys], 1), np.stack([zero + w - 1, ys], 1)])
    xy = camera.undistort_pixels(border)
    lo, hi = xy.min(axis=0), xy.max(axis=0)
    pad = margin * (hi - lo)
    return np.array([lo[0] - pad[0], hi[0] + pad[0], lo[1] - pad[1], hi[1] + pad[1]])


def _norm(v: np.ndarray) -> np.ndarray:
    """(N,) lengths of (N, 3) vectors."""
    return np.sqrt(np.einsum("ij,ij->i", v, v))


def _unblocked(scene: RayCaster, origins: np.ndarray, to: np.ndarray, stop_mm: float) -> np.ndarray:
    """(N,) bool: nothing in ``scene`` between each origin and ``stop_mm`` short of ``origin + to``."""
    return ~scene.occluded(origins, to, 1.0 - stop_mm / _norm(to))


def _texel_class(hit_count: np.ndarray, total: np.ndarray) -> np.ndarray:
    """uint8 class per texel: 2 all of ``total`` (> 0), 1 some, 0 none."""
    return np.where((hit_count == total) & (total > 0), 2, np.where(hit_count > 0, 1, 0)).astype(np.uint8)


def _ray_targets(light: Light, centroid: np.ndarray, t_s: np.ndarray, rank: np.ndarray, count: np.ndarray,
                 n: int, stride: int, phase):
    """The shadow rays of one light for samples of rank ``rank`` among their texel's ``count`` valid
    samples (``t_s`` (S,) their texel in ``centroid`` (T, 3)): (sample index (R,), target point (R, 3)).

    Texel t uses the points ``k = phase[t] + stride * i`` of the light's n (all of them for stride 1),
    shared round-robin among its samples (rank r gets i = r, r + count, ...). A sphere's points are
    those of its silhouette seen from the texel's centroid (over a texel far smaller than the
    light's distance the silhouette moves by a negligible fraction of its size)."""
    if light.shape == "point":
        return np.arange(len(t_s)), np.broadcast_to(np.asarray(light.position, np.float64), (len(t_s), 3))
    n_sub = n // stride
    per = np.maximum((n_sub - rank + count - 1) // count, 0)
    rep = np.repeat(np.arange(len(t_s)), per)
    m = np.arange(len(rep)) - np.repeat(np.cumsum(per) - per, per)
    k = rank[rep] + count[rep] * m
    if stride > 1:
        k = phase[t_s[rep]] + stride * k
    if light.shape == "sphere":                                    # receiver dependent
        return rep, lighting.light_samples_towards(light, centroid[t_s[rep]], n, k)
    return rep, lighting.light_samples(light, n)[k]


class _Samples(NamedTuple):
    """The valid samples of a block of texels in one photograph (texel-major order)."""

    tb: np.ndarray        # (S,) texel within the block
    pos: np.ndarray       # (S, 3) face frame
    nrm: np.ndarray       # (S, 3)
    origin: np.ndarray    # (S, 3) ray origins, offset along the normal
    count: np.ndarray     # (B,) valid samples per texel (all of them, also where not kept)
    rank: np.ndarray      # (S,) rank of the sample among its texel's
    cos_e: np.ndarray     # (S,)
    px: np.ndarray | None       # unused
    in_img: np.ndarray | None   # (S,) bool, inside the image (pass 1)
    centroid: np.ndarray  # (B, 3) mean position of the valid samples
    mean_n: np.ndarray    # (B, 3) mean normal (not unit)


class _Flat(NamedTuple):
    """The valid samples of all texels, texel-major (the same for every photograph)."""

    tex: np.ndarray       # (S,) texel of each sample
    start: np.ndarray     # (M + 1,) texel t's samples are start[t]:start[t + 1]
    pos: np.ndarray       # (S, 3) float64
    nrm: np.ndarray       # (S, 3)
    rank: np.ndarray      # (S,)
    count: np.ndarray     # (M,)
    centroid: np.ndarray  # (M, 3)
    mean_n: np.ndarray    # (M, 3), not unit


_FLAT: list = []   # [(samples.positions, samples.valid, _Flat)]: the last layout, reused across photographs


def _flat(samples: TexelSamples) -> _Flat:
    """The texel-major layout of ``samples`` (cached for the last TexelSamples seen: the arrays are
    compared by identity and kept alive, so a reused id cannot match)."""
    if _FLAT and _FLAT[0][0] is samples.positions and _FLAT[0][1] is samples.valid:
        return _FLAT[0][2]
    tex, jj = np.nonzero(samples.valid.T)
    pos = samples.positions[jj, tex].astype(np.float64)
    nrm = samples.normals[jj, tex].astype(np.float64)
    m = len(samples.index)
    count = np.bincount(tex, minlength=m)
    start = np.concatenate([[0], np.cumsum(count)])
    rank = np.arange(len(tex)) - start[tex]
    k = np.maximum(count, 1)[:, None]
    centroid = np.stack([np.bincount(tex, v, minlength=m) for v in pos.T], axis=1) / k
    mean_n = np.stack([np.bincount(tex, v, minlength=m) for v in nrm.T], axis=1) / k
    flat = _Flat(tex, start, pos, nrm, rank, count, centroid, mean_n)
    _FLAT[:] = [(samples.positions, samples.valid, flat)]
    return flat


def _project(pos, rot, trans, camera: Camera, bounds):
    """Image positions (N, 2) of face-frame points and whether they fall inside the image (N,)."""
    pc = np.einsum("ij,nj->ni", rot, pos) + trans                  # camera frame
    z = pc[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        xn, yn = pc[:, 0] / z, pc[:, 1] / z
    w, h = camera.image_size
    ok = (z > 1e-6) & (xn >= bounds[0]) & (xn <= bounds[1]) & (yn >= bounds[2]) & (yn <= bounds[3])
    px = np.zeros((len(pos), 2))
    px[ok] = camera.distort_normalized(np.stack([xn[ok], yn[ok]], 1))
    ok &= (px[:, 0] >= 0) & (px[:, 0] <= w - 1) & (px[:, 1] >= 0) & (px[:, 1] <= h - 1)
    return px, ok


def _samples(sl, samples: TexelSamples, cam_f, offset_mm, keep=None) -> _Samples:
    """The samples of texels ``sl`` (only texels with ``keep`` (B,) when given): positions, normals,
    ray origins, cosines to the camera. Image positions are filled in by the caller."""
    fl = _flat(samples)
    a, b = fl.start[sl.start], fl.start[sl.stop]
    tb = fl.tex[a:b] - sl.start
    pos, nrm, rank = fl.pos[a:b], fl.nrm[a:b], fl.rank[a:b]
    if keep is not None:
        sel = np.flatnonzero(keep[tb])
        tb, pos, nrm, rank = tb[sel], pos[sel], nrm[sel], rank[sel]
    view = cam_f - pos
    cos_e = np.einsum("ij,ij->i", nrm, view) / _norm(view)
    return _Samples(tb, pos, nrm, pos + offset_mm * nrm, fl.count[sl], rank, cos_e, None, None,
                    fl.centroid[sl], fl.mean_n[sl])


def _light_rays(sm: _Samples, todo: np.ndarray, lights_f, scene: RayCaster, n: int, stride: int, phase,
                stop_mm: float, inner: RayCaster | None = None):
    """Shadow rays for the (texel, light) pairs ``todo`` (B, L) bool: rays that reach the light, rays
    certainly dark and rays tried per pair ((B, L) int each; a point below the sample's tangent plane, or a
    sample behind a one-sided emitter, is tried and dark without a ray), and the rays traced. A ray ``scene``
    blocks is dark only if ``inner`` (the occluders at their smallest, when given) blocks it too."""
    b = len(sm.count)
    reached = np.zeros((b, len(lights_f)), np.int64)
    dark = np.zeros((b, len(lights_f)), np.int64)
    tried = np.zeros((b, len(lights_f)), np.int64)
    rays = 0
    for li, light in enumerate(lights_f):
        sel = np.flatnonzero(todo[sm.tb, li])
        if sel.size == 0:
            continue
        t_s = sm.tb[sel]
        rep, q = _ray_targets(light, sm.centroid, t_s, sm.rank[sel], sm.count[t_s], n, stride, phase)
        s_r = sel[rep]
        ok = np.einsum("ij,ij->i", q - sm.pos[s_r], sm.nrm[s_r]) > 0   # above the sample's tangent plane
        if light.normal is not None:                                   # in front of a one-sided emitter
            ok &= (sm.pos[s_r] - light.position) @ light.normal > 0
        idx = np.flatnonzero(ok)
        reach = np.zeros(len(rep), bool)
        if idx.size:
            o = sm.origin[s_r[idx]]
            reach[idx] = _unblocked(scene, o, q[idx] - o, stop_mm)
            rays += idx.size
        blocked = ~reach
        if inner is not None:
            again = np.flatnonzero(ok & ~reach)
            if again.size:
                o = sm.origin[s_r[again]]
                blocked[again] = ~_unblocked(inner, o, q[again] - o, stop_mm)
                rays += again.size
        reached[:, li] = np.bincount(t_s[rep], reach, minlength=b)
        dark[:, li] = np.bincount(t_s[rep], blocked, minlength=b)
        tried[:, li] = np.bincount(t_s[rep], minlength=b)
    return reached, dark, tried, rays


def _pass1(sl, samples, rot, trans, camera, bounds, lights_f, cam_f, scene, n, phase, offset_mm, stop_mm):
    """Camera rays (the visibility class) and the sparse, interleaved shadow rays of texels ``sl``."""
    sm = _samples(sl, samples, cam_f, offset_mm)
    b = len(sm.count)
    front = np.flatnonzero(sm.cos_e > 0)                           # cull before projecting and tracing
    in_img = np.zeros(len(sm.tb), bool)
    in_img[front] = _project(sm.pos[front], rot, trans, camera, bounds)[1]
    sm = sm._replace(in_img=in_img)
    cand = np.flatnonzero(in_img)
    seen = np.zeros(len(sm.tb), bool)
    if cand.size:
        seen[cand] = _unblocked(scene, sm.origin[cand], cam_f - sm.origin[cand], stop_mm)
    visible = _texel_class(np.bincount(sm.tb, seen, minlength=b), sm.count)
    inside = np.bincount(sm.tb, sm.in_img, minlength=b) == sm.count
    cos_e = np.bincount(sm.tb, np.maximum(sm.cos_e, 0.0), minlength=b) / np.maximum(sm.count, 1)
    go = (visible == 2) & inside
    todo = np.repeat(go[:, None], len(lights_f), axis=1)
    reached, _, tried, rays = _light_rays(sm, todo, lights_f, scene, n, STRIDE, phase[sl], stop_mm)
    return visible, inside, cos_e, reached == tried, rays + cand.size


def _pass2(sl, samples, image, gain, rot, trans, camera, bounds, lights_f, cam_f, scene, n, suspect, full,
           offset_mm, stop_mm, n_quad, inner=None, clean=None):
    """The lighting classes of texels ``sl`` (all n points where ``suspect`` (B, L), full elsewhere
    where ``full`` (B, L)), then radiance / irradiance where usable. A light is all of it (2) where every
    ray reaches it past ``scene``, none (0) where ``inner`` blocks every ray too, some (1) otherwise.
    ``clean`` (H, W) bool: the pixels whose neighbourhood shows the skin alone (:func:`clean_pixels`)."""
    traced = np.any(full[sl] | suspect[sl], axis=1)
    sm = _samples(sl, samples, cam_f, offset_mm, keep=traced)
    b = len(sm.count)
    reached, dark, tried, rays = _light_rays(sm, suspect[sl], lights_f, scene, n, 1, None, stop_mm, inner)
    shade = np.where((reached == tried) & (tried > 0), 2, np.where(dark == tried, 0, 1))
    lit = np.where(suspect[sl], shade, np.where(full[sl], 2, 0)).astype(np.uint8)
    usable = np.any(full[sl] | suspect[sl], axis=1) & np.any(lit == 2, axis=1) & ~np.any(lit == 1, axis=1)
    # Radiance and irradiance (only where usable), E from the fully lit lights (the module, step 4).
    e_sum = np.zeros((b, 3))
    v_sum = np.zeros((b, 3))
    n_unit = np.zeros((b, 3))
    val = np.zeros((b, 3))
    t_u = np.flatnonzero(usable)
    if t_u.size:
        length = np.linalg.norm(sm.mean_n[t_u], axis=1)
        unit_n = sm.mean_n[t_u] / length[:, None]
        for li, light in enumerate(lights_f):
            f = np.flatnonzero(lit[t_u, li] == 2)
            if f.size:
                e_l, v_l = lighting.vector_irradiance(sm.centroid[t_u[f]], unit_n[f], light, n_quad)
                e_sum[t_u[f]] += e_l * length[f, None]
                v_sum[t_u[f]] += v_l
        n_unit[t_u] = unit_n
        s_u = np.flatnonzero(usable[sm.tb])
        px = _project(sm.pos[s_u], rot, trans, camera, bounds)[0]
        value = _bilinear(image, px)
        for c in range(3):
            val[:, c] = np.bincount(sm.tb[s_u], value[:, c], minlength=b)
        val /= np.maximum(sm.count, 1)[:, None]                      # mean_j value_j
        if clean is not None:  # a texel any of whose samples reads a pixel beside an edge is not used
            h, w = clean.shape
            ix = np.clip(np.rint(px[:, 0]).astype(np.int64), 0, w - 1)
            iy = np.clip(np.rint(px[:, 1]).astype(np.int64), 0, h - 1)
            mixed = np.bincount(sm.tb[s_u], ~clean[iy, ix], minlength=b) > 0
            usable &= ~mixed
    usable &= np.all(e_sum > 0, axis=1)
    refl = np.full((b, 3), np.nan)
    refl[usable] = gain * val[usable] / e_sum[usable]
    usable &= np.all(np.isfinite(refl), axis=1)
    refl[~usable] = np.nan
    vn = np.linalg.norm(v_sum, axis=1)
    cos_i = np.zeros(b)
    ok = usable & (vn > 0)
    cos_i[ok] = np.einsum("ij,ij->i", n_unit[ok], v_sum[ok]) / vn[ok]
    return refl, np.maximum(cos_i, 0.0), lit, usable, rays


def photo_reflectance(samples: TexelSamples, image_linear, gain, face_to_cam, camera: Camera, lights,
                      scene: RayCaster, *, light_rays: int = 8, block: int = BLOCK, offset_mm: float = 0.02,
                      stop_mm: float = 0.5, n_quad: int = lighting.N_QUAD, threads: int | None = None,
                      visibility: bool = True, shadow_scene: RayCaster | None = None,
                      skin_faces: int | None = None) -> PhotoMap:
    """One photograph's reverse map: reflectance, cosines and visibility classes per texel (see the module).

    Parameters
    ----------
    samples : TexelSamples (face frame)
    image_linear : (H, W, 3) float32, the photograph linearised and flat-fielded; H, W = camera.image_size
    gain : (3,) the photograph's gain from the reference sample (``calibrate.reference_scale``)
    face_to_cam : (4, 4) the face frame to the camera frame (OpenCV's) for this photograph
    camera : Camera (intrinsics and lens distortion)
    lights : sequence of Light in the camera frame (lights.json)
    scene : RayCaster over the occluders in the face frame (:func:`occluder_mesh`)
    light_rays : shadow-ray points per light per texel (point lights: one per sample)
    block : texels per block; blocks run on ``threads`` threads (default: the CPUs; Embree and
        numpy release the GIL)
    visibility : False skips the occlusion tests (the visibility classes switched off, for measuring
        what they are worth: every front-facing sample inside the image counts as seen, every light
        above its tangent plane as reaching it)
    shadow_scene : the occluders at their smallest (the hat as registered, not grown), or None: a light
        ``scene`` hides from a texel counts as none of it only where these hide it too, else the texel
        is partly lit and unusable (an occluder grown for the camera's rays would otherwise shadow lights
        that reach the skin beside it: 1.5x too bright next to the hat's band, measured in issue 27)
    skin_faces : the number of the skin's triangles at the start of ``scene``'s mesh (:func:`occluder_mesh`),
        or None: with it, a texel whose image value would mix pixels across an edge (the face's silhouette
        against the backdrop, the nose's over the cheek, the hat's or an eyeball's) is not used
        (:func:`clean_pixels`)

    Returns
    -------
    PhotoMap over the M texels of ``samples``
    """
    # over 80 lines, kept whole: the two ray passes share every per-texel array
    if not visibility:
        scene, shadow_scene = _nothing(), None
    image = np.asarray(image_linear, np.float32)
    w, h = camera.image_size
    if image.shape[:2] != (h, w) or image.ndim != 3 or image.shape[2] != 3:
        raise ValueError(f"the image is {image.shape}, the camera {w} x {h} (RGB)")
    m = np.asarray(face_to_cam, np.float64)
    rot, trans = m[:3, :3], m[:3, 3]
    inv_rot = rot.T
    lights_f = [_to_frame(light, inv_rot, -inv_rot @ trans) for light in lights]
    cam_f = -inv_rot @ trans
    gain = np.asarray(gain, np.float64).reshape(3)
    bounds = _normalised_bounds(camera)
    n_tex = len(samples.index)
    n_lights = len(lights_f)
    j = samples.valid.shape[0]
    n = max(int(light_rays), j)
    n = -(-n // STRIDE) * STRIDE                                       # a multiple of the interleave
    slices = [slice(a, min(a + block, n_tex)) for a in range(0, n_tex, block)]
    workers = max(1, min(threads or os.cpu_count() or 1, len(slices)))

    def run(fn, *args):
        if workers > 1:
            with ThreadPoolExecutor(max_workers=workers) as pool:
                return list(pool.map(lambda s: fn(s, *args), slices))
        return [fn(s, *args) for s in slices]

    if n_tex == 0:
        z = np.zeros(0)
        return PhotoMap(np.zeros((0, 3), np.float32), z.astype(np.float32), z.astype(np.float32),
                        z.astype(np.uint8), np.zeros((0, n_lights), np.uint8), z.astype(bool), 0, z.astype(bool))
    # Pass 1: camera rays; sparse shadow rays, interleaved over 2 x 2 texels (texel (r, c) takes the
    # light points k = phase + 4 i, phase = 2 (r mod 2) + (c mod 2)).
    row, col = np.divmod(samples.index, samples.size)
    phase = 2 * (row % 2) + (col % 2)
    parts = run(_pass1, samples, rot, trans, camera, bounds, lights_f, cam_f, scene, n, phase, offset_mm, stop_mm)
    visible, inside, cos_e, clear = (np.concatenate([p[k] for p in parts]) for k in range(4))
    rays = sum(p[4] for p in parts)
    go = (visible == 2) & inside
    # A (texel, light) pair is clear when every sparse ray within ``SPARSE_RADIUS`` texels (which
    # together try all n points, each from within half a millimetre) reached the light and every
    # texel there was traced; the others are suspect and trace all n points in pass 2.
    size = samples.size
    k = 2 * SPARSE_RADIUS + 1
    import cv2

    kernel = np.ones((k, k), np.uint8)
    full = np.zeros((n_tex, n_lights), bool)
    for li in range(n_lights):
        bad = np.ones(size * size, np.uint8)
        bad[samples.index] = ~(go & clear[:, li])
        full[:, li] = go & (cv2.dilate(bad.reshape(size, size), kernel).ravel()[samples.index] == 0)
    suspect = go[:, None] & ~full
    clean = None
    if skin_faces is not None and visibility:
        clean = clean_pixels(samples, rot, trans, camera, bounds, cam_f, scene, int(skin_faces))
    parts = run(_pass2, samples, image, gain, rot, trans, camera, bounds, lights_f, cam_f, scene, n, suspect, full,
                offset_mm, stop_mm, n_quad, shadow_scene, clean)
    refl, cos_i, lit, usable = (np.concatenate([p[k] for p in parts]) for k in range(4))
    rays += sum(p[4] for p in parts)
    return PhotoMap(refl.astype(np.float32), cos_i.astype(np.float32), cos_e.astype(np.float32), visible, lit,
                    usable, int(rays), inside)


#: A jump in depth (mm) between neighbouring pixels that makes an edge (the nose's silhouette over the cheek):
#: the skin's own slope between pixel centres stays below it at grazing angles (0.4 mm pixels on the face at
#: 850 mm, a cosine of 0.2: 2 mm).
EDGE_JUMP_MM = 5.0


def clean_pixels(samples: TexelSamples, rot, trans, camera: Camera, bounds, cam_f, scene: RayCaster,
                 skin_faces: int) -> np.ndarray:
    """(H, W) bool: the pixels whose 3 x 3 neighbourhood shows the skin alone, without an edge.

    One ray through each pixel centre (through the lens model) of the skin's bounding box in the image
    meets ``scene`` first at the skin (a face index below ``skin_faces``) or not; a pixel is an edge where
    its depth differs from a neighbour's by more than :data:`EDGE_JUMP_MM`; ``clean`` is the skin less its
    edges, eroded by one pixel, so that a bilinear lookup (2 x 2 pixels) and the lens's blur around a
    clean pixel read the skin alone: at the face's silhouette the image mixes in the backdrop (texels seen
    only there measured 0.03-0.05 against a true 0.48), at the hat's or an eyeball's edge their colours.
    """
    import cv2

    w, h = camera.image_size
    fl = _flat(samples)
    px, inside = _project(fl.centroid, rot, trans, camera, bounds)
    clean = np.zeros((h, w), bool)
    if not inside.any():
        return clean
    lo = np.floor(px[inside].min(axis=0)).astype(int) - 2
    hi = np.ceil(px[inside].max(axis=0)).astype(int) + 3
    x0, y0 = max(lo[0], 0), max(lo[1], 0)
    x1, y1 = min(hi[0], w), min(hi[1], h)
    xs, ys = np.meshgrid(np.arange(x0, x1, dtype=np.float64), np.arange(y0, y1, dtype=np.float64))
    xy = camera.undistort_pixels(np.stack([xs.ravel(), ys.ravel()], axis=1))
    d_cam = np.concatenate([xy, np.ones((len(xy), 1))], axis=1)       # z = 1: t is the depth
    d_face = d_cam @ rot                                                # rot.T @ d, row-wise
    t, face, _ = scene.intersect(np.broadcast_to(cam_f, d_face.shape), d_face)
    shape = (y1 - y0, x1 - x0)
    skin = ((face >= 0) & (face < skin_faces)).reshape(shape)
    depth = np.where(np.isfinite(t), t, 1e9).reshape(shape).astype(np.float32)
    k = np.ones((3, 3), np.uint8)
    jump = (cv2.dilate(depth, k) - cv2.erode(depth, k)) > EDGE_JUMP_MM
    ok = (skin & ~jump).astype(np.uint8)
    clean[y0:y1, x0:x1] = cv2.erode(ok, k, borderType=cv2.BORDER_CONSTANT, borderValue=0).astype(bool)
    return clean


def release_cache() -> None:
    """Forget the cached texel-major sample layout (hundreds of MB at 2048^2) once a map is done."""
    _FLAT.clear()


def _nothing() -> RayCaster:
    """A scene nothing is hidden by: one degenerate triangle far outside any face."""
    far = np.full((3, 3), 1e9)
    return RayCaster(far, np.array([[0, 1, 2]]))


def occluder_mesh(skin, eyes=(), hat_points_faces=None, hat_to_face=None) -> tuple[np.ndarray, np.ndarray]:
    """One triangle mesh of everything that can hide or shadow the skin, in the face frame.

    skin : (points (V, 3), faces (F, 3)); eyes : iterable of (points, faces) (the eyeballs, face
    frame); hat_points_faces : (points, faces) of the hat (plates, band, strap) in the hat's frame,
    or None; hat_to_face : (4, 4), the hat's pose in the face frame (``inv(head_to_hat)``).
    Returns points (V', 3) float64 and faces (F', 3) int64 (the skin's first, so its face indices
    are unchanged), for :class:`usdface.geometry.query.RayCaster`.
    """
    parts = [(np.asarray(skin[0], np.float64).reshape(-1, 3), np.asarray(skin[1], np.int64).reshape(-1, 3))]
    for p, f in eyes:
        parts.append((np.asarray(p, np.float64).reshape(-1, 3), np.asarray(f, np.int64).reshape(-1, 3)))
    if hat_points_faces is not None:
        hp = np.asarray(hat_points_faces[0], np.float64).reshape(-1, 3)
        if hat_to_face is not None:
            t = np.asarray(hat_to_face, np.float64)
            hp = hp @ t[:3, :3].T + t[:3, 3]
        parts.append((hp, np.asarray(hat_points_faces[1], np.int64).reshape(-1, 3)))
    base = np.cumsum([0] + [len(p) for p, _ in parts[:-1]])
    return np.concatenate([p for p, _ in parts]), np.concatenate([f + o for (_, f), o in zip(parts, base)])
