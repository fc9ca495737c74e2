"""The ``usdface`` command line: thin over the stage registry, no logic of its own.

Every registered stage (:data:`usdface.pipeline.REGISTRY`) is a sub-command whose options come
from its ``Params`` dataclass and whose files come from its declared inputs, so a new stage gets
its command, its help and its recipe entry by being registered. ``build`` runs recipes,
``check`` validates files, ``env`` prints the schema plug-in path to set, ``subdivide`` pre-tessellates
Loop meshes, ``package`` writes a usdz, ``demo`` builds the sample.

Errors a user can cause (:class:`usdface.errors.UsdFaceError`) are printed as one line on
standard error with exit status 1; an interrupt (SIGINT, SIGTERM) exits 130. Outputs are
committed together when a stage finishes, so an interrupted run leaves them as they were.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import os
import re
import sys
import typing
import warnings

#: A value on the command line that starts with a minus and a digit (-1e9, -.5, -5:3, -1,1) or is -inf/-nan:
#: argparse's own test knows only -1 and -1.5, so ``--time -1e9`` or ``--frames -5:3`` read the value as an
#: unknown option (no option of usdface starts with a digit).
_NUMBER = re.compile(r"^-\.?\d|^-(inf|infinity|nan)\b", re.IGNORECASE)


class _Parser(argparse.ArgumentParser):
    """An argument parser whose usage errors are one line like every other error
    (``usdface: error: COMMAND: ...``, exit status 2), and that reads every negative number as a value."""

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self._negative_number_matcher = _NUMBER

    def parse_args(self, args=None, namespace=None):
        ns, extra = self.parse_known_args(args, namespace)
        if extra:  # blamed on the command they were given to, as its own errors are
            commands = getattr(self, "commands", {})
            commands.get(getattr(ns, "command", None), self).error(f"unrecognized arguments: {' '.join(extra)}")
        return ns

    def error(self, message):
        command = self.prog.split(" ", 1)[1] if " " in self.prog else ""
        where = f"{command}: " if command else ""
        hint = f"usdface {command} --help" if command else "usdface --help"
        self.exit(2, f"usdface: error: {where}{message} (see {hint})\n")


def _flag(f: dataclasses.Field) -> str:
    return f.metadata.get("flag") or "--" + f.name.replace("_", "-")


def _help(f: dataclasses.Field) -> str:
    meta = f.metadata
    text = meta.get("help", "")
    units = f" {meta['units']}" if meta.get("units") else ""
    default = f.default if f.default is not dataclasses.MISSING else None
    if isinstance(default, tuple):
        default = " ".join(f"{v:g}" if isinstance(v, float) else str(v) for v in default)
    if default not in (None, "", False):
        text += f" (default {default:g}{units})" if isinstance(default, float) else f" (default {default}{units})"
    elif units:
        text += f" ({units.strip()})"
    return text.replace("%", "%%")


def add_stage_command(sub, stage) -> None:
    """A sub-command for ``stage``: its positional and flagged inputs, ``-o``, and one option per parameter."""
    from usdface import contract

    p = sub.add_parser(stage.name, help=stage.help, description=stage.description or stage.help)
    for role, spec in stage.inputs.items():
        suffixes = "/".join(spec.suffixes)
        text = spec.help + (f" [{suffixes}]" if suffixes else "")
        if spec.positional:
            optional = spec.optional or spec.default is not None
            nargs = ("*" if optional else "+") if spec.several else ("?" if optional else None)
            p.add_argument(f"input_{role}", nargs=nargs, metavar=role.upper(), help=text)
            if optional:  # `motion --eyes E --gaze G` has no MARKERS; `--markers M` (unlisted) as it had
                p.add_argument(f"--{role.replace('_', '-')}", dest=f"flag_{role}", nargs="+" if spec.several else None,
                               default=None, help=argparse.SUPPRESS)
        else:
            p.add_argument(f"--{role.replace('_', '-')}", dest=f"input_{role}", nargs="+" if spec.several else None,
                           required=not (spec.optional or spec.default), metavar="FILE", help=text)
    p.add_argument("-o", "--output", required=True, metavar=stage.output, help=f"output ({'/'.join(stage.suffixes)})")
    hints = typing.get_type_hints(stage.params)
    for f in contract.param_fields(stage.params):
        if not f.metadata.get("cli", True):
            continue
        t = hints.get(f.name)
        kwargs = dict(dest=f"param_{f.name}", default=None, help=_help(f))
        if t is bool:
            p.add_argument(_flag(f), action="store_const", const=True, **kwargs)
            if f.default is True:  # a switch that is on by default can be turned off
                name = _flag(f)[2:]
                p.add_argument(f"--no-{name}", dest=f"param_{f.name}", action="store_const", const=False,
                               default=None, help=f"do not: {f.metadata.get('help', name)}".replace("%", "%%"))
            continue
        if typing.get_origin(t) is tuple:
            kwargs["nargs"] = len(typing.get_args(t))
        choices = f.metadata.get("choices")
        metavar = f.metadata.get("metavar") or ("{" + ",".join(c for c in choices if c) + "}" if choices else
                                                f.name.upper())
        p.add_argument(_flag(f), metavar=metavar, **kwargs)
        for old in f.metadata.get("renamed_from", ()):  # the old flag, unlisted, for one release
            p.add_argument(f"--{old.replace('_', '-')}", dest=f"old_{old}", default=None, help=argparse.SUPPRESS,
                           **({"nargs": kwargs["nargs"]} if "nargs" in kwargs else {}))
    p.set_defaults(func=_run_stage_command, stage_spec=stage)


def _unswallow(stage, args) -> None:
    """``--face a.usda b.usdc TAKE.c3d``: a flag taking several layers (argparse's ``nargs="+"``) swallows the
    positional file typed after it. When the positional input is empty and the flag's last files have a
    suffix the positional input takes and the flag's does not, they are the positional input's again."""
    positional = [(r, s) for r, s in stage.inputs.items() if s.positional]
    for role, spec in stage.inputs.items():
        given = getattr(args, f"input_{role}", None)
        if spec.positional or not spec.layers or not isinstance(given, list):
            continue
        for p_role, p_spec in positional:
            if getattr(args, f"input_{p_role}", None) not in (None, []) or len(given) < 2:
                continue
            tail = []
            while (len(given) > 1 and (p_spec.several or not tail) and _suffix(given[-1]) in p_spec.suffixes
                   and _suffix(given[-1]) not in spec.suffixes):
                tail.insert(0, given.pop())
            if tail:
                setattr(args, f"input_{p_role}", tail if p_spec.several else tail[0])


def _suffix(path) -> str:
    import pathlib

    return pathlib.Path(str(path)).suffix.lower()


def _run_stage_command(args) -> int:
    from usdface import contract, pipeline
    from usdface.errors import UsdFaceError

    stage = args.stage_spec
    for role, spec in stage.inputs.items():  # a positional input given as --ROLE instead
        flagged, given = getattr(args, f"flag_{role}", None), getattr(args, f"input_{role}", None)
        if flagged is not None:
            if given not in (None, []):
                raise UsdFaceError(f"{stage.name}: give the {role} once (positionally or with --{role})")
            setattr(args, f"input_{role}", flagged)
    _unswallow(stage, args)
    inputs = {role: getattr(args, f"input_{role}") for role in stage.inputs
              if getattr(args, f"input_{role}", None) not in (None, [])}
    fields = contract.param_fields(stage.params)
    values = {f.name: getattr(args, f"param_{f.name}") for f in fields
              if getattr(args, f"param_{f.name}", None) is not None}
    typed = {f.name: _flag(f) for f in fields}  # each value's option as the user typed it
    for f in fields:
        for old in f.metadata.get("renamed_from", ()):
            if getattr(args, f"old_{old}", None) is not None:
                typed[old] = f"--{old.replace('_', '-')}"
                if f.name in values:
                    raise UsdFaceError(f"give {_flag(f)} once ({typed[old]} is its old name)")
                values[old] = getattr(args, f"old_{old}")  # make_params maps it, with the warning
    for name, given in values.items():
        if any(isinstance(v, str) and not v.strip() for v in (given if isinstance(given, list) else [given])):
            # an empty value is a typing slip (a variable that was not set): no option means "" on purpose
            raise UsdFaceError(f"{typed[name]}: the value is empty (leave the option out for its default)")
    params = contract.make_params(stage.params, values, "--")
    result = pipeline.run_stage(stage, inputs, args.output, params, log=print)
    for name, path in result.products.items():
        print(f"wrote {path}" if name == "main" else f"wrote {path} ({name})")
    return 0


def _cmd_check(args) -> int:
    from usdface.usd import validate

    status = 0
    for path in args.files:
        problems = validate.check_file(path)
        errors = [p for p in problems if p.severity == validate.ERROR]
        for p in problems:
            if p.severity != validate.INFO or args.verbose:
                print(f"{path}: {p}")
        if errors:
            status = 1
        print(f"{path}: {len(errors)} errors, {sum(p.severity == validate.WARNING for p in problems)} warnings")
    return status


def _cmd_env(args) -> int:
    import os
    import shlex

    from usdface.usd import schema

    # USD reads PXR_PLUGINPATH_NAME (os.pathsep-separated) when its plug-in registry starts:
    # keep what is already there after usdface's folder.
    folder = str(schema.PLUGIN_DIR)
    if args.shell == "fish":
        # --path: fish exports a list joined by ':' (without it, by spaces, which USD cannot split)
        print(f"set -gx --path PXR_PLUGINPATH_NAME {shlex.quote(folder)} $PXR_PLUGINPATH_NAME")
    else:
        print(f"export PXR_PLUGINPATH_NAME={shlex.quote(folder)}${{PXR_PLUGINPATH_NAME:+{os.pathsep}$PXR_PLUGINPATH_NAME}}")
    return 0


def _clean_stale_temps(output) -> None:
    """Remove the temporary files that killed runs left beside ``output``, as the stages' runner does."""
    import pathlib

    from usdface import files

    files.remove_stale_temps([pathlib.Path(output).parent])


def _cmd_subdivide(args) -> int:
    from usdface.usd import subdivide

    _clean_stale_temps(args.output)
    for s in subdivide.subdivide_file(args.input, args.output, args.level, args.limit, args.max_triangles):
        print(f"{s['prim']}: {s['vertices'][0]} -> {s['vertices'][1]} vertices, "
              f"{s['faces'][0]} -> {s['faces'][1]} triangles"
              + (f", {s['time_samples']} time samples" if s["time_samples"] else ""))
    print(f"wrote {args.output}")
    return 0


def _cmd_package(args) -> int:
    from usdface.usd import package

    _clean_stale_temps(args.output)
    result = package.package(args.input, args.output, arkit=args.arkit, log=lambda m: print(f"note: {m}"))
    print(f"wrote {args.output}: {len(result['entries'])} files, {result['bytes']} bytes"
          + (" (ARKit profile)" if args.arkit else ""))
    return 0


def _cmd_build(args) -> int:
    from usdface import pipeline

    if args.dry_run:
        steps = pipeline.plan(args.recipe, args.output, args.set, force=args.force, only=args.only)
        for i, step in enumerate(steps, 1):
            print(f"[{i}/{len(steps)}] {step.id}: " + (f"would run: {'; '.join(step.reasons)}" if step.runs
                                                       else "unchanged"))
        print(f"plan for {args.output}: {sum(s.runs for s in steps)} of {len(steps)} stages would run; "
              "nothing was run (--dry-run)")
        return 0
    result = pipeline.build(args.recipe, args.output, args.set, force=args.force, only=args.only, log=print)
    print(f"built {args.output}: {len(result.ran)} ran, {len(result.skipped)} unchanged"
          + (f" ({', '.join(result.skipped)})" if result.skipped else ""))
    return 0


def demo_sets(level: int = 3, spp: int = 64, seed: int = 0) -> list[str]:
    """The ``--set`` overrides ``usdface demo --level L --spp S --seed N`` gives the sample recipe."""
    # the capture sessions simulate the same subject: their seeds follow the subject's
    return [f"fit.level={level}", f"render.spp={spp}",
            *[f"{step}.seed={seed}" for step in ("subject", "capture", "mocap", "photos")]]


def _cmd_demo(args) -> int:
    from usdface import pipeline

    sets = demo_sets(args.level, args.spp, args.seed)
    result = pipeline.build(pipeline.find_recipe("sample"), args.output, sets, log=print, what="the demo folder")
    out = result.folder
    print(f"demo: {len(result.ran)} stages ran, {len(result.skipped)} unchanged; open {out / 'face.usda'}, "
          f"see {out / 'frame.png'}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    """The argument parser: one sub-command per registered stage plus build, check, subdivide, package, demo."""
    import usdface
    from usdface import pipeline

    parser = _Parser(
        prog="usdface",
        description="Measured faces to layered USD assets (Marschner, Guenter & Raghupathy, EGWR 2000).")
    parser.add_argument("--version", action="version", version=f"usdface {usdface.__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True, parser_class=_Parser)
    parser.commands = sub.choices

    p = sub.add_parser("build", help="run a pipeline recipe (TOML) into a folder, skipping unchanged stages")
    p.add_argument("recipe", metavar="RECIPE.toml", help="a recipe file, or a shipped one by name (sample, scan)")
    p.add_argument("-o", "--output", required=True, metavar="DIR", help="build folder (created if missing)")
    p.add_argument("--set", action="append", default=[], metavar="STAGE.NAME=VALUE",
                   help="set a stage's parameter, input (a path relative to the current folder) or output "
                        "(inside the build folder); repeatable")
    p.add_argument("--force", action="store_true", help="rerun every stage, even unchanged ones")
    p.add_argument("--dry-run", action="store_true",
                   help="print which stages would run and why (a changed input, parameter or version), run none")
    p.add_argument("--only", action="append", default=None, metavar="STAGE",
                   help="run only this stage (and what it needs); repeatable")
    p.set_defaults(func=_cmd_build)

    for stage in pipeline.stages().values():
        add_stage_command(sub, stage)

    p = sub.add_parser("check", help="validate USD files (UsdValidation + usdface's conventions)")
    p.add_argument("files", nargs="+", metavar="FILE")
    p.add_argument("-v", "--verbose", action="store_true", help="also print informational findings")
    p.set_defaults(func=_cmd_check)

    p = sub.add_parser("env", help="print the shell line that lets usdview and plain pxr scripts see usdface's "
                                   "schema (eval \"$(usdface env)\")")
    p.add_argument("--shell", choices=("sh", "fish"), default="sh", help="shell syntax (default sh: bash, zsh)")
    p.set_defaults(func=_cmd_env)

    p = sub.add_parser("subdivide", help="pre-tessellate every Loop mesh of a layer with usdface's operators")
    p.add_argument("input", metavar="IN.usda")
    p.add_argument("-o", "--output", required=True, metavar="OUT.usda")
    p.add_argument("--level", type=int, default=2, help="subdivision level (default 2)")
    p.add_argument("--limit", action="store_true", help="move points to the limit surface (and author limit normals)")
    p.add_argument("--max-triangles", type=int, default=20_000_000, metavar="N",
                   help="refuse a refinement with more triangles than this, all meshes together (default 20000000)")
    p.set_defaults(func=_cmd_subdivide)

    p = sub.add_parser("package", help="pack an asset and every file it uses into one .usdz (validated)")
    p.add_argument("input", metavar="ROOT.usda", help="the asset's root layer (e.g. face.usda)")
    p.add_argument("-o", "--output", required=True, metavar="OUT.usdz")
    p.add_argument("--arkit", action="store_true",
                   help="ARKit/RealityKit profile: one flattened .usdc, preview material and PNG/JPEG textures only")
    p.set_defaults(func=_cmd_package)

    p = sub.add_parser("demo", help="build the sample recipe (pipelines/sample.toml) on the shipped sample")
    p.add_argument("-o", "--output", default="demo", metavar="DIR", help="output folder (default ./demo)")
    p.add_argument("--level", type=int, default=3, help="render mesh subdivision level (default 3)")
    p.add_argument("--seed", type=int, default=0, help="sample subject's identity seed (default 0)")
    p.add_argument("--spp", type=int, default=64, help="samples per pixel of the rendered picture (default 64)")
    p.set_defaults(func=_cmd_demo)
    return parser


def _caused_by_interrupt(exc: BaseException) -> bool:
    """Whether a KeyboardInterrupt is among ``exc``'s causes and contexts."""
    seen = set()
    while exc is not None and id(exc) not in seen:
        if isinstance(exc, KeyboardInterrupt):
            return True
        seen.add(id(exc))
        exc = exc.__cause__ or exc.__context__
    return False


def main(argv=None) -> int:
    """Entry point of the ``usdface`` console script."""
    import signal

    from usdface import errors
    from usdface.errors import UsdFaceError

    interrupted = errors.PENDING_INTERRUPTS
    interrupted.clear()  # a forked or repeated main starts with none

    def interrupt(signum, frame):
        interrupted.append(signum)
        raise KeyboardInterrupt

    def show_warning(message, category, filename, lineno, file=None, line=None):
        print(f"usdface: warning: {message}", file=sys.stderr)

    with contextlib.suppress(ValueError):  # a signal handler can be set in the main thread only
        signal.signal(signal.SIGINT, interrupt)
        signal.signal(signal.SIGTERM, interrupt)
    try:
        parser = build_parser()
        args = parser.parse_args(argv)
        if args.command != "env":
            # loaded here, under the handler: USD's module loader catches an interrupt raised while it loads
            # a module and goes on, so one in the first second would be lost without the check below
            from usdface import usd

            usd.load()
        if interrupted:
            raise KeyboardInterrupt
        if args.command not in ("build", "demo") and isinstance(getattr(args, "output", None), str) \
                and not args.output.strip():
            # `-o ""` (an unset variable) would name the current folder (build and demo check their folder's name)
            raise UsdFaceError(f"{args.command}: -o: the value is empty (name the output)")
        warnings.showwarning = show_warning
        return int(args.func(args) or 0)
    except UsdFaceError as exc:
        print(f"usdface: error: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("usdface: interrupted; the outputs are as they were", file=sys.stderr)
        return 130
    except BrokenPipeError:  # stdout closed by its reader (`usdface ... | head -1`): the work is done, say nothing
        with contextlib.suppress(OSError):
            os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())  # no second error at the exit's flush
        return 141
    except Exception as exc:
        # an interrupt raised inside a library's callback comes back as that library's error (Dr.Jit's
        # "error while performing a custom differentiable operation", its cause our KeyboardInterrupt)
        if interrupted or _caused_by_interrupt(exc):
            print("usdface: interrupted; the outputs are as they were", file=sys.stderr)
            return 130
        raise
    finally:
        interrupted.clear()  # an in-process caller's next run starts with none


if __name__ == "__main__":
    sys.exit(main())
