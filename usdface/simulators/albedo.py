"""The photo-capture simulator's ground truth: a subject's true albedo texture.

A seeded, spatially varying diffuse reflectance (linear sRGB, the Lambertian rho_d) on the skin's
UV chart (the eyes stage's stitched ``/Face/Skin/Mesh``), the texture the albedo stage (issue 12,
paper section 5.1) must recover from photographs. Regions are defined on the face, not in UV
space: every texel's 3D point comes from :func:`usdface.geometry.texels.texel_positions`, and
the regions are smooth functions of 3D distance to the mesh's FaceMeshAPI features:

- base tone: a seeded blend of two measured skin reflectances (below), times a brightness;
- redness (haemoglobin: green and blue absorbed) on the cheeks and the nose;
- darker, browner brows along brow_inner -> brow_outer, with a hair-like streak texture;
- redder, darker lips inside the vermilion (an ellipse through the cheilia and labialia);
- freckles: seeded small dark brown spots, densest on the nose and cheeks;
- a few blemishes (larger red spots);
- low-frequency mottling (random 3D sinusoids, wavelengths 12-45 mm).

Measured ranges used (linear sRGB reflectance):

- ``SKIN_RHO_D`` of :mod:`usdface.shading.skin`, (0.428, 0.301, 0.331): the diffuse term of the
  measured Lafortune skin fit (pbrt's skin, thought to be the Cornell measurements of Marschner
  et al. 1999), the render's measured rho_d;
- ColorChecker "light skin" (colour-science's ``ColorChecker24 - After November 2014``, xyY to
  linear sRGB with Bradford adaptation): (0.560, 0.277, 0.211), a measured light-skin reflectance;
- every texel is kept inside ``ALBEDO_MIN``..``ALBEDO_MAX`` = (0.30, 0.15, 0.10)..(0.70, 0.50, 0.40)
  (red, green, blue), the span of light-to-medium skin diffuse albedo, brows and lips included
  (the measured dark-skin patch, (0.174, 0.079, 0.053), lies below it: the simulator's subjects
  are light-to-medium skinned, like the paper's).
"""

from __future__ import annotations

import numpy as np

# region_weights moved to usdface.geometry.regions (the albedo stage's specular map uses it too);
# it and its helpers stay importable from here under their old names.
from usdface.geometry.regions import gauss as _gauss  # noqa: F401
from usdface.geometry.regions import region_weights
from usdface.geometry.regions import segment_distance as _segment_distance  # noqa: F401
from usdface.geometry.regions import snap as _snap  # noqa: F401
from usdface.geometry.texels import texel_positions

#: The measured Lafortune skin fit's diffuse reflectance (copied from usdface.shading.skin.SKIN_RHO_D).
LAFORTUNE_RHO_D = np.array([0.428425, 0.301341, 0.331054])
#: ColorChecker "light skin" in linear sRGB (colour-science, see the module docstring).
COLORCHECKER_LIGHT_SKIN = np.array([0.559784, 0.277447, 0.210892])
#: The span every texel stays in (linear sRGB reflectance).
ALBEDO_MIN = np.array([0.30, 0.15, 0.10])
ALBEDO_MAX = np.array([0.70, 0.50, 0.40])

#: Colour changes, as multipliers of (R, G, B) at full strength. Haemoglobin absorbs green and
#: blue (redness); melanin and hair absorb blue most (brows, freckles).
REDNESS = np.array([1.04, 0.78, 0.82])
BROW = np.array([0.58, 0.50, 0.45])
LIPS = np.array([1.0, 0.56, 0.66])
FRECKLE = np.array([0.80, 0.70, 0.62])
BLEMISH = np.array([1.05, 0.72, 0.75])


def _mottling(rng, positions, n=24):
    """Low-frequency noise (...,) in about [-1, 1]: a sum of random 3D sinusoids (wavelengths 12-45 mm)."""
    d = rng.normal(size=(n, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    k = 2 * np.pi / rng.uniform(12.0, 45.0, n)
    phase = rng.uniform(0, 2 * np.pi, n)
    amp = rng.uniform(0.5, 1.0, n)
    flat = positions.reshape(-1, 3)
    out = np.zeros(len(flat))
    for i in range(n):  # a loop over the few sinusoids, each vectorised over all texels
        out += amp[i] * np.sin(flat @ (d[i] * k[i]) + phase[i])
    return (out / np.sqrt(0.5 * (amp ** 2).sum()) / 2.0).reshape(positions.shape[:-1])


def _spots(rng, positions, mask, density, n, radius):
    """Seeded spots on the surface: centres drawn from the covered texels with probability ~ density.

    Returns the (...,) strength in [0, 1] (a soft disc per spot, the maximum over spots) and the
    (n, 3) centres.
    """
    from scipy.spatial import cKDTree

    flat = positions[mask]
    p = density[mask].astype(np.float64)
    p = p / p.sum()
    centres = flat[rng.choice(len(flat), size=n, p=p)]
    radii = rng.uniform(*radius, n)
    strength = rng.uniform(0.5, 1.0, n)
    tree = cKDTree(centres)
    dist, idx = tree.query(flat, k=4, distance_upper_bound=2.0 * radius[1])
    ok = np.isfinite(dist)
    idx_c = np.where(ok, idx, 0)
    val = np.where(ok, strength[idx_c] * np.clip(1.5 - dist / radii[idx_c], 0.0, 1.0) ** 1.5, 0.0)
    out = np.zeros(mask.shape)
    out[mask] = np.minimum(val.max(axis=1), 1.0)
    return out, centres


def albedo_layers(seed, positions, mask, points, features) -> dict[str, np.ndarray]:
    """The true albedo's parts at texel points (see :func:`true_albedo`).

    Returns
    -------
    dict: ``albedo`` (size, size, 3) float32, ``base`` (3,), region weights (:func:`region_weights`),
    ``freckles`` / ``blemishes`` (size, size) strengths, ``freckle_centres`` (N, 3) mm,
    ``mottling`` (size, size)
    """
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), 0xA1BED0]))
    # Base tone: between the two measured skins, a brightness of 0.9-1.15.
    w = rng.uniform(0.0, 1.0)
    base = ((1 - w) * LAFORTUNE_RHO_D + w * COLORCHECKER_LIGHT_SKIN) * rng.uniform(0.9, 1.15)
    regions = region_weights(positions, points, features)
    rgb = np.broadcast_to(base, positions.shape).copy()

    def tint(weight, colour, strength=1.0):
        rgb[...] *= 1.0 + (strength * weight)[..., None] * (np.asarray(colour) - 1.0)

    mott = _mottling(rng, positions)
    # Mottling: +-5 % brightness with a slight haemoglobin tint where brighter-red.
    rgb *= (1.0 + 0.05 * mott)[..., None]
    tint(np.clip(mott, 0, 1), REDNESS, 0.25)
    tint(np.clip(regions["cheeks"] + regions["nose"], 0.0, 1.0), REDNESS, rng.uniform(0.7, 1.0))
    density = 0.05 + np.clip(regions["nose"] + regions["cheeks"], 0.0, 1.0)
    n_freckles = int(rng.integers(350, 600))
    freckles, centres = _spots(rng, positions, mask, density, n_freckles, (0.5, 1.3))
    tint(freckles, FRECKLE, 1.0)
    blem_density = 0.3 + regions["chin"] + regions["forehead"] + regions["cheeks"]
    blemishes, _ = _spots(rng, positions, mask, blem_density, int(rng.integers(3, 7)), (1.5, 3.0))
    tint(blemishes, BLEMISH, 1.0)
    # Brows: hair streaks along the brow (a fine 3D sinusoid across it) modulate the darkening.
    streak = 0.75 + 0.25 * np.sin(positions @ np.array([0.9, 0.3, 0.0]) * 2.2)
    tint(regions["brows"] * streak, BROW, rng.uniform(0.85, 1.0))
    tint(regions["lips"], LIPS, rng.uniform(0.85, 1.0))
    rgb = np.clip(rgb, ALBEDO_MIN, ALBEDO_MAX)
    rgb[~mask] = 0.0
    return {"albedo": rgb.astype(np.float32), "base": base, **regions, "freckles": freckles,
            "blemishes": blemishes, "freckle_centres": centres, "mottling": mott}


def true_albedo(seed: int, size: int = 1024, uv=None, features=None, points=None, faces=None,
                uv_indices=None) -> tuple[np.ndarray, np.ndarray]:
    """A subject's true albedo texture on the skin's UV chart, seeded and deterministic.

    Parameters
    ----------
    seed : int
    size : int, texels per side
    uv : (N, 2) ``primvars:st`` values; uv_indices : (F, 3) face-varying indices into ``uv``
        (None when ``uv`` is per vertex)
    features : dict name -> vertex index (FaceMeshAPI; needs the brow, eye-corner, nose, lip,
        zygion, glabella and pogonion features)
    points : (V, 3) mm; faces : (F, 3)

    Returns
    -------
    albedo : (size, size, 3) float32 linear sRGB reflectance, 0 outside the chart
    mask : (size, size) bool, the texels inside the chart
    """
    if uv is None or features is None or points is None or faces is None:
        raise ValueError("true_albedo needs uv, features, points and faces")
    tm = texel_positions(uv, uv_indices, points, faces, size)
    layers = albedo_layers(seed, tm.positions, tm.mask, np.asarray(points, np.float64), features)
    return layers["albedo"], tm.mask


def write_true_albedo(path, albedo: np.ndarray, metadata: dict | None = None):
    """Write the true albedo as a linear float32 EXR (no timestamp: the same texture, the same bytes)."""
    from usdface.io.image import write_exr

    return write_exr(albedo, path, metadata={"content": "true albedo (linear sRGB reflectance)",
                                             **(metadata or {})}, timestamp=False)
