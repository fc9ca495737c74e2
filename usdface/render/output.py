"""Writing renders: linear float EXR with the render settings as metadata, and sRGB PNG.

Both are written atomically (a temporary file beside the target, renamed over
it), so an interrupted render never leaves a half-written image.
"""

from __future__ import annotations

import os
import pathlib

import numpy as np

from usdface.errors import UsdFaceError

#: Prefix of usdface's EXR string attributes.
META_PREFIX = "usdface:"


def _folder_ok(path: pathlib.Path) -> None:
    folder = path.parent if str(path.parent) else pathlib.Path(".")
    if not folder.is_dir():
        raise UsdFaceError("the folder does not exist", folder)
    if not os.access(folder, os.W_OK):
        raise UsdFaceError("the folder is not writable", folder)


def write_exr(image: np.ndarray, path, metadata: dict | None = None) -> pathlib.Path:
    """Write an (H, W, 3) linear image as a float32 (half=False) EXR with ``usdface:*`` string attributes.

    Parameters
    ----------
    image : (H, W, C) float array
    metadata : dict, optional
        Key -> value; each is written as the string attribute ``usdface:<key>``.
    """
    import OpenImageIO as oiio

    path = pathlib.Path(path)
    _folder_ok(path)
    img = np.ascontiguousarray(image, dtype=np.float32)
    if img.ndim == 2:
        img = img[..., None]
    spec = oiio.ImageSpec(img.shape[1], img.shape[0], img.shape[2], oiio.FLOAT)
    if img.shape[2] == 3:
        spec.channelnames = ("R", "G", "B")
    spec.attribute("compression", "zip")
    for k, v in (metadata or {}).items():
        spec.attribute(f"{META_PREFIX}{k}", str(v))
    return _write_image(path, img, spec, "EXR")


def read_exr(path) -> tuple[np.ndarray, dict]:
    """Read an EXR written by :func:`write_exr`: the (H, W, C) float32 image and its ``usdface:*`` metadata."""
    import OpenImageIO as oiio

    inp = oiio.ImageInput.open(str(path))
    if inp is None:
        raise UsdFaceError(f"cannot read image: {oiio.geterror()}", path)
    spec = inp.spec()
    img = np.asarray(inp.read_image(0, 0, 0, spec.nchannels, oiio.FLOAT), np.float32)
    inp.close()
    meta = {a.name[len(META_PREFIX):]: a.value for a in spec.extra_attribs if a.name.startswith(META_PREFIX)}
    return img.reshape(spec.height, spec.width, spec.nchannels), meta


def to_srgb8(image: np.ndarray, exposure: float = 0.0) -> np.ndarray:
    """Linear image -> uint8 sRGB (colour-science's sRGB transfer function, clipped to [0, 1])."""
    import colour

    lin = np.clip(np.asarray(image, np.float64)[..., :3] * 2.0 ** exposure, 0.0, 1.0)
    enc = colour.cctf_encoding(lin, function="sRGB")
    return np.round(np.clip(enc, 0, 1) * 255).astype(np.uint8)


def write_png(image: np.ndarray, path, metadata: dict | None = None, exposure: float = 0.0) -> pathlib.Path:
    """Write a linear (H, W, 3) float image (or a uint8 one as is) as an sRGB PNG, atomically."""
    import OpenImageIO as oiio

    path = pathlib.Path(path)
    _folder_ok(path)
    img = image if image.dtype == np.uint8 else to_srgb8(image, exposure)
    img = np.ascontiguousarray(img)
    spec = oiio.ImageSpec(img.shape[1], img.shape[0], img.shape[2], oiio.UINT8)
    spec.attribute("oiio:ColorSpace", "sRGB")
    for k, v in (metadata or {}).items():
        spec.attribute(f"{META_PREFIX}{k}", str(v))
    return _write_image(path, img, spec, "PNG")


def _write_image(path: pathlib.Path, img: np.ndarray, spec, what: str) -> pathlib.Path:
    """Write ``img`` with OpenImageIO to a temporary file beside ``path``, then rename it onto ``path``."""
    import OpenImageIO as oiio

    from usdface.usd.stage import atomic_path

    with atomic_path(path) as tmp:
        out = oiio.ImageOutput.create(str(tmp))
        if out is None or not out.open(str(tmp), spec):
            raise UsdFaceError(f"cannot write {what}: {oiio.geterror()}", path)
        ok = out.write_image(img)
        out.close()
        if not ok:
            raise UsdFaceError(f"cannot write {what}: {oiio.geterror()}", path)
    return path


def write_outputs(image: np.ndarray, path, metadata: dict | None = None) -> list[pathlib.Path]:
    """Write ``path`` by its suffix: ``.exr`` writes the EXR and an sRGB PNG beside it; ``.png`` only the PNG."""
    path = pathlib.Path(path)
    suffix = path.suffix.lower()
    if suffix == ".exr":
        return [write_exr(image, path, metadata), write_png(image, path.with_suffix(".png"), metadata)]
    if suffix == ".png":
        return [write_png(image, path, metadata)]
    raise UsdFaceError("output must end in .exr (linear EXR + sRGB PNG) or .png", path)
