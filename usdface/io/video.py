"""Frames for tracking: a video file (OpenCV's VideoCapture) or a list of image files, read one at a time.

:func:`open_frames` checks its inputs up front (the video opens and yields a first frame; every
image's header gives the same size) and returns a :class:`FrameSource` whose iterator yields gray
uint8 (H, W) frames one at a time, so a long take never sits in memory.
"""

from __future__ import annotations

import os
import pathlib
from collections.abc import Iterator, Sequence
from dataclasses import dataclass

import numpy as np

from usdface.errors import UsdFaceError

VIDEO_SUFFIXES = (".mp4", ".mov", ".avi", ".mkv", ".m4v", ".webm", ".mpg", ".mpeg", ".mts")
IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".tif", ".tiff", ".exr", ".bmp")


@dataclass
class FrameSource:
    """Where frames come from: ``size`` (W, H), ``fps`` (0: independent stills), ``count`` (or None when the
    container does not say), ``names`` (file names of image frames, None for a video), ``path`` (the video)."""

    size: tuple[int, int]
    fps: float
    count: int | None
    names: list | None
    paths: list
    is_video: bool

    def __iter__(self) -> Iterator[np.ndarray]:
        return _iter_video(self.paths[0]) if self.is_video else _iter_images(self.paths)


def _gray(img: np.ndarray) -> np.ndarray:
    import cv2

    if img.ndim == 3 and img.shape[2] == 1:
        img = img[:, :, 0]
    if img.ndim == 3:
        img = cv2.cvtColor(img[:, :, :3], cv2.COLOR_BGR2GRAY)
    if img.dtype != np.uint8:
        if np.issubdtype(img.dtype, np.floating):
            # linear EXR: the sRGB-like curve brings the targets' black and white apart as a camera would
            img = np.clip(np.power(np.clip(img, 0, None), 1 / 2.2) * 255.0 + 0.5, 0, 255)
        else:
            img = img / (np.iinfo(img.dtype).max / 255.0)
        img = img.astype(np.uint8)
    return np.ascontiguousarray(img)


def read_gray(path) -> np.ndarray:
    """One image file as gray uint8 (H, W), as displayed (EXIF orientation applied); :class:`UsdFaceError`
    naming it when unreadable. EXR (linear) goes through :func:`usdface.io.image.read_photo_gray`, which
    exposes it as a photograph."""
    import cv2

    from usdface.files import read_bytes
    from usdface.io.image import quiet_stderr, read_photo_gray

    if str(path).lower().endswith(".exr"):
        return read_photo_gray(path)
    data = np.frombuffer(read_bytes(path, 1 << 30), np.uint8)
    with quiet_stderr():  # libpng prints its own line about a truncated file; the error below says it
        img = cv2.imdecode(data, cv2.IMREAD_ANYDEPTH | cv2.IMREAD_ANYCOLOR) if data.size else None
    if img is None:
        raise UsdFaceError("cannot read the image (corrupt or not an image)", path)
    return _gray(img)


def _capture(path):
    """``cv2.VideoCapture`` through FFmpeg with FFmpeg's and OpenCV's own messages off (a corrupt file's
    complaints would go to stderr past usdface's one-line error)."""
    os.environ.setdefault("OPENCV_FFMPEG_LOGLEVEL", "-8")
    import cv2

    log = cv2.utils.logging
    level = log.getLogLevel()
    log.setLogLevel(log.LOG_LEVEL_SILENT)
    try:
        return cv2.VideoCapture(os.fspath(path), cv2.CAP_FFMPEG)
    finally:
        log.setLogLevel(level)


def _iter_video(path) -> Iterator[np.ndarray]:
    cap = _capture(path)
    try:
        while True:
            ok, img = cap.read()
            if not ok:
                break
            yield _gray(img)
    finally:
        cap.release()


def _iter_images(paths) -> Iterator[np.ndarray]:
    first = None
    for p in paths:
        img = read_gray(p)
        if first is None:
            first = img.shape
        elif img.shape != first:
            raise UsdFaceError(f"is {img.shape[1]} x {img.shape[0]}, the first frame is {first[1]} x {first[0]} "
                               f"(every frame must have the same size)", p)
        yield img


def _header_size(data: bytes) -> tuple[int, int] | None:
    """(W, H) from a PNG's IHDR or a JPEG's first SOF marker, or None for other files."""
    import struct

    if data[:8] == b"\x89PNG\r\n\x1a\n" and data[12:16] == b"IHDR":
        return struct.unpack(">II", data[16:24])
    if data[:2] == b"\xff\xd8":
        i = 2
        while i + 9 < len(data):
            if data[i] != 0xFF:
                return None
            marker = data[i + 1]
            if marker in (0xD8, 0x01) or 0xD0 <= marker <= 0xD7:
                i += 2
                continue
            length = struct.unpack(">H", data[i + 2:i + 4])[0]
            if 0xC0 <= marker <= 0xCF and marker not in (0xC4, 0xC8, 0xCC):
                h, w = struct.unpack(">HH", data[i + 5:i + 9])
                return w, h
            i += 2 + length
    return None


def _image_size(path) -> tuple[int, int]:
    """(W, H) as displayed, from the file's header without decoding its pixels: a PNG's IHDR parsed here,
    other files (JPEG, whose EXIF orientation may swap W and H) through :func:`usdface.io.image.photo_size`."""
    from usdface.io.image import photo_size

    with open(path, "rb") as fh:
        head = fh.read(64)
    size = _header_size(head) if head[:8] == PNG_MAGIC else None
    if size is not None:
        return int(size[0]), int(size[1])
    return photo_size(path)


#: Leading bytes of image files that a video suffix would hide (a still renamed .mp4 opens as a one-frame
#: "video" through FFmpeg's image demuxers).
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
IMAGE_MAGIC = {PNG_MAGIC: "a PNG image", b"\xff\xd8\xff": "a JPEG image", b"II*\x00": "a TIFF image",
               b"MM\x00*": "a TIFF image", b"\x76\x2f\x31\x01": "an EXR image", b"BM": "a BMP image"}


def open_frames(paths: Sequence[str | os.PathLike], fps: float | None = None) -> FrameSource:
    """A :class:`FrameSource` over one video file or a list of image files (in the order given).

    Parameters
    ----------
    paths : one video, or image files
    fps : for images, the sequence's rate (0: independent stills; None: 30); a video keeps its
        container's rate (``CAP_PROP_FPS``)
    """
    import cv2

    paths = [pathlib.Path(p) for p in paths]
    if not paths:
        raise UsdFaceError("no frames given (a video file or image files)")
    videos = [p for p in paths if p.suffix.lower() in VIDEO_SUFFIXES]
    if videos:
        if len(paths) > 1:
            raise UsdFaceError("give one video, or image files, not both or several videos", videos[0])
        path = videos[0]
        try:
            with open(path, "rb") as fh:
                head = fh.read(8)
        except OSError:
            head = b""  # VideoCapture's failure below names the file
        kind = next((k for m, k in IMAGE_MAGIC.items() if head.startswith(m)), None)
        if kind:
            raise UsdFaceError(f"is {kind}, not a video (give image files their own suffix; stills with --fps 0)",
                               path)
        cap = _capture(path)
        try:
            ok, img = cap.read() if cap.isOpened() else (False, None)
            if not ok or img is None:
                raise UsdFaceError("cannot read the video (corrupt, empty or an unsupported codec)", path)
            rate = float(cap.get(cv2.CAP_PROP_FPS) or 0.0)
            count = int(cap.get(cv2.CAP_PROP_FRAME_COUNT) or 0) or None
        finally:
            cap.release()
        if not (np.isfinite(rate) and rate > 0):
            raise UsdFaceError("the video does not say its frame rate (convert it to image files and give --fps)", path)
        return FrameSource((img.shape[1], img.shape[0]), rate, count, None, [path], True)
    odd = [p for p in paths if p.suffix.lower() not in IMAGE_SUFFIXES]
    if odd:
        raise UsdFaceError(f"is neither a video ({', '.join(VIDEO_SUFFIXES[:4])}, ...) nor an image "
                           f"({', '.join(IMAGE_SUFFIXES[:4])}, ...)", odd[0])
    size = None
    for p in paths:
        s = _image_size(p)
        if size is None:
            size = s
        elif s != size:
            raise UsdFaceError(f"is {s[0]} x {s[1]}, the first image ({paths[0].name}) is {size[0]} x {size[1]} "
                               f"(every frame must have the same size)", p)
    rate = 30.0 if fps is None else float(fps)
    return FrameSource(size, rate, len(paths), file_keys(paths), paths, False)


def file_keys(paths: Sequence[pathlib.Path]) -> list[str]:
    """The names that key image frames (``usdface:capture:files``, a clicks or pose file's ``"file"``): the file
    names when they are unique, else the paths relative to the files' common folder (two cameras' ``IMG_0001.jpg``
    in ``100/`` and ``101/`` stay apart), POSIX-style."""
    names = [p.name for p in paths]
    if len(set(names)) == len(names):
        return names
    absolute = [pathlib.Path(os.path.abspath(p)) for p in paths]
    root = pathlib.Path(os.path.commonpath(absolute))
    return [p.relative_to(root).as_posix() for p in absolute]


def frame_index(name: str, keys: Sequence[str], paths: Sequence[pathlib.Path]) -> int | None:
    """Index of the frame that ``name`` (a key of :func:`file_keys`, or a path ending in one's parts, such as
    ``stills/IMG_0001.jpg``) names; None when none or several match."""
    if name in keys:
        return list(keys).index(name)
    want = pathlib.PurePosixPath(name.replace("\\", "/")).parts
    if not want:
        return None
    hits = [i for i, p in enumerate(paths) if pathlib.Path(os.path.abspath(p)).parts[-len(want):] == want]
    return hits[0] if len(hits) == 1 else None
