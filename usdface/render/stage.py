"""``usdface shot`` and ``usdface render`` as stages: a shot layer over an asset, and its pictures.

The shot stage writes a layer (camera, portrait lights) that sublayers the asset; the render
stage path-traces a composed stage (:mod:`usdface.render.adapter`) at one time code or over a
frame range, writing a linear EXR and an sRGB PNG per frame. Every frame of a range is committed
together when the last one is done: a failure leaves all earlier pictures as they were.

A range renders serially in this process, or with ``--workers N`` / ``--scheduler ADDRESS`` as one
Dask task per frame (:mod:`usdface.render.distribute`): :func:`render_frame` is the same function
either way, so a frame's pixels do not depend on where it was rendered.
"""

from __future__ import annotations

import pathlib
from dataclasses import dataclass

from usdface.contract import Input, Output, Stage, StageResult, param
from usdface.files import USD_READ_SUFFIXES, USD_SUFFIXES

#: Size limits against typing mistakes (--spp 1000000000) that would run for days or fail deep inside
#: Mitsuba; USDFACE_ALLOW_LARGE=1 lifts them (usdface.contract.param's soft_max). The image's memory is
#: bounded too: width * height at most USDFACE_MAX_PIXELS (default 2**25 pixels, about 2 GiB of film at
#: FILM_BYTES_PER_PIXEL, 16 times that with USDFACE_ALLOW_LARGE=1; see usdface.render.camera.check_film).
MAX_SPP = 1 << 16
MAX_SIDE = 16384
MAX_FRAMES = 100_000
#: More local worker processes than this is a typing mistake on one machine (USDFACE_ALLOW_LARGE=1 lifts it).
MAX_WORKERS = 256


@dataclass
class ShotParams:
    """Parameters of the shot layer.

    >>> from usdface.contract import make_params
    >>> make_params(ShotParams, {}).time is None, make_params(ShotParams, {"time": "12"}).time
    (True, 12.0)
    """

    time: float | None = param(None, "time code whose meshes are framed (default: the start)")


def _run_shot(inputs: dict, output: Output, params: ShotParams) -> StageResult:
    from usdface.render import shot

    layer, metrics = shot.shot_layer(inputs["asset"], output.path, time=params.time)
    return StageResult(layer=layer, metrics=metrics)


SHOT = Stage(
    name="shot", help="a shot layer: the asset + a framing camera + portrait lighting",
    params=ShotParams,
    inputs={"asset": Input("the asset to frame (e.g. face.usda)", USD_READ_SUFFIXES, positional=True)},
    # a shot is a layer over the asset (a .usdz holds one: `usdface package shot.usda -o shot.usdz` makes it)
    output="shot.usda", suffixes=USD_SUFFIXES, run=_run_shot)


@dataclass
class RenderParams:
    """Parameters of a render (Mitsuba 3, the Lafortune skin BSDF).

    >>> from usdface.contract import make_params
    >>> make_params(RenderParams, {}).times()
    [None]
    >>> make_params(RenderParams, {"frames": "0:10:5"}).times()
    [0.0, 5.0, 10.0]
    >>> make_params(RenderParams, {"time": 3, "frames": "0:10"})
    Traceback (most recent call last):
    ...
    usdface.errors.UsdFaceError: give either --time or --frames, not both
    """

    time: float | None = param(None, "time code (default: the start time code)")
    frames: str = param("", "frame range A:B or A:B:STEP in the stage's time codes (exclusive with --time)",
                        metavar="A:B")
    spp: int = param(64, "samples per pixel", min=1, max=1 << 24, soft_max=MAX_SPP)
    resolution: tuple[int, int] = param((0, 0), "image size (0 0: 512 wide with the camera's aspect)",
                                        min=0, max=1 << 16, soft_max=MAX_SIDE, metavar=("W", "H"))
    camera: str = param("", "camera prim (default: the shot's)", metavar="PATH")
    integrator: str = param("direct", "direct lighting with MIS, as the paper, or full path tracing",
                            choices=("direct", "path"))
    max_depth: int = param(8, "path depth for --integrator path", min=1, max=64)
    denoise: bool = param(True, "a finished frame: a box pixel filter, albedo, normal, depth and object-id passes "
                          "in the EXR's layers, the beauty denoised with them (Open Image Denoise) in its RGB and "
                          "the PNG, the noisy beauty beside; --no-denoise: the beauty alone, Gaussian-filtered, "
                          "as rendered")
    workers: int = param(0, "render the frames on a local Dask cluster of N worker processes (0: serially, "
                         "in this process)", min=0, max=4096, soft_max=MAX_WORKERS, metavar="N",
                         output=False)
    scheduler: str = param("", "render the frames on the Dask cluster whose scheduler is at ADDRESS "
                           "(e.g. tcp://host:8786; its workers must see the output folder at the same path)",
                           metavar="ADDRESS", output=False)

    def check(self):
        from usdface.errors import UsdFaceError

        if self.time is not None and self.frames:
            raise UsdFaceError("give either --time or --frames, not both")
        from usdface.contract import shown

        if self.workers and self.scheduler:
            raise UsdFaceError(f"give either --workers {self.workers} or --scheduler {shown(self.scheduler)}, "
                               "not both")
        if self.scheduler and ("://" not in self.scheduler and ":" not in self.scheduler):
            raise UsdFaceError(f"--scheduler {shown(repr(self.scheduler))}: give the scheduler's address, e.g. "
                               "tcp://host:8786")
        w, h = self.resolution
        if (w == 0) != (h == 0):
            raise UsdFaceError(f"--resolution {w} {h}: give both sides (or 0 0 for the default)")
        if w:
            from usdface.render.camera import FILM_BYTES_PER_PIXEL, FINISHED_BYTES_PER_PIXEL, check_film

            check_film(w, h, "--resolution",
                       bytes_per_pixel=FINISHED_BYTES_PER_PIXEL if self.denoise else FILM_BYTES_PER_PIXEL)
        self.times()

    def times(self) -> list:
        """The time codes to render (``[None]``: the stage's start)."""
        from usdface.render.frames import parse_frames

        import os

        from usdface.contract import ALLOW_LARGE_ENV

        if self.frames:
            large = os.environ.get(ALLOW_LARGE_ENV) == "1"
            return parse_frames(self.frames, max_frames=100 * MAX_FRAMES if large else MAX_FRAMES)
        return [self.time]


def _render_products(out: pathlib.Path, params: RenderParams) -> dict:
    from usdface.render.frames import frame_path

    times = params.times()
    many = len(times) > 1
    products = {}
    for i, t in enumerate(times):
        path = frame_path(out, t if t is not None else 0.0, many) if many else out
        key = "main" if i == 0 else f"frame{i}"
        products[key] = path
        if path.suffix.lower() == ".exr":
            products["png" if i == 0 else f"png{i}"] = path.with_suffix(".png")
    return products


@dataclass(frozen=True)
class FrameJob:
    """One frame of a render: what a worker (or the serial loop) needs to render it and write its files.

    ``outputs`` are (temporary path, ``"exr"`` or ``"png"``) pairs, the paths the runner gave the stage.
    Small and picklable: it travels to Dask workers (:mod:`usdface.render.distribute`).
    """

    source: str
    time: float | None
    camera: str
    resolution: tuple | None
    spp: int
    integrator: str
    max_depth: int
    outputs: tuple
    denoise: bool = True
    first: bool = False
    threads: int = 0
    run: str = ""


#: The stage and mesh reader a process opened, kept for the next frames of the same render:
#: {(path, run): (stage, reader)}.
_OPENED: dict = {}


def _opened(source: str, run: str = ""):
    """The composed stage at ``source`` and a :class:`MeshReader` for it, opened once per render (``run``).

    Keyed by the render, not by the shot file's time stamp: a worker of a long-lived cluster (or a
    script's process) must not reuse a stage whose weaker layers (material, geometry) changed since.
    """
    import os

    from usdface.render import adapter
    from usdface.usd import stage as usdstage

    key = (os.path.abspath(source), run)
    if key not in _OPENED:
        _OPENED.clear()  # one stage at a time
        _OPENED[key] = (usdstage.open_stage(source), adapter.MeshReader(adapter.DEFAULT_LOOP_LEVEL, source))
    return _OPENED[key]


def render_frame(job: FrameJob) -> dict:
    """Render one frame and write its pictures to ``job.outputs``; returns its figures.

    With ``job.denoise`` the frame is finished (:func:`usdface.render.passes.finish`): rendered with a box
    filter, its passes computed and its beauty denoised, here (on the worker, for a distributed range); the
    EXR holds every pass as a named layer (:func:`usdface.render.passes.exr_channels`), the PNG the denoised
    beauty. Every frame uses the same sampler seed and the denoiser a fixed input scale, so a region that
    does not move between frames gets the same noise and changes only as far as the denoiser's reach sees
    what moves near it (benchmarks/denoise.py measures it).

    Each file is written under a temporary name of its own (with this process's id) and renamed onto
    its output path, so that a killed attempt leaves no partial file there. Returns ``seconds`` (the
    render), ``denoise_seconds`` (the passes and the denoiser), ``warnings`` (the scene build's), ``worker``
    and, for the first frame, ``width``, ``height`` and ``mean`` (of the linear RGB written).
    """
    import os

    from usdface.files import temp_name
    from usdface.io import image as images
    from usdface.render import adapter
    from usdface.render.distribute import worker_name
    from usdface.version import __version__

    if job.threads:  # several workers on one machine: share its cores instead of each taking all of them
        import drjit as dr

        dr.set_thread_count(job.threads)
    usd, reader = _opened(job.source, job.run)
    mi = adapter.mitsuba()
    build = adapter.build_scene(usd, job.time, camera=job.camera or None, resolution=job.resolution, spp=job.spp,
                                integrator=job.integrator, max_depth=job.max_depth, source=job.source,
                                reader=reader, rfilter="box" if job.denoise else "gaussian")
    scene = adapter.load_scene(build)
    img, seconds = adapter.render(build, scene=scene)
    meta = build.metadata()
    # Only what the picture depends on: no timings, no absolute paths (same inputs, same bytes).
    meta.update(stage=pathlib.Path(job.source).name, variant=mi.variant(), version=f"usdface {__version__}",
                maxDepth=job.max_depth if job.integrator == "path" else "")
    exr, names, finish_seconds = img, None, 0.0
    if job.denoise:
        from usdface.render import passes

        frame = passes.finish(build, scene, img, threads=job.threads)
        img, finish_seconds = frame.beauty, sum(frame.seconds.values())
        exr, names = passes.exr_channels(frame)
        meta.update(frame.metadata())
    del scene
    for path, kind in job.outputs:
        part = temp_name(path)
        try:
            if kind == "exr":
                images.write_exr(exr, part, meta, channels=names)
            else:
                images.write_png(img, part, meta)
            os.replace(part, path)
        finally:
            if os.path.exists(part):
                os.remove(part)
    out = {"seconds": seconds, "denoise_seconds": finish_seconds, "warnings": list(build.warnings),
           "worker": worker_name()}
    if job.first:
        import numpy as np

        out.update(width=int(img.shape[1]), height=int(img.shape[0]), mean=float(np.mean(img[..., :3])))
    return out


def _run_render(inputs: dict, output: Output, params: RenderParams) -> StageResult:
    import os
    import sys
    import time

    distributed = bool(params.workers or params.scheduler)
    # Workers of --scheduler run in folders of their own: they get absolute paths.
    here = os.path.abspath if distributed else os.fspath
    source = here(inputs["shot"])
    times = params.times()
    resolution = tuple(params.resolution) if params.resolution[0] else None
    threads = max(1, (os.cpu_count() or 1) // params.workers) if params.workers else 0
    run = f"{os.getpid()}-{time.time_ns()}"  # this render: workers open the stage once for it
    jobs, labels = [], []
    for i, t in enumerate(times):
        key, png = ("main", "png") if i == 0 else (f"frame{i}", f"png{i}")
        kind = "exr" if output.products[key].suffix.lower() == ".exr" else "png"
        outputs = [(here(output.temp(key)), kind)]
        if png in output.products:
            outputs.append((here(output.temp(png)), "png"))
        jobs.append(FrameJob(source, t, params.camera, resolution, params.spp, params.integrator, params.max_depth,
                             tuple(outputs), denoise=params.denoise, first=i == 0, threads=threads, run=run))
        labels.append(f"frame {t:g}" if t is not None else "the frame")
    if not distributed:
        _opened(source, run)  # open errors before any progress bar
    bar = None
    if len(times) > 1:
        from tqdm import tqdm

        bar = tqdm(total=len(times), desc="render", unit="frame", file=sys.stderr, disable=None)
    try:
        if distributed:
            from usdface.render import distribute

            results = distribute.run(render_frame, jobs, labels, workers=params.workers, scheduler=params.scheduler,
                                     log=output.log, progress=None if bar is None else lambda: bar.update(1))
            import warnings

            for text in dict.fromkeys(w for r in results for w in r["warnings"]):  # once each, in order
                warnings.warn(text)
        else:
            results = []
            for job in jobs:
                results.append(render_frame(job))
                if bar is not None:
                    bar.update(1)
    finally:
        if bar is not None:
            bar.close()
        _OPENED.clear()
    first = results[0]
    metrics = {"frames": len(times), "spp": params.spp, "integrator": params.integrator, "denoised": params.denoise,
               "width": first["width"], "height": first["height"], "mean": first["mean"]}
    return StageResult(metrics=metrics, timings={"render_seconds": sum(r["seconds"] for r in results),
                                                 "denoise_seconds": sum(r["denoise_seconds"] for r in results)})


RENDER = Stage(
    name="render", help="path-trace a composed stage with Mitsuba (Lafortune skin): linear EXR + sRGB PNG",
    params=RenderParams,
    inputs={"shot": Input("the composed stage to render (a shot layer)", USD_READ_SUFFIXES, positional=True,
                          renamed_from=("stage",))},
    output="frame.exr", suffixes=(".exr", ".png"), run=_run_render, products=_render_products,
    validate_layer=False)


@dataclass
class PreviewParams:
    """Parameters of a raster preview.

    >>> from usdface.contract import make_params
    >>> make_params(PreviewParams, {"size": [320, 240]}).size
    (320, 240)
    """

    frames: str = param("", "frame range A:B or A:B:STEP for a contact sheet (default: the start)", metavar="A:B")
    size: tuple[int, int] = param((0, 0), "size of one frame (0 0: 512 square, 256 in a contact sheet)", min=0,
                                  max=8192, metavar=("W", "H"))

    def check(self):
        from usdface.errors import UsdFaceError
        from usdface.render.camera import check_film
        from usdface.render.frames import parse_frames

        w, h = self.size
        if (w == 0) != (h == 0):
            raise UsdFaceError(f"--size {w} {h}: give both sides (or 0 0 for the default)")
        n = len(parse_frames(self.frames, max_frames=1024)) if self.frames else 1
        if w:  # the contact sheet holds every frame: its pixels are bounded as a render's are
            check_film(w * n, h, "--size" if n == 1 else f"--size x {n} frames")


def _run_preview(inputs: dict, output: Output, params: PreviewParams) -> StageResult:
    from usdface.errors import UsdFaceError
    from usdface.render import frames, preview
    from usdface.io import image as images
    from usdface.usd import stage as usdstage

    usd = usdstage.open_stage(inputs["asset"])
    times = frames.parse_frames(params.frames, max_frames=1024) if params.frames else [None]
    size = tuple(params.size) if params.size[0] else ((512, 512) if len(times) == 1 else (256, 256))
    shots = []
    try:
        for t in times:  # a loop over frames
            p, f, n = frames.preview_meshes(usd, t)
            shots.append(preview.render_mesh(p, f, n, size=size))
    except UsdFaceError as exc:
        if exc.path is not None:
            raise
        raise UsdFaceError(exc.message, inputs["asset"]) from None  # what is wrong is the stage's
    meta = {"stage": pathlib.Path(inputs["asset"]).name,
            "frames": "default" if times == [None] else f"{times[0]:g}:{times[-1]:g} ({len(times)})"}
    images.write_png(frames.contact_sheet(shots), output.temp(), meta)
    return StageResult(metrics={"frames": len(times), "width": size[0], "height": size[1]})


PREVIEW = Stage(
    name="preview", help="fast raster preview (pyrender, EGL); a contact sheet for frame ranges",
    params=PreviewParams,
    inputs={"asset": Input("the stage to preview (an asset, or a shot layer)", USD_READ_SUFFIXES, positional=True,
                           renamed_from=("stage",))},
    output="preview.png", suffixes=(".png",), run=_run_preview, validate_layer=False)
