"""A finished frame: the beauty denoised with its auxiliary passes, and the passes compositors use.

:func:`finish` takes a frame rendered with a box pixel filter (:func:`usdface.render.adapter.render` of a
build made with ``rfilter="box"``) and computes, from the same scene:

- **albedo** and **normal** (world-space shading normal), the first visible surface's, averaged over
  ``min(spp, MAX_AUX_SPP)`` jittered camera samples over each pixel's box, as the beauty's are (Mitsuba's
  ``aov`` integrator, the same sensor and box filter, samples of their own): OIDN's auxiliary inputs.
  A cornea (a thin dielectric: specular reflection, straight transmission) has no diffuse albedo, and
  OIDN's guidance for such a delta surface is the surface seen through it: the auxiliary scene leaves the
  corneas out, so behind a cornea these are the iris's, the pupil's and the sclera's.
- **coverage**: the fraction of those samples that hit a surface (corneas left out, so the eyes count
  through them). It is a matte in a layer of its own, not the beauty's alpha: the beauty shows the dome (the
  studio backdrop) wherever the face does not cover the pixel, so its RGB is not premultiplied by it (and
  with an environment light Mitsuba's own alpha counts every camera ray as valid).
- **depth**: the distance along the camera's viewing axis (planar Z) to the first surface a ray through the
  pixel's centre hits, in the stage's units; ``inf`` where it hits nothing (OpenEXR's convention for an
  empty pixel). Not anti-aliased, as compositors expect of Z.
- **object id**: the prim hit by the ray through the pixel's centre, numbered 1..n over the prims of the
  scene's shapes (meshes, and lights with a shape) sorted by path (0: nothing); the table id -> prim path
  travels in the file's metadata (``objectIds``).
- the beauty **denoised** (:func:`usdface.render.denoise.denoise`, prefiltered auxiliaries), and the
  noisy beauty beside it.

:func:`exr_channels` lays them out as named layers the way Nuke and Blender's compositor read them:
``R G B`` (the denoised beauty), ``noisy.R/G/B``, ``albedo.R/G/B``, ``normal.X/Y/Z``, ``depth.Z``,
``objectid.X``, ``coverage.X`` (Blender shows them as the Image node's outputs ``Combined``, ``noisy``,
``albedo``, ``normal``, ``depth``, ``objectid``, ``coverage``). OpenEXR stores channels sorted by name:
read them by name (:func:`usdface.io.image.read_exr_layers`), not by position.
"""

from __future__ import annotations

import json
import time as _time
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

#: OIDN's auxiliary passes take at most this many samples per pixel: they converge far faster than the
#: beauty (one camera ray each, no light sampling) and are prefiltered anyway (the demo's shot at 64 spp,
#: benchmarks/denoise.py: the denoised face's relative RMSE 0.0278 with 16, 0.0276 with 64, at half the time).
MAX_AUX_SPP = 16


@dataclass
class Frame:
    """One finished frame (H x W pixels).

    beauty : (H, W, 3) float32, the denoised linear RGB
    noisy : (H, W, 3) float32, the rendered linear RGB
    coverage : (H, W) float32, the fraction of the pixel's camera rays that hit a surface
    albedo, normal : (H, W, 3) float32
    depth : (H, W) float32, planar distance from the camera, stage units (inf: nothing)
    object_id : (H, W) float32, integer ids (0: nothing)
    ids : {id: prim path}
    seconds : {"aux": s, "hits": s, "denoise": s}
    """

    beauty: np.ndarray
    noisy: np.ndarray
    coverage: np.ndarray
    albedo: np.ndarray
    normal: np.ndarray
    depth: np.ndarray
    object_id: np.ndarray
    ids: dict
    seconds: dict

    def metadata(self) -> dict:
        """The EXR's ``usdface:*`` attributes that say what its layers hold."""
        from usdface.render import denoise

        return {"denoiser": denoise.describe(), "rfilter": "box",
                "objectIds": json.dumps({str(k): v for k, v in sorted(self.ids.items())}, separators=(",", ":")),
                "passes": "R G B: denoised beauty (see denoiser); noisy: beauty as "
                          "rendered (box filter); albedo, normal (world, pixel means): OIDN's inputs; coverage: "
                          "the fraction of camera rays that hit a surface; depth.Z: planar, stage units, inf "
                          "where empty; objectid: objectIds"}


def aux_scene(build) -> dict:
    """The Mitsuba dict of ``build`` for the auxiliary passes: its sensor with an RGBA film, its meshes but the
    corneas (an emissive mesh stays), none of its lights, and the ``aov`` integrator writing albedo and
    shading normal after its inner ``direct`` integrator's RGBA (light samples only: no second ray; its
    alpha is the coverage)."""
    sensor = dict(build.scene["sensor"])
    sensor["film"] = {**sensor["film"], "pixel_format": "rgba"}
    scene = {"type": "scene", "sensor": sensor,
             "integrator": {"type": "aov", "aovs": "albedo:albedo,normal:sh_normal",
                            "inner": {"type": "direct", "emitter_samples": 1, "bsdf_samples": 0}}}
    for key, kind in build.shape_kinds.items():
        if kind != "cornea":
            scene[key] = build.scene[key]
    return scene


def render_aux(build, seed: int = 0, spp: int | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(albedo (H, W, 3), normal (H, W, 3), coverage (H, W)) float32 of ``build`` (:func:`aux_scene`), at
    ``spp`` samples per pixel (default ``min(build.spp, MAX_AUX_SPP)``): each the mean over the pixel's samples
    (zero for the samples that hit nothing), as OIDN takes them (a normal need not be unit length)."""
    from usdface.render import adapter

    mi = adapter.mitsuba()
    scene = mi.load_dict(aux_scene(build), optimize=False)
    n = min(build.spp, MAX_AUX_SPP) if spp is None else int(spp)
    img = adapter.accumulate(scene, n, build.resolution, seed).astype(np.float32)
    coverage = np.clip(img[..., 3], 0.0, 1.0).astype(np.float32)
    albedo = np.clip(img[..., 4:7], 0.0, 1.0).astype(np.float32)
    normal = np.clip(img[..., 7:10], -1.0, 1.0).astype(np.float32)
    return albedo, normal, coverage


class Hits(NamedTuple):
    """What the ray through each pixel's centre hits first: depth (H, W) float32 (planar, stage units; inf:
    nothing), object_id (H, W) float32 (0: nothing), ids {id: prim path}, points (H, W, 3) float32 (world
    space; 0 where nothing)."""

    depth: np.ndarray
    object_id: np.ndarray
    ids: dict
    points: np.ndarray


#: Pixels whose centre rays are traced at once (bounds Dr.Jit's memory: about 200 bytes a ray and its hit).
HIT_BLOCK = 1 << 20


def pixel_hits(build, scene) -> Hits:
    """One ray through each pixel's centre (the aperture's centre for a thin lens) into the loaded beauty
    ``scene`` (corneas included: they are what the camera sees first), :data:`HIT_BLOCK` pixels at a time.
    The shapes are numbered by their prims' sorted paths."""
    from usdface.render import adapter

    mi = adapter.mitsuba()
    w, h = build.resolution
    sensor = scene.sensors()[0]
    # planar depth: the hit's distance along the camera's forward axis (Mitsuba's cameras look along +Z)
    to_world = np.array(sensor.world_transform().matrix, np.float64).reshape(4, 4)
    forward = to_world[:3, 2] / np.linalg.norm(to_world[:3, 2])
    shapes = [(shape, build.shape_paths.get(shape.id(), shape.id())) for shape in scene.shapes()]
    paths = sorted({path for _, path in shapes})
    number = {p: i + 1 for i, p in enumerate(paths)}
    n = w * h
    depth, ids, hit = np.full(n, np.inf, np.float32), np.zeros(n, np.float32), np.zeros((n, 3), np.float32)
    for start in range(0, n, HIT_BLOCK):  # blocks of a million pixels, not a loop over pixels
        k = np.arange(start, min(n, start + HIT_BLOCK))
        ray, _ = sensor.sample_ray(0.0, 0.5, mi.Point2f((k % w + 0.5) / w, (k // w + 0.5) / h), mi.Point2f(0.5, 0.5))
        si = scene.ray_intersect(ray)
        valid = np.array(si.is_valid(), bool)
        p = np.stack([np.array(si.p.x), np.array(si.p.y), np.array(si.p.z)], axis=1).astype(np.float64)
        hit[k[valid]] = p[valid]
        depth[k[valid]] = (p[valid] - to_world[:3, 3]) @ forward
        for shape, path in shapes:  # a loop over the scene's few shapes, not over pixels
            ids[k[np.array(si.shape == mi.ShapePtr(shape), bool) & valid]] = number[path]
    return Hits(depth.reshape(h, w), ids.reshape(h, w), {number[p]: p for p in paths}, hit.reshape(h, w, 3))


def finish(build, scene, image: np.ndarray, *, threads: int = 0, seed: int = 0) -> Frame:
    """The finished :class:`Frame` of ``image`` ((H, W, 3) linear RGB, rendered from ``build`` with a box
    filter) and its loaded ``scene``: auxiliary passes (sampler ``seed``), depth and ids, the denoised beauty
    (OIDN on ``threads`` threads, 0: all)."""
    from usdface.render import denoise as dn

    t0 = _time.perf_counter()
    albedo, normal, coverage = render_aux(build, seed)
    t1 = _time.perf_counter()
    depth, object_id, ids, _ = pixel_hits(build, scene)
    t2 = _time.perf_counter()
    noisy = np.ascontiguousarray(image[..., :3], np.float32)
    beauty = dn.denoise(noisy, albedo, normal, threads=threads)
    t3 = _time.perf_counter()
    return Frame(beauty, noisy, coverage, albedo, normal, depth, object_id, ids,
                 {"aux": t1 - t0, "hits": t2 - t1, "denoise": t3 - t2})


#: The EXR's channels (as written: OpenEXR stores them sorted by name) and the Frame field and component of each.
CHANNELS = (("R", "beauty", 0), ("G", "beauty", 1), ("B", "beauty", 2),
            ("noisy.R", "noisy", 0), ("noisy.G", "noisy", 1), ("noisy.B", "noisy", 2),
            ("albedo.R", "albedo", 0), ("albedo.G", "albedo", 1), ("albedo.B", "albedo", 2),
            ("normal.X", "normal", 0), ("normal.Y", "normal", 1), ("normal.Z", "normal", 2),
            ("depth.Z", "depth", None), ("objectid.X", "object_id", None), ("coverage.X", "coverage", None))


def exr_channels(frame: Frame) -> tuple[np.ndarray, tuple[str, ...]]:
    """The frame's (H, W, 15) float32 pixels and their channel names (:data:`CHANNELS`), in that order."""
    planes = [getattr(frame, field) if k is None else getattr(frame, field)[..., k] for _, field, k in CHANNELS]
    return np.stack(planes, axis=2).astype(np.float32), tuple(name for name, _, _ in CHANNELS)
