"""``usdface package``: an asset and everything it uses as one ``.usdz`` file.

The dependencies are the ones USD follows (:func:`usdface.usd.depends.walk`, each file checked before USD
parses it: sublayers, references, payloads, clips, every variant's asset paths, the shader definition
named by ``info:usdface:sourceAsset``);
each is stored once, at its path relative to the root layer's folder, the root layer first (the usdz
rule: the first layer is the package's root), through :class:`pxr.Sdf.ZipFileWriter` (uncompressed,
64-byte aligned). The package is written to a temporary file, validated with USD's usdz validators
(``usdUtilsValidators:*``: package encapsulation, file types, missing references, root package) and
only then renamed onto the output, so an existing package survives any failure.

Why not ``UsdUtils.CreateNewUsdzPackage`` (measured with usd-core 26.11): it warns and goes on when a
dependency is missing (the package then lacks it); it packs the ``.tx`` files of the albedo layer's ``tx``
variant, which are not a usdz file type (the package fails ``UnsupportedFileExtensionInPackage``); it moves
a dependency outside the root's folder, or one named by a search path (``shaders/X.usda``), to ``0/X.usda``;
and it is not atomic. ``CreateNewARKitUsdzPackage`` flattens, puts the textures in ``0/`` and the shader
definition in the package's top folder while the flattened layer points at ``1/LafortuneSkin.usda``
(``UnresolvableDependency``). The doubled ``shaders/shaders/`` of the issue is the shader definition's own
``@./LafortuneSkin.usda@`` (the definition names itself) remapped relative to the root instead of to its
own layer, which resolves, inside ``shaders/``, to ``shaders/shaders/``; 26.11 did not do it on usdface's
layouts here, and this module never rewrites a relative path, so no path can double (the tests check that
every asset path of every packaged layer resolves inside the package).

What is changed in the packaged copies of the layers (the sources are never written):

- absolute asset paths to files inside the root's folder become relative to their layer;
- a variant whose files are not a usdz file type (the albedo layer's ``textureFormat = tx``) is removed,
  with its files; the selection falls back to the set's first remaining variant.

``arkit=True`` writes the ARKit / RealityKit profile instead (the rules of ``usdchecker --arkit``, which
usd-core 26.11 no longer ships): one flattened ``.usdc`` layer (no composition arcs, no variants), textures
PNG/JPEG only, shaders only ``UsdPreviewSurface`` / ``UsdUVTexture`` / ``UsdPrimvarReader_float2`` /
``UsdTransform2d`` (the Lafortune shader, its render context and the EXR texture nodes are removed), no
applied schemas outside core USD (``FaceMeshAPI`` removed). What it loses is usdface's own: the measured
skin shader, the linear maps, the variants and the schema.
"""

from __future__ import annotations

import contextlib
import os
import pathlib
import tempfile

from usdface import files
from usdface.errors import UsdFaceError

#: File types a usdz package may hold (UsdUtils' FileExtensionValidator).
USDZ_TYPES = frozenset({".usda", ".usdc", ".usd", ".png", ".jpg", ".jpeg", ".exr", ".avif", ".m4a", ".mp3",
                        ".wav"})
ARKIT_TEXTURES = frozenset({".png", ".jpg", ".jpeg"})
ARKIT_SHADERS = frozenset({"UsdPreviewSurface", "UsdUVTexture", "UsdPrimvarReader_float2", "UsdTransform2d"})
#: Prefixes of usdface's own applied schemas (not core USD: the ARKit profile removes them).
CUSTOM_SCHEMAS = ("FaceMeshAPI", "LafortuneSkinAPI", "UsdFace")
LAYER_TYPES = frozenset({".usda", ".usdc", ".usd"})


def _real(p) -> pathlib.Path:
    return pathlib.Path(os.path.realpath(os.fspath(p)))


def dependencies(root) -> tuple[list[pathlib.Path], list[pathlib.Path]]:
    """The layers (root first) and other files (textures) that ``root`` uses, as real paths
    (:func:`usdface.usd.depends.walk`: each file checked before USD parses it, so a sublayer that is a
    FIFO or a device is refused, never opened).

    Raises UsdFaceError naming the first dependency that does not resolve (a missing sublayer,
    payload, reference, texture or shader definition) or is not a regular file."""
    from usdface.usd import depends

    root = _real(root)
    found = depends.walk([root])
    if found.unresolved:
        # a missing layer first: what it would have pulled in is unknown
        name, layer = sorted(found.unresolved, key=lambda u: not depends.is_layer(u[0]))[0]
        more = f" (and {len(found.unresolved) - 1} more)" if len(found.unresolved) > 1 else ""
        raise UsdFaceError(f"missing dependency {name}{more}"
                           + (f", named by {layer}" if layer != root else ""), root)
    return found.layers, found.assets


#: The first bytes of each image format a package may hold.
_MAGIC = {".png": (b"\x89PNG\r\n\x1a\n",), ".jpg": (b"\xff\xd8\xff",), ".jpeg": (b"\xff\xd8\xff",),
          ".exr": (b"\x76\x2f\x31\x01",)}


def _check_image(path: pathlib.Path, root) -> None:
    """Refuse an image whose bytes are not of the format its suffix names (a text file called ``.png``)."""
    magic = _MAGIC.get(path.suffix.lower())
    if magic is None:
        return
    with open(path, "rb") as f:
        head = f.read(8)
    if not any(head.startswith(m) for m in magic):
        kind = {".png": "a PNG", ".exr": "an EXR"}.get(path.suffix.lower(), "a JPEG")
        raise UsdFaceError(f"{path.name}, which the asset uses, is not {kind} image (its first bytes are not that "
                           f"format's)", root)


def _asset_values(value):
    from pxr import Sdf

    if isinstance(value, Sdf.AssetPath):
        return [value.path]
    if hasattr(value, "__len__") and len(value) and isinstance(value[0], Sdf.AssetPath):
        return [v.path for v in value]
    return []


def _spec_assets(prim_spec) -> list[str]:
    """Every asset path authored on ``prim_spec`` and below (attribute defaults and time samples)."""
    out = []
    for attr in prim_spec.attributes:
        out += _asset_values(attr.default)
        for t in prim_spec.layer.ListTimeSamplesForPath(attr.path):
            out += _asset_values(prim_spec.layer.QueryTimeSample(attr.path, t))
    for child in prim_spec.nameChildren:
        out += _spec_assets(child)
    return out


def _drop_variants(layer, bad) -> list[str]:
    """Remove from ``layer`` each variant that authors an asset path ``bad(path)`` says cannot be packed;
    returns their names (``/Prim{set=variant}``)."""
    dropped = []

    def visit(spec):
        for vs_name, vs in list(spec.variantSets.items()):
            for v in list(vs.variants.values()):
                if any(bad(p) for p in _spec_assets(v.primSpec)):
                    dropped.append(f"{spec.path}{{{vs_name}={v.name}}}")
                    vs.RemoveVariant(v)
            remaining = list(vs.variants.keys())
            if spec.variantSelections.get(vs_name) not in remaining and remaining:
                spec.variantSelections[vs_name] = remaining[0]
        for child in spec.nameChildren:
            visit(child)

    for spec in layer.rootPrims:
        visit(spec)
    return dropped


def _packed_layer(path: pathlib.Path, folder: pathlib.Path, scratch: pathlib.Path, notes: list[str]):
    """The file to store for layer ``path``: itself, or an edited copy in ``scratch`` (absolute paths made
    relative, variants whose files cannot be packed removed)."""
    from pxr import Sdf, UsdUtils

    copy = Sdf.Layer.OpenAsAnonymous(os.fspath(path))
    if copy is None:
        raise UsdFaceError("cannot open as USD", path)
    authored = []
    UsdUtils.ModifyAssetPaths(copy, lambda p: authored.append(p) or p)

    def unsupported(p):
        return pathlib.PurePosixPath(p.split("[")[0]).suffix.lower() not in USDZ_TYPES

    absolute = [p for p in authored if os.path.isabs(p)]
    if not absolute and not any(unsupported(p) for p in authored):
        return path
    dropped = _drop_variants(copy, unsupported)
    notes += [f"{path.name}: variant {d} left out (its files are not a usdz file type)" for d in dropped]

    def fix(p):
        if os.path.isabs(p) and _real(p).is_relative_to(folder):
            return "./" + os.path.relpath(_real(p), path.parent).replace(os.sep, "/")
        return p

    UsdUtils.ModifyAssetPaths(copy, fix)
    out = scratch / path.relative_to(folder)
    out.parent.mkdir(parents=True, exist_ok=True)
    if not copy.Export(os.fspath(out)):
        raise UsdFaceError("cannot write a packaged copy of the layer", path)
    return out


def _entries(root: pathlib.Path, scratch: pathlib.Path, notes: list[str], layers,
             assets) -> list[tuple[pathlib.Path, str]]:
    """``(file to store, name in the archive)`` for the package of ``root``, the root first; ``layers`` and
    ``assets`` are its :func:`dependencies`."""
    folder = root.parent
    for p in layers + assets:
        if not p.is_relative_to(folder):
            raise UsdFaceError(f"dependency {p} is outside the asset's folder {folder}; a package keeps every "
                               "file at its place relative to the root layer", root)
    entries = [(_packed_layer(p, folder, scratch, notes), p.relative_to(folder).as_posix()) for p in layers]
    kept = []
    for p in assets:
        if p.suffix.lower() not in USDZ_TYPES:
            notes.append(f"{p.relative_to(folder).as_posix()} left out (not a usdz file type)")
            continue
        kept.append((p, p.relative_to(folder).as_posix()))
    return entries + kept


def _connected_sources(stage) -> set[str]:
    """Prim paths of the shaders some remaining property connects to."""
    out = set()
    for prim in stage.Traverse():
        for attr in prim.GetAttributes():
            out |= {str(c.GetPrimPath()) for c in attr.GetConnections()}
    return out


def _arkit_entries(root: pathlib.Path, scratch: pathlib.Path, notes: list[str], layers, assets):
    """The ARKit profile: one flattened ``.usdc`` root (preview material only, no custom schemas) and its
    PNG/JPEG textures (an EXR that a preview network reads becomes an 8-bit sRGB PNG)."""
    from pxr import Sdf, Usd, UsdShade, UsdUtils

    from usdface.io import image
    from usdface.usd import reading

    folder = root.parent  # every dependency is present: package() walked them (``layers``, ``assets``)
    with reading.guarded(root, "cannot flatten"):
        layer = Usd.Stage.Open(os.fspath(root)).Flatten()
    flat = Usd.Stage.Open(layer)
    removed = set()
    for prim in flat.Traverse():
        if prim.IsA(UsdShade.Shader) and UsdShade.Shader(prim).GetIdAttr().Get() not in ARKIT_SHADERS:
            removed.add(str(prim.GetPath()))
        if prim.IsA(UsdShade.Material):  # render-context outputs (outputs:usdface:surface)
            for prop in prim.GetAuthoredProperties():
                if prop.GetName().startswith("outputs:") and prop.GetName().count(":") > 1:
                    prim.RemoveProperty(prop.GetName())
        schemas = list(prim.GetAppliedSchemas())
        core = [x for x in schemas if not x.startswith(CUSTOM_SCHEMAS)]
        if core != schemas:
            prim.ClearMetadata("apiSchemas")
            for x in core:
                prim.AddAppliedSchema(x)
    for path in sorted(removed, key=len, reverse=True):
        flat.RemovePrim(path)
    # texture nodes that fed only the removed shaders (the skin shader's linear maps)
    used = _connected_sources(flat)
    orphans = [str(p.GetPath()) for p in flat.Traverse() if p.IsA(UsdShade.Shader)
               and UsdShade.Shader(p).GetIdAttr().Get() == "UsdUVTexture" and str(p.GetPath()) not in used]
    for path in orphans:
        flat.RemovePrim(path)
    removed |= set(orphans)
    for prim in flat.Traverse():  # connections to what was removed
        for attr in prim.GetAttributes():
            conns = list(attr.GetConnections())
            keep = [c for c in conns if str(c.GetPrimPath()) not in removed]
            if keep != conns:
                attr.SetConnections(keep) if keep else attr.ClearConnections()
    if removed:
        notes.append("ARKit: removed " + ", ".join(sorted(removed)))
    textures: dict[str, pathlib.Path] = {}
    for prim in flat.Traverse():  # the remaining textures: PNG/JPEG, or converted to PNG
        shader = UsdShade.Shader(prim)
        f = shader.GetInput("file") if prim.IsA(UsdShade.Shader) else None
        v = f.Get() if f else None
        if v is None or not v.resolvedPath:
            continue
        src = _real(v.resolvedPath)
        if not src.is_relative_to(folder):
            raise UsdFaceError(f"texture {src} is outside the asset's folder {folder}", root)
        name = src.relative_to(folder).as_posix()
        if src.suffix.lower() not in ARKIT_TEXTURES:
            cs = shader.GetInput("sourceColorSpace")
            name = name.rsplit(".", 1)[0] + ".png"
            out = scratch / name
            if name not in textures:
                linear = image.read_image(src, cs.Get() if cs and cs.Get() else "auto")
                out.parent.mkdir(parents=True, exist_ok=True)
                # sRGB 8-bit keeps the dark end of colour textures; the node decodes it back to linear
                image.write_png(linear[..., :3] if linear.shape[2] >= 3 else linear[..., 0], out)
                notes.append(f"ARKit: {src.relative_to(folder).as_posix()} converted to {name}")
            shader.CreateInput("sourceColorSpace", Sdf.ValueTypeNames.Token).Set("sRGB")
            src = out
        textures[name] = src
        f.Set(Sdf.AssetPath("./" + name))

    def localize(p):
        return p if p.startswith("./") and p[2:] in textures else ""  # the rest (confidence map): removed

    UsdUtils.ModifyAssetPaths(layer, localize)
    out = scratch / (root.stem + ".usdc")
    if not layer.Export(os.fspath(out)):
        raise UsdFaceError("cannot write the flattened layer", root)
    return [(out, out.name)] + [(src, name) for name, src in sorted(textures.items())]


def usdz_problems(path) -> list[str]:
    """USD's usdz validators (``usdUtilsValidators:*``) on the package at ``path``: error messages."""
    from pxr import Usd, UsdValidation

    registry = UsdValidation.ValidationRegistry()
    names = [m.name for m in registry.GetAllValidatorMetadata() if str(m.name).startswith("usdUtilsValidators:")]
    stage = Usd.Stage.Open(os.fspath(path))
    errors = UsdValidation.ValidationContext(registry.GetOrLoadValidatorsByName(names)).Validate(stage)
    return [f"{e.GetName()}: {e.GetMessage()}" for e in errors
            if e.GetType() == UsdValidation.ValidationErrorType.Error]


def arkit_problems(path) -> list[str]:
    """The ARKit profile's rules (see the module docstring) checked on the package at ``path``."""
    import zipfile

    from pxr import Usd, UsdShade

    problems = []
    names = zipfile.ZipFile(path).namelist()
    layers = [n for n in names if pathlib.PurePosixPath(n).suffix.lower() in LAYER_TYPES]
    if layers != [names[0]] or not names[0].endswith(".usdc"):
        problems.append(f"ARKit: one .usdc layer, first in the package (has {layers})")
    problems += [f"ARKit: texture {n} is not PNG/JPEG" for n in names[1:]
                 if pathlib.PurePosixPath(n).suffix.lower() not in ARKIT_TEXTURES]
    stage = Usd.Stage.Open(os.fspath(path))
    for prim in stage.Traverse():
        if prim.IsA(UsdShade.Shader) and UsdShade.Shader(prim).GetIdAttr().Get() not in ARKIT_SHADERS:
            problems.append(f"ARKit: shader {prim.GetPath()} is not a preview shader")
        bad = [s for s in prim.GetAppliedSchemas() if s.startswith(CUSTOM_SCHEMAS)]
        if bad:
            problems.append(f"ARKit: {prim.GetPath()} applies custom schemas {bad}")
        if prim.GetVariantSets().GetNames():
            problems.append(f"ARKit: {prim.GetPath()} has variant sets")
    return problems


def package(root, output, arkit: bool = False, log=None) -> dict:
    """Write the usdz package of the asset ``root`` (a ``.usda``/``.usdc`` root layer) to ``output``.

    Returns a dict: ``entries`` (names in the archive, in order), ``notes`` (what was left out or
    changed), ``bytes`` (the package's size). Raises UsdFaceError (one line) for a bad input, a missing
    dependency or a package that fails USD's usdz validators; ``output`` is then left as it was.
    """
    from pxr import Sdf

    root = pathlib.Path(root)
    files.check_input_file(root, suffixes=files.USD_SUFFIXES)
    output = files.check_output_file(output, suffixes=(".usdz",))
    root = _real(root)
    layers, assets = dependencies(root)
    files.check_not_an_input([output], layers + assets)
    for asset in assets:
        _check_image(asset, root)
    from usdface.usd import validate

    errors = [p for p in validate.check_file(root) if p.severity == validate.ERROR]
    if errors:  # a package is what others receive: never of an asset usdface check fails
        raise UsdFaceError(f"the asset does not pass usdface check: {errors[0]}"
                           + (f" (and {len(errors) - 1} more)" if len(errors) > 1 else ""), root)
    notes: list[str] = []
    with tempfile.TemporaryDirectory(prefix="usdface-package-") as scratch:
        entries = (_arkit_entries if arkit else _entries)(root, pathlib.Path(scratch), notes, layers, assets)
        with files.atomic_path(output) as tmp:
            writer = Sdf.ZipFileWriter.CreateNew(os.fspath(tmp))
            for src, name in entries:
                if not writer.AddFile(os.fspath(src), name):
                    writer.Discard()
                    raise UsdFaceError(f"cannot add {name} to the package", src)
            writer.Save()
            problems = usdz_problems(tmp) + (arkit_problems(tmp) if arkit else [])
            if problems:
                raise UsdFaceError(f"the package fails validation: {problems[0]}"
                                   + (f" (and {len(problems) - 1} more)" if len(problems) > 1 else ""), root)
    for n in notes:
        (log or (lambda m: None))(n)
    return {"entries": [name for _, name in entries], "notes": notes, "bytes": output.stat().st_size}


@contextlib.contextmanager
def local_file(resolved_path: str):
    """A real file holding the asset ``resolved_path`` resolves to: the path itself for a plain file; for a
    file inside a package (``face.usdz[textures/albedo.exr]``) its bytes, read through Ar, in a temporary
    file of the same suffix (removed on exit), for readers that need a file (OpenImageIO)."""
    from pxr import Ar

    if os.path.isfile(resolved_path) or not Ar.IsPackageRelativePath(resolved_path):
        yield resolved_path
        return
    asset = Ar.GetResolver().OpenAsset(Ar.ResolvedPath(resolved_path))
    if asset is None:
        raise UsdFaceError("cannot read from its package", resolved_path)
    inner = Ar.SplitPackageRelativePathInner(resolved_path)[1]
    fd, tmp = tempfile.mkstemp(prefix="usdface-", suffix=pathlib.PurePosixPath(inner).suffix)
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(bytes(asset.GetBuffer()))
        yield tmp
    finally:
        os.unlink(tmp)
