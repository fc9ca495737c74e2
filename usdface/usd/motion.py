"""The skin's time-sampled points as USD: inline time samples for short takes, value clips for long ones.

:func:`build_motion` authors ``/Face/Skin/Mesh``'s (and ``/Face/Skin/Proxy``'s, when asked)
``points``, ``normals`` (``vertex``
interpolation) and ``extent`` at every frame of a take, streamed from an iterator of frame chunks:

- a take of at most ``clip_frames`` frames is written inline in the motion layer;
- a longer one becomes USD value clips: every ``clip_frames`` frames go to one clip layer
  (``motion.clips/clip_0000.usdc``, ... beside the motion layer), saved and released before the next
  is built, so peak memory is one clip's frames whatever the take's length. ``UsdUtils`` stitches
  them: :func:`pxr.UsdUtils.StitchClipsTopology` writes the topology layer (the attributes' declarations,
  ``motion.topology.usdc``, sublayered by the motion layer), :func:`pxr.UsdUtils.StitchClipsManifest` the
  clip manifest (``motion.manifest.usdc``), and the motion layer holds the ``default`` clip set
  (asset paths, active clips, identity clip times).

Every file goes through a ``place(name, final_path) -> path to write`` callback, so a stage writes its
temporary names (``output.add_product`` then ``output.temp``) while the clip set names the final ones.
"""

from __future__ import annotations

import os
import pathlib
from collections.abc import Callable, Iterable

import numpy as np

from usdface.usd import stage as usdstage

#: Frames per clip layer (and the most frames written inline), by default.
CLIP_FRAMES = 600
#: The clip set's name.
CLIP_SET = "default"


def clip_name(index: int) -> str:
    """The product name of clip ``index`` (``clip_0000``)."""
    return f"clip_{index:04d}"


def motion_files(path: os.PathLike, n_frames: int, clip_frames: int = CLIP_FRAMES) -> dict[str, pathlib.Path]:
    """The files (product name -> final path) :func:`build_motion` writes for ``n_frames`` frames, besides
    the motion layer itself: none inline; else the topology, manifest and clip layers."""
    path = pathlib.Path(path)
    if n_frames <= clip_frames:
        return {}
    n_clips = -(-n_frames // clip_frames)
    folder = path.with_name(f"{path.stem}.clips")
    out = {"topology": path.with_name(f"{path.stem}.topology.usdc"),
           "manifest": path.with_name(f"{path.stem}.manifest.usdc")}
    out.update({clip_name(i): folder / f"{clip_name(i)}.usdc" for i in range(n_clips)})
    return out


def _new_layer(where, fps, start, end, anonymous=False):
    from pxr import Sdf

    layer = Sdf.Layer.CreateAnonymous(".usdc") if anonymous else Sdf.Layer.CreateNew(os.fspath(where))
    if layer is None:
        raise OSError(f"USD could not create {where}")
    layer.defaultPrim = usdstage.DEFAULT_PRIM
    layer.pseudoRoot.SetInfo("metersPerUnit", usdstage.METERS_PER_UNIT)
    layer.pseudoRoot.SetInfo("upAxis", usdstage.UP_AXIS)
    layer.timeCodesPerSecond = fps
    layer.framesPerSecond = fps
    layer.startTimeCode, layer.endTimeCode = float(start), float(end)
    return layer


def _mesh_spec(layer, prim_path=usdstage.RENDER):
    """``over`` ``prim_path`` (a mesh under ``/Face/Skin``) and its three animated attributes' specs."""
    from pxr import Sdf

    spec = Sdf.CreatePrimInLayer(layer, prim_path)
    for s in (spec, spec.nameParent, spec.nameParent.nameParent):
        s.specifier = Sdf.SpecifierOver
    pts = Sdf.AttributeSpec(spec, "points", Sdf.ValueTypeNames.Point3fArray)
    nrm = Sdf.AttributeSpec(spec, "normals", Sdf.ValueTypeNames.Normal3fArray)
    nrm.SetInfo("interpolation", "vertex")
    ext = Sdf.AttributeSpec(spec, "extent", Sdf.ValueTypeNames.Float3Array)
    return spec, pts.path, nrm.path, ext.path


def _mesh_specs(layer, meshes):
    """The animated attributes' paths of each mesh of ``meshes`` in ``layer``: a list of (points, normals, extent)."""
    return [tuple(_mesh_spec(layer, m)[1:]) for m in meshes]


def _write_samples(layer, paths, times, points, normals) -> None:
    """Sdf's per-sample setter for ``len(times)`` frames (USD has no bulk time-sample setter in Python)."""
    from pxr import Vt

    p_path, n_path, e_path = paths
    points = np.asarray(points, np.float32)
    normals = np.asarray(normals, np.float32)
    lo, hi = points.min(axis=1), points.max(axis=1)  # (f, 3): the extent per frame, one pass over the chunk
    for k, t in enumerate(np.asarray(times, np.float64).tolist()):
        layer.SetTimeSample(p_path, t, Vt.Vec3fArray.FromNumpy(points[k]))
        layer.SetTimeSample(n_path, t, Vt.Vec3fArray.FromNumpy(normals[k]))
        layer.SetTimeSample(e_path, t, Vt.Vec3fArray.FromNumpy(np.stack([lo[k], hi[k]])))


def _pieces(chunks: Iterable, size: int, n_meshes: int = 1):
    """``(block, [(points, normals), ...])``: the frames of ``chunks`` cut where blocks of ``size`` frames
    begin, so a writer can stream each piece into its block's layer without holding the block (block = frame
    index // size). A chunk is ``(points (f, V, 3), normals (f, V, 3))`` for one mesh, or a sequence of
    ``n_meshes`` such pairs (one per mesh, the same f)."""
    done = 0
    for chunk in chunks:
        pairs = [chunk] if n_meshes == 1 else list(chunk)
        if len(pairs) != n_meshes:
            raise ValueError(f"a chunk must hold points and normals of {n_meshes} meshes, got {len(pairs)}")
        pairs = [(np.asarray(p, np.float32), np.asarray(n, np.float32)) for p, n in pairs]
        for p, n in pairs:
            if p.ndim != 3 or p.shape[-1] != 3 or n.shape != p.shape or len(p) != len(pairs[0][0]):
                raise ValueError(f"a chunk must be points and normals (f, V, 3) of one shape, got {p.shape}, "
                                 f"{n.shape}")
        f = len(pairs[0][0])
        at = 0
        while at < f:
            take = min(size - done % size, f - at)
            yield done // size, [(p[at:at + take], n[at:at + take]) for p, n in pairs]
            done += take
            at += take


def build_motion(path: os.PathLike, times, chunks: Iterable, rate: float, clip_frames: int = CLIP_FRAMES,
                 place: Callable[[str, pathlib.Path], os.PathLike] | None = None,
                 meshes: tuple[str, ...] = (usdstage.RENDER,)):
    """Author the skin's animation for ``times`` from ``chunks``; returns ``(layer, files)``.

    ``meshes`` names the animated meshes (default the render mesh; ``(RENDER, PROXY)`` animates the proxy
    too): with more than one, each chunk is a sequence of ``(points, normals)`` pairs, one per mesh, and each
    clip layer holds every mesh's samples (each mesh has its own clip set, of the same clip layers).

    Parameters
    ----------
    path : final path of the motion layer (the clip set's asset paths are relative to its folder)
    times : (F,) increasing time codes, one per frame
    chunks : iterable of ``(points (f, V, 3), normals (f, V, 3))`` float arrays (mm; unit normals), in
        frame order, ``sum f = F``; any chunk sizes (several meshes: a sequence of such pairs per chunk)
    rate : time codes per second (``timeCodesPerSecond`` and ``framesPerSecond``)
    clip_frames : most frames inline, and frames per clip layer beyond that
    place : ``place(product_name, final_path) -> path to write`` (default: the final path itself)

    Returns
    -------
    layer : an anonymous ``pxr.Sdf.Layer``, the motion layer to save at ``path`` (the caller saves it:
        a stage hands it to the runner)
    files : dict product name -> final path of every other file written (empty inline)
    """
    path = pathlib.Path(path)
    place = place or (lambda name, final: final)
    times = np.asarray(times, np.float64).reshape(-1)
    if not len(times) or not np.isfinite(times).all() or (np.diff(times) <= 0).any():
        raise ValueError("times must be finite, increasing and not empty")
    if clip_frames < 1:
        raise ValueError("clip_frames must be >= 1")
    F = len(times)
    layer = _new_layer(None, float(rate), times[0], times[-1], anonymous=True)
    meshes = tuple(meshes)
    if F <= clip_frames:
        _write_inline(layer, chunks, times, meshes)
        return layer, {}
    finals = motion_files(path, F, clip_frames)
    clip_names = [k for k in finals if k.startswith("clip_")]
    written = _write_clips(chunks, times, rate, meshes, clip_frames, clip_names, finals, place)
    _stitch(written, meshes, finals, place)
    _clip_sets(layer, path, times, meshes, clip_frames, clip_names, finals)
    return layer, finals


def _write_inline(layer, chunks, times, meshes) -> None:
    """Every frame's samples in ``layer`` itself."""
    F = len(times)
    specs = _mesh_specs(layer, meshes)
    done = 0
    for _, pairs in _pieces(chunks, F, len(meshes)):
        f = len(pairs[0][0])
        if done + f > F:
            raise ValueError(f"the chunks hold more frames than the {F} times")
        for paths, (p, n) in zip(specs, pairs):
            _write_samples(layer, paths, times[done:done + f], p, n)
        done += f
    if done != F:
        raise ValueError(f"the chunks hold {done} frames, not the {F} times")


def _write_clips(chunks, times, rate, meshes, clip_frames: int, clip_names, finals, place) -> list[str]:
    """The samples streamed into clip layers of ``clip_frames`` frames, each saved and released as the next
    begins; returns the paths written, in order."""
    F = len(times)
    written, done, clip, where = [], 0, None, None

    def close():
        if not clip.Save():
            raise OSError(f"USD could not write {where}")
        written.append(os.fspath(where))

    for i, pairs in _pieces(chunks, clip_frames, len(meshes)):
        f = len(pairs[0][0])
        if i >= len(clip_names) or done + f > F:
            raise ValueError(f"the chunks hold more frames than the {F} times")
        if i == len(written) + 1:  # a new clip begins: the last one is saved and released first
            close()
            clip = None
        if clip is None:
            final = finals[clip_names[i]]
            final.parent.mkdir(parents=True, exist_ok=True)
            where = pathlib.Path(place(clip_names[i], final))
            a, b = i * clip_frames, min((i + 1) * clip_frames, F) - 1
            clip = _new_layer(where, float(rate), times[a], times[b])
            specs = _mesh_specs(clip, meshes)
        for paths, (p, n) in zip(specs, pairs):
            _write_samples(clip, paths, times[done:done + f], p, n)
        done += f
    if clip is not None:
        close()
        clip = None
    if done != F:
        raise ValueError(f"the chunks hold {done} frames, not the {F} times")
    return written


def _stitch(written, meshes, finals, place) -> None:
    """The clips' topology layer and manifest (UsdUtils), one manifest for every animated mesh."""
    from pxr import Sdf, UsdUtils

    topo_where = pathlib.Path(place("topology", finals["topology"]))
    topology = Sdf.Layer.CreateNew(os.fspath(topo_where))
    if not UsdUtils.StitchClipsTopology(topology, written):
        raise OSError(f"UsdUtils could not stitch the clips' topology into {topo_where}")
    topology.defaultPrim = usdstage.DEFAULT_PRIM
    topology.pseudoRoot.SetInfo("metersPerUnit", usdstage.METERS_PER_UNIT)
    topology.pseudoRoot.SetInfo("upAxis", usdstage.UP_AXIS)
    topology.Save()
    man_where = pathlib.Path(place("manifest", finals["manifest"]))
    manifest = Sdf.Layer.CreateNew(os.fspath(man_where))
    # one manifest for every animated mesh: stitched at their common ancestor when there are several (the skin's
    # two meshes: /Face/Skin; with the mouth's cavity: /Face)
    clip_root = meshes[0] if len(meshes) == 1 else _common_ancestor(meshes)
    if not UsdUtils.StitchClipsManifest(manifest, topology, written, Sdf.Path(clip_root)):
        raise OSError(f"UsdUtils could not write the clips' manifest {man_where}")
    manifest.Save()
    del topology, manifest


def _common_ancestor(paths) -> str:
    """The deepest prim path above every one of ``paths``."""
    from pxr import Sdf

    parts = [Sdf.Path(p).GetPrefixes() for p in paths]
    common = [a for a, *rest in zip(*parts) if all(a == b for b in rest)]
    return str(common[-1].GetParentPath() if len(common) == min(map(len, parts)) else common[-1])


def _clip_sets(layer, path, times, meshes, clip_frames: int, clip_names, finals) -> None:
    """The motion layer's topology sublayer and, on each animated mesh, its clip set over the clip layers
    (identity clip times: stage time = clip time over each clip's frames)."""
    from pxr import Sdf, Vt

    F = len(times)

    def rel(p):
        return "./" + os.path.relpath(p, path.parent).replace(os.sep, "/")

    layer.subLayerPaths.append(rel(finals["topology"]))
    starts = np.arange(0, F, clip_frames)
    clip_times = []
    for a in starts:  # identity clip times: stage time = clip time over each clip's frames
        b = min(a + clip_frames, F) - 1
        clip_times += [(float(times[a]), float(times[a])), (float(times[b]), float(times[b]))]
    for mesh_path in meshes:
        spec = Sdf.CreatePrimInLayer(layer, mesh_path)
        for s in (spec, spec.nameParent, spec.nameParent.nameParent):
            s.specifier = Sdf.SpecifierOver
        spec.SetInfo("clips", {CLIP_SET: {
            "assetPaths": Sdf.AssetPathArray([rel(finals[k]) for k in clip_names]),
            "primPath": mesh_path,
            "active": Vt.Vec2dArray([(float(times[a]), float(i)) for i, a in enumerate(starts)]),
            "times": Vt.Vec2dArray(clip_times),
            "manifestAssetPath": Sdf.AssetPath(rel(finals["manifest"])),
            "interpolateMissingClipValues": False}})


def write_motion(path: os.PathLike, times, chunks: Iterable, rate: float, clip_frames: int = CLIP_FRAMES,
                 place: Callable[[str, pathlib.Path], os.PathLike] | None = None,
                 meshes: tuple[str, ...] = (usdstage.RENDER,)) -> list[pathlib.Path]:
    """:func:`build_motion` and save the motion layer at ``place("main", path)``; returns every file
    written (final paths, the motion layer first)."""
    path = pathlib.Path(path)
    layer, files = build_motion(path, times, chunks, rate, clip_frames, place, meshes)
    where = (place or (lambda name, final: final))("main", path)
    if not layer.Export(os.fspath(where)):
        raise OSError(f"USD could not write {where}")
    return [path, *files.values()]
