"""Denoising a rendered frame with Intel Open Image Denoise (OIDN 2.5, CPU, through ``pyoidn``).

OIDN's ``RT`` filter is a neural network trained on path-traced images whose pixel samples are
independent between pixels: it needs a box pixel filter (a Gaussian film splats each sample into
several pixels, and the correlated noise it leaves passes for texture: measured on the demo's shot at
64 spp over the face, relative RMSE 0.118 -> 0.110 with the Gaussian, 0.208 -> 0.028 with the box;
benchmarks/denoise.py).
Its auxiliary inputs are the first visible surface's albedo and shading normal, averaged over each
pixel's box like the colour (:mod:`usdface.render.passes`); they are noisy too at low sample counts
(anti-aliased edges, the Lafortune skin's textured albedo), so by default they are *prefiltered*:
each denoised with the same filter first, then the colour with ``cleanAux`` (OIDN's documented
recipe for the highest quality).

The device is created once per process (and thread count); its thread count follows the process's
share of the machine (``threads``), as the renderer's does.
"""

from __future__ import annotations

import threading

import numpy as np

from usdface.errors import UsdFaceError

#: OIDN's scratch memory, MB: larger images are denoised in tiles (a 2048 x 2048 frame's three passes peaked at
#: 3.3 GB without it, 0.9 GB at 512 MB, 1.6x slower; a 512 x 512 frame needs no tiles).
MAX_MEMORY_MB = 1024
#: OIDN's input scale: usdface's radiance is display-referred (1 is white in the PNG, the face about 0.1-0.6),
#: the range OIDN's HDR network expects at scale 1; fixed rather than OIDN's automatic exposure, which is a
#: function of the whole image and so of what moves elsewhere in the frame (benchmarks/denoise.py).
INPUT_SCALE = 1.0
#: The auxiliary images' prefilter quality: "balanced" denoises the demo's shot as well as "high" (relative RMSE
#: over the face 0.0278 both, benchmarks/denoise.py) at a third of the time (OIDN's "high" prefilter is a
#: larger network: 3.9 s a 512 x 512 image here against 1.2-1.3 s).
AUX_QUALITY = "balanced"
_LOCK = threading.Lock()
_DEVICES: dict = {}


def _device(threads: int):
    """A committed OIDN CPU device with ``threads`` threads (0: all cores), one per thread count."""
    import pyoidn

    key = int(threads)
    if key not in _DEVICES:
        dev = pyoidn.Device(pyoidn.OIDN_DEVICE_TYPE_CPU)
        if key:
            dev.set_int("numThreads", key)
            # a share of the machine (one of several Dask workers): OIDN would pin its threads to the first
            # cores, the same ones in every worker
            dev.set_bool("setAffinity", False)
        dev.commit()
        error = dev.get_error()
        if error:
            raise UsdFaceError(f"Open Image Denoise could not start its CPU device: {error}")
        _DEVICES[key] = dev
    return _DEVICES[key]


#: OIDN's quality settings by name.
QUALITIES = ("high", "balanced", "fast")


def describe() -> str:
    """What :func:`denoise` does at its defaults, for a picture's metadata."""
    from pyoidn.version import oidn_version

    return (f"Open Image Denoise {oidn_version} RT high, albedo and normal prefiltered ({AUX_QUALITY}), "
            f"input scale {INPUT_SCALE:g}")


def _run(dev, images: dict, out: np.ndarray, *, hdr: bool = False, clean_aux: bool = False,
         quality: str = "high", input_scale: float | None = None) -> np.ndarray:
    """One execution of the ``RT`` filter over ``images`` (slot name -> (H, W, 3) float32) into ``out``."""
    import pyoidn

    flt = pyoidn.Filter(dev, pyoidn.OIDN_FILTER_TYPE_RT)
    try:
        for name, img in images.items():
            flt.set_image(name, img, pyoidn.OIDN_FORMAT_FLOAT3)
        flt.set_image(pyoidn.OIDN_IMAGE_OUTPUT, out, pyoidn.OIDN_FORMAT_FLOAT3)
        if pyoidn.OIDN_IMAGE_COLOR in images:
            flt.set_bool("hdr", hdr)
            flt.set_bool("cleanAux", clean_aux)
            if input_scale is not None:
                flt.set_float("inputScale", float(input_scale))
        flt.set_quality(getattr(pyoidn, f"OIDN_QUALITY_{quality.upper()}"))
        flt.set_int("maxMemoryMB", MAX_MEMORY_MB)
        flt.commit()
        flt.execute()
        error = dev.get_error()
        if error:
            raise UsdFaceError(f"Open Image Denoise failed: {error}")
    finally:
        flt.release()
    return out


def _image(a, name: str, shape) -> np.ndarray:
    img = np.ascontiguousarray(a, dtype=np.float32)
    if img.shape != shape:
        raise ValueError(f"{name} has shape {img.shape}, the colour {shape}")
    return img


def denoise(color, albedo=None, normal=None, *, prefilter: bool = True, threads: int = 0,
            quality: str = "high", aux_quality: str = AUX_QUALITY,
            input_scale: float | None = INPUT_SCALE) -> np.ndarray:
    """The denoised linear HDR colour: OIDN's ``RT`` filter at its high quality.

    Parameters
    ----------
    color : (H, W, 3) float array, linear radiance (non-negative; box-filtered samples)
    albedo : (H, W, 3) float array in [0, 1], optional: the first visible surface's albedo
    normal : (H, W, 3) float array in [-1, 1], optional (needs ``albedo``): its shading normal, any frame
    prefilter : bool
        Denoise the auxiliary images first (``cleanAux``); False gives them to the filter as they are.
    threads : int
        OIDN's worker threads (0: all cores).
    quality, aux_quality : ``"high"``, ``"balanced"`` or ``"fast"``: the colour's filter and the auxiliary
        images' prefilters (OIDN's "high" prefilter is a larger network: about 3x the time of the colour's)
    input_scale : float or None
        OIDN's ``inputScale`` (the factor that brings the radiance to its network's range); None: OIDN's
        automatic exposure, which depends on the whole image (so a change anywhere moves every pixel a
        little); :data:`INPUT_SCALE` by default, the same for every frame of a range.

    Returns
    -------
    (H, W, 3) float32
    """
    import pyoidn

    col = np.ascontiguousarray(color, dtype=np.float32)
    if col.ndim != 3 or col.shape[2] != 3 or 0 in col.shape:
        raise ValueError(f"color must be (H, W, 3), got {col.shape}")
    if not np.isfinite(col).all():  # OIDN passes an inf through and spreads a huge firefly over the image
        raise ValueError(f"color has {int((~np.isfinite(col)).any(axis=2).sum())} pixels that are not finite")
    if quality not in QUALITIES or aux_quality not in QUALITIES:
        raise ValueError(f"quality must be one of {', '.join(QUALITIES)}")
    if normal is not None and albedo is None:
        raise ValueError("OIDN takes a normal only with an albedo")
    images = {pyoidn.OIDN_IMAGE_COLOR: np.maximum(col, 0.0)}
    with _LOCK:  # one filter at a time on a device (threads of one process share it)
        dev = _device(threads)
        for slot, aux in ((pyoidn.OIDN_IMAGE_ALBEDO, albedo), (pyoidn.OIDN_IMAGE_NORMAL, normal)):
            if aux is None:
                continue
            img = np.nan_to_num(_image(aux, slot, col.shape), nan=0.0, posinf=1.0, neginf=-1.0)
            if prefilter:
                img = _run(dev, {slot: img}, np.empty_like(img), quality=aux_quality)
            images[slot] = img
        return _run(dev, images, np.empty_like(col), hdr=True, clean_aux=prefilter and len(images) > 1,
                    quality=quality, input_scale=input_scale)
