"""Merging the per-photograph reflectance maps into one albedo map (paper section 5.1).

Each photograph n gives a reflectance estimate r_n at texel m (NaN where it is unusable: not fully
visible, not fully lit, covered by the hat, outside the image). The merged albedo is their weighted
mean, per channel,

    albedo_m = sum_n w_nm r_nm / sum_n w_nm,      w_nm = max(cos theta_i cos theta_e - c, 0)^p

with c = 0.2 and p = 4 as in the paper: a texel seen or lit at a grazing angle (where a small error
in the normal, the registration or the light's position changes the estimate most, and where the
texel's footprint in the image is smallest) counts little, and nothing once cos theta_i cos theta_e
falls to c. The per-texel confidence is the sum of the weights, kept as its own map, with the count
of photographs that contributed. Everything is vectorised over texels; the only loop is over the
photographs (to accumulate without an (N, M, 3) float64 temporary).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

#: The paper's weight parameters: w = max(cos_i cos_e - C, 0)^P.
C = 0.2
P = 4


class Merged(NamedTuple):
    """The merged map over M texels.

    albedo : (M, 3) float32, the weighted mean reflectance (NaN where no photograph counts)
    confidence : (M,) float32, the sum of the weights (0 where no photograph counts)
    count : (M,) int32, the photographs with a weight above 0
    """

    albedo: np.ndarray
    confidence: np.ndarray
    count: np.ndarray


def merge_weights(cos_i, cos_e, usable, c: float = C, p: float = P) -> np.ndarray:
    """The paper's merging weight w = max(cos_i cos_e - c, 0)^p, 0 where not usable.

    Parameters
    ----------
    cos_i, cos_e : (N, M) (or any common shape) cosines of the incidence angle (theta_i, the one the
        reverse mapping chose per texel) and of the viewing angle (theta_e); NaN counts as unusable
    usable : same shape, bool

    Returns
    -------
    (N, M) float64 weights, >= 0
    """
    cos_i = np.asarray(cos_i, np.float64)
    cos_e = np.asarray(cos_e, np.float64)
    usable = np.asarray(usable, bool)
    x = np.nan_to_num(cos_i * cos_e, nan=0.0) - c
    w = np.maximum(x, 0.0) ** p
    return np.where(usable & (x > 0.0), w, 0.0)


class Accumulator:
    """The weighted mean of :func:`merge`, one photograph at a time (the stage maps a photograph, adds
    it and forgets it: an (N, M, 3) stack of 2048^2 maps would hold gigabytes).

    ``add(reflectance (M, C), weight (M,))`` per photograph, then ``result()`` -> :class:`Merged`.
    """

    def __init__(self, m: int, channels: int = 3):
        self.num = np.zeros((int(m), int(channels)))
        self.den = np.zeros(int(m))
        self.count = np.zeros(int(m), np.int32)

    def add(self, reflectance, weight) -> None:
        r = np.asarray(reflectance, np.float64)
        if r.ndim == 1:
            r = r[:, None]
        w = np.asarray(weight, np.float64)
        if r.shape != self.num.shape or w.shape != self.den.shape:
            raise ValueError(f"merge: a map of {r.shape} with weights {w.shape}, expected {self.num.shape}")
        ok = np.isfinite(r).all(axis=1)
        w = np.where(ok, np.maximum(w, 0.0), 0.0)
        self.num += w[:, None] * np.where(ok[:, None], r, 0.0)
        self.den += w
        self.count += w > 0.0

    def result(self) -> Merged:
        with np.errstate(invalid="ignore", divide="ignore"):
            albedo = np.where(self.den[:, None] > 0.0, self.num / self.den[:, None], np.nan)
        return Merged(albedo.astype(np.float32), self.den.astype(np.float32), self.count.copy())


def merge(reflectances, weights) -> Merged:
    """The weighted mean, per channel, of the per-photograph reflectance maps.

    Parameters
    ----------
    reflectances : (N, M, C) reflectance per photograph and texel, NaN where unusable (a texel whose
        estimate is NaN in any channel gets weight 0 in that photograph)
    weights : (N, M), from :func:`merge_weights`

    Returns
    -------
    :class:`Merged` (albedo (M, C) float32, confidence (M,) float32, count (M,) int32)
    """
    weights = np.asarray(weights, np.float64)
    n, m = weights.shape
    if len(reflectances) != n:
        raise ValueError(f"merge: {len(reflectances)} reflectance maps but {n} weight rows")
    acc = None
    for k in range(n):  # a loop over photographs, each vectorised over texels
        r = np.asarray(reflectances[k], np.float64)
        if acc is None:
            acc = Accumulator(m, 1 if r.ndim == 1 else r.shape[1])
        acc.add(r, weights[k])
    return acc.result()


def merge_photo_maps(maps, c: float = C, p: float = P) -> Merged:
    """:func:`merge` over per-photograph maps with ``reflectance`` (M, 3), ``cos_i`` (M,),
    ``cos_e`` (M,) and ``usable`` (M,) fields (the reverse mapping's ``PhotoMap``), one at a time."""
    maps = list(maps)
    if not maps:
        raise ValueError("merge_photo_maps: no photographs")
    weights = np.stack([merge_weights(pm.cos_i, pm.cos_e, pm.usable, c, p) for pm in maps])
    return merge([pm.reflectance for pm in maps], weights)


def scatter(index, values, size: int, fill=np.nan) -> np.ndarray:
    """Texel values (M, ...) at flat texel indices (M,) (row * size + col) as a (size, size, ...) image,
    ``fill`` elsewhere."""
    values = np.asarray(values)
    out = np.full((size * size,) + values.shape[1:], fill, dtype=np.result_type(values.dtype, np.float32))
    out[np.asarray(index, np.int64)] = values
    return out.reshape((size, size) + values.shape[1:])
