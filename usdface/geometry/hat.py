"""The target hat's band: an elliptic strap behind its side boards and an arc over the head to its top boards.

Plain arrays only (this floor does not know :class:`usdface.io.capture.Hat`): a target is its
``to_hat`` (4, 4) matrix (board frame to hat frame, the board's printed face looking along its -Z)
and its board's size ``(width, height)`` in millimetres (the board frame's origin is its top-left
corner, +X along the width, +Y down the height). The hat frame: origin at the band's centre, Y up,
+Z towards the face's front, X the subject's left.

The band is the ellipse ``(x / a)^2 + (z / b)^2 = 1`` in the plane ``y = 0`` that passes
``gap_mm`` behind the band boards' centres (least squares over the boards whose printed face is
within 60 degrees of horizontal), as a closed ribbon ``band_mm`` tall and ``thickness_mm`` thick.
Boards facing up (the top targets) sit on a strap arched over the head from one side of the band
to the other, in the plane through their centre across the head.
"""

from __future__ import annotations

import numpy as np


def board_centres(to_hats, sizes_mm):
    """Centres and printed-face normals of boards in the hat frame.

    Parameters
    ----------
    to_hats : (T, 4, 4) float array
    sizes_mm : (T, 2) float array
        Board width and height (the chessboard, mm).

    Returns
    -------
    centres : (T, 3) float array
    normals : (T, 3) float array
        Unit directions the printed faces look along (each board's -Z in the hat frame).
    """
    m = np.asarray(to_hats, np.float64).reshape(-1, 4, 4)
    s = np.asarray(sizes_mm, np.float64).reshape(-1, 2)
    local = np.concatenate([s / 2.0, np.zeros((len(s), 1))], axis=1)
    centres = np.einsum("tij,tj->ti", m[:, :3, :3], local) + m[:, :3, 3]
    return centres, -m[:, :3, 2]


def band_ellipse(to_hats, sizes_mm, gap_mm: float = 4.0, thickness_mm: float = 2.0):
    """The band's inner semi-axes ``(a, b)`` (along X and Z, mm) fitted to the band boards.

    Each band board's centre, moved ``gap_mm + thickness_mm`` back along its normal, should lie on
    the inner ellipse; ``1/a^2`` and ``1/b^2`` are the linear least-squares solution of
    ``x^2 / a^2 + z^2 / b^2 = 1``. With boards only on one axis the other semi-axis equals it (a circle).

    Returns
    -------
    (a, b) : floats
    """
    c, n = board_centres(to_hats, sizes_mm)
    side = np.abs(n[:, 1]) < 0.5
    if not side.any():
        raise ValueError("no band boards (boards whose printed face looks sideways)")
    p = c[side] - (gap_mm + thickness_mm) * n[side]
    A = np.stack([p[:, 0] ** 2, p[:, 2] ** 2], axis=1)
    has_x = np.abs(p[:, 0]).max() > 1e-6
    has_z = np.abs(p[:, 2]).max() > 1e-6
    if has_x and has_z:
        inv, *_ = np.linalg.lstsq(A, np.ones(len(p)), rcond=None)
        if np.all(inv > 0):
            return float(inv[0] ** -0.5), float(inv[1] ** -0.5)
    r = float(np.sqrt((p[:, 0] ** 2 + p[:, 2] ** 2).mean()))
    return r, r


def _ribbon(curve, across, width, thickness, closed):
    """A rectangular-section tube along a polyline: (points (4 S, 3), faces).

    ``curve`` (S, 3) points, ``across`` (S, 3) unit vectors spanning the ribbon's width; the
    thickness goes along ``outward = tangent x across`` normalised towards the curve's outside.
    """
    S = len(curve)
    tangent = np.gradient(curve, axis=0)
    if closed:
        tangent = np.roll(curve, -1, axis=0) - np.roll(curve, 1, axis=0)
    out = np.cross(tangent, across)
    out /= np.linalg.norm(out, axis=1, keepdims=True)
    # outward points away from the curve's centroid
    sign = np.sign(np.einsum("ij,ij->i", out, curve - curve.mean(axis=0)).sum())
    out *= sign if sign != 0 else 1.0
    h = width / 2.0
    ring = np.stack([curve - h * across, curve + h * across, curve + h * across + thickness * out,
                     curve - h * across + thickness * out], axis=1)  # (S, 4, 3): inner-low, inner-high, ...
    points = ring.reshape(-1, 3)
    seg = np.arange(S if closed else S - 1)
    nxt = (seg + 1) % S
    faces = []
    for k in range(4):  # four sides of the section
        a, b = seg * 4 + k, seg * 4 + (k + 1) % 4
        c, d = nxt * 4 + (k + 1) % 4, nxt * 4 + k
        faces.append(np.stack([a, b, c], axis=1))
        faces.append(np.stack([a, c, d], axis=1))
    faces = np.concatenate(faces)
    if not closed:  # end caps
        caps = np.array([[0, 1, 2], [0, 2, 3]])
        faces = np.concatenate([faces, caps[:, ::-1], caps + 4 * (S - 1)])
    return points, faces


def strap_mesh(to_hats, sizes_mm, band_mm: float = 30.0, thickness_mm: float = 2.0, gap_mm: float = 4.0,
               strap_mm: float = 20.0, segments: int = 128):
    """The hat's fabric: the band around the head and the strap over it to the top boards.

    Parameters
    ----------
    to_hats : (T, 4, 4) float array
        Board frame to hat frame of every target.
    sizes_mm : (T, 2) float array
        Each board's chessboard width and height.
    band_mm, thickness_mm : float
        The band's height (along Y) and thickness.
    gap_mm : float
        Space between the band's outer face and a board's back (the mounts).
    strap_mm : float
        Width of the strap over the head.
    segments : int
        Segments of the band's ellipse (the strap gets half as many).

    Returns
    -------
    points : (N, 3) float array, hat frame, mm
    faces : (M, 3) int64 array, outward-facing triangles (closed tubes)
    """
    a, b = band_ellipse(to_hats, sizes_mm, gap_mm, thickness_mm)
    t = np.linspace(0.0, 2.0 * np.pi, int(segments), endpoint=False)
    curve = np.stack([a * np.sin(t), np.zeros_like(t), b * np.cos(t)], axis=1)
    up = np.tile([0.0, 1.0, 0.0], (len(t), 1))
    pts, faces = _ribbon(curve, up, band_mm, thickness_mm, closed=True)
    parts_p, parts_f, n = [pts], [faces], len(pts)
    c, nrm = board_centres(to_hats, sizes_mm)
    for centre, normal in zip(c[nrm[:, 1] >= 0.5], nrm[nrm[:, 1] >= 0.5]):
        z = float(np.clip(centre[2], -0.95 * b, 0.95 * b))
        half = a * np.sqrt(1.0 - (z / b) ** 2)  # the band's half-width at the strap's z
        # the strap's top passes gap + thickness below the board's centre, along its normal
        top = centre - (gap_mm + thickness_mm) * normal
        height = max(float(top[1]), 1.0)
        phi = np.linspace(0.0, np.pi, max(int(segments) // 2, 8))
        arc = np.stack([half * np.cos(phi), height * np.sin(phi), np.full_like(phi, z)], axis=1)
        across = np.tile([0.0, 0.0, 1.0], (len(phi), 1))
        sp, sf = _ribbon(arc, across, strap_mm, thickness_mm, closed=False)
        parts_p.append(sp)
        parts_f.append(sf + n)
        n += len(sp)
    return np.concatenate(parts_p), np.concatenate(parts_f).astype(np.int64)


def plate_quads(to_hats, sizes_mm, margin_mm: float = 10.0):
    """The hat's plates as flat quads (two triangles each) in the hat frame, each board's chessboard
    grown by ``margin_mm`` on every side (its white margin and mount, for occlusion tests: err on the
    large side).

    Returns
    -------
    points : (4 T, 3) float array, mm; faces : (2 T, 3) int64 array
    """
    to_hats = np.asarray(to_hats, np.float64).reshape(-1, 4, 4)
    sizes = np.asarray(sizes_mm, np.float64).reshape(-1, 2)
    m = float(margin_mm)
    w, h = sizes[:, 0], sizes[:, 1]
    local = np.stack([np.stack([-m + 0 * w, -m + 0 * h], 1), np.stack([w + m, -m + 0 * h], 1),
                      np.stack([w + m, h + m], 1), np.stack([-m + 0 * w, h + m], 1)], axis=1)  # (T, 4, 2)
    local = np.concatenate([local, np.zeros(local.shape[:2] + (1,))], axis=2)
    pts = np.einsum("tij,tkj->tki", to_hats[:, :3, :3], local) + to_hats[:, None, :3, 3]
    base = 4 * np.arange(len(to_hats))[:, None]
    faces = np.concatenate([base + [0, 1, 2], base + [0, 2, 3]], axis=0)
    return pts.reshape(-1, 3), faces.astype(np.int64)
