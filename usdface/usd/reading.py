"""Guarded reads of USD files: a corrupt or hostile file is one :class:`UsdFaceError`, not a traceback.

A crate (``.usdc``) file is read lazily: ``Usd.Stage.Open`` succeeds on a file whose arrays claim
2**31 entries or whose compressed sections do not decompress, and the failure comes later, at the
first ``Get``. So :func:`open_checked` opens the stage and then reads, once, every authored value
of every layer the stage uses (each field of each spec, each time sample), checks that each value
has its declared type and that each attribute's opinions agree on their type with the schema's,
and collects USD's composition errors (missing, cyclic and self sublayers, unresolved references).
After it, the commands' own reads of authored values cannot fail inside USD.

USD's diagnostics (warnings, errors) are trapped while it reads (``Tf.DiagnosticTrap``) and the
raw text it prints on standard error is captured; what is not turned into an error is returned
as findings (warnings), so nothing USD reports is lost, but it is said once, in usdface's words.
"""

from __future__ import annotations

import contextlib
import os
import re
import tempfile
from typing import NamedTuple

from usdface.errors import UsdFaceError

#: Characters of USD's own message kept in a one-line error.
MAX_DETAIL = 200

#: Exceptions USD's Python bindings raise for unreadable data (Tf.ErrorException is a RuntimeError;
#: a name that is not UTF-8 fails when converted to str; a crate size that cannot be allocated).
USD_EXCEPTIONS = (RuntimeError, UnicodeError, MemoryError, OverflowError)

ERROR, WARNING = "error", "warning"


class Finding(NamedTuple):
    """A problem found while reading a file: severity (``error``/``warning``), where (prim, property or
    layer), message, and kind: ``composition``, ``type`` or ``usd`` (a warning USD printed)."""

    severity: str
    where: str
    message: str
    kind: str = "usd"


_TF_ERROR = re.compile(r"Error in '[^']*' at line \d+ in file [^\n]*? : '(.*?)'(?=\n\s*Error in |\s*$)", re.S)


def clean(text: str, limit: int = MAX_DETAIL) -> str:
    """One line of at most ``limit`` characters: whitespace collapsed, USD's ``@path@`` quoting dropped."""
    text = re.sub(r"@([^@\s]*)@", r"\1", " ".join(str(text).split()))
    text = re.sub(r"pxrInternal_v\w*?__pxrReserved_+(::)?", "", text)  # USD's C++ namespace in parse errors
    return text if len(text) <= limit else text[:limit - 3] + "..."


def _text(value, attribute: str | None = None) -> str:
    """``str(value)`` (or of its ``attribute``), or "" when that fails (USD's message holds bytes that
    are not UTF-8: the conversion to str decodes them)."""
    try:
        return str(getattr(value, attribute) if attribute else value)
    except Exception:  # noqa: BLE001
        return ""


def tf_detail(exc: BaseException) -> str:
    """The root cause in a Tf.ErrorException's text (its first message), as one short line."""
    text = _text(exc)
    messages = [m for m in _TF_ERROR.findall(text) if m.strip()]
    # The last message is usually the generic "Failed to open layer"; the first is the cause.
    detail = messages[0] if messages else (text.strip() or "")
    if isinstance(exc, UnicodeError) or not detail:
        detail = "a name or string that is not UTF-8"
    elif isinstance(exc, MemoryError):
        detail = "a size that cannot be allocated (a corrupt count?)"
    return clean(detail)


@contextlib.contextmanager
def _captured_stderr(sink: list[str]):
    """Capture what C++ code prints on file descriptor 2 into ``sink`` (lines), then restore it."""
    import sys

    try:
        sys.stderr.flush()
        saved = os.dup(2)
    except (OSError, ValueError, AttributeError):
        yield
        return
    with tempfile.TemporaryFile() as tmp:
        os.dup2(tmp.fileno(), 2)
        try:
            yield
        finally:
            os.dup2(saved, 2)
            os.close(saved)
            tmp.seek(0)
            text = tmp.read(1 << 16).decode("utf-8", "replace")
            sink.extend(line for line in text.splitlines() if line.strip())


@contextlib.contextmanager
def guarded(path, what: str = "cannot read as USD"):
    """Run USD calls on the file ``path``; yields a list that receives USD's warnings (one line each).

    A USD exception, or an error USD posted without raising, becomes
    ``UsdFaceError(f"{what}: {detail}", path)``. A :class:`UsdFaceError` raised inside passes through.
    """
    from pxr import Tf

    notes: list[str] = []
    raw: list[str] = []
    failed = False
    try:
        with _captured_stderr(raw), Tf.DiagnosticTrap() as trap:
            try:
                yield notes
            except USD_EXCEPTIONS as exc:
                failed = True
                raise UsdFaceError(f"{what}: {tf_detail(exc)}", path) from None
            except BaseException:
                failed = True
                raise
            finally:
                errors = [clean(_text(e, "commentary") or "an error whose text is not UTF-8")
                          for e in trap.GetErrors()]
                notes.extend(clean(_text(w, "commentary") or "a warning whose text is not UTF-8")
                             for w in trap.GetWarnings())
                trap.Clear()  # said in usdface's words (or as the error), not re-posted on stderr
            if errors:
                failed = True
                raise UsdFaceError(f"{what}: {errors[0]}", path)
    finally:
        if not failed and raw:
            notes.append(clean(raw[0]) + (f" (and {len(raw) - 1} more lines)" if len(raw) > 1 else ""))


def python_type(type_name):
    """The Python class of values of an Sdf value type (None when values cannot be checked)."""
    value = type_name.defaultValue
    if value is None or type(value).__name__ == "OpaqueValue":
        return None
    if isinstance(value, bool):
        return (bool, int)
    if isinstance(value, (int, float)):
        return (int, float) if isinstance(value, float) else int
    return type(value)


def _is_block(value) -> bool:
    return type(value).__name__ in ("ValueBlock", "AnimationBlock")


def _check_value(value, expected, type_name, where, findings, when=""):
    if type(value).__name__ in ("TokenArray", "StringArray"):
        list(value)  # each element becomes a str here: a token that is not UTF-8 fails now, not later
    if expected is None or value is None or _is_block(value) or isinstance(value, expected):
        return
    findings.append(Finding(ERROR, where, f"value{when} is {describe(value)}, not {type_name}", "type"))


def describe(value) -> str:
    """``value``'s type as an error message names it (``a string ('...')``, ``a float``, ``a Vec3fArray``)."""
    name = type(value).__name__
    if isinstance(value, str):
        return f"a string ({clean(repr(value), 40)})"
    return {"float": "a float", "int": "an int", "bool": "a bool"}.get(name, f"a {name}")


#: Layer metadata the commands read, and the Python type of a well-formed value.
_LAYER_METADATA = {"upAxis": str, "defaultPrim": str, "metersPerUnit": (int, float),
                   "timeCodesPerSecond": (int, float), "framesPerSecond": (int, float),
                   "startTimeCode": (int, float), "endTimeCode": (int, float)}


def read_layer(layer) -> list[Finding]:
    """Read every field of every spec of ``layer`` and each time sample once; returns type findings.

    The values are read and dropped (a time sample at a time, so memory stays bounded by the largest
    value). Raises what USD raises for unreadable data (run it inside :func:`guarded`).
    """
    from pxr import Sdf

    findings: list[Finding] = []
    root = layer.pseudoRoot
    for key, expected in _LAYER_METADATA.items():
        if root.HasInfo(key) and not isinstance(root.GetInfo(key), expected):
            findings.append(Finding(ERROR, "layer", f"{key} is {describe(root.GetInfo(key))}", "type"))
    paths = []
    layer.Traverse(Sdf.Path.absoluteRootPath, paths.append)
    for path in paths:
        spec = layer.GetObjectAtPath(path)
        if spec is None:
            continue
        for key in spec.ListInfoKeys():
            if key not in ("default", "timeSamples"):
                try:
                    spec.GetInfo(key)
                except TypeError:  # read, but has no Python converter (e.g. subLayerOffsets)
                    pass
        if not isinstance(spec, Sdf.AttributeSpec):
            continue
        type_name = spec.typeName
        expected = python_type(type_name)
        where = str(path)
        if spec.HasDefaultValue():
            _check_value(spec.default, expected, type_name, where, findings)
        for t in layer.ListTimeSamplesForPath(path):
            _check_value(layer.QueryTimeSample(path, t), expected, type_name, where, findings, f" at time {t:g}")
            if len(findings) > 100:  # enough to say the file is broken
                return findings
    return findings


#: Entries a crate section's leading count may claim per byte of the section: its integers are coded
#: in at least 2 bits each and then LZ4-compressed (at most 255:1), so 1024 per byte is generous.
CRATE_ENTRIES_PER_BYTE = 1024


def check_crate_layout(path) -> None:
    """Refuse a crate (``.usdc``) file whose table of contents or section counts cannot be right,
    before USD allocates by them (a count of 10**9 paths in a 2 kB file makes USD zero-fill gigabytes).

    The crate layout (``Sdf_CrateFile``): ``PXR-USDC``, an 8-byte version, the table of contents'
    offset (int64); there, a section count (uint64) and per section a 16-byte name, start and size
    (int64); each structural section starts with a uint64 count of its entries (TOKENS: count,
    uncompressed and compressed sizes). Text layers and files that are not crates are left to USD.
    """
    import struct

    with open(path, "rb") as f:
        head = f.read(24)
        if len(head) < 24 or not head.startswith(b"PXR-USDC"):
            return
        size = os.fstat(f.fileno()).st_size
        toc = struct.unpack_from("<q", head, 16)[0]
        if not 24 <= toc <= size - 8:
            raise UsdFaceError(f"corrupt crate file: table of contents at offset {toc} in a file of {size} bytes",
                               path)
        f.seek(toc)
        n = struct.unpack("<Q", f.read(8))[0]
        if n > (size - toc - 8) // 32:
            raise UsdFaceError(f"corrupt crate file: {n} sections in a table of contents of {size - toc - 8} bytes",
                               path)
        table = f.read(32 * n)
        for i in range(n):
            name, start, length = struct.unpack_from("<16sqq", table, 32 * i)
            name = name.split(b"\0", 1)[0].decode("ascii", "replace")
            if start < 0 or length < 0 or start + length > size:
                raise UsdFaceError(f"corrupt crate file: section {clean(name, 20)} ({length} bytes at {start}) "
                                   f"outside the file of {size} bytes", path)
            if length < 8 or tuple(head[8:10]) < (0, 4):  # before 0.4.0 the sections were not compressed
                continue
            f.seek(start)
            counts = struct.unpack("<3Q", f.read(24)) if name == "TOKENS" and length >= 24 else \
                struct.unpack("<Q", f.read(8))
            limit = CRATE_ENTRIES_PER_BYTE * length + 16
            if name == "TOKENS" and len(counts) == 3:
                if counts[2] > length or counts[1] > 256 * counts[2] + 64 or counts[0] > counts[1] + 1:
                    raise UsdFaceError(f"corrupt crate file: TOKENS section claims {counts[0]} tokens in "
                                       f"{counts[1]} bytes from {counts[2]} of its {length}", path)
            elif counts[0] > limit:
                raise UsdFaceError(f"corrupt crate file: section {clean(name, 20)} claims {counts[0]} entries in "
                                   f"{length} bytes", path)


def _layer_name(layer) -> str:
    return layer.realPath or layer.identifier


def open_layer(path: str | os.PathLike, check_values: bool = True):
    """Open one layer (no composition) with its values read and checked; raises UsdFaceError if it is
    unreadable or a value has the wrong type. Returns ``(pxr.Sdf.Layer, warnings)``."""
    from pxr import Sdf

    path = _check_path(path)
    check_crate_layout(path)
    with guarded(path, "cannot open as USD") as notes:
        layer = Sdf.Layer.FindOrOpen(os.fspath(path))
        if layer is None:
            raise UsdFaceError("cannot open as USD", path)
    with guarded(path) as read_notes:
        findings = read_layer(layer) if check_values else []
    notes += read_notes
    errors = [f for f in findings if f.severity == ERROR]
    if errors:
        raise UsdFaceError(f"{errors[0].where}: {errors[0].message}", path)
    return layer, notes


def _check_path(path):
    import pathlib

    path = pathlib.Path(path)
    if not path.exists():
        raise UsdFaceError("no such file", path)
    if path.is_dir():
        raise UsdFaceError("is a folder, not a USD file", path)
    return path


def composition_findings(stage) -> list[Finding]:
    """USD's composition errors (missing, cyclic and self sublayers, unresolved arcs) as findings."""
    findings = []
    for err in stage.GetCompositionErrors():
        site = err.rootSite
        where = str(site.path) if site and not site.path.isEmpty and site.path != site.path.absoluteRootPath \
            else "stage"
        findings.append(Finding(ERROR, where, clean(re.sub(r";\s*skipping\.?\s*$", "", str(err).strip())),
                                "composition"))
    return findings


def type_findings(stage) -> list[Finding]:
    """Attributes whose authored opinions disagree with their (schema's) type, e.g. ``string
    faceVertexIndices`` or ``float points`` on a Mesh."""
    from pxr import Sdf

    findings = []
    for prim in stage.Traverse():
        for attr in prim.GetAuthoredAttributes():
            expected = attr.GetTypeName()
            for spec in attr.GetPropertyStack():
                if isinstance(spec, Sdf.AttributeSpec) and spec.typeName.type != expected.type:
                    findings.append(Finding(ERROR, str(attr.GetPath()),
                                            f"authored as {spec.typeName} in {os.path.basename(_layer_name(spec.layer))}"
                                            f", but its type is {expected}", "type"))
                    break
    return findings


#: The layer metadata a stage takes from its root layer: a stage of several layers takes each from the strongest
#: layer that authors it (and refuses layers whose units or up axis disagree).
STAGE_METADATA = ("defaultPrim", "upAxis", "metersPerUnit", "timeCodesPerSecond", "framesPerSecond",
                  "startTimeCode", "endTimeCode")
#: What one stage's units and axis must agree on across the layers composed for it.
FRAME_METADATA = ("upAxis", "metersPerUnit")


def source_name(path) -> str:
    """A USD input as messages name it: the file, or several layers as ``a.usdc + b.usda`` (strongest first)."""
    if isinstance(path, (list, tuple)):
        return " + ".join(os.fspath(p) for p in path)
    return os.fspath(path)


def layer_stack(paths):
    """An in-memory root layer whose sublayers are ``paths`` (strongest first), with the stage metadata of
    :data:`STAGE_METADATA` taken from the strongest layer that authors each; layers whose ``upAxis`` or
    ``metersPerUnit`` disagree are refused (composing them would mix frames)."""
    from pxr import Sdf

    layers, seen = [], set()
    for p in paths:
        real = os.path.realpath(p)
        if real in seen:
            raise UsdFaceError("is given twice among the layers of one input (each layer composes once)", p)
        seen.add(real)
        with guarded(p, "cannot open as USD"):
            layer = Sdf.Layer.FindOrOpen(os.fspath(p))
        if layer is None:
            raise UsdFaceError("cannot open as USD", p)
        layers.append((p, layer))
    root = Sdf.Layer.CreateAnonymous("usdface-layers.usda")
    for key in STAGE_METADATA:
        authored = [(p, layer.pseudoRoot.GetInfo(key)) for p, layer in layers if layer.pseudoRoot.HasInfo(key)]
        if not authored:
            continue
        if key in FRAME_METADATA:
            first, value = authored[0]
            for p, other in authored[1:]:
                if other != value:
                    raise UsdFaceError(f"its {key} is {other}, but {os.path.basename(os.fspath(first))}'s is "
                                       f"{value}: the layers of one input must share their frame", p)
        root.pseudoRoot.SetInfo(key, authored[0][1])
    root.subLayerPaths = [os.path.abspath(os.fspath(p)) for p in paths]
    return root


def open_checked(path: str | os.PathLike | list):
    """Open a USD file as a stage (payloads loaded), read every value of every layer it uses once (sublayers,
    references, payload layers), and collect what is wrong. ``path`` may be a list of layers, strongest first:
    the stage is their composition (:func:`layer_stack`).

    Returns
    -------
    (pxr.Usd.Stage, list of Finding)
        Findings: composition errors, values or opinions of the wrong type (errors) and USD's
        warnings (warnings).

    Raises
    ------
    UsdFaceError
        When the file (or a layer it uses) does not exist, does not parse, or holds data that USD
        cannot read (truncated, corrupt crate sections, impossible array sizes); the message names
        the layer that failed.
    """
    from pxr import Usd

    from usdface.usd import depends

    several = isinstance(path, (list, tuple))
    paths = [_check_path(p) for p in (path if several else [path])]
    if not paths:
        raise UsdFaceError("no USD file given")
    label = source_name(paths if several else paths[0])
    findings: list[Finding] = []
    # every layer it uses a regular file with a sane crate layout (its own too), before USD opens one
    depends.walk(paths)
    with guarded(label, "cannot open as USD") as notes:
        # payloads loaded: the layers behind the root's payload are read and checked like its sublayers
        stage = Usd.Stage.Open(layer_stack(paths) if several else os.fspath(paths[0]), Usd.Stage.LoadAll)
        if stage is None:
            raise UsdFaceError("cannot open as USD", label)
    roots = {os.path.realpath(p) for p in paths}
    for layer in stage.GetUsedLayers():
        if layer.anonymous:
            continue
        name = _layer_name(layer)
        used_by = "" if os.path.realpath(name) in roots else f" (used by {label})"
        named = bool(used_by) or several  # of several layers, a finding names the one it is in
        with guarded(name, "cannot read as USD" + used_by) as layer_notes:
            found = read_layer(layer)
        notes += layer_notes
        findings += [f._replace(where=f"{name}: {f.where}") if named else f for f in found]
    with guarded(label, "cannot compose") as compose_notes:
        composition = composition_findings(stage)
        findings += composition + type_findings(stage)
    notes += compose_notes
    composed = {f.message for f in composition}
    # USD also warns about each composition error; say it once.
    findings += [Finding(WARNING, "stage", f"USD: {n}") for n in dict.fromkeys(notes)
                 if not any(c[:60] in n for c in composed)]
    return stage, findings
