"""Layer conventions: stage metadata, prim paths, atomic saves, provenance, the root layer.

Every usdface layer is in millimetres (``metersPerUnit = 0.001``), Y up, with
``defaultPrim = Face``. Layers are authored in memory and written with
:func:`save_atomic`, so that a failed or interrupted run never leaves a
half-written layer and never destroys the previous one.
"""

from __future__ import annotations

import contextlib
import math
import os
import pathlib
from collections.abc import Mapping, Sequence
from typing import NamedTuple

import numpy as np

from usdface.errors import UsdFaceError
from usdface import files

METERS_PER_UNIT = 0.001
UP_AXIS = "Y"
DEFAULT_PRIM = "Face"

#: Prim paths of DESIGN.md.
FACE = "/Face"
SKIN = "/Face/Skin"
CONTROL = "/Face/Skin/Control"
RENDER = "/Face/Skin/Mesh"
PROXY = "/Face/Skin/Proxy"
EYES = "/Face/Eyes"
LOOKS = "/Face/Looks"

#: Key of usdface's provenance dictionary in a layer's customLayerData.
PROVENANCE_KEY = "usdface"



def new_stage():
    """Create an in-memory stage with usdface's metadata and an Xform at ``/Face``.

    Returns
    -------
    pxr.Usd.Stage
        Anonymous stage; write it with :func:`save_atomic`.
    """
    from pxr import Usd, UsdGeom

    stage = Usd.Stage.CreateInMemory()
    set_stage_metadata(stage)
    face = UsdGeom.Xform.Define(stage, FACE)
    stage.SetDefaultPrim(face.GetPrim())
    return stage


def set_stage_metadata(stage) -> None:
    """Author millimetres, Y up and (when ``/Face`` exists) ``defaultPrim = Face``."""
    from pxr import UsdGeom

    UsdGeom.SetStageMetersPerUnit(stage, METERS_PER_UNIT)
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y)
    prim = stage.GetPrimAtPath(FACE)
    if prim:
        stage.SetDefaultPrim(prim)


def check_output_path(path: str | os.PathLike) -> pathlib.Path:
    """Check that ``path`` is a USD file name in an existing, writable folder."""
    return files.check_output_file(path, files.USD_SUFFIXES,
                                   f"not a USD file name (use one of {', '.join(files.USD_SUFFIXES)})")


def save_atomic(stage_or_layer, path: str | os.PathLike) -> pathlib.Path:
    """Write a stage's root layer (or a layer) to ``path`` atomically.

    The layer is exported to a temporary file in the same folder and renamed
    over ``path``, so readers see either the old layer or the complete new one.
    The file format follows the extension (``.usda`` text, ``.usdc`` crate).
    """
    path = check_output_path(path)
    layer = stage_or_layer.GetRootLayer() if hasattr(stage_or_layer, "GetRootLayer") else stage_or_layer
    with files.atomic_path(path) as tmp:
        if not layer.Export(str(tmp)):
            raise UsdFaceError("USD could not write the layer", path)
    return path


def _vt_value(value):
    """Convert a Python/numpy value into something customLayerData can hold."""
    from pxr import Vt

    if isinstance(value, Mapping):
        return {str(k): _vt_value(v) for k, v in value.items()}
    if isinstance(value, (np.generic,)):
        value = value.item()
    if isinstance(value, (bool, int, float, str)):
        return value
    if isinstance(value, os.PathLike):
        return os.fspath(value)
    if isinstance(value, (Sequence, np.ndarray)) and not isinstance(value, str):
        arr = np.asarray(value)
        if arr.dtype.kind in "iub":
            return Vt.IntArray([int(v) for v in arr.ravel()]) if arr.dtype.kind != "b" else Vt.BoolArray(list(arr.ravel()))
        if arr.dtype.kind == "f":
            return Vt.DoubleArray.FromNumpy(arr.astype(np.float64).ravel())
        return Vt.StringArray([str(v) for v in arr.ravel()])
    if value is None:
        return ""
    return str(value)


def set_provenance(stage_or_layer, stage_name: str, parameters: Mapping | None = None,
                   inputs: Mapping[str, str | os.PathLike] | None = None,
                   metrics: Mapping | None = None, *, input_record: Mapping | None = None,
                   key: str | None = None) -> dict:
    """Record how a layer was made in its ``customLayerData["usdface"]``.

    Parameters
    ----------
    stage_name : str
        The usdface stage (``basemesh``, ``fit``, ``subdivide``, ...).
    parameters : mapping, optional
        The parameters the stage ran with (numbers, strings, lists, nested mappings).
    inputs : mapping of str to path, optional
        Input files by role; each is recorded with its path and SHA-256, so
        that ``build`` can tell whether an input changed.
    metrics : mapping, optional
        Figures the stage measured (errors, counts; timings belong in the build state, not here).
    input_record : mapping, optional
        ``{role: {"path", "sha256"}}`` already computed by the runner (paths relative to the layer);
        used instead of ``inputs``.
    key : str, optional
        The runner's key of this run (stage, version, parameters, input hashes).

    Returns
    -------
    dict
        The provenance dictionary as authored.
    """
    from usdface.version import __version__

    layer = stage_or_layer.GetRootLayer() if hasattr(stage_or_layer, "GetRootLayer") else stage_or_layer
    record = {
        "tool": "usdface",
        "version": __version__,
        "stage": stage_name,
        "parameters": dict(parameters or {}),
        "inputs": dict(input_record) if input_record is not None else
        {role: {"path": os.fspath(p), "sha256": files.file_sha256(p)} for role, p in (inputs or {}).items()},
        "metrics": dict(metrics or {}),
    }
    if key:
        record["key"] = key
    data = dict(layer.customLayerData)
    data[PROVENANCE_KEY] = _vt_value(record)
    layer.customLayerData = data
    return record


def get_provenance(stage_or_layer) -> dict:
    """The ``customLayerData["usdface"]`` dictionary of a layer (empty if none)."""
    layer = stage_or_layer.GetRootLayer() if hasattr(stage_or_layer, "GetRootLayer") else stage_or_layer
    return dict(layer.customLayerData.get(PROVENANCE_KEY, {}))


@contextlib.contextmanager
def write_errors(what: str, source):
    """Turn an ``OSError`` or a USD error (``Tf.ErrorException``) raised while files are written (a full disk, a
    folder not writable) into one line: UsdFaceError ``"{what} ({the reason})"`` naming ``source``."""
    from pxr import Tf

    try:
        yield
    except (OSError, Tf.ErrorException) as exc:
        msg = getattr(exc, "strerror", None) or str(exc).strip().splitlines()[-1][:200]
        raise UsdFaceError(f"{what} ({msg})", source) from None


def gf_matrix(m):
    """A column-vector 4x4 matrix (usdface's convention, (4, 4) array) as ``Gf.Matrix4d``, which acts on row
    vectors: its transpose."""
    from pxr import Gf

    return Gf.Matrix4d(np.asarray(m, np.float64).T.tolist())


def meters_per_unit(stage) -> float:
    """The stage's ``metersPerUnit`` (USD's fallback, 0.01, when it authors none)."""
    from pxr import UsdGeom

    return float(UsdGeom.GetStageMetersPerUnit(stage))


def read_provenance(path) -> dict:
    """The provenance (:func:`get_provenance`) of the layer file ``path``, read afresh (not a layer cached in
    this process); empty when the file is not a layer. Raises what USD raises on an unreadable file."""
    from pxr import Sdf

    layer = Sdf.Layer.OpenAsAnonymous(str(path))
    return get_provenance(layer) if layer else {}


def export_layer(stage_or_layer, tmp: str | os.PathLike, final: str | os.PathLike) -> None:
    """Export a stage's root layer (or a layer) to the temporary file ``tmp`` destined for ``final``.

    Relative asset paths in the layer are written as authored, so they must be relative to
    ``final``'s folder, which is ``tmp``'s too.
    """
    layer = stage_or_layer.GetRootLayer() if hasattr(stage_or_layer, "GetRootLayer") else stage_or_layer
    if not layer.Export(os.fspath(tmp)):
        raise UsdFaceError("USD could not write the layer", final)


def layer_time_range(path: str | os.PathLike) -> dict | None:
    """``{"fps", "start", "end"}`` of a layer that authors a time range (an animated take), else None."""
    from usdface.usd import reading

    layer, _ = reading.open_layer(path, check_values=False)  # root_layer has read and checked it already
    if not (layer.HasStartTimeCode() and layer.HasEndTimeCode()):
        return None
    fps = layer.timeCodesPerSecond if layer.HasTimeCodesPerSecond() else (
        layer.framesPerSecond if layer.HasFramesPerSecond() else 24.0)
    start, end = float(layer.startTimeCode), float(layer.endTimeCode)
    if not (math.isfinite(fps) and 1e-3 <= fps <= 1e6):
        raise UsdFaceError(f"its timeCodesPerSecond is {fps:g}: a take needs a positive rate of time codes "
                           f"(up to a million a second)", path)
    if not (math.isfinite(start) and math.isfinite(end) and start <= end):
        raise UsdFaceError(f"its time range {start:g} to {end:g} is not a range of time codes", path)
    return {"fps": float(fps), "start": start, "end": end}


def take_placement(takes: Sequence[dict | None], fps: float | None, offsets_s: Sequence[float]):
    """The root's time base over animated takes (pure arithmetic; DESIGN.md "the root owns time").

    Each take authors its own ``timeCodesPerSecond`` and range; USD maps a sublayer's time codes
    into the root's by the ratio of the rates, and the root adds a layer offset per take
    (``offset_s`` seconds, in root time codes) so takes of different rates line up in seconds.

    Parameters
    ----------
    takes : per sublayer, ``{"fps", "start", "end"}`` or None (not animated)
    fps : the root's rate, or None for the fastest take's (24 when nothing is animated)
    offsets_s : per sublayer, its start shift in seconds

    Returns
    -------
    (fps, start, end, offsets) : root rate, root range (None when nothing is animated) and the
    layer offset of each sublayer in root time codes.
    """
    animated = [t for t in takes if t]
    rate = float(fps) if fps else (max(t["fps"] for t in animated) if animated else 24.0)
    offsets = [float(o) * rate for o in offsets_s]
    if not animated:
        return rate, None, None, offsets
    starts = [t["start"] * rate / t["fps"] + o for t, o in zip(takes, offsets) if t]
    ends = [t["end"] * rate / t["fps"] + o for t, o in zip(takes, offsets) if t]
    return rate, min(starts), max(ends), offsets


#: Prim types whose prims make a layer heavy (geometry a viewer must load to draw).
HEAVY_TYPES = frozenset({"Mesh", "BasisCurves", "Points", "NurbsPatch", "NurbsCurves", "TetMesh"})


#: An array-valued attribute default or time sample longer than this makes a layer heavy (a face-varying
#: colour primvar of the render mesh: ~13.5k colours and ~80k indices at level 3; a transform or an eye's
#: rotation is a handful of values).
HEAVY_ARRAY_LENGTH = 4096


def is_heavy(layer) -> bool:
    """Whether a layer belongs behind the root's payload: it has a prim spec of a geometry type
    (:data:`HEAVY_TYPES`: the fit's and the eyes' meshes), time samples of ``points`` (the motion
    layer's skin), value clips, or an array-valued attribute (inside variants too) whose default or a
    time sample has more than :data:`HEAVY_ARRAY_LENGTH` elements (the albedo layer's face-varying
    ``primvars:displayColor`` overs). Materials, overs of textures, transforms and eye rotations are light.

    Only Sdf specs are read (nothing is composed); array values are read only when no cheaper rule
    decides, and only their lengths are looked at."""
    from pxr import Sdf

    found = []
    arrays = []  # paths of array-valued attribute specs, looked at when nothing else made the layer heavy

    def visit(path):
        if found:
            return
        if path.IsPrimPath() or path.IsPrimVariantSelectionPath():
            spec = layer.GetPrimAtPath(path)
            if spec is not None and (spec.typeName in HEAVY_TYPES or spec.HasInfo("clips")):
                found.append(path)
        elif path.IsPropertyPath():
            if path.name == "points" and layer.GetNumTimeSamplesForPath(path):
                found.append(path)
                return
            spec = layer.GetAttributeAtPath(path)
            if spec is not None and spec.typeName.isArray:
                arrays.append(path)

    layer.Traverse(Sdf.Path.absoluteRootPath, visit)
    if found:
        return True

    def long(value) -> bool:
        return value is not None and len(value) > HEAVY_ARRAY_LENGTH

    for path in arrays:
        spec = layer.GetAttributeAtPath(path)
        if spec.HasDefaultValue() and long(spec.default):
            return True
        if any(long(layer.QueryTimeSample(path, t)) for t in layer.ListTimeSamplesForPath(path)):
            return True
    return False


def payload_name(path: str | os.PathLike) -> str:
    """File name of the payload layer beside the root ``path``: ``<root stem>.payload.usda``."""
    return f"{pathlib.Path(path).stem}.payload.usda"


class RootLayers(NamedTuple):
    """The root layer, its payload layer (None when no layer is heavy) and the metrics."""

    root: object
    payload: object
    metrics: dict


def _new_layer(suffix: str, rate: float):
    from pxr import Sdf

    layer = Sdf.Layer.CreateAnonymous(suffix)
    layer.defaultPrim = DEFAULT_PRIM
    layer.pseudoRoot.SetInfo("metersPerUnit", METERS_PER_UNIT)
    layer.pseudoRoot.SetInfo("upAxis", UP_AXIS)
    layer.timeCodesPerSecond = rate
    return layer


def _check_one_frame(layers, stages) -> None:
    """Every layer that says its unit and up axis says the same ones: a root over layers in millimetres and in
    metres (or Y and Z up) would compose them at scales or orientations a thousand-fold or 90 degrees apart."""
    from pxr import UsdGeom

    seen: dict[str, tuple] = {}
    for layer_path, st in zip(layers, stages):
        said = (("metersPerUnit", UsdGeom.GetStageMetersPerUnit(st)), ("upAxis", UsdGeom.GetStageUpAxis(st)))
        for key, value in said:
            if not st.HasAuthoredMetadata(key):
                continue
            first = seen.setdefault(key, (value, layer_path))
            if first[0] != value:
                raise UsdFaceError(f"its {key} is {value}, but {first[1]} says {first[0]}: the layers of one asset "
                                   f"share one unit and up axis (convert the layer first)", layer_path)


def root_layers(path: str | os.PathLike, layers: Sequence[str | os.PathLike], fps: float | None = None,
                offsets: Mapping[str, float] | None = None, asset_name: str | None = None,
                version: str | None = None, payload: bool = True) -> RootLayers:
    """The root layer that composes ``layers`` (strongest first) on one time base, heavy ones behind a payload.

    Sublayer paths are relative to the root's folder (an asset folder moves as a whole). The root
    authors usdface's metadata, ``timeCodesPerSecond`` and the range over every animated take
    (:func:`take_placement`); ``offsets`` maps a sublayer's file name to its start in seconds.
    ``/Face`` is a ``def Xform``, a ``component`` model with ``assetInfo`` (name: ``asset_name``, else the
    root's file stem; version: ``version``, else usdface's; identifier: the root layer).

    The payload (``payload=True``): the layers from the first heavy one (:func:`is_heavy`) on go, in their
    order and with their time offsets, into the sublayers of a small text layer ``<root stem>.payload.usda``
    beside the root, which ``/Face`` names in ``payload``; the light layers stronger than every heavy one
    stay sublayers of the root. A payload is weaker than the root's local opinions, so a light layer weaker
    than a heavy one goes into the payload too: the strength order of ``layers`` is kept exactly. Root prims
    of the payload's layers other than ``/Face`` (the head layer's ``/Capture``) get an ``over`` of their own
    with a payload to the same prim of the payload layer. ``payload=False`` sublayers every layer.

    Returns
    -------
    RootLayers : ``(root, payload, metrics)``, anonymous layers to save at ``path`` and beside it
    (``payload`` None when no layer is heavy).
    """
    # over 80 lines, kept whole: the root's layers, their time base and the payload split decided together
    from pxr import Kind, Sdf

    from usdface.version import __version__

    path = pathlib.Path(path)
    offsets = dict(offsets or {})
    names = [pathlib.Path(p).name for p in layers]
    unknown = sorted(set(offsets) - set(names))
    if unknown:
        raise UsdFaceError(f"offsets name {unknown[0]!r}, which is not one of the layers ({', '.join(names)})")
    ambiguous = sorted(n for n in offsets if names.count(n) > 1)
    if ambiguous:
        raise UsdFaceError(f"offsets name {ambiguous[0]!r}, the file name of {names.count(ambiguous[0])} of the "
                           f"layers: rename one so that the offset says which")
    # each layer composes and reads (its own sublayers too), named if not; held while the root is made
    stages = [open_stage(layer_path) for layer_path in layers]
    opened = [st.GetRootLayer() for st in stages]  # handles: valid while their stages are held
    _check_one_frame(layers, stages)
    takes = [layer_time_range(p) for p in layers]
    rate, start, end, offs = take_placement(takes, fps, [offsets.get(n, 0.0) for n in names])
    heavy = [is_heavy(layer) for layer in opened] if payload else [False] * len(layers)
    split = heavy.index(True) if any(heavy) else len(layers)
    subs = []
    for layer_path in layers:
        rel = os.path.relpath(pathlib.Path(layer_path).resolve(), path.resolve().parent).replace(os.sep, "/")
        subs.append(rel if rel.startswith("../") else f"./{rel}")
    root = _new_layer(path.suffix or ".usda", rate)
    if start is not None:
        root.startTimeCode, root.endTimeCode = start, end
    root.subLayerPaths = subs[:split]
    for i, o in enumerate(offs[:split]):
        if o:
            root.subLayerOffsets[i] = Sdf.LayerOffset(o, 1.0)
    face = Sdf.CreatePrimInLayer(root, FACE)
    face.specifier = Sdf.SpecifierDef
    face.typeName = "Xform"
    face.SetInfo("kind", Kind.Tokens.component)
    face.assetInfo = {"name": asset_name or path.stem, "version": version or __version__,
                      "identifier": Sdf.AssetPath(f"./{path.name}")}
    payload_layer = None
    if split < len(layers):
        payload_layer = _new_layer(".usda", rate)
        payload_layer.comment = (f"the heavy layers of {path.name} (and every layer weaker than one), loaded with "
                                 f"the payload of its /Face")
        payload_layer.subLayerPaths = subs[split:]
        for i, o in enumerate(offs[split:]):
            if o:
                payload_layer.subLayerOffsets[i] = Sdf.LayerOffset(o, 1.0)
        target = f"./{payload_name(path)}"
        face.payloadList.explicitItems = [Sdf.Payload(target)]
        outside = []
        for layer in opened[split:]:
            outside += [p.name for p in layer.rootPrims if p.name != DEFAULT_PRIM and p.name not in outside]
        for name in outside:  # e.g. /Capture/Camera of the head layer, which shot and render read through the root
            spec = Sdf.CreatePrimInLayer(root, f"/{name}")
            spec.specifier = Sdf.SpecifierOver
            spec.payloadList.explicitItems = [Sdf.Payload(target, Sdf.Path(f"/{name}"))]
    metrics = {"layers": len(subs), "payload_layers": len(subs) - split, "fps": rate,
               "animated_takes": sum(t is not None for t in takes)}
    if start is not None:
        metrics.update(start=start, end=end)
    return RootLayers(root, payload_layer, metrics)


def root_layer(path: str | os.PathLike, layers: Sequence[str | os.PathLike], fps: float | None = None,
               offsets: Mapping[str, float] | None = None, asset_name: str | None = None):
    """The root of :func:`root_layers` without a payload (every layer a sublayer), as ``(layer, metrics)``;
    kept for callers of the old interface."""
    root, _, metrics = root_layers(path, layers, fps, offsets, asset_name, payload=False)
    return root, metrics


def compose_root(path: str | os.PathLike, layers: Sequence[str | os.PathLike], **time_base) -> pathlib.Path:
    """Write the root layer of :func:`root_layers` to ``path`` (and its payload layer beside it) atomically
    (for scripts and tests; ``usdface compose`` runs the same through the stage runner)."""
    path = check_output_path(path)
    for layer_path in layers:
        if not pathlib.Path(layer_path).is_file():
            raise UsdFaceError("stage layer does not exist", layer_path)
    root, payload, _ = root_layers(path, layers, **time_base)
    if payload is not None:
        save_atomic(payload, path.with_name(payload_name(path)))
    return save_atomic(root, path)


def check_frame(stage, path) -> None:
    """Refuse a stage that says it is in another unit than millimetres or another up axis than Y (usdface's
    frame: DESIGN.md); a stage that says neither is taken to be usdface's."""
    from pxr import UsdGeom

    if stage.HasAuthoredMetadata("metersPerUnit"):
        mpu = UsdGeom.GetStageMetersPerUnit(stage)
        if not math.isclose(mpu, 0.001, rel_tol=1e-6):
            raise UsdFaceError(f"its metersPerUnit is {mpu:g}, not 0.001: usdface reads layers in millimetres "
                               f"(scale it to millimetres first)", path)
    if stage.HasAuthoredMetadata("upAxis") and UsdGeom.GetStageUpAxis(stage) != UsdGeom.Tokens.y:
        raise UsdFaceError(f"its upAxis is {UsdGeom.GetStageUpAxis(stage)}, not Y: usdface reads layers Y up "
                           f"(rotate it first)", path)


def open_stage(path: str | os.PathLike | Sequence[str | os.PathLike]):
    """Open a USD file as a stage, raising :class:`UsdFaceError` (one line, not a USD traceback) if it is
    unreadable, corrupt, fails to compose (missing, cyclic or self sublayers) or authors a value of the
    wrong type; every value it uses has been read once (:func:`usdface.usd.reading.open_checked`), so
    later reads of authored values cannot fail inside USD. USD's warnings become Python warnings.

    ``path`` may be a list of layers, strongest first (an input declared with ``layers``): the stage is
    their composition, as the sublayers of one in-memory root; messages name them as
    :func:`source_name` does."""
    import warnings

    from usdface.usd import reading

    stage, findings = reading.open_checked(path)
    errors = [f for f in findings if f.severity == reading.ERROR]
    label = source_name(path)
    if errors:
        first = errors[0]
        more = f" (and {len(errors) - 1} more; see usdface check)" if len(errors) > 1 else ""
        raise UsdFaceError((first.message if first.where == "stage" else f"{first.where}: {first.message}") + more,
                           label)
    for f in findings:
        warnings.warn(f"{label}: {f.message}", stacklevel=2)
    return stage


def source_name(path) -> str:
    """A USD input as messages name it: the file, or several layers as ``a.usdc + b.usda`` (strongest first)."""
    from usdface.usd import reading

    return reading.source_name(path)
