"""Photometric calibration for the albedo measurement (paper section 5.1): pure numpy functions.

* the camera response by Debevec & Malik (SIGGRAPH 1997) from a bracket of exposures
  (:func:`recover_response`, our own sparse least-squares solve; :func:`opencv_response` runs
  OpenCV's ``createCalibrateDebevec`` on the same bracket for comparison), :func:`linearise` and
  :func:`merge_hdr`;
* the flat field from a white-card photograph (:func:`flat_field`, :func:`apply_flat_field`);
* the absolute scale and per-photograph light drift from a reference sample of known reflectance
  (:func:`colourchecker_reflectance`, :func:`measure_patch`, :func:`reference_scale`);
* the response corrected between the codes of a grey scale beside the reference sample
  (:func:`grey_scale_correction`, :func:`corrected_response`): a bracket's solve leaves the curve's
  shape a few per cent off across the codes of the skin (2.2 % between the reference's codes and the
  skin's, measured on the simulator: the map's largest error, issue 27), which known reflectances at
  those codes measure directly.

A response is the inverse camera response as a (256, C) lookup: the relative linear exposure
exp g_c(z) of code z in channel c, normalised at mid-grey (g_c(128) = 0 in every channel). Debevec
& Malik recover g only up to an additive constant per channel, so the white balance and the
absolute scale are left to the reference sample.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from usdface.errors import UsdFaceError

MID = 128
"""The code the response is normalised at (exp g(MID) = 1)."""


def hat_weight(z_min: int = 5, z_max: int = 250) -> np.ndarray:
    """Debevec & Malik's hat weighting w(z) (256,) in [0, 1]: min(z - z_min, z_max - z), zero at and
    outside [z_min, z_max] so codes next to 0 and 255 (clipping, JPEG ringing around it) count
    nothing, normalised to a peak of 1."""
    z = np.arange(256, dtype=np.float64)
    w = np.clip(np.minimum(z - z_min, z_max - z), 0.0, None)
    return w / w.max()


def _smooth_sample_mask(images: np.ndarray, channel: int, max_gradient: float) -> np.ndarray:
    """(H, W) bool: pixels whose local gradient in ``channel`` is at most ``max_gradient`` codes per
    pixel in every exposure, so a slight misalignment between exposures moves them little."""
    import cv2

    ok = np.ones(images.shape[1:3], dtype=bool)
    for img in images:
        c = cv2.GaussianBlur(img[..., channel].astype(np.float32), (0, 0), 1.0)
        gx = cv2.Sobel(c, cv2.CV_32F, 1, 0, ksize=3) / 8.0
        gy = cv2.Sobel(c, cv2.CV_32F, 0, 1, ksize=3) / 8.0
        # The 5x5 neighbourhood's largest gradient: a shift of up to about 2 px stays on the flat part.
        g = cv2.dilate(np.hypot(gx, gy), np.ones((5, 5), np.uint8))
        ok &= g <= max_gradient
    ok[:3, :] = ok[-3:, :] = False
    ok[:, :3] = ok[:, -3:] = False
    return ok


def select_samples(images: np.ndarray, channel: int, n_samples: int, rng: np.random.Generator, *,
                   max_gradient: float = 5.0, intensity_bins: int = 96, grid: int = 16,
                   usable: np.ndarray | None = None, monotone_tolerance: int | None = None,
                   order: np.ndarray | None = None, z_range: tuple[int, int] = (5, 250)) -> np.ndarray:
    """Flat indices (N,) of sample pixels for one channel, well spread in intensity and in space and
    taken from smooth regions.

    Candidates are pixels flat in every exposure (:func:`_smooth_sample_mask`; relaxed to the
    flattest 20 % when too few are flat). They are binned by their summed code over the exposures
    (a monotone proxy of scene radiance, so the whole bracket's range is covered evenly) and by a
    ``grid`` x ``grid`` spatial cell; one pixel per (intensity bin, cell) in a seeded random order,
    then an equal share per intensity bin. ``usable`` (P, H*W) bool, optional: observations that
    count (a pixel needs two usable, unclipped ones); ``monotone_tolerance`` with ``order`` (the
    exposures' indices by increasing time): pixels whose usable codes fall by more than that as the
    exposure grows are left out (they moved between exposures). ``z_range``: codes strictly inside it
    are unclipped.
    """
    p, h, w = images.shape[:3]
    mask = _smooth_sample_mask(images, channel, max_gradient)
    if mask.sum() < 4 * n_samples:
        import cv2

        g = np.zeros((h, w), np.float32)
        for img in images:
            c = cv2.GaussianBlur(img[..., channel].astype(np.float32), (0, 0), 1.0)
            g = np.maximum(g, np.abs(cv2.Laplacian(c, cv2.CV_32F)))
        mask = g <= np.quantile(g, 0.2)
    idx = np.flatnonzero(mask.ravel())
    total = images[..., channel].reshape(p, -1)[:, idx].astype(np.int64).sum(axis=0)
    # Pixels clipped or black in all exposures say nothing about g.
    z_all = images[..., channel].reshape(p, -1)[:, idx]
    ok_obs = (z_all > z_range[0]) & (z_all < z_range[1])
    if usable is not None:
        ok_obs &= usable[:, idx]
    informative = ok_obs.sum(axis=0) >= 2
    if monotone_tolerance is not None and order is not None:
        # Codes of the usable observations in order of exposure: each at least the previous one's
        # (minus the tolerance); unusable ones carry the running maximum so they never fail the test.
        zo = np.where(ok_obs[order], z_all[order].astype(np.int64), -1)
        run = np.maximum.accumulate(zo, axis=0)
        informative &= ~np.any(ok_obs[order] & (zo < run - monotone_tolerance), axis=0)
    idx, total = idx[informative], total[informative]
    if idx.size == 0:
        raise ValueError("no pixel of the bracket is unclipped in two exposures")
    ibin = np.minimum(total * intensity_bins // (255 * p + 1), intensity_bins - 1)
    ys, xs = np.divmod(idx, w)
    cell = (ys * grid // h) * grid + xs * grid // w
    # Priority: the k-th pixel of an (intensity bin, cell) pair in a seeded random order comes after
    # every pair's (k-1)-th, so each bin's share is spread over the cells first.
    order = rng.permutation(idx.size)
    key = ibin[order] * grid * grid + cell[order]
    srt = np.argsort(key, kind="stable")
    ks = key[srt]
    rank_in_key = np.empty(idx.size, dtype=np.int64)
    rank_in_key[srt] = np.arange(idx.size) - np.searchsorted(ks, ks)
    b = ibin[order]
    # An equal share per intensity bin: the smallest cap that gives n_samples in all.
    counts = np.bincount(b, minlength=intensity_bins)
    caps = np.arange(1, counts.max() + 1)
    totals = np.minimum(counts[None, :], caps[:, None]).sum(axis=1)
    per_bin = caps[min(np.searchsorted(totals, n_samples), caps.size - 1)]
    srt = np.lexsort((rank_in_key, b))
    bs = b[srt]
    rank = np.empty(idx.size, dtype=np.int64)
    rank[srt] = np.arange(idx.size) - np.searchsorted(bs, bs)
    chosen = order
    return idx[chosen[rank < per_bin]]


def solve_g(z: np.ndarray, log_times: np.ndarray, lam: float, weight: np.ndarray, *,
            log_axis: bool = False, valid: np.ndarray | None = None) -> np.ndarray:
    """Debevec & Malik's least squares for one channel: minimise

        sum_ij [w(Z_ij) (g(Z_ij) - ln E_i - ln dt_j)]^2 + lam^2 n sum_z [w_s(z) g''(z)]^2

    over g (256,) and ln E_i, with g(MID) = 0; ``z`` (N, P) integer codes, ``log_times`` (P,),
    ``weight`` the hat w (256,), n = (number of data terms) / 254 so ``lam`` does not depend on the
    sample count, w_s = max(w, 0.05) so g extrapolates smoothly into the clipped ends (``log_axis``:
    penalise d^2 g / d(ln z)^2 instead, measured no better on the simulator); ``valid`` (N, P) bool,
    optional: observations to use (False: weight 0, e.g. next to clipping). Solved by the sparse
    normal equations (scipy.sparse.linalg.spsolve). Returns g (256,)."""
    import scipy.sparse as sp
    from scipy.sparse.linalg import spsolve

    n, p = z.shape
    wz = weight[z]
    if valid is not None:
        wz = np.where(valid, wz, 0.0)
    i, j = np.nonzero(wz > 0)
    k = np.arange(i.size)
    wk = wz[i, j]
    data_rows = np.concatenate([k, k])
    data_cols = np.concatenate([z[i, j], 256 + i])
    data_vals = np.concatenate([wk, -wk])
    b_data = wk * log_times[j]
    zz = np.arange(1, 255)
    scale = lam * np.sqrt(max(i.size, 1) / 254.0) * np.maximum(weight[zz], 0.05)
    srow = i.size + np.arange(zz.size)
    rows = np.concatenate([data_rows, np.repeat(srow, 3), [i.size + zz.size]])
    cols = np.concatenate([data_cols, np.stack([zz - 1, zz, zz + 1], 1).ravel(), [MID]])
    if log_axis:
        # d^2 g / d(ln z)^2 = z^2 g'' + z g' (scaled to g'' at MID): zero for a power-law toe, the
        # shape a camera's response has near black, so the smoothing does not bend it.
        zf = zz[:, None].astype(np.float64)
        stencil = (zf ** 2 * np.array([1.0, -2.0, 1.0]) + zf * np.array([-0.5, 0.0, 0.5])) / MID ** 2
    else:
        stencil = np.broadcast_to(np.array([1.0, -2.0, 1.0]), (zz.size, 3))
    vals = np.concatenate([data_vals, (scale[:, None] * stencil).ravel(),
                           [np.sqrt(max(i.size, 1))]])
    a = sp.csr_matrix((vals, (rows, cols)), shape=(i.size + zz.size + 1, 256 + n))
    b = np.concatenate([b_data, np.zeros(zz.size + 1)])
    # Samples with no weighted observation have no equation: pin their ln E to 0 (their column is empty).
    ata = (a.T @ a).tocsc() + sp.diags(np.r_[np.zeros(256), np.where(np.bincount(i, minlength=n) == 0, 1.0, 0.0)])
    x = spsolve(ata, a.T @ b)
    g = x[:256]
    # Normalise at mid-grey through a quadratic fitted to g over MID +- 16: the single code's value
    # carries that code's own noise, which would otherwise shift the whole curve.
    zz = np.arange(MID - 16, MID + 17)
    return g - np.polyval(np.polyfit(zz - MID, g[zz], 2), 0.0)


def recover_response(images, times, *, n_samples: int = 3000, lam: float = 10.0, seed: int = 0,
                     z_min: int = 2, z_max: int = 250, max_gradient: float = 5.0, align: bool = True,
                     clip_margin: int = 4, clip_code: int = 250, monotone_tolerance: int = 6,
                     log_axis: bool = False) -> np.ndarray:
    """The inverse camera response from a bracket (Debevec & Malik 1997, section 2.1).

    ``images``: P exposures of one scene, each (H, W, C) or (H, W) uint8, in any order; ``times``
    (P,) exposure times (any common unit; EXIF labels through :func:`shutter_times`). Robust to a
    real hand-held camera's bracket:

    * ``align``: the exposures are aligned by integer translations (median-threshold bitmaps,
      :func:`align_bracket`; the residual sub-pixel shift is what the gradient limit is for);
    * samples from smooth regions well spread in intensity and space (:func:`select_samples`), no
      steeper than ``max_gradient`` codes per pixel in any exposure (edges, sharpening halos);
    * an observation is dropped when any channel of that exposure is clipped (>= ``clip_code``)
      within ``clip_margin`` pixels (camera JPEG processing, chroma subsampling and
      blooming corrupt the codes next to clipped areas), and a sample whose codes fall by more than
      ``monotone_tolerance`` as the exposure grows (something moved) is dropped altogether;
    * the hat-weighted least squares with a second-derivative smoothness term (:func:`solve_g`),
      g(MID) = 0. The hat starts at ``z_min`` = 2 (not 5): with little weight on the shadows the
      smoothness term straightens the toe (-15 % at code 10 on the simulator's 5-exposure brackets;
      about -2 % with 2: benchmarks/response.py).

    Returns the (256, C) float64 lookup exp g_c(z) of relative linear exposure, 1 at mid-grey in
    every channel.
    """
    stack = _as_stack(images)
    times = np.asarray(times, dtype=np.float64)
    if times.shape != (stack.shape[0],) or np.any(~np.isfinite(times)) or np.any(times <= 0):
        raise ValueError(f"need {stack.shape[0]} positive exposure times, got {times!r}")
    if align:
        stack, _ = align_bracket(stack)
    rng = np.random.default_rng(np.random.SeedSequence(seed))
    weight = hat_weight(z_min, z_max)
    p, h, w, c = stack.shape
    near_clip = _near_clipped(stack, clip_margin, clip_code, z_min).reshape(p, -1)   # (P, H*W)
    order = np.argsort(times, kind="stable")
    out = np.empty((256, c))
    for ch in range(c):
        idx = select_samples(stack, ch, n_samples, rng, max_gradient=max_gradient,
                             usable=~near_clip, monotone_tolerance=monotone_tolerance, order=order,
                             z_range=(z_min, z_max))
        z = stack[..., ch].reshape(p, -1)[:, idx].T.astype(np.int64)
        out[:, ch] = np.exp(solve_g(z, np.log(times), lam, weight, valid=~near_clip[:, idx].T, log_axis=log_axis))
    return out


def _near_clipped(stack: np.ndarray, margin: int, clip_code: int, z_min: int) -> np.ndarray:
    """(P, H, W) bool: pixels of each exposure within ``margin`` pixels of a code >= ``clip_code`` in any
    channel (saturation bleeds into its neighbours through demosaicing, chroma subsampling and
    ringing; black does not, and the hat weight already ignores codes <= ``z_min``)."""
    import cv2

    clipped = np.any(stack >= clip_code, axis=-1).astype(np.uint8)
    if margin <= 0:
        return clipped.astype(bool)
    k = np.ones((2 * margin + 1, 2 * margin + 1), np.uint8)
    return np.stack([cv2.dilate(m, k) for m in clipped]).astype(bool)


def align_bracket(images, *, max_bits: int = 6, exclude: int = 4) -> tuple[np.ndarray, np.ndarray]:
    """Align the exposures of a hand-held bracket by integer translations (Ward's median-threshold
    bitmaps, OpenCV's ``AlignMTB.calculateShift``, which does not depend on the exposure), each to the
    middle exposure (by index), and crop every exposure to the part all of them see.

    ``images`` P (H, W[, C]) uint8; ``max_bits``: the pyramid depth (shifts up to 2**max_bits px);
    ``exclude``: codes within this of the median are ignored (noise). Returns the (P, H', W', C)
    uint8 aligned stack and the (P, 2) integer shifts (dx, dy) that move each exposure's content onto
    the middle one's (aligned_j(x, y) = image_j(x - dx, y - dy), before the crop)."""
    import cv2

    stack = _as_stack(images)
    p, h, w, c = stack.shape
    grey = [s[..., 0] if c == 1 else cv2.cvtColor(np.ascontiguousarray(s[..., :3]), cv2.COLOR_RGB2GRAY)
            for s in stack]
    # A hand-held bracket moves a few pixels; the pyramid may not look further than 1/16 of the image
    # (on a small image the coarsest levels are a few pixels wide and their "shifts" are noise)
    max_bits = int(min(max_bits, max(0, np.floor(np.log2(max(min(h, w), 1) / 16.0)))))
    mtb = cv2.createAlignMTB(max_bits, exclude, False)
    ref = p // 2
    shifts = np.zeros((p, 2), np.int64)
    for j in range(p):  # a loop over the bracket's few exposures
        if j != ref:
            shifts[j] = mtb.calculateShift(grey[ref], grey[j])
    if not shifts.any():
        return stack, shifts
    lo = np.maximum(shifts.max(axis=0), 0)
    hi = np.maximum(-shifts.min(axis=0), 0)
    if lo[0] + hi[0] >= w // 2 or lo[1] + hi[1] >= h // 2:
        raise ValueError(f"the exposures are shifted by up to {np.abs(shifts).max()} pixels: not one scene")
    out = np.empty((p, h - lo[1] - hi[1], w - lo[0] - hi[0], c), np.uint8)
    for j in range(p):
        dx, dy = shifts[j]
        # Cropped pixel (x, y) is the aligned (x + lo_x, y + lo_y), i.e. exposure j's (x + lo_x - dx, ...).
        y0, x0 = lo[1] - dy, lo[0] - dx
        out[j] = stack[j, y0:y0 + out.shape[1], x0:x0 + out.shape[2]]
    return out, shifts


def shutter_times(labels, step: float = 1.0 / 3.0) -> np.ndarray:
    """The true exposure times (P,) of a camera's nominal shutter-speed labels (EXIF ``ExposureTime``
    as written by most cameras: 1/60, 1/15, 1/125 ...): cameras step the shutter in exact fractions of
    a stop of 1 s (``step`` 1/3, or 1/2 on some bodies), and label 2**-6 s "1/60" and 2**-4 s "1/15",
    so a bracket's label ratios can be off by 7 % (1/15 : 1/4 is 3.75, the shutter's is 4). Each
    label is rounded to the nearest ``step`` stop; ``step`` None (or 0) keeps them as they are."""
    t = np.asarray(labels, dtype=np.float64)
    if not step:
        return t
    return np.exp2(np.round(np.log2(t) / step) * step)


def opencv_response(images, times, *, samples: int = 70, lam: float = 10.0, random: bool = False) -> np.ndarray:
    """OpenCV's ``createCalibrateDebevec`` on the same bracket, as a (256, C) lookup normalised at
    mid-grey like :func:`recover_response` (OpenCV also fixes g(128) = 0). For comparison."""
    import cv2

    stack = _as_stack(images)
    if stack.shape[-1] == 1:
        stack = np.repeat(stack, 3, axis=-1)[..., :3]
    cal = cv2.createCalibrateDebevec(samples=samples, lambda_=lam, random=random)
    resp = cal.process([np.ascontiguousarray(s) for s in stack], np.asarray(times, dtype=np.float32))
    resp = np.asarray(resp, dtype=np.float64).reshape(256, -1)
    resp = resp / resp[MID]
    return resp[:, :_as_stack(images).shape[-1]]


def _as_stack(images) -> np.ndarray:
    """P images (H, W[, C]) uint8 -> (P, H, W, C) uint8."""
    stack = np.stack([np.asarray(im) for im in images])
    if stack.dtype != np.uint8:
        raise ValueError(f"bracket images must be 8-bit, got {stack.dtype}")
    if stack.ndim == 3:
        stack = stack[..., None]
    if stack.shape[0] < 2:
        raise ValueError("a bracket needs at least two exposures")
    return stack


def linearise(image: np.ndarray, response: np.ndarray) -> np.ndarray:
    """The relative linear exposure (H, W, C) float32 of an 8-bit ``image`` (H, W, C) or (H, W)
    through ``response`` (256, C): response[image[..., c], c]."""
    image = np.asarray(image)
    if image.dtype != np.uint8:
        raise ValueError(f"linearise needs an 8-bit image, got {image.dtype}")
    response = np.asarray(response, dtype=np.float32)
    if image.ndim == 2:
        return response[image, 0]
    return response[image, np.arange(image.shape[-1])]


def merge_hdr(images, times, response: np.ndarray, *, z_min: int = 5, z_max: int = 250) -> np.ndarray:
    """The weighted radiance map (Debevec & Malik equation 6):

        ln E = sum_j w(Z_j) (g(Z_j) - ln dt_j) / sum_j w(Z_j)

    ``images`` P (H, W, C) uint8, ``times`` (P,), ``response`` (256, C) (exp g). Pixels no exposure
    weights (clipped or black in all) take the shortest exposure where that is bright, the longest
    where it is dark. Returns (H, W, C) float32 relative radiance."""
    stack = _as_stack(images)
    times = np.asarray(times, dtype=np.float64)
    g = np.log(np.maximum(np.asarray(response, dtype=np.float64), 1e-30))
    w = hat_weight(z_min, z_max)
    ch = np.arange(stack.shape[-1])
    num = np.zeros(stack.shape[1:], np.float64)
    den = np.zeros(stack.shape[1:], np.float64)
    for img, t in zip(stack, times):
        wj = w[img]
        num += wj * (g[img, ch] - np.log(t))
        den += wj
    short, long_ = stack[np.argmin(times)], stack[np.argmax(times)]
    fallback = np.where(short >= MID, g[short, ch] - np.log(times.min()), g[long_, ch] - np.log(times.max()))
    log_e = np.where(den > 0, num / np.maximum(den, 1e-12), fallback)
    return np.exp(log_e).astype(np.float32)


def flat_field(card_linear: np.ndarray, predicted_irradiance: np.ndarray, *, mask: np.ndarray | None = None,
               degree: int = 8, sigma: float | None = None, step: int = 3) -> np.ndarray:
    """The flat field from a white-card photograph: F = card / predicted, smoothed, F(centre) = 1.

    ``card_linear`` (H, W, C) or (H, W): the linearised card photograph; ``predicted_irradiance``
    (H, W): the irradiance the light model predicts on the card (inverse-square law, cosines), so
    the fall-off the albedo stage computes itself is not counted twice; ``mask`` (H, W) bool: where
    the card is seen. F is the least-squares 2-D polynomial of total ``degree`` in coordinates
    normalised to [-1, 1] (fitted on every ``step``-th pixel), or, with ``sigma``, a normalised
    Gaussian convolution of that width in pixels. Returns (H, W, C) (or (H, W)) float32, 1 at the
    image centre ((H-1)/2, (W-1)/2)."""
    card = np.asarray(card_linear, dtype=np.float64)
    squeeze = card.ndim == 2
    if squeeze:
        card = card[..., None]
    h, w, c = card.shape
    pred = np.asarray(predicted_irradiance, dtype=np.float64)
    if pred.shape != (h, w):
        raise ValueError(f"predicted irradiance is {pred.shape}, the card photograph {(h, w)}")
    valid = (pred > 0) & np.all(np.isfinite(card), axis=-1) & np.all(card > 0, axis=-1)
    if mask is not None:
        valid &= np.asarray(mask, dtype=bool)
    ratio = np.where(valid[..., None], card / np.where(pred > 0, pred, 1.0)[..., None], 0.0)
    cy, cx = (h - 1) / 2.0, (w - 1) / 2.0
    if sigma is None:
        ys = (np.arange(h) - cy) / max(cy, 1.0)
        xs = (np.arange(w) - cx) / max(cx, 1.0)
        powers = [(a, b) for a in range(degree + 1) for b in range(degree + 1 - a)]
        vy = ys[:, None] ** np.arange(degree + 1)   # (H, D+1)
        vx = xs[:, None] ** np.arange(degree + 1)   # (W, D+1)
        sub = np.zeros((h, w), bool)
        sub[::step, ::step] = True
        yi, xi = np.nonzero(valid & sub)
        if yi.size < 4 * len(powers):
            raise ValueError("too few card pixels for the flat-field fit")
        design = np.stack([vy[yi, a] * vx[xi, b] for a, b in powers], axis=1)
        coef, *_ = np.linalg.lstsq(design, ratio[yi, xi], rcond=None)   # (T, C)
        fit = np.empty((h, w, c))
        for ch in range(c):
            cm = np.zeros((degree + 1, degree + 1))
            for t, (a, b) in enumerate(powers):
                cm[a, b] = coef[t, ch]
            fit[..., ch] = vy @ cm @ vx.T
        centre = np.array([sum(coef[t] * (0.0 ** a) * (0.0 ** b) for t, (a, b) in enumerate(powers))]).reshape(c)
    else:
        from scipy.ndimage import gaussian_filter

        wgt = gaussian_filter(valid.astype(np.float64), sigma, mode="nearest")
        fit = np.stack([gaussian_filter(ratio[..., ch], sigma, mode="nearest") for ch in range(c)], -1)
        fit = fit / np.maximum(wgt, 1e-12)[..., None]
        iy, ix = int(round(cy)), int(round(cx))
        centre = fit[iy, ix]
    out = (fit / centre).astype(np.float32)
    return out[..., 0] if squeeze else out


def apply_flat_field(image_linear: np.ndarray, flat: np.ndarray) -> np.ndarray:
    """``image_linear`` (H, W, C) divided by the flat field (H, W, C) or (H, W): the photograph as a
    vignetting-free camera would have recorded it. float32."""
    image = np.asarray(image_linear, dtype=np.float32)
    flat = np.asarray(flat, dtype=np.float32)
    if flat.ndim == 2 and image.ndim == 3:
        flat = flat[..., None]
    return image / flat


def colourchecker_reflectance(patch: str = "neutral 5 (.70 D)", chart: str = "ColorChecker N Ohta") -> np.ndarray:
    """The linear sRGB reflectance (3,) of a ColorChecker patch: its spectral reflectance
    (colour.SDS_COLOURCHECKERS) integrated under D65 with the CIE 1931 2-degree observer
    (colour.sd_to_XYZ, Y of the perfect diffuser = 1), then XYZ -> linear sRGB (D65 white, no
    adaptation needed). :func:`usdface.io.lights.patch_reflectance`, which lights.json's patch
    names go through; an unknown chart or patch is a UsdFaceError."""
    import warnings

    from usdface.io.lights import patch_reflectance

    with warnings.catch_warnings():
        # colour warns without matplotlib and when it aligns the spectral shapes (harmless here).
        warnings.simplefilter("ignore")
        return patch_reflectance(patch, chart)


def measure_patch(image: np.ndarray, mask: np.ndarray, response: np.ndarray, *, clip_code: int = 250,
                  max_clipped: float = 0.01) -> tuple[np.ndarray, float]:
    """The reference sample in one 8-bit photograph (H, W, C): the mean linearised value (C,) over
    ``mask`` (H, W) bool, and the fraction of its pixels at or above ``clip_code`` in any channel
    (> ``max_clipped`` means overexposed; :func:`reference_scale` refuses it)."""
    image = np.asarray(image)
    px = image[np.asarray(mask, dtype=bool)]
    if px.size == 0:
        raise ValueError("the reference mask is empty")
    lin = linearise(px[None], response)[0]
    return lin.mean(axis=0).astype(np.float64), float(np.mean(np.any(px >= clip_code, axis=-1)))


def reference_scale(measured_patch_rgb: np.ndarray, known_reflectance: np.ndarray, irradiance_at_patch: np.ndarray,
                    *, clipped_fraction: np.ndarray | None = None, names=None, max_clipped: float = 0.01) -> np.ndarray:
    """Per-photograph gains (N, 3) from a reference sample of known reflectance seen in every photograph.

    A Lambertian sample of reflectance rho under irradiance E_n records m_n = rho E_n / k_n, k_n the
    unknown absolute scale of photograph n (camera gain, white balance, and the lights' intensity
    drift between photographs). The gain k_n = rho E_n / m_n per channel, so that
    reflectance = gain_n * image_n / irradiance_n anywhere in photograph n.
    ``measured_patch_rgb`` (N, 3) linear, ``known_reflectance`` (3,), ``irradiance_at_patch`` (N,) or
    (N, 3) the light model's irradiance at the sample (relative units as elsewhere; per channel when the
    lights are tinted, as the reverse mapping divides by each channel's own). ``clipped_fraction``
    (N,) (from :func:`measure_patch`) above ``max_clipped``, or a non-positive measurement, is a
    UsdFaceError naming the photograph (``names`` (N,), default its index)."""
    m = np.asarray(measured_patch_rgb, dtype=np.float64)
    rho = np.asarray(known_reflectance, dtype=np.float64)
    e = np.asarray(irradiance_at_patch, dtype=np.float64)
    if e.ndim == 1:
        e = e[:, None]  # one irradiance for every channel
    if m.ndim != 2 or e.shape[0] != m.shape[0] or e.shape[1] not in (1, m.shape[1]) or rho.shape != (m.shape[1],):
        raise ValueError(f"shapes: measured {m.shape}, reflectance {rho.shape}, irradiance {e.shape}")
    names = [f"photograph {n}" for n in range(m.shape[0])] if names is None else [str(s) for s in names]
    if clipped_fraction is not None:
        frac = np.asarray(clipped_fraction, dtype=np.float64)
        bad = np.flatnonzero(frac > max_clipped)
        if bad.size:
            n = bad[0]
            raise UsdFaceError(f"the reference sample is overexposed ({100 * frac[n]:.0f} % of its pixels clipped); "
                               "shorten the exposure or move the sample", names[n])
    bad = np.flatnonzero(~np.all(np.isfinite(m) & (m > 0), axis=1) | ~np.all(e > 0, axis=1))
    if bad.size:
        raise UsdFaceError("the reference sample is black or unlit in this photograph", names[bad[0]])
    return rho[None, :] * e / m


@dataclass(frozen=True)
class GreyScaleCorrection:
    """A per-channel correction of an inverse response, fitted to patches of known reflectance.

    The corrected relative exposure of a value x the response gave is ``x exp(p_c(log x))`` with
    ``p_c(u) = sum_j coef[c, j] (u - u0[c])^(j + 1)``, for u clamped to ``[lo[c], hi[c]]`` (the patches'
    span: beyond it the correction is held at its end value, never extrapolated). ``worst`` (C,): the
    largest |exp(p) - 1| over the span; ``rms`` (C,): the fit's residual (log units); ``patches``: how many
    patches took part.
    """

    coef: np.ndarray
    u0: np.ndarray
    lo: np.ndarray
    hi: np.ndarray
    worst: np.ndarray
    rms: np.ndarray
    patches: int

    def factor(self, x: np.ndarray) -> np.ndarray:
        """exp(p_c(log x)) (..., C) for values x (..., C) > 0."""
        u = np.clip(np.log(np.maximum(np.asarray(x, np.float64), 1e-30)), self.lo, self.hi) - self.u0
        p = sum(self.coef[:, j] * u ** (j + 1) for j in range(self.coef.shape[1]))
        return np.exp(p)


def grey_scale_correction(readings: np.ndarray, valid: np.ndarray, reflectance: np.ndarray,
                          irradiance: np.ndarray, *, degree: int = 2) -> GreyScaleCorrection:
    """Correct a response curve between the codes of K neutral patches seen in N photographs.

    Each patch k of known reflectance rho_k under the lights' irradiance E_k records, in photograph n,
    m_nk = rho_k E_k / s_n through a correct response (s_n the photograph's unknown scale and drift).
    Through a response off by a smooth factor, log m_nk + p(log m_nk) = log(rho_k E_k) - log s_n; per
    channel, p (a polynomial of ``degree`` in u - u0, no constant term: the constant is the scale the
    reference sample sets) and the N log s_n are the linear least-squares solution over the valid
    readings. The degree drops to the number of distinct patches less one.

    readings : (N, K, C) the patches' mean linear values through the current response (before any flat field:
        the correction is of the curve's codes)
    valid : (N, K) or (N, K, C) bool, readings to use (not clipped, not in the noise)
    reflectance : (K, C); irradiance : (K, C) or (K,), times the flat field's value at each patch when there is one

    Returns :class:`GreyScaleCorrection`; ValueError when fewer than two patches are usable in a channel.
    """
    m = np.asarray(readings, np.float64)
    n, k, c = m.shape
    ok = np.broadcast_to(np.asarray(valid, bool).reshape(n, k, -1), m.shape) & np.isfinite(m) & (m > 0)
    target = np.log(np.asarray(reflectance, np.float64).reshape(k, -1) *
                    np.asarray(irradiance, np.float64).reshape(k, -1))
    target = np.broadcast_to(target, (k, c))
    deg = max(min(int(degree), int(ok.any(axis=0).sum(axis=0).min()) - 1), 0)
    if deg < 1:
        raise ValueError("fewer than two patches of the grey scale are usable in some channel")
    coef, u0, lo, hi, worst, rms = (np.zeros((c, deg)), np.zeros(c), np.zeros(c), np.zeros(c), np.zeros(c),
                                    np.zeros(c))
    for ch in range(c):  # a loop over the 3 channels: a small dense least-squares problem each
        nn, kk = np.nonzero(ok[..., ch])
        u = np.log(m[nn, kk, ch])
        u0[ch], lo[ch], hi[ch] = u.mean(), u.min(), u.max()
        du = u - u0[ch]
        a = np.zeros((len(u), deg + n))
        for j in range(deg):
            a[:, j] = du ** (j + 1)
        a[np.arange(len(u)), deg + nn] = -1.0  # -log s_n
        b = target[kk, ch] - u
        sol, *_ = np.linalg.lstsq(a, b, rcond=None)
        coef[ch] = sol[:deg]
        rms[ch] = float(np.sqrt(np.mean((a @ sol - b) ** 2)))
        grid = np.linspace(lo[ch], hi[ch], 64) - u0[ch]
        p = sum(coef[ch, j] * grid ** (j + 1) for j in range(deg))
        worst[ch] = float(np.abs(np.expm1(p)).max())
    return GreyScaleCorrection(coef, u0, lo, hi, worst, rms, int(ok.any(axis=(0, 2)).sum()))


def corrected_response(response: np.ndarray, correction: GreyScaleCorrection) -> np.ndarray:
    """The inverse response (256, C) with :class:`GreyScaleCorrection` applied, 1 at code 128 again.
    ValueError if the corrected curve is not increasing where the original is (a grey scale at odds with
    the bracket)."""
    r = np.asarray(response, np.float64)
    out = r * correction.factor(r)
    if np.any((np.diff(out, axis=0) <= 0) & (np.diff(r, axis=0) > 0)):
        raise ValueError("the grey scale's correction would make the response curve fold back")
    return out / out[128][None, :]
