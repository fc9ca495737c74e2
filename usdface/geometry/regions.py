"""Smooth regions of a face, from 3D distances to its FaceMeshAPI features (no UV-space masks).

Shared by the simulator's true albedo (:mod:`usdface.simulators.albedo`) and the albedo stage's
specular map (:mod:`usdface.albedo.specular`): every function takes points on the surface (for a
texture, each texel's point from :func:`usdface.geometry.texels.texel_positions`), the mesh's
points and its features (name -> vertex index, the names of :mod:`usdface.geometry.basemesh`), in
the face frame (millimetres, Y up, the face looking down +Z, X = the subject's left).
"""

from __future__ import annotations

import numpy as np


def gauss(d, sigma):
    """exp(-d^2 / (2 sigma^2)), elementwise."""
    return np.exp(-0.5 * (d / sigma) ** 2)


def segment_distance(p, a, b):
    """Distance (...,) from points p (..., 3) to the segment a-b."""
    ab = b - a
    t = np.clip(((p - a) @ ab) / (ab @ ab), 0.0, 1.0)
    return np.linalg.norm(p - (a + t[..., None] * ab), axis=-1), t


def snap(points, x):
    """The mesh vertex nearest to x (so a derived region centre lies on the skin)."""
    return points[np.argmin(np.linalg.norm(points - x, axis=1))]


def region_weights(positions: np.ndarray, points: np.ndarray, features: dict[str, int]) -> dict[str, np.ndarray]:
    """Smooth region weights in [0, 1] of each texel, from 3D distances to the face's features.

    Parameters
    ----------
    positions : (..., 3) texel surface points, mm; points : (V, 3) mesh points; features : name -> vertex

    Returns
    -------
    dict with ``cheeks``, ``nose``, ``brows``, ``lips``, ``forehead``, ``chin`` (each (...,) float)
    """
    f = {k: points[v] for k, v in features.items()}
    out = {}
    cheeks = np.zeros(positions.shape[:-1])
    for s in ("l", "r"):
        # The cheek's apex: below the outer eye corner, between it, the nostril wing and the zygion.
        centre = snap(points, 0.4 * f[f"exocanthion_{s}"] + 0.4 * f[f"alare_{s}"] + 0.2 * f[f"zygion_{s}"])
        cheeks = np.maximum(cheeks, gauss(np.linalg.norm(positions - centre, axis=-1), 16.0))
    out["cheeks"] = cheeks
    nose_line = segment_distance(positions, 0.5 * (f["nasion"] + f["pronasale"]), f["pronasale"])[0]
    alae = np.minimum(np.linalg.norm(positions - f["alare_l"], axis=-1),
                      np.linalg.norm(positions - f["alare_r"], axis=-1))
    out["nose"] = np.maximum(gauss(nose_line, 9.0), 0.7 * gauss(alae, 6.0))
    brows = np.zeros_like(cheeks)
    for s in ("l", "r"):
        a, b = f[f"brow_inner_{s}"], f[f"brow_outer_{s}"]
        d, t = segment_distance(positions, a, b)
        # A band ~9 mm tall, thinning and fading towards the outer end.
        half = 4.5 - 1.5 * t
        band = np.clip((half + 1.5 - d) / 3.0, 0.0, 1.0)
        brows = np.maximum(brows, band * (1.0 - 0.35 * t))
    out["brows"] = brows
    # The vermilion: an ellipse in the face's (X, Y) plane centred on the stomion, reaching the cheilia
    # sideways and the labialia up and down, near the lips' depth only.
    st = f["stomion"]
    ax = 0.5 * np.linalg.norm(f["cheilion_l"] - f["cheilion_r"])
    up = max(f["labiale_superius"][1] - st[1], 3.0)
    down = max(st[1] - f["labiale_inferius"][1], 3.0)
    dx = (positions[..., 0] - st[0]) / ax
    dy = positions[..., 1] - st[1]
    dy = np.where(dy > 0, dy / up, dy / down)
    # The upper lip's bow: its edge dips towards the corners.
    r = np.sqrt(dx ** 2 + (dy * (1.0 + 0.25 * dx ** 2)) ** 2)
    depth = gauss(np.abs(positions[..., 2] - st[2]), 14.0)
    out["lips"] = np.clip((1.08 - r) / 0.16, 0.0, 1.0) * depth
    out["forehead"] = gauss(np.linalg.norm(positions - (f["glabella"] + [0.0, 25.0, -6.0]), axis=-1), 20.0)
    out["chin"] = gauss(np.linalg.norm(positions - f["pogonion"], axis=-1), 12.0)
    return out
