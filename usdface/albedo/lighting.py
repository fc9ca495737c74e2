"""The irradiance the rig's measured lights deliver (paper section 5.1): pure numpy on arrays.

Units follow ``usdface.io.lights``: relative radiant intensity ``I`` (RGB), millimetres. A point
light, or a sphere light above the receiver's horizon, gives ``E = I cos(theta_i) / d^2``; disks
and rects are one-sided Lambertian emitters of radiance ``L = I / area``, integrated exactly
(Lambert's polygon formula) or, where they straddle the horizon, by a midpoint quadrature. No pi
appears: the reference sample's gain absorbs it.

Every function works in whatever frame its points and lights share (the albedo stage moves the
lights into the face frame of each photograph; the reference sample and the white card stay in the
camera frame).

Light sample points (for shadow rays) are fixed, stratified and deterministic: half on the rim
(where a partial shadow always begins), the rest a sunflower (golden-angle) spiral inside a disk
or a rank-1 Fibonacci lattice inside a rect; for a sphere, the same on the disk the receiver
sees as the sphere's silhouette (the circle where the cone of directions from the receiver
touches the sphere), so the rays cover exactly the directions the sphere fills as seen from it.
"""

from __future__ import annotations

import math

import numpy as np

from usdface.io.capture import Camera
from usdface.io.lights import Light, Patch

#: Default quadrature points on a disk or rect light.
N_QUAD = 64
#: Rows of points per chunk in the area-light quadrature (bounds the working memory).
_CHUNK_ELEMENTS = 2_000_000
_GOLDEN = (math.sqrt(5.0) - 1.0) / 2.0
_GOLDEN_ANGLE = math.pi * (3.0 - math.sqrt(5.0))


def _frame(normal: np.ndarray, up: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Two unit vectors (3,) spanning the plane orthogonal to ``normal`` (``up`` as the second
    when given)."""
    n = np.asarray(normal, np.float64)
    if up is None:
        a = np.array([1.0, 0.0, 0.0]) if abs(n[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
        up = np.cross(n, a)
        up /= np.linalg.norm(up)
    up = np.asarray(up, np.float64)
    right = np.cross(up, n)
    return right / np.linalg.norm(right), up


def _sunflower(n: int) -> np.ndarray:
    """(n, 2) points in the unit disk, equal area each (golden-angle spiral, r = sqrt((k + 1/2) / n))."""
    k = np.arange(n) + 0.5
    r = np.sqrt(k / n)
    phi = np.arange(n) * _GOLDEN_ANGLE
    return np.stack([r * np.cos(phi), r * np.sin(phi)], axis=1)


def _disk_points(n: int) -> np.ndarray:
    """(n, 2) points in the closed unit disk for shadow rays: half of them (n // 2, for n >= 4)
    evenly round the rim, the rest a sunflower inside. An occluder that hides part of a light
    always hides part of its rim first (and leaves part of the rim last), so rim points find
    partial shadows that interior points would need many more rays for; the interior points
    catch thin occluders across the middle (lashes, hair)."""
    n_rim = n // 2 if n >= 4 else 0
    phi = (np.arange(n_rim) + 0.5) / max(n_rim, 1) * 2.0 * math.pi
    rim = np.stack([np.cos(phi), np.sin(phi)], axis=1)
    return np.concatenate([rim, _sunflower(n - n_rim)])


def _rect_points(n: int) -> np.ndarray:
    """(n, 2) points in [-1/2, 1/2]^2 for shadow rays: half of them (n >= 4) evenly along the
    perimeter, the rest a Fibonacci lattice inside (see :func:`_disk_points`)."""
    n_rim = n // 2 if n >= 4 else 0
    s = (np.arange(n_rim) + 0.5) / max(n_rim, 1) * 4.0          # arc length along the unit square's edges
    side, f = np.divmod(s, 1.0)
    corners = np.array([[-0.5, -0.5], [0.5, -0.5], [0.5, 0.5], [-0.5, 0.5]])
    side = side.astype(np.int64)
    rim = corners[side] + f[:, None] * (corners[(side + 1) % 4] - corners[side])
    return np.concatenate([rim, _lattice(n - n_rim)])


def _lattice(n: int) -> np.ndarray:
    """(n, 2) points in [-1/2, 1/2]^2: the rank-1 Fibonacci lattice ((k + 1/2) / n, frac((k + 1/2) g))."""
    k = np.arange(n) + 0.5
    return np.stack([k / n, np.mod(k * _GOLDEN, 1.0)], axis=1) - 0.5


def light_samples(light: Light, n: int) -> np.ndarray:
    """(n, 3) fixed stratified points on a light's emitting surface, for shadow rays.

    rect: half the points evenly along the perimeter, the rest a Fibonacci lattice inside; disk:
    half evenly round the rim, the rest a sunflower spiral inside (:func:`_disk_points`: the rim
    finds partial shadows); point: its position repeated. A sphere's useful points depend on the
    receiver (:func:`light_samples_towards`); here a sphere gives its silhouette seen from the
    frame's origin (the camera, for lights.json).
    """
    c = np.asarray(light.position, np.float64)
    if light.shape == "point":
        return np.repeat(c[None], n, axis=0)
    if light.shape == "sphere":
        return light_samples_towards(light, np.zeros((1, 3)), n)[0]
    if light.shape == "disk":
        right, up = _frame(light.normal)
        uv = _disk_points(n) * light.radius
    else:
        right, up = light.right, light.up
        uv = _rect_points(n) * np.asarray(light.size, np.float64)
    return c + uv[:, :1] * right + uv[:, 1:] * up


def light_samples_towards(light: Light, receivers, n: int, k=None) -> np.ndarray:
    """(M, n, 3) light sample points for each receiver (M, 3); with ``k`` (M,) int, only point
    ``k[m]`` of the n for receiver m: (M, 3).

    For a sphere of radius r at distance d: points on the silhouette disk (rim and interior as
    :func:`_disk_points`), centred ``c - (r^2 / d) w`` (``w`` the unit direction from the receiver
    to the centre), of radius ``r sqrt(1 - r^2 / d^2)``, orthogonal to ``w``: the rays to it fill
    the cone of half-angle ``asin(r / d)``, exactly the directions in which the receiver sees the
    sphere. Other shapes broadcast :func:`light_samples`. A receiver inside the sphere gets its
    centre.
    """
    p = np.asarray(receivers, np.float64).reshape(-1, 3)
    if light.shape != "sphere":
        pts = light_samples(light, n)
        return np.broadcast_to(pts, (len(p), n, 3)) if k is None else pts[np.asarray(k)]
    c = np.asarray(light.position, np.float64)
    r = float(light.radius)
    to = c - p
    d = np.maximum(np.linalg.norm(to, axis=1), 1e-300)
    w = to / d[:, None]
    inside = d <= r
    rho = np.where(inside, 0.0, r * np.sqrt(np.clip(1.0 - (r / d) ** 2, 0.0, 1.0)))
    centre = c - np.where(inside, 0.0, r * r / d)[:, None] * w
    # A frame orthogonal to each w (the branch avoids a helper vector parallel to w).
    # e1 = unit(w x x) or unit(w x y) (whichever is far from parallel), e2 = w x e1, written out.
    wx, wy, wz = w[:, 0], w[:, 1], w[:, 2]
    use_x = np.abs(wx) < 0.9
    zero = np.zeros_like(wx)
    e1 = np.where(use_x[:, None], np.stack([zero, wz, -wy], 1), np.stack([-wz, zero, wx], 1))
    e1 /= np.sqrt(np.einsum("ij,ij->i", e1, e1))[:, None]
    e2 = np.stack([wy * e1[:, 2] - wz * e1[:, 1], wz * e1[:, 0] - wx * e1[:, 2], wx * e1[:, 1] - wy * e1[:, 0]], 1)
    s = _disk_points(n)
    if k is not None:
        s = s[np.asarray(k)]
        return centre + rho[:, None] * (s[:, :1] * e1 + s[:, 1:] * e2)
    offsets = s[None, :, :1] * e1[:, None, :] + s[None, :, 1:] * e2[:, None, :]
    return centre[:, None, :] + rho[:, None, None] * offsets


def _quadrature(light: Light, n_quad: int) -> tuple[np.ndarray, float]:
    """Midpoint quadrature of a disk or rect: points (K, 3) and the area each stands for.

    rect: an nx x ny grid of cell centres (nx / ny close to the aspect ratio, nx ny >= n_quad);
    disk: equal-area polar cells (rings in r^2, sectors in angle), midpoint in (r^2, phi), which
    is second-order accurate for the smooth integrands of a light at a distance.
    """
    c = np.asarray(light.position, np.float64)
    if light.shape == "rect":
        w, h = light.size
        nx = max(1, int(math.ceil(math.sqrt(n_quad * w / h))))
        ny = max(1, int(math.ceil(n_quad / nx)))
        x = ((np.arange(nx) + 0.5) / nx - 0.5) * w
        y = ((np.arange(ny) + 0.5) / ny - 0.5) * h
        gx, gy = np.meshgrid(x, y, indexing="xy")
        pts = c + gx.reshape(-1, 1) * light.right + gy.reshape(-1, 1) * light.up
        return pts, w * h / (nx * ny)
    nr = max(1, int(round(math.sqrt(n_quad / math.pi))))
    ns = max(3, int(math.ceil(n_quad / nr)))
    s = (np.arange(nr) + 0.5) / nr                    # r^2 / R^2 at each ring's midpoint
    phi = (np.arange(ns) + 0.5) / ns * 2.0 * math.pi
    # Each ring turned by half a sector from the last (spreads the points; exactness is unchanged).
    phi = phi[None, :] + (np.arange(nr)[:, None] % 2) * math.pi / ns
    r = light.radius * np.sqrt(s)[:, None]
    right, up = _frame(light.normal)
    x = (r * np.cos(phi)).reshape(-1, 1)
    y = (r * np.sin(phi)).reshape(-1, 1)
    return c + x * right + y * up, math.pi * light.radius ** 2 / (nr * ns)


def _sphere_factor(cos_t: np.ndarray, sin2_sigma: np.ndarray) -> np.ndarray:
    """E / L for a uniform cone of directions of half-angle sigma whose axis makes the angle t with
    the normal, clipped by the horizon (Snyder 1996; the form Lagarde and de Rousiers 2014 give):
    ``pi sin^2(sigma) cos t`` while the cone is above the horizon, the clipped integral otherwise,
    0 once it is below."""
    cos_t = np.clip(cos_t, -1.0, 1.0)
    sin_t = np.sqrt(np.maximum(1.0 - cos_t * cos_t, 0.0))
    above = cos_t * cos_t > sin2_sigma
    out = np.where(above, math.pi * sin2_sigma * np.maximum(cos_t, 0.0), 0.0)
    clip = ~above
    if np.any(clip):
        ct, st, s2 = cos_t[clip], np.maximum(sin_t[clip], 1e-12), sin2_sigma[clip]
        x = np.sqrt(np.maximum(1.0 / s2 - 1.0, 0.0))
        y = np.clip(-x * ct / st, -1.0, 1.0)
        sy = st * np.sqrt(1.0 - y * y)
        val = (ct * np.arccos(y) - x * sy) * s2 + np.arctan2(sy, x)
        out[clip] = np.maximum(val, 0.0)
    return out


def vector_irradiance(points, normals, light: Light, n_quad: int = N_QUAD) -> tuple[np.ndarray, np.ndarray]:
    """Unoccluded irradiance (M, 3) RGB and the vector irradiance (M, 3) of the light's channel mean.

    The vector irradiance ``V = integral of L w dw`` over the light's directions w (a point or a sphere:
    ``I_mean / d^2`` times the unit direction to the centre) is what a Lambertian receiver's
    irradiance is linear in: ``E = n . V`` while the light is above the horizon. So ``V / |V|`` is
    the light's effective direction and ``n . V / |V|`` its effective ``cos theta_i``.

    points, normals : (M, 3) (normals unit); returns E (M, 3), V (M, 3), float64. Receivers inside a
    sphere light get NaN.
    """
    p = np.asarray(points, np.float64).reshape(-1, 3)
    nrm = np.asarray(normals, np.float64).reshape(-1, 3)
    intensity = np.asarray(light.intensity, np.float64)
    imean = float(intensity.mean())
    if light.shape in ("point", "sphere"):
        to = np.asarray(light.position, np.float64) - p
        d2 = np.einsum("ij,ij->i", to, to)
        d = np.sqrt(d2)
        w = to / np.maximum(d, 1e-300)[:, None]
        cos_t = np.einsum("ij,ij->i", nrm, w)
        if light.shape == "point":
            factor = np.maximum(cos_t, 0.0) / d2                    # E / I
        else:
            r2 = float(light.radius) ** 2
            s2 = np.minimum(r2 / d2, 1.0)
            # L = I / (pi r^2): E / I = factor(cos t, sin^2 sigma) / (pi r^2).
            factor = _sphere_factor(cos_t, s2) / (math.pi * r2)
            factor[d2 <= r2] = np.nan
        return factor[:, None] * intensity, (imean / d2)[:, None] * w
    # Disk and rect: Lambert's exact polygon formula where the whole emitter is above the receiver's
    # horizon (a disk as the regular 32-gon of its area); the midpoint quadrature, which clips
    # each point at the horizon, where it straddles it. Receivers behind the emitter get nothing.
    corners = _polygon(light)
    ln = np.asarray(light.normal, np.float64)
    e = np.zeros(len(p))
    v = np.zeros((len(p), 3))
    front = (p - np.asarray(light.position, np.float64)) @ ln > 0
    step = max(1, _CHUNK_ELEMENTS // (8 * len(corners)))
    for a in range(0, len(p), step):
        b = min(a + step, len(p))
        f = np.flatnonzero(front[a:b]) + a
        if f.size == 0:
            continue
        to = corners[None, :, :] - p[f, None, :]                       # (B, K, 3)
        above = np.all(np.einsum("bkj,bj->bk", to, nrm[f]) > 0, axis=1)
        u = to / np.linalg.norm(to, axis=2, keepdims=True)
        w = np.roll(u, -1, axis=1)
        cr = np.cross(u, w)
        sin = np.linalg.norm(cr, axis=2)
        theta = np.arctan2(sin, np.einsum("bkj,bkj->bk", u, w))
        gamma = np.einsum("bk,bkj->bj", theta / np.maximum(sin, 1e-300), cr)
        # The sum's sign depends on the corners' order as seen from the receiver: V points at the light.
        gamma *= np.sign(np.einsum("bj,bj->b", gamma, np.asarray(light.position) - p[f]))[:, None]
        v_unit = gamma / (2.0 * light.area)                            # V / I (L = I / area)
        v[f] = imean * v_unit
        e[f[above]] = np.einsum("bj,bj->b", v_unit[above], nrm[f[above]])
        clip = f[~above]
        if clip.size:
            e[clip] = _quadrature_irradiance(p[clip], nrm[clip], light, n_quad)
    return e[:, None] * intensity, v


def _polygon(light: Light, sides: int = 32) -> np.ndarray:
    """(K, 3) corners of a rect, or of the regular ``sides``-gon with a disk's area (its circumradius
    ``r sqrt(2 pi / (K sin(2 pi / K)))``), in order round it."""
    c = np.asarray(light.position, np.float64)
    if light.shape == "rect":
        w, h = light.size
        return np.array([c + sx * w / 2 * light.right + sy * h / 2 * light.up
                         for sx, sy in [(-1, -1), (1, -1), (1, 1), (-1, 1)]])
    right, up = _frame(light.normal)
    radius = light.radius * math.sqrt(2.0 * math.pi / (sides * math.sin(2.0 * math.pi / sides)))
    phi = np.arange(sides) / sides * 2.0 * math.pi
    return c + radius * (np.cos(phi)[:, None] * right + np.sin(phi)[:, None] * up)


def _quadrature_irradiance(p: np.ndarray, nrm: np.ndarray, light: Light, n_quad: int) -> np.ndarray:
    """(M,) E / I of a disk or rect by the midpoint quadrature of ``L cos_l max(cos_r, 0) / r^2``."""
    pts, da = _quadrature(light, n_quad)
    ln = np.asarray(light.normal, np.float64)
    radiance_da = da / light.area                                  # L dA / I
    e = np.empty(len(p))
    step = max(1, _CHUNK_ELEMENTS // len(pts))
    for a in range(0, len(p), step):
        b = min(a + step, len(p))
        to = pts[None, :, :] - p[a:b, None, :]                     # (B, K, 3) receiver -> light point
        d2 = np.einsum("bkj,bkj->bk", to, to)
        inv_d = 1.0 / np.sqrt(d2)
        cos_l = np.maximum(-(to @ ln) * inv_d, 0.0)                # one-sided emitter
        cos_r = np.einsum("bkj,bj->bk", to, nrm[a:b]) * inv_d
        e[a:b] = (radiance_da * cos_l / d2 * np.maximum(cos_r, 0.0)).sum(axis=1)
    return e


def irradiance(points, normals, light: Light, n_quad: int = N_QUAD) -> tuple[np.ndarray, np.ndarray]:
    """Unoccluded irradiance from one light and the cosine of incidence.

    point: ``E = I max(cos theta_i, 0) / d^2``; sphere: exact, ``I cos theta_i / d^2`` while the sphere
    is above the horizon and the horizon-clipped cone integral (Snyder's formula) while it
    straddles it; disk / rect (one-sided, radiance ``L = I / area``): exact by Lambert's polygon
    formula ``E = L/2 sum_k theta_k n . unit(v_k x v_k+1)`` while the whole emitter is above the
    horizon (a disk as the regular 32-gon of its area: within 1e-4 of the disk at a light's
    distances), and the midpoint quadrature (``n_quad`` points) of ``L cos_l max(cos_r, 0) / r^2``
    while it straddles it; 0 behind the emitter.

    points, normals : (M, 3), normals unit. Returns E (M, 3) float64 (RGB) and cos_i (M,): the cosine
    between the normal and the light's vector irradiance (:func:`vector_irradiance`), i.e. the
    direction to the centre of a point or sphere; negative when the light is behind the surface.
    """
    e, v = vector_irradiance(points, normals, light, n_quad)
    length = np.linalg.norm(v, axis=1)
    n = np.asarray(normals, np.float64).reshape(-1, 3)
    cos_i = np.divide(np.einsum("ij,ij->i", n, v), length, out=np.zeros(len(v)), where=length > 0)
    return e, cos_i


def _patch_grid(patch: Patch, n: int) -> np.ndarray:
    """(n * n, 3) bilinear cell centres over a quad patch's corners (in order round it)."""
    s = (np.arange(n) + 0.5) / n
    u, v = np.meshgrid(s, s, indexing="xy")
    u, v = u.reshape(-1, 1), v.reshape(-1, 1)
    c = np.asarray(patch.corners, np.float64)
    return (1 - u) * (1 - v) * c[0] + u * (1 - v) * c[1] + u * v * c[2] + (1 - u) * v * c[3]


def patch_irradiance(patch: Patch, lights, n: int = 16) -> np.ndarray:
    """(3,) mean unoccluded irradiance over a flat patch (the reference sample) from all lights:
    the mean over an ``n x n`` grid of cell centres (the patch is small against the lights'
    distance; a parallelogram's cells are equal in area)."""
    pts = _patch_grid(patch, n)
    nrm = np.broadcast_to(patch.normal, pts.shape)
    return sum(irradiance(pts, nrm, light)[0] for light in lights).mean(axis=0)


def _pixel_rays(camera: Camera, x0: int, y0: int, x1: int, y1: int) -> np.ndarray:
    """Ray directions (h * w, 3) (z = 1) through the pixel centres of columns x0..x1-1, rows y0..y1-1,
    through the lens model (undistorted)."""
    xs, ys = np.meshgrid(np.arange(x0, x1, dtype=np.float64), np.arange(y0, y1, dtype=np.float64))
    xy = camera.undistort_pixels(np.stack([xs.ravel(), ys.ravel()], axis=1))
    return np.concatenate([xy, np.ones((len(xy), 1))], axis=1)


def _hit_patch(patch: Patch, rays: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Points (N, 3) where rays from the origin meet the patch's plane and whether they fall inside
    its (convex) quad."""
    c = np.asarray(patch.corners, np.float64)
    n = patch.normal
    den = rays @ n
    t = np.divide(np.dot(n, patch.centre), den, out=np.full(len(rays), -1.0), where=np.abs(den) > 1e-12)
    x = rays * t[:, None]
    inside = t > 0
    sign = None
    for k in range(4):
        e = c[(k + 1) % 4] - c[k]
        s = (np.cross(e, x - c[k])) @ n
        if sign is None:
            sign = np.sign(np.dot(np.cross(e, patch.centre - c[k]), n))
        inside &= s * sign >= 0
    return x, inside


def plane_irradiance(camera: Camera, patch: Patch, lights, *, rows: int = 64) -> tuple[np.ndarray, np.ndarray]:
    """The predicted irradiance on the white card at every pixel, for ``calibrate.flat_field``.

    Each pixel centre's ray (undistorted through the lens model) meets the card's plane; where it
    falls inside the card, E is the sum over the lights of :func:`irradiance` there (the channel
    mean: the flat field is normalised per channel, so the lights' common colour cancels).
    Returns E (H, W) float32 (0 off the card) and mask (H, W) bool (the card is seen there).
    Processed ``rows`` image rows at a time.
    """
    w, h = camera.image_size
    e = np.zeros((h, w), np.float32)
    mask = np.zeros((h, w), bool)
    for y0 in range(0, h, rows):
        y1 = min(y0 + rows, h)
        x, inside = _hit_patch(patch, _pixel_rays(camera, 0, y0, w, y1))
        val = np.zeros(len(x))
        if np.any(inside):
            nrm = np.broadcast_to(patch.normal, (int(inside.sum()), 3))
            val[inside] = sum(irradiance(x[inside], nrm, light)[0].mean(axis=1) for light in lights)
        e[y0:y1] = val.reshape(y1 - y0, w)
        mask[y0:y1] = inside.reshape(y1 - y0, w) & (val.reshape(y1 - y0, w) > 0)
    return e, mask


def patch_mask(camera: Camera, patch: Patch, shrink_px: int = 3) -> np.ndarray:
    """(H, W) bool: the pixels whose centre's ray (through the lens model) meets the patch, shrunk
    by ``shrink_px`` pixels (a disk) so that the mask keeps off the patch's blurred edge. Only the
    bounding box of the patch's projected outline is ray-cast."""
    import cv2

    w, h = camera.image_size
    c = np.asarray(patch.corners, np.float64)
    s = np.linspace(0.0, 1.0, 33)[:, None]
    outline = np.concatenate([c[k] + s * (c[(k + 1) % 4] - c[k]) for k in range(4)])
    out = np.zeros((h, w), bool)
    if np.any(outline[:, 2] <= 0):
        raise ValueError("the patch is not in front of the camera")
    px = camera.project(outline)
    pad = 2
    x0 = int(np.clip(np.floor(px[:, 0].min()) - pad, 0, w))
    x1 = int(np.clip(np.ceil(px[:, 0].max()) + pad + 1, 0, w))
    y0 = int(np.clip(np.floor(px[:, 1].min()) - pad, 0, h))
    y1 = int(np.clip(np.ceil(px[:, 1].max()) + pad + 1, 0, h))
    if x1 <= x0 or y1 <= y0:
        return out
    _, inside = _hit_patch(patch, _pixel_rays(camera, x0, y0, x1, y1))
    out[y0:y1, x0:x1] = inside.reshape(y1 - y0, x1 - x0)
    if shrink_px > 0:
        k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * shrink_px + 1, 2 * shrink_px + 1))
        out = cv2.erode(out.astype(np.uint8), k, borderType=cv2.BORDER_CONSTANT, borderValue=0).astype(bool)
    return out
