"""Images with OpenImageIO: textures and renders in, linear float EXR and sRGB PNG out.

Every stage that reads or writes pictures (the renderer, previews, the albedo
stage) uses these functions, so none of them has to import another stage's
package. Writes are atomic (a temporary file beside the target, renamed over
it), so an interrupted run never leaves a half-written image.
"""

from __future__ import annotations

import contextlib
import os
import pathlib

import numpy as np

from usdface import files
from usdface.errors import UsdFaceError

#: Prefix of usdface's string attributes (render settings) in written images.
META_PREFIX = "usdface:"


def _read(path, what: str) -> tuple[np.ndarray, object]:
    """(H, W, C) float32 pixels as stored and the OpenImageIO ``ImageSpec`` of ``path``."""
    import OpenImageIO as oiio

    inp = oiio.ImageInput.open(os.fspath(path))
    if inp is None:
        raise UsdFaceError(f"cannot read {what}: {oiio.geterror().strip() or 'unknown format'}", path)
    try:
        spec = inp.spec()
        data = inp.read_image(0, 0, 0, spec.nchannels, oiio.FLOAT)
    finally:
        inp.close()
    if data is None:
        raise UsdFaceError(f"cannot read {what}: {oiio.geterror().strip()}", path)
    return np.asarray(data, np.float32).reshape(spec.height, spec.width, spec.nchannels), spec


def read_image(path: str | os.PathLike, color_space: str = "auto") -> np.ndarray:
    """Read an image as linear float32 (H, W, C) with OpenImageIO.

    ``color_space``: ``raw`` (as stored), ``sRGB`` (decode the sRGB transfer
    function), ``auto`` (sRGB for 8-bit integer files, raw otherwise).
    """
    import OpenImageIO as oiio

    img, spec = _read(path, "texture")
    srgb = color_space == "sRGB" or (color_space == "auto" and spec.format.basetype in (oiio.UINT8, oiio.INT8))
    if srgb:
        from usdface.io.colour import srgb_decode

        c = min(img.shape[2], 3)
        img = img.copy()
        img[..., :c] = srgb_decode(img[..., :c])
    return img


def read_exr(path: str | os.PathLike) -> tuple[np.ndarray, dict]:
    """Read an EXR written by :func:`write_exr`: the (H, W, C) float32 image and its ``usdface:*`` metadata."""
    img, spec = _read(path, "image")
    return img, _metadata(spec)


def read_exr_layers(path: str | os.PathLike) -> tuple[dict[str, np.ndarray], dict]:
    """Read a (multi-layer) EXR: {channel name (``R``, ``albedo.G``, ``depth.Z``, ...): (H, W) float32} and its
    ``usdface:*`` metadata (a file's channels come back in OpenEXR's order, not the order written)."""
    img, spec = _read(path, "image")
    return {name: img[..., i] for i, name in enumerate(spec.channelnames)}, _metadata(spec)


def _metadata(spec) -> dict:
    """The ``usdface:*`` attributes of an OpenImageIO ``ImageSpec``, without the prefix."""
    return {a.name[len(META_PREFIX):]: a.value for a in spec.extra_attribs if a.name.startswith(META_PREFIX)}


def srgb_encode(linear: np.ndarray) -> np.ndarray:
    """The sRGB transfer function (IEC 61966-2-1) of linear values in [0, 1] (clipped), as float32:
    ``12.92 x`` up to 0.0031308, ``1.055 x^(1/2.4) - 0.055`` above (numpy: importing colour-science
    for it cost a second per command)."""
    x = np.clip(np.asarray(linear, np.float32), 0.0, 1.0)
    return np.where(x <= 0.0031308, x * np.float32(12.92),
                    np.float32(1.055) * np.power(x, np.float32(1 / 2.4)) - np.float32(0.055))


def to_srgb8(image: np.ndarray, exposure: float = 0.0) -> np.ndarray:
    """Linear (H, W, C) image -> (H, W, 3) uint8 sRGB (:func:`srgb_encode`, clipped to [0, 1])."""
    lin = np.asarray(image, np.float32)[..., :3] * np.float32(2.0 ** exposure)
    return np.round(srgb_encode(lin) * 255).astype(np.uint8)

def write_exr(image: np.ndarray, path, metadata: dict | None = None, timestamp: bool = True,
              channels=None) -> pathlib.Path:
    """Write an (H, W, C) linear image as a float32 (not half) EXR with ``usdface:*`` string attributes.

    Parameters
    ----------
    image : (H, W, C) or (H, W) float array
    metadata : dict, optional
        Key -> value; each is written as the string attribute ``usdface:<key>``.
    channels : sequence of C str, optional
        The channels' names (``layer.channel`` for the layers of a multi-layer file); default R, G, B for
        three channels, OpenImageIO's defaults otherwise.
    timestamp : bool
        Write the EXR's ``DateTime`` (a render's); False for data such as textures, so that the same
        texture gives the same bytes (and the layers that record its sha256 stay reproducible).
    """
    import OpenImageIO as oiio

    path = files.check_output_file(path)
    img = np.ascontiguousarray(image, dtype=np.float32)
    if img.ndim == 2:
        img = img[..., None]
    spec = oiio.ImageSpec(img.shape[1], img.shape[0], img.shape[2], oiio.FLOAT)
    if channels is not None:
        if len(channels) != img.shape[2]:
            raise ValueError(f"{len(channels)} channel names for {img.shape[2]} channels")
        spec.channelnames = tuple(channels)
    elif img.shape[2] == 3:
        spec.channelnames = ("R", "G", "B")
    spec.attribute("compression", "zip")
    # OpenEXR files carry their write time; SOURCE_DATE_EPOCH (the reproducible-builds convention)
    # fixes it, so that the same render gives the same bytes.
    epoch = os.environ.get("SOURCE_DATE_EPOCH", "")
    if not timestamp:
        spec.attribute("DateTime", "")  # OpenImageIO then writes none
    elif epoch.isdigit():
        import time

        spec.attribute("DateTime", time.strftime("%Y:%m:%d %H:%M:%S", time.gmtime(int(epoch))))
    return _write_image(path, img, spec, metadata, "EXR")


def write_png(image: np.ndarray, path, metadata: dict | None = None, exposure: float = 0.0,
              dpi: float | None = None) -> pathlib.Path:
    """Write a linear (H, W, 3) float image (or a uint8 one as is, (H, W) grey included) as an sRGB PNG, atomically.

    ``dpi``: the print resolution recorded in the PNG (its ``pHYs`` chunk), so that the image
    prints to scale.
    """
    import OpenImageIO as oiio

    path = files.check_output_file(path)
    img = image if image.dtype == np.uint8 else to_srgb8(image, exposure)
    img = np.ascontiguousarray(img[..., None] if img.ndim == 2 else img)
    spec = oiio.ImageSpec(img.shape[1], img.shape[0], img.shape[2], oiio.UINT8)
    spec.attribute("oiio:ColorSpace", "sRGB")
    if dpi is not None:
        spec.attribute("XResolution", float(dpi))
        spec.attribute("YResolution", float(dpi))
        spec.attribute("ResolutionUnit", "inch")
    return _write_image(path, img, spec, metadata, "PNG")


def _write_image(path: pathlib.Path, img: np.ndarray, spec, metadata: dict | None, what: str) -> pathlib.Path:
    """Write ``img`` with OpenImageIO to a temporary file beside ``path``, then rename it onto ``path``."""
    import OpenImageIO as oiio

    for k, v in (metadata or {}).items():
        spec.attribute(f"{META_PREFIX}{k}", str(v))
    with files.atomic_path(path) as tmp:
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


# --------------------------------------------------------------------------- photographs

#: Largest photograph read (pixels): a 200-megapixel frame; larger is surely a mistake.
MAX_PHOTO_PIXELS = 200_000_000


def orient(image: np.ndarray, orientation: int) -> np.ndarray:
    """``image`` as displayed, given its EXIF ``Orientation`` tag (1..8; others are treated as 1).

    The tag says how the stored pixels must be transformed for display (TIFF/EXIF 2.3):
    2 mirror left-right, 3 rotate 180 degrees, 4 mirror top-bottom, 5 transpose, 6 rotate 90
    degrees clockwise, 7 transverse, 8 rotate 90 degrees counter-clockwise.

    Parameters
    ----------
    image : (H, W) or (H, W, C) array

    Returns
    -------
    (H', W'[, C]) array (a view where numpy allows)
    """
    ops = {1: lambda a: a, 2: lambda a: a[:, ::-1], 3: lambda a: a[::-1, ::-1], 4: lambda a: a[::-1],
           5: lambda a: a.swapaxes(0, 1), 6: lambda a: np.rot90(a, -1), 7: lambda a: a[::-1, ::-1].swapaxes(0, 1),
           8: lambda a: np.rot90(a, 1)}
    return ops.get(int(orientation), ops[1])(image)


@contextlib.contextmanager
def quiet_stderr():
    """Silence the C libraries' own prints to file descriptor 2 (libpng's "libpng error: ...") meanwhile."""
    try:
        fd = os.dup(2)
    except OSError:  # no stderr to silence
        yield
        return
    try:
        with open(os.devnull, "wb") as null:
            os.dup2(null.fileno(), 2)
            try:
                yield
            finally:
                os.dup2(fd, 2)
    finally:
        os.close(fd)


def _open_photo(path):
    """(ImageInput, spec, orientation) of a photograph, checked."""
    import OpenImageIO as oiio

    p = pathlib.Path(path)
    if not p.is_file():
        raise UsdFaceError("no such photograph", path)
    with quiet_stderr():
        inp = oiio.ImageInput.open(os.fspath(p))
    if inp is None:
        msg = oiio.geterror().strip().splitlines()
        raise UsdFaceError(f"cannot read the photograph: {msg[0] if msg else 'not an image OpenImageIO reads'}", path)
    spec = inp.spec()
    if spec.width < 1 or spec.height < 1 or spec.width * spec.height > MAX_PHOTO_PIXELS:
        inp.close()
        raise UsdFaceError(f"is {spec.width} x {spec.height} pixels: not a photograph usdface reads "
                           f"(at most {MAX_PHOTO_PIXELS // 1_000_000} megapixels)", path)
    return inp, spec, spec.get_int_attribute("Orientation", 1)


def _read_pixels(inp, spec, nch: int, fmt, path) -> np.ndarray:
    """The first ``nch`` channels of an opened photograph (``_open_photo``) as (H, W, nch) in ``fmt``;
    closes it. A truncated or corrupt file is a UsdFaceError naming it."""
    import OpenImageIO as oiio

    try:
        with quiet_stderr():  # libpng prints its own complaint about a truncated file; OIIO's error says it too
            data = inp.read_image(0, 0, 0, nch, fmt)
        err = inp.geterror().strip()
    finally:
        inp.close()
    if data is None or err:
        line = (err or oiio.geterror().strip() or "unreadable pixels").splitlines()[0]
        raise UsdFaceError(f"the photograph is corrupt or truncated ({line[:160]})", path)
    return np.asarray(data).reshape(spec.height, spec.width, nch)


def photo_size(path: str | os.PathLike) -> tuple[int, int]:
    """Width and height of a photograph as displayed (after its EXIF orientation), read from its header."""
    inp, spec, orientation = _open_photo(path)
    inp.close()
    return (spec.height, spec.width) if orientation in (5, 6, 7, 8) else (spec.width, spec.height)


def read_photo_gray(path: str | os.PathLike) -> np.ndarray:
    """A photograph (JPEG, PNG, TIFF, EXR, ... through OpenImageIO) as an 8-bit grey image for detection.

    The EXIF orientation is applied (:func:`orient`), so the image is the one a viewer shows.
    Integer images (8 or 16 bit, display-encoded) give Rec. 601 luma of their encoded values,
    as OpenCV's ``cvtColor`` does; floating-point images (EXR, linear radiance) are exposed so
    that their 99th-percentile luminance (Rec. 709) sits at 0.9 of full scale and encoded with
    the sRGB transfer function, which gives the markers' edges the contrast of an ordinary photograph.

    Returns
    -------
    (H, W) uint8 array

    Raises
    ------
    UsdFaceError
        The file is missing, not an image, truncated or corrupt (naming the file and the reader's complaint).
    """
    import OpenImageIO as oiio

    inp, spec, orientation = _open_photo(path)
    floating = spec.format.basetype in (oiio.FLOAT, oiio.HALF, oiio.DOUBLE)
    nch = min(spec.nchannels, 3)
    img = _read_pixels(inp, spec, nch, oiio.FLOAT if floating or spec.format.basetype != oiio.UINT8 else oiio.UINT8,
                       path)
    if floating:
        rgb = np.nan_to_num(img.astype(np.float32), nan=0.0, posinf=0.0, neginf=0.0)
        lum = rgb[..., 0] if nch < 3 else rgb @ np.array([0.2126, 0.7152, 0.0722], np.float32)
        lum = np.maximum(lum, 0.0)
        top = float(np.percentile(lum[::4, ::4], 99.0)) if lum.size else 0.0
        lin = np.clip(lum * np.float32(0.9 / top), 0.0, 1.0) if top > 0 else lum * 0.0
        enc = np.where(lin <= 0.0031308, 12.92 * lin, 1.055 * np.power(lin, 1 / 2.4) - 0.055)
        gray = np.round(enc * 255.0).astype(np.uint8)
    else:
        scale = np.float32(1.0 if img.dtype == np.uint8 else 255.0)
        if nch >= 3:
            g = img.astype(np.float32) @ np.array([0.299, 0.587, 0.114], np.float32)
        else:
            g = img[..., 0].astype(np.float32)
        gray = np.clip(np.round(g * scale), 0, 255).astype(np.uint8)
    return np.ascontiguousarray(orient(gray, orientation))


# --------------------------------------------------------------------------- textures for renderers, JPEG with EXIF

def make_tx(src: str | os.PathLike, dst: str | os.PathLike, *, tile: int = 64, wrap: str = "clamp") -> pathlib.Path:
    """A tiled, mip-mapped texture (``.tx``: TIFF tiles of ``tile`` pixels, every MIP level down to 1 x 1)
    of the image ``src``, made with OpenImageIO's ``ImageBufAlgo.make_texture`` (what ``maketx`` runs),
    written atomically. Pixels are kept as stored (float EXR stays float, no colour conversion);
    ``wrap`` is recorded as the texture's wrap modes. The same image gives the same bytes: OpenImageIO
    stamps the TIFF's ``DateTime`` tags and its XMP ``CreateDate`` with the time of writing whatever the
    configuration says, so every ``YYYY:MM:DD HH:MM:SS`` stamp in the file is overwritten in place with a
    fixed one (``SOURCE_DATE_EPOCH`` when set, else 1970-01-01; the same length, so no offset moves)."""
    import OpenImageIO as oiio

    src = pathlib.Path(src)
    dst = files.check_output_file(dst)
    buf = oiio.ImageBuf(os.fspath(src))
    if buf.has_error or buf.spec().width < 1:
        raise UsdFaceError(f"cannot read the texture to convert: {buf.geterror().strip() or 'unknown format'}", src)
    config = oiio.ImageSpec()
    config.tile_width = config.tile_height = int(tile)
    config.attribute("wrapmodes", f"{wrap},{wrap}")
    config.attribute("maketx:filtername", "lanczos3")
    config.attribute("maketx:fixnan", "box3")
    config.attribute("compression", "zip")
    config.attribute("DateTime", "")
    config.attribute("maketx:fileformatname", "tiff")
    with files.atomic_path(dst) as tmp:
        ok = oiio.ImageBufAlgo.make_texture(oiio.MakeTxTexture, buf, os.fspath(tmp), config)
        if not ok:
            raise UsdFaceError(f"cannot make the tiled texture: {oiio.geterror().strip()}", dst)
        import re
        import time

        epoch = os.environ.get("SOURCE_DATE_EPOCH", "")
        stamp = time.strftime("%Y:%m:%d %H:%M:%S", time.gmtime(int(epoch) if epoch.isdigit() else 0)).encode()
        data = pathlib.Path(tmp).read_bytes()
        # the stamps sit in the TIFF's ASCII tags and XMP text; a 19-byte run of this exact shape in the
        # zip-compressed pixels is beyond unlikely (and would only change those bytes' time, not the layout)
        pathlib.Path(tmp).write_bytes(re.sub(rb"(?<![0-9])[12][0-9]{3}:[01][0-9]:[0-3][0-9] [0-2][0-9]:[0-5][0-9]:[0-6][0-9]",
                                             stamp, data))
    return dst


def texture_levels(path: str | os.PathLike) -> list[tuple[int, int, int, int]]:
    """(width, height, tile width, tile height) of each MIP level of a texture file (one entry for a flat image)."""
    import OpenImageIO as oiio

    inp = oiio.ImageInput.open(os.fspath(path))
    if inp is None:
        raise UsdFaceError(f"cannot read the texture: {oiio.geterror().strip()}", path)
    levels = []
    try:
        m = 0
        while inp.seek_subimage(0, m):
            s = inp.spec()
            levels.append((s.width, s.height, s.tile_width, s.tile_height))
            m += 1
    finally:
        inp.close()
    return levels


def exposure_time(path: str | os.PathLike) -> float | None:
    """A photograph's EXIF ``ExposureTime`` in seconds (read with OpenImageIO from its header), or
    None when the file records none (or a non-positive one)."""
    inp, spec, _ = _open_photo(path)
    inp.close()
    value = spec.getattribute("ExposureTime")
    try:
        t = float(value)
    except (TypeError, ValueError):
        return None
    return t if np.isfinite(t) and t > 0 else None


def read_photo_rgb(path: str | os.PathLike) -> np.ndarray:
    """A photograph as measured data for the albedo stage: (H, W, 3) RGB as displayed (EXIF orientation
    applied). 8-bit files stay uint8 (their codes go through the camera's inverse response); 16-bit
    integer files become uint8 by rounding (a response is per code); float files (EXR, float TIFF:
    linear radiance) are float32, non-finite values an error. A grey image is repeated to three channels.

    Raises
    ------
    UsdFaceError
        The file is missing, not an image, truncated or corrupt, or holds NaN or infinite values.
    """
    import OpenImageIO as oiio

    inp, spec, orientation = _open_photo(path)
    floating = spec.format.basetype in (oiio.FLOAT, oiio.HALF, oiio.DOUBLE)
    nch = min(spec.nchannels, 3)
    img = _read_pixels(inp, spec, nch, oiio.FLOAT if floating else
                       (oiio.UINT8 if spec.format.basetype == oiio.UINT8 else oiio.UINT16), path)
    if floating:
        img = img.astype(np.float32)
        if not np.isfinite(img).all():
            raise UsdFaceError("the photograph holds NaN or infinite values", path)
    elif img.dtype != np.uint8:
        img = np.round(img.astype(np.float32) / 257.0).astype(np.uint8)
    if nch < 3:
        img = np.repeat(img[..., :1], 3, axis=2)
    return np.ascontiguousarray(orient(img, orientation))


def write_jpeg(image: np.ndarray, path, quality: int = 95, exif: dict | None = None) -> pathlib.Path:
    """An 8-bit photograph ((H, W) grey or (H, W, 3) RGB uint8) as a baseline JPEG of ``quality``
    (4:2:0 chroma, as cameras write), atomically, with EXIF tags from ``exif`` (OpenImageIO names:
    ``ExposureTime`` in seconds, ``FNumber``, ``ISOSpeedRatings``, ``Make``, ``Model``, ...)."""
    import OpenImageIO as oiio

    path = files.check_output_file(path)
    img = np.asarray(image)
    if img.dtype != np.uint8 or img.ndim not in (2, 3) or (img.ndim == 3 and img.shape[2] not in (1, 3)):
        raise ValueError(f"write_jpeg needs (H, W) or (H, W, 3) uint8, got {img.dtype} {img.shape}")
    img = np.ascontiguousarray(img[..., None] if img.ndim == 2 else img)
    spec = oiio.ImageSpec(img.shape[1], img.shape[0], img.shape[2], oiio.UINT8)
    spec.attribute("Compression", f"jpeg:{int(quality)}")
    spec.attribute("oiio:ColorSpace", "sRGB")
    for key, value in (exif or {}).items():
        spec.attribute(str(key), float(value) if isinstance(value, (int, float, np.floating, np.integer))
                       and not isinstance(value, bool) else str(value))
    return _write_image(path, img, spec, None, "JPEG")


def read_bracket(paths, times=None) -> tuple[list[np.ndarray], np.ndarray]:
    """The exposures of a bracket: P (H, W, 3) uint8 photographs (:func:`read_photo_rgb`) and their
    exposure times (P,) in seconds: ``times`` when given, else each file's EXIF ``ExposureTime`` label.
    A photograph without one (when ``times`` is None), not 8-bit, or of another size than the first,
    is a UsdFaceError naming it."""
    images, labels = [], []
    for k, p in enumerate(paths):
        t = exposure_time(p) if times is None else float(times[k])
        if t is None:
            raise UsdFaceError("the bracket's photograph records no EXIF ExposureTime", p)
        img = read_photo_rgb(p)
        if img.dtype != np.uint8:
            raise UsdFaceError("a bracket's photograph must hold 8-bit codes (the response maps codes to "
                               "exposure); this one is floating point", p)
        if images and img.shape != images[0].shape:
            raise UsdFaceError(f"is {img.shape[1]} x {img.shape[0]} pixels, the bracket's first photograph "
                               f"{images[0].shape[1]} x {images[0].shape[0]}", p)
        images.append(img)
        labels.append(t)
    if len(images) < 2:
        raise UsdFaceError("a bracket needs at least two photographs", paths[0] if paths else "bracket")
    return images, np.asarray(labels, np.float64)
