"""The stage contract: what a stage declares and what it returns (DESIGN.md, "The stage contract").

A stage package (``fit/``, ``samples/``, ``render/``, ...) exposes in its ``stage.py`` one
:class:`Stage` per sub-command: a ``Params`` dataclass (defaults, types, units, ranges and help
text in one place, through :func:`param`), the inputs it reads (:class:`Input`), the output it
writes and its companion products, and a ``run(inputs, output, params) -> StageResult``.

The runner (:mod:`usdface.pipeline`) owns everything a stage would otherwise repeat: it checks
the parameters and the input files before any work starts, hands the stage an :class:`Output`
whose :meth:`Output.temp` paths are committed together when the stage returns (and removed when
it fails), records provenance, validates the layer, and skips a stage whose inputs and
parameters did not change.

This module sits on the lowest floor (with ``errors`` and ``files``): it imports nothing heavy,
so registering every stage keeps ``usdface --help`` fast.
"""

from __future__ import annotations

import dataclasses
import math
import os
import pathlib
import typing
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field

from usdface.errors import UsdFaceError
from usdface.files import check_not_an_input, check_output_file, temp_name


#: Set to 1 to lift the size limits (``soft_max``) of parameters, up to their hard ``max``.
ALLOW_LARGE_ENV = "USDFACE_ALLOW_LARGE"


def param(default, help: str, *, units: str = "", min=None, max=None, min_open: bool = False, soft_max=None,
          choices=None, flag: str | None = None, metavar=None, finite: bool = True, cli: bool = True,
          output: bool = True, renamed_from: tuple[str, ...] = ()):
    """A ``Params`` field with its help text, units and the range the runner enforces.

    Parameters
    ----------
    default : the default value (a tuple for pairs such as schedules)
    help : one line for ``--help``
    units : units shown in the help (``mm``, ``px``, ...)
    min, max : inclusive bounds (``min_open=True`` makes the lower bound exclusive)
    soft_max : a size limit below ``max`` against typing mistakes that would run for hours or
        exhaust memory (``--level 9``, ``--spp 1e9``); ``USDFACE_ALLOW_LARGE=1`` lifts it
    choices : allowed values for strings
    flag : the command-line flag when it is not ``--name-with-dashes``
    finite : numbers must be finite (the default)
    cli : whether the sub-command exposes it
    output : whether it can change the products; ``False`` for how a stage runs, not what it makes
        (``render --workers``): left out of provenance and of the runner's key, so changing it
        neither re-runs a current stage nor changes a byte it writes
    renamed_from : the parameter's old names, still accepted by :func:`make_params` (a recipe, ``--set``,
        ``run_stage``) and as the command line's unlisted old flag, for one release with a
        :class:`usdface.errors.UsdFaceDeprecation` warning (a ``Params(old=...)`` built by hand is not mapped)
    """
    meta = dict(help=help, units=units, min=min, max=max, min_open=min_open, soft_max=soft_max, choices=choices,
                flag=flag, metavar=metavar, finite=finite, cli=cli, output=output, renamed_from=tuple(renamed_from))
    if isinstance(default, (list, dict, set)):
        return field(default_factory=lambda: type(default)(default), metadata=meta)
    return field(default=default, metadata=meta)


@dataclass(frozen=True)
class Input:
    """One input a stage reads.

    Attributes
    ----------
    help : str
    suffixes : tuple of str
        Accepted file suffixes (lower case, with the dot); empty: any.
    optional : bool
        The stage runs without it (``default`` may name a shipped resource instead).
    many : bool
        A list of files (e.g. the layers a root composes).
    layers : bool
        A USD asset given as one file or as several layers, strongest first (``face = ["@mouth", "@eyes"]``
        in a recipe, ``--face mouth.usda eyes.usdc``): the stage reads their composition, the layers as the
        sublayers of one in-memory root (:func:`usdface.usd.stage.open_stage`). One file stays one path (its
        key and provenance as before); several are a list.
    default : str, optional
        ``"resource:NAME"`` for a file shipped with usdface.
    positional : bool
        Given on the command line without a flag (``usdface fit SCAN``).
    distinct : bool
        With ``many``: no two of the files may hold the same bytes (the same photograph twice would count
        as two views).
    renamed_from : tuple of str
        The input's old role names, still accepted (a recipe's ``inputs``, ``--set``, ``run_stage``) for one
        release with a :class:`usdface.errors.UsdFaceDeprecation` warning.
    """

    help: str
    suffixes: tuple[str, ...] = ()
    optional: bool = False
    many: bool = False
    default: str | None = None
    positional: bool = False
    distinct: bool = False
    renamed_from: tuple[str, ...] = ()
    layers: bool = False

    @property
    def several(self) -> bool:
        """Whether the input may be given as a list of files (``many`` or ``layers``)."""
        return self.many or self.layers

    def shaped(self, paths: list):
        """``paths`` (a list) as the stage takes them: a list for ``many``, one path for a single file, a list
        for several ``layers``."""
        return paths if self.many or (self.layers and len(paths) > 1) else paths[0]


def current_role(inputs: Mapping, role: str, where: str = "", warn: bool = True) -> str:
    """``role``, or the input of ``inputs`` (role -> :class:`Input`) an old name of it now names, with a
    deprecation warning (unless ``warn`` is false)."""
    if role in inputs:
        return role
    for new, spec in inputs.items():
        if role in spec.renamed_from:
            if warn:
                from usdface.errors import deprecated

                deprecated(f"{where}input {role!r} is now {new!r} (the old name works until the next release)", 2)
            return new
    return role


@dataclass
class StageResult:
    """What a stage's ``run`` returns.

    Attributes
    ----------
    layer : pxr.Usd.Stage or pxr.Sdf.Layer or None
        The layer to write at the output path (the runner adds provenance, validates and saves
        it); None when the primary output is not USD (the stage wrote it to ``output.temp()``).
    metrics : dict
        Figures the stage measured (recorded in provenance: keep them reproducible).
    timings : dict
        Wall-clock figures (seconds): reported and kept in the build state, never in layers,
        so that the same inputs give byte-identical layers.
    notes : list of str
        What a user should know (printed by the runner).
    products : dict of str to pathlib.Path
        Filled in by the runner: every file committed, by product name (``"main"`` first).
    extra : dict
        In-memory results for Python callers (arrays, objects); never written.
    """

    layer: object = None
    metrics: dict = field(default_factory=dict)
    timings: dict = field(default_factory=dict)
    notes: list = field(default_factory=list)
    products: dict = field(default_factory=dict)
    extra: dict = field(default_factory=dict)

    @property
    def path(self) -> pathlib.Path | None:
        """The primary output written."""
        return self.products.get("main")


class Output:
    """Where a stage writes: the final paths of its products and the temporary files it fills.

    A stage never writes a final path. It asks :meth:`temp` for a temporary file beside each
    product's final path, writes that file completely, and returns; the runner then commits
    every temporary file at once (or removes them all when the stage fails or is interrupted).

    Attributes
    ----------
    path : pathlib.Path
        The primary output's final path.
    products : dict of str to pathlib.Path
        Final paths of all products, ``"main"`` included.
    log : callable taking one line
        Progress messages (the runner's log).
    """

    def __init__(self, path: pathlib.Path, products: Mapping[str, pathlib.Path], log: Callable = print,
                 reads: Sequence = ()):
        self.log = log
        #: Every file the run reads: no product, declared or added at run time, may be written over one.
        self.reads = list(reads)
        self.path = pathlib.Path(path)
        self.products = {"main": self.path, **{k: pathlib.Path(v) for k, v in products.items()}}
        self.temps: dict[str, pathlib.Path] = {}
        #: Names of the products registered at run time (:meth:`add_product`), in order.
        self.added: list[str] = []

    def add_product(self, name: str, path: os.PathLike) -> pathlib.Path:
        """Register a product known only at run time (one clip layer per chunk of a take); returns its path.

        The runner commits, hashes and records it like a declared product; a product the previous run of
        the same output recorded and this run does not write is removed at the commit. ``path`` is a
        file beside the primary output or in a folder below it (created here), and never one of the
        files the run reads (:class:`usdface.errors.UsdFaceError` naming both)."""
        path = pathlib.Path(path)
        if not name or not isinstance(name, str) or name == "main":
            raise ValueError(f"bad product name {name!r}")
        if name in self.products:
            if pathlib.Path(os.path.abspath(self.products[name])) == pathlib.Path(os.path.abspath(path)):
                return self.products[name]
            raise ValueError(f"product {name!r} is registered already, at {self.products[name]}")
        here = pathlib.Path(os.path.abspath(self.path.parent))
        full = pathlib.Path(os.path.abspath(path))
        if here != full.parent and here not in full.parents:
            raise ValueError(f"product {name!r} at {path} is not beside or below {self.path.name}")
        if any(pathlib.Path(os.path.abspath(p)) == full for p in self.products.values()):
            raise ValueError(f"product {name!r}: another product is written at {path}")
        check_not_an_input([path], self.reads)
        check_output_file(path, create_folder=True)  # not a folder, nor read-only: before any commit
        self.products[name] = path
        self.added.append(name)
        return path

    def temp(self, product: str = "main") -> pathlib.Path:
        """A temporary file name for ``product`` (same folder and suffix as its final path)."""
        if product not in self.products:
            raise KeyError(f"stage declared no product {product!r}")
        if product not in self.temps:
            self.temps[product] = temp_name(self.products[product])
        return self.temps[product]


@dataclass(frozen=True)
class Stage:
    """A registered stage: the sub-command, its parameters, inputs, outputs and ``run``.

    Attributes
    ----------
    name : str
        Sub-command and recipe name.
    help : str
        One line for ``usdface --help``.
    params : type
        The ``Params`` dataclass.
    inputs : mapping of role to :class:`Input`
    output : str
        Default file name of the primary output (its suffix is the default format).
    suffixes : tuple of str
        Accepted suffixes of the primary output.
    products : callable (output path, params) -> dict of name to path, optional
        The companion files written beside the primary output.
    run : callable (inputs, output, params) -> StageResult
    validate_layer : bool
        Run UsdValidation on the layer before committing it.
    legacy_inputs : callable, optional
        Maps a recipe step's inputs given in an old form to the current roles (with a warning).
    """

    name: str
    help: str
    params: type
    inputs: Mapping[str, Input]
    output: str
    suffixes: tuple[str, ...]
    run: Callable
    products: Callable | None = None
    validate_layer: bool = True
    description: str = ""
    #: ``f(inputs, suffix_of) -> inputs``: a recipe step's inputs in an old form this stage still takes, mapped
    #: to the current roles (``suffix_of(value)``: the suffix of a path, or of the file an ``@`` reference names)
    legacy_inputs: Callable | None = None

    def product_paths(self, output: os.PathLike, params) -> dict[str, pathlib.Path]:
        """Final paths of every product for ``output`` (``"main"`` first)."""
        output = pathlib.Path(output)
        extra = self.products(output, params) if self.products else {}
        return {"main": output, **{k: pathlib.Path(v) for k, v in extra.items()}}


# --------------------------------------------------------------------------- parameters

def param_fields(params_type) -> list[dataclasses.Field]:
    """The dataclass fields of a ``Params`` type."""
    return list(dataclasses.fields(params_type))


def _field_type(params_type, f: dataclasses.Field):
    hints = typing.get_type_hints(params_type)
    return hints.get(f.name, type(f.default))


def shown(value) -> str:
    """``value`` as an error message shows it: floats in ``%g``, tuples space-separated, at most 60
    characters."""
    if isinstance(value, float):
        return f"{value:g}"
    if isinstance(value, (tuple, list)):
        return " ".join(shown(v) for v in value)
    text = str(value)
    return text if len(text) <= 60 else text[:57] + "..."


def check_power_of_two(value: int, flag: str) -> None:
    """Refuse a texture size (or any count) ``value`` that is not a power of two, naming ``flag`` and the
    powers on either side."""
    if value & (value - 1):
        raise UsdFaceError(f"{flag} {value} is not a power of two (use {1 << (value.bit_length() - 1)} or "
                           f"{1 << value.bit_length()})")


def parse_range(value, flag: str = "--frames", *, step: bool = False, single: bool = False
                ) -> tuple[float, float, float]:
    """A frame range as typed, ``"A:B"`` (inclusive), with ``step`` also ``"A:B:STEP"``, with ``single``
    also ``"A"`` (a one-frame range), or an (A, B[, STEP]) sequence -> ``(first, last, step)``.

    The one parser of every frame-range option (``render``/``preview`` ``--frames``, ``gaze``'s and
    ``motion``'s): the numbers are finite, ``first <= last``, ``step > 0`` (1 when not given).

    Raises
    ------
    UsdFaceError
        Naming ``flag`` and the value as typed.
    """
    text = repr(value) if len(repr(value)) <= 40 else f"{repr(value)[:37]}..."
    forms = "A:B" + (" or A:B:STEP" if step else "") + (" or A" if single else "")
    items = list(value) if isinstance(value, (tuple, list)) else str(value).split(":")
    if len(items) not in ((1, 2, 3) if step and single else (2, 3) if step else (1, 2) if single else (2,)):
        raise UsdFaceError(f"{flag} {text}: use {forms}")
    try:
        parts = [float(x) for x in items]
    except (TypeError, ValueError):
        raise UsdFaceError(f"{flag} {text}: use {forms} (numbers)") from None
    if not all(math.isfinite(v) for v in parts):
        raise UsdFaceError(f"{flag} {text}: the numbers must be finite")
    first, last = parts[0], parts[1] if len(parts) > 1 else parts[0]
    every = parts[2] if len(parts) == 3 else 1.0
    if last < first:
        raise UsdFaceError(f"{flag} {text}: the range runs backwards (need A <= B)")
    if every <= 0:
        raise UsdFaceError(f"{flag} {text}: STEP must be > 0")
    return first, last, every


def coerce_param(params_type, name: str, value, where: str = ""):
    """Convert ``value`` (from TOML, ``--set`` or a script) to the field's type and check its range.

    Raises :class:`UsdFaceError` naming the parameter for a wrong type, a non-finite number,
    a value out of range or not among the choices.
    """
    fields = {f.name: f for f in param_fields(params_type)}
    if name not in fields:
        known = f"known: {', '.join(sorted(fields))}" if fields else "this stage has no parameters"
        raise UsdFaceError(f"{where}unknown parameter {shown(name)!r} ({known})")
    f = fields[name]
    meta = f.metadata
    # on the command line (where "--") the option as the user typed it (--texture-size, not --texture_size)
    label = (meta.get("flag") or "--" + name.replace("_", "-")) if where == "--" else f"{where}{name}"
    ftype = _field_type(params_type, f)
    origin = typing.get_origin(ftype)
    if origin is tuple:
        args = typing.get_args(ftype)
        if isinstance(value, str):
            value = value.replace(",", " ").split()
        if not isinstance(value, (list, tuple)) or len(value) != len(args):
            raise UsdFaceError(f"{label} needs {len(args)} values, got {shown(value)!r}")
        return tuple(_scalar(a, v, label, meta) for a, v in zip(args, value))
    if origin is typing.Union or (origin is not None and type(None) in typing.get_args(ftype)):
        args = [a for a in typing.get_args(ftype) if a is not type(None)]
        if value is None or value == "":
            return None
        return _scalar(args[0], value, label, meta)
    return _scalar(ftype, value, label, meta)


def _scalar(t, value, label: str, meta):
    if t is bool:
        if isinstance(value, bool):
            out = value
        elif isinstance(value, str) and value.lower() in ("true", "yes", "1", "on", "false", "no", "0", "off"):
            out = value.lower() in ("true", "yes", "1", "on")
        else:
            raise UsdFaceError(f"{label} must be true or false, got {shown(value)!r}")
        return out
    if t is int:
        if isinstance(value, bool):
            raise UsdFaceError(f"{label} must be an integer, got {shown(value)!r}")
        try:
            if isinstance(value, float):
                if not value.is_integer():
                    raise ValueError
                value = int(value)
            out = int(str(value).strip()) if isinstance(value, str) else int(value)
        except (TypeError, ValueError, OverflowError):
            raise UsdFaceError(f"{label} must be an integer, got {shown(value)!r}") from None
    elif t is float:
        if isinstance(value, bool):
            raise UsdFaceError(f"{label} must be a number, got {shown(value)!r}")
        try:
            out = float(value)
        except (TypeError, ValueError, OverflowError):
            raise UsdFaceError(f"{label} must be a number, got {shown(value)!r}") from None
        if meta.get("finite", True) and not math.isfinite(out):
            raise UsdFaceError(f"{label} must be a finite number, got {shown(value)!r}")
    elif t is str:
        if not isinstance(value, str):
            raise UsdFaceError(f"{label} must be a string, got {shown(value)!r}")
        out = value
        if len(out) > 4096 or "\n" in out or "\x00" in out:
            raise UsdFaceError(f"{label} must be one short line of text")
    else:
        out = value
    choices = meta.get("choices")
    if choices is not None and out not in choices:
        named = ", ".join(str(c) for c in choices if c != "")
        # on the command line the default is the option left out (an empty value is refused there)
        empty = "" if "" not in choices else " (or leave it out: the default)" if label.startswith("--") else \
            " (or empty: the default)"
        raise UsdFaceError(f"{label} must be one of {named}{empty}, got {shown(out)!r}")
    lo, hi = meta.get("min"), meta.get("max")
    if lo is not None and (out < lo or (meta.get("min_open") and out == lo)):
        rel = ">" if meta.get("min_open") else ">="
        raise UsdFaceError(f"{label} must be {rel} {shown(lo)}, got {shown(out)}")
    if hi is not None and out > hi:
        raise UsdFaceError(f"{label} must be <= {shown(hi)}, got {shown(out)}")
    soft = meta.get("soft_max")
    if soft is not None and out > soft and os.environ.get(ALLOW_LARGE_ENV) != "1":
        raise UsdFaceError(f"{label} = {shown(out)} is over the size limit {shown(soft)} (set {ALLOW_LARGE_ENV}=1 to "
                           f"allow up to {shown(hi)})")
    return out


def make_params(params_type, values: Mapping | None = None, where: str = ""):
    """A ``Params`` instance from ``values`` (name -> value), every value checked by :func:`coerce_param`.

    Each stage's ``Params`` is a frozen dataclass of :func:`param` fields (``usdface STAGE --help`` shows
    them); strings convert as the command line's do, and a value out of range is one line:

    >>> from usdface.contract import make_params, params_record
    >>> from usdface.fit.stage import Params
    >>> p = make_params(Params, {"level": "2", "bound": 3})
    >>> p.level, p.bound, p.smooth
    (2, 3.0, 1)
    >>> params_record(p)["level"]
    2
    >>> make_params(Params, {"level": 9})
    Traceback (most recent call last):
    ...
    usdface.errors.UsdFaceError: level must be <= 6, got 9
    >>> make_params(Params, {"levels": 2})
    Traceback (most recent call last):
    ...
    usdface.errors.UsdFaceError: ...levels...
    """
    values = renamed_keys(dict(values or {}), lambda k, warn=True: current_name(params_type, k, where, warn),
                          lambda new, old: f"{where}{new} is given twice ({old} is its old name)")
    kwargs = {k: coerce_param(params_type, k, v, where) for k, v in values.items()}
    out = params_type(**kwargs)
    return check_params(out, where)


def renamed_keys(values: Mapping, rename: Callable[..., str], twice: Callable[[str, str], str], source=None) -> dict:
    """``values`` with each key named as ``rename(key)`` says now (``rename(key, warn=False)``: without its
    deprecation warning); a field given under its old and its new name raises UsdFaceError ``twice(new, old)``
    (naming ``source``)."""
    out = {}
    for k, v in values.items():
        new = rename(k)
        if new in out:
            old = k if k != new else next(g for g in values if g != k and rename(g, warn=False) == new)
            raise UsdFaceError(twice(new, old), source)
        out[new] = v
    return out


def current_name(params_type, name: str, where: str = "", warn: bool = True) -> str:
    """``name``, or the field an old name of it (``renamed_from``) now names, with a deprecation warning (unless
    ``warn`` is false)."""
    fields = {f.name for f in param_fields(params_type)}
    if name in fields:
        return name
    for f in param_fields(params_type):
        if name in f.metadata.get("renamed_from", ()):
            if warn:
                from usdface.errors import deprecated

                old = f"--{name}" if where == "--" else f"{where}{name}"
                new = (f.metadata.get("flag") or "--" + f.name.replace("_", "-")) if where == "--" else f.name
                deprecated(f"{old} is now {new} (the old name works until the next release)", 2)
            return f.name
    return name


def check_params(params, where: str = ""):
    """Check every field of a ``Params`` instance (scripts may build one by hand); returns it."""
    for f in param_fields(type(params)):
        # keep the converted value: a script's Params(pupil="4") runs with 4.0, and keys the same as 4.0
        object.__setattr__(params, f.name, coerce_param(type(params), f.name, getattr(params, f.name), where))
    check = getattr(params, "check", None)
    if callable(check):
        check()
    return params


def params_record(params) -> dict:
    """The parameters that can change the products as plain JSON-able values (tuples become lists), for
    provenance and keys (a ``param(..., output=False)`` is left out)."""
    out = {}
    for f in param_fields(type(params)):
        if not f.metadata.get("output", True):
            continue
        v = getattr(params, f.name)
        out[f.name] = list(v) if isinstance(v, tuple) else v
    return out
