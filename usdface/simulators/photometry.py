"""A small photometric camera simulator: exposure brackets of a seeded scene through a seeded,
non-linear camera response, with sensor clipping, noise, 8-bit quantisation, an optional JPEG
round trip and an optional sub-pixel misalignment between exposures.

The ground truth for :mod:`usdface.albedo.calibrate` (Debevec & Malik 1997): the true inverse
response at each code is :meth:`CameraResponse.inverse`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class CameraResponse:
    """A per-channel response f: linear exposure X in [0, 1] -> code fraction in [0, 1].

    f_c(X) = s_c(X^(1/gamma_c)), with the contrast S-curve s_c(y) = y^a_c / (y^a_c + k_c (1 - y)^a_c)
    (a toe in the shadows and a shoulder in the highlights, as camera JPEG tone curves have; k_c
    shifts the mid-tones). Monotone, f(0) = 0, f(1) = 1. Arrays ``gamma``, ``contrast`` (a),
    ``shift`` (k) are (C,).
    """

    gamma: np.ndarray
    contrast: np.ndarray
    shift: np.ndarray

    @staticmethod
    def random(rng: np.random.Generator, channels: int = 3) -> "CameraResponse":
        """A seeded camera-like response, each channel slightly different."""
        return CameraResponse(gamma=rng.uniform(2.0, 2.4) + rng.uniform(-0.1, 0.1, channels),
                              contrast=rng.uniform(1.0, 1.4) + rng.uniform(-0.05, 0.05, channels),
                              shift=rng.uniform(0.8, 1.25) * np.exp(rng.uniform(-0.1, 0.1, channels)))

    def forward(self, x: np.ndarray) -> np.ndarray:
        """f(X) for X (..., C) clipped to [0, 1]; returns code fractions (..., C)."""
        y = np.clip(np.asarray(x, dtype=np.float64), 0.0, 1.0) ** (1.0 / self.gamma)
        ya = y ** self.contrast
        return ya / (ya + self.shift * (1.0 - y) ** self.contrast)

    def _rounded(self, x: np.ndarray) -> np.ndarray:
        """The 8-bit codes as the sensor rounds them: f evaluated, cast to float32, times 255, rounded."""
        return np.round(self.forward(x).astype(np.float32) * np.float32(255.0))

    def thresholds(self, dtype=np.float32) -> np.ndarray:
        """(255, C) values of ``dtype``: ``t[k]`` the least value X of that type whose code
        (:meth:`_rounded`) exceeds k. The codes of non-negative values of one type are ordered as the
        values' bit patterns, and f is monotone, so a bisection over the bit patterns finds each threshold
        exactly (31 or 63 steps)."""
        dtype = np.dtype(dtype)
        ints = np.int32 if dtype == np.float32 else np.int64
        lo = np.zeros((255, len(self.gamma)), ints)  # the bits of 0.0: code 0
        hi = np.full_like(lo, np.array(1.0, dtype).view(ints))  # the bits of 1.0: code 255
        want = np.arange(1, 256)[:, None]
        while np.any(hi - lo > 1):  # bisection steps (a few dozen), not a loop over data
            mid = lo + (hi - lo) // 2
            up = self._rounded(mid.view(dtype)) >= want
            hi, lo = np.where(up, mid, hi), np.where(up, lo, mid)
        return hi.view(dtype)

    def codes(self, x: np.ndarray) -> np.ndarray:
        """8-bit codes (uint8, the shape of ``x`` (..., C)) of exposures ``x``: ``round(255 f(X))`` as
        :meth:`_rounded` gives them, found by searching :meth:`thresholds` of ``x``'s type (float32 or
        float64; others as float64): the same codes, about twice as fast on a photograph. Values below 0
        give 0, above 1 give 255, NaN gives 0."""
        x = np.asarray(x)
        if x.ndim == 0 or x.shape[-1] != len(self.gamma):
            raise ValueError(f"exposures of shape {x.shape} for a response of {len(self.gamma)} channels")
        if x.dtype not in (np.float32, np.float64):
            x = x.astype(np.float64)
        t = self.thresholds(x.dtype)
        out = np.empty(x.shape, np.uint8)
        for c in range(x.shape[-1]):  # a loop over the 3 channels
            out[..., c] = np.searchsorted(t[:, c], np.ascontiguousarray(x[..., c]), side="right")
        out[np.isnan(x)] = 0
        return out

    def inverse(self, codes: np.ndarray | None = None) -> np.ndarray:
        """The true inverse response f^-1(z / 255) at integer ``codes`` (K,) (default 0..255): (K, C)
        linear exposure, by interpolating a dense tabulation of f (f is monotone)."""
        codes = np.arange(256) if codes is None else np.asarray(codes)
        x = np.concatenate([[0.0], np.geomspace(1e-9, 1.0, 40001)])
        y = self.forward(np.repeat(x[:, None], len(self.gamma), axis=1))
        return np.stack([np.interp(codes / 255.0, y[:, c], x) for c in range(len(self.gamma))], axis=1)


def _gaussian_reflect(x: np.ndarray, sigma: float, truncate: float = 4.0) -> np.ndarray:
    """``scipy.ndimage.gaussian_filter(x, sigma, mode="reflect", truncate=truncate)`` of a (H, W) array,
    by FFT: the reflected extension of a row of n samples is periodic with period 2n, so the
    filter is a circular convolution of the row and its mirror image with the truncated kernel
    wrapped onto 2n samples. O(N log N) instead of O(N sigma): the same values (to rounding) for
    the large sigmas (a quarter of the image) the scene's smooth fields use.
    """
    r = int(truncate * float(sigma) + 0.5)
    j = np.arange(-r, r + 1)
    k = np.exp(-0.5 * (j / float(sigma)) ** 2)
    k /= k.sum()
    out = np.asarray(x, np.float64)
    for axis in (0, 1):
        n = out.shape[axis]
        ext = np.concatenate([out, np.flip(out, axis)], axis)
        kernel = np.bincount(j % (2 * n), weights=k, minlength=2 * n)
        shape = [1, 1]
        shape[axis] = -1
        spec = np.fft.rfft(ext, axis=axis) * np.fft.rfft(kernel).reshape(shape)
        out = np.take(np.fft.irfft(spec, n=2 * n, axis=axis), np.arange(n), axis=axis)
    return out


def scene_radiance(shape: tuple[int, int], rng: np.random.Generator, stops: float = 9.0) -> np.ndarray:
    """A seeded HDR scene (H, W, 3) of relative radiance in (0, 1]: a smooth multi-scale log field
    spanning about ``stops`` stops, tinted per channel, with flat-coloured rectangles (hard edges,
    where misalignment hurts)."""
    h, w = shape
    gaussian_filter = _gaussian_reflect
    field = np.zeros((h, w))
    for sigma, amp in ((h / 4, 1.0), (h / 12, 0.5), (h / 40, 0.2)):
        layer = gaussian_filter(rng.standard_normal((h, w)), sigma)
        field += amp * layer / (layer.std() + 1e-12)
    # Rank-transform to an even spread of log radiance (every code gets samples).
    ranks = np.argsort(np.argsort(field.ravel())).reshape(h, w) / (h * w - 1)
    log2e = -stops + stops * ranks
    tint = np.stack([gaussian_filter(rng.standard_normal((h, w)), h / 6) for _ in range(3)], -1)
    log2rgb = log2e[..., None] + 0.4 * tint / (tint.std() + 1e-12)
    for _ in range(12):
        y0, x0 = rng.integers(0, h - h // 8), rng.integers(0, w - w // 8)
        dy, dx = rng.integers(h // 16, h // 6), rng.integers(w // 16, w // 6)
        log2rgb[y0:y0 + dy, x0:x0 + dx] = rng.uniform(-stops, 0.0) + rng.uniform(-0.4, 0.4, 3)
    return np.exp2(np.minimum(log2rgb, 0.0))


def _shift(image: np.ndarray, dy: float, dx: float) -> np.ndarray:
    """``image`` (H, W, C) translated by (dy, dx) pixels, bilinear, edges replicated."""
    import cv2

    m = np.array([[1.0, 0.0, dx], [0.0, 1.0, dy]])
    return cv2.warpAffine(image.astype(np.float32), m, (image.shape[1], image.shape[0]),
                          flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)


def expose(radiance: np.ndarray, time: float, response: CameraResponse, rng: np.random.Generator, *,
           read_noise: float = 0.0002, shot_noise: float = 3e-5, jpeg_quality: int | None = None,
           shift: tuple[float, float] = (0.0, 0.0), sharpen: float = 0.0) -> np.ndarray:
    """One 8-bit photograph (H, W, 3) uint8 RGB of ``radiance`` (H, W, 3) at exposure ``time``:
    X = E t (+ Gaussian read and shot noise, variance read^2 + shot X), clipped at sensor
    saturation 1, through ``response``, optionally sharpened as camera JPEG engines do (an unsharp
    mask of ``sharpen`` times the detail above a 1-pixel Gaussian, on the tone-mapped codes),
    quantised to 8 bits, optionally JPEG round-tripped (cv2.imencode, 4:2:0) and translated by
    ``shift`` (dy, dx) pixels before exposure."""
    e = radiance if shift == (0.0, 0.0) else _shift(radiance, *shift).astype(np.float64)
    x = e * time
    x = x + rng.standard_normal(x.shape) * np.sqrt(read_noise ** 2 + shot_noise * np.clip(x, 0, None))
    y = 255.0 * response.forward(x)
    if sharpen:
        import cv2

        y = y + sharpen * (y - cv2.GaussianBlur(y, (0, 0), 1.0))
    codes = np.clip(np.round(y), 0, 255).astype(np.uint8)
    if jpeg_quality is not None:
        import cv2

        ok, buf = cv2.imencode(".jpg", codes[..., ::-1].copy(), [cv2.IMWRITE_JPEG_QUALITY, int(jpeg_quality)])
        assert ok
        codes = cv2.imdecode(buf, cv2.IMREAD_COLOR)[..., ::-1].copy()
    return codes


def bracket(radiance: np.ndarray, times: np.ndarray, response: CameraResponse, rng: np.random.Generator, *,
            jpeg_quality: int | None = None, misalign_px: float = 0.0, **noise) -> list[np.ndarray]:
    """Exposures of ``radiance`` at each of ``times`` (P,): a list of P (H, W, 3) uint8 images; with
    ``misalign_px`` > 0 each exposure but the first is shifted by a seeded offset of up to that many
    pixels (a hand-held bracket)."""
    images = []
    for j, t in enumerate(np.asarray(times, dtype=np.float64)):
        shift = (0.0, 0.0) if j == 0 or misalign_px <= 0 else tuple(rng.uniform(-misalign_px, misalign_px, 2))
        images.append(expose(radiance, t, response, rng, jpeg_quality=jpeg_quality, shift=shift, **noise))
    return images
