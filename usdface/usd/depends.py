"""The files a USD file reads, found before USD opens any of them.

:func:`pxr.UsdUtils.ComputeAllDependencies` opens every layer it meets (a sublayer that is a FIFO
blocks it forever, a device is read). :func:`walk` follows the same arcs one layer at a time and
checks each file (:func:`usdface.files.check_input_file`: a regular, readable file) before
``UsdUtils.ExtractExternalReferences`` parses it: sublayers, references, payloads, value clips
(asset paths and manifests) and asset-valued attributes (textures, the shader definition named by
``info:usdface:sourceAsset``). Asset paths are resolved as USD resolves them (``Ar``'s
identifiers, anchored at the layer that names them, then the search paths).

What it is for: the runner compares every product a command writes with every file its inputs read
(:func:`usdface.files.check_not_an_input`), so that no ``-o`` can overwrite a layer, texture or clip
the command is reading; and the packager reads the dependency list of a root without ever blocking.
"""

from __future__ import annotations

import glob
import os
import pathlib
from dataclasses import dataclass, field

from usdface import files
from usdface.errors import UsdFaceError

#: Suffixes USD opens as layers (a dependency with one of them is walked in turn).

#: The most layers one walk follows: far beyond any asset (a build has about ten), a bound on hostile input.
MAX_LAYERS = 10_000


@dataclass
class Dependencies:
    """What a walk found, as real paths (symlinks resolved), in the order met.

    Attributes
    ----------
    layers : list of pathlib.Path
        The roots first, then every layer they use (sublayers, references, payloads, clips).
    assets : list of pathlib.Path
        Other files the layers name (textures, shader definitions) that exist.
    unresolved : list of (str, pathlib.Path)
        Asset paths that resolve to nothing, with the layer that names them.
    """

    layers: list = field(default_factory=list)
    assets: list = field(default_factory=list)
    unresolved: list = field(default_factory=list)

    @property
    def files(self) -> list[pathlib.Path]:
        """Every existing file read: the layers, then the other assets."""
        return self.layers + self.assets


def real(path) -> pathlib.Path:
    """``path`` with every symlink resolved (the file a write to it would replace)."""
    return pathlib.Path(os.path.realpath(os.fspath(path)))


def is_layer(path) -> bool:
    return pathlib.PurePath(os.fspath(path)).suffix.lower() in files.USD_SUFFIXES


def walk(roots, *, max_layers: int = MAX_LAYERS) -> Dependencies:
    """Every file the USD files ``roots`` read, directly or through composition.

    Parameters
    ----------
    roots : iterable of path
        USD layers (``.usda``, ``.usdc``, ``.usd``); other files are listed as assets, not parsed.

    Returns
    -------
    Dependencies

    Raises
    ------
    UsdFaceError
        When a root or a layer it uses is not a regular, readable file (a FIFO, a device, a folder:
        named, with the layer that uses it), or cannot be parsed.
    """
    # over 80 lines, kept whole: one breadth-first walk: its queue and its seen and arc sets are every branch's
    from pxr import Ar, UsdUtils

    from usdface.usd import reading

    resolver = Ar.GetResolver()
    out = Dependencies()
    seen: set[pathlib.Path] = set()
    arcs: set[pathlib.Path] = set()  # sublayers and payloads: USD opens them with the layer that names them
    # each entry: (the path as USD names it, absolute but symlinks kept: relative asset paths are anchored
    # there, as USD anchors them; the layer that names it); what is reported and compared is the real path
    queue = [(pathlib.Path(os.path.abspath(os.fspath(r))), None) for r in roots]

    def asset(dep_abs: pathlib.Path, named_by: pathlib.Path) -> None:
        dep = real(dep_abs)
        if dep in seen:
            return
        seen.add(dep)
        try:
            files.check_input_file(dep_abs)  # a texture that is a device or a FIFO is named, never read
        except UsdFaceError as exc:
            raise UsdFaceError(f"a file it uses, {dep_abs}, {exc.message}", named_by) from None
        out.assets.append(dep)

    while queue:
        where, used_by = queue.pop(0)
        path = real(where)
        if path in seen:
            continue
        seen.add(path)
        if not is_layer(path) and used_by is not None:
            out.assets.append(path)
            continue
        if len(out.layers) >= max_layers:
            raise UsdFaceError(f"uses more than {max_layers} layers", used_by or path)
        try:
            files.check_input_file(where)
            reading.check_crate_layout(where)  # a crate claiming 1e9 paths is refused before USD parses it
        except UsdFaceError as exc:
            if used_by is None:
                raise
            raise UsdFaceError(f"a layer it uses, {where}, {exc.message}", used_by) from None
        if path.suffix.lower() == ".usdz":
            out.layers.append(path)
            continue  # a package holds its own files: nothing outside it is read through it
        try:
            with reading.guarded(where, "cannot open as USD" + (f" (used by {used_by.name})" if used_by else "")):
                sublayers, references, payloads = UsdUtils.ExtractExternalReferences(os.fspath(where))
        except UsdFaceError:
            if used_by is None or path in arcs:
                raise
            # a layer-named asset that is no composition arc (an asset attribute: a clip is only opened by
            # USD when it is active): a file it reads, whose own contents are the reader's business
            out.assets.append(path)
            continue
        out.layers.append(path)
        anchor = Ar.ResolvedPath(os.fspath(where))
        for kind, names in (("layer", sublayers), ("asset", references), ("layer", payloads)):
            for name in names:
                if not name or Ar.IsPackageRelativePath(name):  # a file inside a package: the package is read
                    continue
                if "<UDIM>" in name:  # a texture set: every tile present
                    template = resolver.CreateIdentifier(name, anchor)
                    for tile in sorted(glob.glob(glob.escape(template).replace(glob.escape("<UDIM>"), "[0-9]" * 4))):
                        asset(pathlib.Path(tile), where)
                    continue
                resolved = resolver.Resolve(resolver.CreateIdentifier(name, anchor))
                if not resolved:
                    out.unresolved.append((name, where))
                    continue
                dep_abs = pathlib.Path(os.path.abspath(str(resolved)))
                if real(dep_abs) in seen:
                    continue
                if kind == "layer" or is_layer(dep_abs):
                    if kind == "layer":
                        arcs.add(real(dep_abs))
                    queue.append((dep_abs, where))
                else:
                    asset(dep_abs, where)
    return out


def named_files(found: Dependencies) -> list[pathlib.Path]:
    """Where the unresolved asset paths of ``found`` would be, anchored at the layers that name them: a file
    written there later is read by those layers (a root written where a sublayer names it closes a cycle)."""
    out = []
    for name, layer in found.unresolved:
        p = pathlib.Path(name)
        out.append(real(p if p.is_absolute() else layer.parent / p))
    return out


def read_files(paths) -> list[pathlib.Path]:
    """The real paths of ``paths`` and of every file the USD ones among them read (:func:`walk`)."""
    return reads_and_names(paths)[0]


def reads_and_names(paths) -> tuple[list[pathlib.Path], list[pathlib.Path]]:
    """(:func:`read_files` of ``paths``, :func:`named_files` of their walk): what they read, and where the
    files they name that do not exist would be."""
    paths = [pathlib.Path(os.fspath(p)) for p in paths]
    usd = [p for p in paths if is_layer(p)]
    found = walk(usd) if usd else Dependencies()
    return list(dict.fromkeys([*(real(p) for p in paths), *found.files])), named_files(found)
