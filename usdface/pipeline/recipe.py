"""Recipes (``pipelines/*.toml``): reading them (``include``, ``--set`` overrides), their references
(``@ID``, ``@ID.PRODUCT``, ``@ID.PATTERN`` for every matching product of a many-file input,
``resource:NAME`` for shipped data) and the order of their steps (a cycle is an error)."""

from __future__ import annotations

import fnmatch
import os
import pathlib
import re
import tomllib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

from usdface import contract, files
from usdface.contract import Stage
from usdface.errors import UsdFaceError
from usdface.files import check_input_file
from usdface.pipeline.registry import RESOURCE_PREFIX, get_stage
from usdface.pipeline.workspace import STATE_DIR

#: A recipe step's name (``[stages.NAME]``, ``--set NAME.key``, ``@NAME``): a word.
STEP_NAME = re.compile(r"[A-Za-z_][A-Za-z0-9_-]{0,63}")

#: A recipe's output, and each name in it, at most this long (bytes): the file systems' 255 a name less the room
#: for the temporaries written beside it (usdface.files.check_output_file), and Linux's 4,096 a path less the room
#: for the build folder's own path.
MAX_NAME_BYTES = 200
MAX_OUTPUT_BYTES = 1024


@dataclass
class Step:
    """One stage of a recipe."""

    id: str
    stage: Stage
    output: str
    inputs: dict = field(default_factory=dict)
    params: dict = field(default_factory=dict)


@dataclass
class Recipe:
    """A parsed recipe: its steps in dependency order."""

    path: pathlib.Path
    description: str
    steps: list[Step]


_STEP_KEYS = {"stage", "output", "inputs", "params", "drop"}  # drop is applied (and removed) while reading
#: Step ids renamed in the shipped recipes: old -> new. The old id still names the step (a table overriding the
#: inherited step, ``--set``, ``--only``, an ``@`` reference) where the recipe has no step of that id, with a
#: warning, until the next release.
RENAMED_STEPS = {"root": "compose"}


def _renamed(sid: str, steps, what: str, path) -> str:
    """``sid``, or the new id of a renamed step the recipe has under its new id only (with a warning)."""
    new = RENAMED_STEPS.get(sid)
    if new is None or sid in steps or new not in steps:
        return sid
    from usdface.errors import deprecated

    deprecated(f"{path.name}: {what}: the step {sid!r} is now {new!r} (the old id works until the next release)")
    return new


def load_recipe(path: os.PathLike, overrides: Sequence[str] | Mapping | None = None) -> Recipe:
    """Read a recipe (TOML, with ``include``) and apply ``--set`` overrides; check it and order its steps.

    Parameters
    ----------
    path : the recipe file
    overrides : ``["fit.level=2", "fit.scan=/data/scan.ply", ...]`` or ``{"fit.level": 2, ...}``;
        a name that is one of the stage's inputs sets that input (a path relative to the current
        folder), ``output`` the step's output (inside the build folder), otherwise a parameter.
    """
    path = find_recipe(path)
    doc = _read_toml(path, set())
    steps_doc = doc.get("stages", {})
    if not isinstance(steps_doc, dict) or not steps_doc:
        raise UsdFaceError("the recipe names no [stages.*]", path)
    for key, value in _overrides(overrides):
        sid, _, name = key.partition(".")
        sid = _renamed(sid, steps_doc, f"--set {contract.shown(key)}", path)
        if not sid or not name or sid not in steps_doc:
            raise UsdFaceError(f"--set {contract.shown(key)}: use STAGE.NAME=VALUE with a stage of the recipe "
                               f"({', '.join(steps_doc)})", path)
        step = steps_doc[sid]
        try:
            stage = get_stage(step.get("stage", sid))
        except UsdFaceError as exc:
            raise UsdFaceError(f"stages.{sid}: {exc}", path) from None
        name = _current(stage, name, f"--set {sid}: ")
        if name == "output":  # where the step writes, inside the build folder (checked with the recipe's own)
            step["output"] = value
        elif name in stage.inputs:
            step.setdefault("inputs", {})[name] = _override_input(value, stage.inputs[name])
        else:
            step.setdefault("params", {})[name] = value
    steps = []
    for sid, step in steps_doc.items():
        where = f"{path.name}: stages.{sid}: "
        if not isinstance(step, dict):
            raise UsdFaceError(f"{where}must be a table")
        bad = sorted(set(step) - _STEP_KEYS)
        if bad:
            raise UsdFaceError(f"{where}unknown key {bad[0]!r} (use {', '.join(sorted(_STEP_KEYS))})")
        try:
            stage = get_stage(step.get("stage", sid))
        except UsdFaceError as exc:
            raise UsdFaceError(f"{where}{exc}") from None
        output = step.get("output", stage.output)
        if isinstance(output, str) and not output.strip():
            raise UsdFaceError(f"{where}output is empty: give a file name inside the build folder")
        if isinstance(output, str) and any(c in output for c in "\n\r\x00"):
            raise UsdFaceError(f"{where}output must be one line, got {contract.shown(output)!r}")
        if (not isinstance(output, str) or os.path.isabs(output)
                or ".." in pathlib.PurePosixPath(output).parts):
            raise UsdFaceError(f"{where}output must be a path inside the build folder, got {contract.shown(output)!r}")
        if pathlib.PurePosixPath(output).parts[:1] == (STATE_DIR,):
            raise UsdFaceError(f"{where}output {contract.shown(output)!r} is inside {STATE_DIR}/, the build's own "
                               "state: choose another folder")
        # the file system's limits, with room for the temporaries and the build folder's own path
        parts = pathlib.PurePosixPath(output).parts
        longest = max(len(os.fsencode(p)) for p in parts)
        if longest > MAX_NAME_BYTES or len(os.fsencode(output)) > MAX_OUTPUT_BYTES:
            raise UsdFaceError(f"{where}output is too long ({len(os.fsencode(output))} bytes, a name of {longest}; at "
                               f"most {MAX_OUTPUT_BYTES}, each name at most {MAX_NAME_BYTES})")
        params = step.get("params", {})
        if not isinstance(params, dict):
            raise UsdFaceError(f"{where}params must be a table")
        contract.make_params(stage.params, params, where)  # check now, before anything runs
        inputs = {}
        for role, value in (step.get("inputs") or {}).items():
            role = contract.current_role(stage.inputs, role, where)
            if role not in stage.inputs:
                raise UsdFaceError(f"{where}stage {stage.name} has no input {role!r} "
                                   f"(inputs: {', '.join(stage.inputs) or 'none'})")
            inputs[role] = _renamed_refs(_recipe_input(value, stage.inputs[role], where), steps_doc, f"stages.{sid}: ",
                                         path)
        if stage.legacy_inputs is not None:
            inputs = stage.legacy_inputs(inputs, lambda v: _suffix_of(v, steps_doc))
        steps.append(Step(sid, stage, output, inputs, params))
    outputs = [pathlib.PurePosixPath(s.output) for s in steps]
    twice = sorted({str(o) for o in outputs if outputs.count(o) > 1})
    if twice:
        raise UsdFaceError(f"two stages write {twice[0]}: give each its own output", path)
    return Recipe(path, str(doc.get("recipe", {}).get("description", "")), _order(steps, path))


def find_recipe(name: os.PathLike) -> pathlib.Path:
    """A recipe file, or the name of a shipped one (``sample``, ``scan``: ``usdface/resources/pipelines/``)."""
    path = pathlib.Path(name)
    if not path.suffix and not path.exists() and path.name == str(name):
        shipped = files.resource_path("pipelines", f"{path.name}.toml")
        if shipped.is_file():
            return shipped
        known = sorted(p.stem for p in files.resource_path("pipelines").glob("*.toml"))
        raise UsdFaceError(f"no such recipe (give a .toml file, or one of the shipped: {', '.join(known)})", path)
    check_input_file(path, suffixes=(".toml",))
    return path


def _read_toml(path: pathlib.Path, seen: set) -> dict:
    if path.resolve() in seen:
        raise UsdFaceError("the recipe includes itself", path)
    seen = seen | {path.resolve()}
    try:
        doc = tomllib.loads(path.read_text(encoding="utf-8"))
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise UsdFaceError(f"not a valid TOML recipe ({exc})", path) from None
    except RecursionError:
        raise UsdFaceError("not a recipe: its TOML is nested too deeply", path) from None
    bad = sorted(set(doc) - {"recipe", "stages"})
    if bad:
        raise UsdFaceError(f"unknown table [{bad[0]}] (use [recipe] and [stages.NAME])", path)
    if not isinstance(doc.get("recipe", {}), dict) or not isinstance(doc.get("stages", {}), dict):
        raise UsdFaceError("[recipe] and [stages] must be tables", path)
    unknown = sorted(set(doc.get("recipe", {})) - {"description", "include"})
    if unknown:
        raise UsdFaceError(f"[recipe]: unknown key {contract.shown(unknown[0])!r} (use description, include)", path)
    if not isinstance(doc.get("recipe", {}).get("description", ""), str):
        raise UsdFaceError("[recipe]: description must be a string", path)
    for sid, step in doc.get("stages", {}).items():
        if not STEP_NAME.fullmatch(sid):
            raise UsdFaceError(f"stages.{contract.shown(sid)!r}: a step's name is a word of letters, digits, - and _ "
                               "(at most 64, a letter or _ first)", path)
        if not isinstance(step, dict):
            raise UsdFaceError(f"stages.{sid} must be a table", path)
        if "stage" in step and not isinstance(step["stage"], str):
            raise UsdFaceError(f"stages.{sid}: stage must be the name of a stage", path)
        if "inputs" in step and not isinstance(step["inputs"], dict):
            raise UsdFaceError(f"stages.{sid}: inputs must be a table of ROLE = PATH", path)
    for step in doc.get("stages", {}).values():
        if isinstance(step, dict) and isinstance(step.get("inputs"), dict):
            # Paths are relative to the recipe that names them (an including recipe has its own folder).
            step["inputs"] = {role: _absolute(v, path.parent) for role, v in step["inputs"].items()}
    includes = doc.get("recipe", {}).get("include", [])
    includes = [includes] if isinstance(includes, str) else includes
    if not isinstance(includes, list) or not all(isinstance(i, str) and i for i in includes):
        raise UsdFaceError("include must be a recipe file, a shipped recipe's name, or a list of them", path)
    merged: dict = {}
    for inc in includes:
        # a bare name is a shipped recipe (whatever the current folder holds); anything else a file beside this one
        inc_path = (files.resource_path("pipelines", f"{inc}.toml") if "/" not in inc and not inc.endswith(".toml")
                    else path.parent / inc)
        check_input_file(inc_path, suffixes=(".toml",))
        _merge(merged, _read_toml(inc_path, seen))
    inherited = merged.get("stages", {})
    for old in [sid for sid in doc.get("stages", {}) if sid in RENAMED_STEPS]:
        new = _renamed(old, inherited, f"[stages.{old}]", path)  # a table overriding the renamed inherited step
        if new != old:
            if new in doc["stages"]:
                raise UsdFaceError(f"[stages.{old}] and [stages.{new}] are one step ({old!r} is its old id): "
                                   f"keep [stages.{new}]", path)
            doc["stages"][new] = doc["stages"].pop(old)
    _normalise_names(merged, doc, path)
    _drop(merged, doc, path)
    _merge(merged, doc)
    return merged


def _current(stage: Stage, name: str, where: str) -> str:
    """A ``--set`` name as the stage calls it now: an input's or a parameter's old name mapped (with a warning)."""
    role = contract.current_role(stage.inputs, name, where)
    return role if role in stage.inputs else contract.current_name(stage.params, name, where)


def _suffix_of(value: str, steps: Mapping) -> str:
    """The suffix of an input's file: a path's, or that of the main output an ``@ID`` reference names ("" for a
    product reference or a shipped resource, which a recipe cannot tell)."""
    if value.startswith(RESOURCE_PREFIX):
        return ""
    if value.startswith("@"):
        sid, dot, _ = value[1:].partition(".")
        step = steps.get(sid)
        if dot or not isinstance(step, dict):
            return ""
        try:
            output = step.get("output", get_stage(step.get("stage", sid)).output)
        except UsdFaceError:
            return ""
        return pathlib.PurePosixPath(str(output)).suffix
    return pathlib.PurePosixPath(value).suffix


def _normalise_names(merged: dict, doc: dict, path: pathlib.Path) -> None:
    """Each step table of ``doc`` with its parameters, inputs and drops named as its stage names them now (an
    old name mapped, with a warning), so that the deep merge meets one key per field: a new name set over an
    inherited old one replaces it. The same field given twice in one table is an error."""
    for sid, step in doc.get("stages", {}).items():
        inherited = merged.get("stages", {}).get(sid, {})
        try:
            stage = get_stage(step.get("stage") or inherited.get("stage") or sid)
        except UsdFaceError:
            continue  # an unknown stage: named later, with the recipe's own error
        where = f"{path.name}: stages.{sid}: "
        for table, rename in (("params", lambda k, warn=True: contract.current_name(stage.params, k, where, warn)),
                              ("inputs", lambda k, warn=True: contract.current_role(stage.inputs, k, where, warn))):
            if isinstance(step.get(table), dict):
                step[table] = contract.renamed_keys(
                    step[table], rename, lambda new, old: f"{where}{table[:-1]} {new!r} is given twice (under its "
                                                          f"old and its new name)", path)
        if isinstance(step.get("drop"), list):
            drops = []
            for d in step["drop"]:
                table, dot, name = d.partition(".") if isinstance(d, str) else ("", "", "")
                if table == "inputs":
                    d = f"inputs.{contract.current_role(stage.inputs, name, where)}"
                elif table == "params":
                    d = f"params.{contract.current_name(stage.params, name, where)}"
                drops.append(d)
            step["drop"] = drops


def _renamed_refs(value, steps, where: str, path):
    """An input's ``@ID`` references with a renamed step's old id replaced by its new one (with a warning)."""
    def one(v: str) -> str:
        if not v.startswith("@"):
            return v
        sid, dot, product = v[1:].partition(".")
        return f"@{_renamed(sid, steps, where + '@' + sid, path)}{dot}{product}"

    return [one(v) for v in value] if isinstance(value, list) else one(value)


def _drop(merged: dict, doc: dict, path: pathlib.Path) -> None:
    """Apply each step's ``drop = ["inputs.NAME", "params.NAME", ...]`` of ``doc`` to what its includes gave that
    step (``merged``), and remove the key: an including recipe drops an inherited input or parameter (a deep
    merge alone can only add or replace them)."""
    for sid, step in doc.get("stages", {}).items():
        if "drop" not in step:
            continue
        drops = step.pop("drop")
        if not isinstance(drops, list) or not all(isinstance(d, str) for d in drops):
            raise UsdFaceError(f"stages.{sid}: drop must be a list of \"inputs.NAME\" or \"params.NAME\"", path)
        inherited = merged.get("stages", {}).get(sid, {})
        for d in drops:
            table, _, name = d.partition(".")
            if table not in ("inputs", "params") or not name:
                raise UsdFaceError(f"stages.{sid}: drop {contract.shown(d)!r}: use \"inputs.NAME\" or "
                                   f"\"params.NAME\"", path)
            if not isinstance(inherited.get(table, {}), dict):
                raise UsdFaceError(f"stages.{sid}: drop {d!r}: the included {table} is not a table", path)
            if name not in (inherited.get(table) or {}):
                raise UsdFaceError(f"stages.{sid}: drop {d!r}: no included recipe gives the step {sid!r} that "
                                   f"{table[:-1]} (drop takes away what an include set)", path)
            del inherited[table][name]


def _absolute(value, base: pathlib.Path):
    if isinstance(value, list):
        return [_absolute(v, base) for v in value]
    if isinstance(value, str) and value and not value.startswith(("@", RESOURCE_PREFIX)):
        return str(base / value)
    return value


def _merge(into: dict, new: Mapping) -> None:
    for k, v in new.items():
        if isinstance(v, Mapping) and isinstance(into.get(k), dict):
            _merge(into[k], v)
        else:
            into[k] = dict(v) if isinstance(v, Mapping) else v


def _overrides(overrides) -> list[tuple[str, object]]:
    if overrides is None:
        return []
    if isinstance(overrides, Mapping):
        return list(overrides.items())
    out = []
    for item in overrides:
        key, sep, text = str(item).partition("=")
        if not sep:
            raise UsdFaceError(f"--set {contract.shown(item)!r}: use STAGE.NAME=VALUE")
        try:
            value = tomllib.loads(f"v = {text}")["v"]
        except (tomllib.TOMLDecodeError, RecursionError):
            value = text
        out.append((key.strip(), value))
    return out


def _override_input(value, spec: contract.Input):
    """An input given with ``--set``: paths are relative to the current folder."""
    values = value if isinstance(value, list) else [value]
    if not values:
        raise UsdFaceError(f"--set: an input takes {'files' if spec.several else 'a file'}, got an empty list")
    resolved = [v if str(v).startswith(("@", RESOURCE_PREFIX)) else str(pathlib.Path(str(v)).absolute())
                for v in values]
    return spec.shaped(resolved)


def _recipe_input(value, spec: contract.Input, where: str):
    values = value if isinstance(value, list) else [value]
    if not values or (not spec.several and len(values) != 1):
        raise UsdFaceError(f"{where}input takes one file, got {len(values)}")
    out = []
    for v in values:
        if not isinstance(v, str) or not v:
            raise UsdFaceError(f"{where}an input must be a path, @stage or @stage.product, got {contract.shown(v)!r}")
        out.append(v)
    return spec.shaped(out)


def references(step: Step) -> list[tuple[str, str]]:
    """The (step id, product) every ``@`` input of ``step`` names (``main`` for a bare ``@ID``)."""
    refs = []
    for value in step.inputs.values():
        for v in value if isinstance(value, list) else [value]:
            if v.startswith("@"):
                sid, _, product = v[1:].partition(".")
                refs.append((sid, product or "main"))
    return refs


def _order(steps: list[Step], path) -> list[Step]:
    """Steps in dependency order (stable: recipe order where there is no dependency)."""
    by_id = {s.id: s for s in steps}
    for s in steps:
        for sid, _ in references(s):
            if sid not in by_id:
                raise UsdFaceError(f"stages.{s.id}: refers to @{sid}, which the recipe does not define", path)
    ordered, state = [], {}

    def visit(s: Step, chain):
        if state.get(s.id) == "done":
            return
        if state.get(s.id) == "active":
            raise UsdFaceError(f"the stages depend on each other in a circle: {' -> '.join(chain + [s.id])}", path)
        state[s.id] = "active"
        for sid, _ in references(s):
            visit(by_id[sid], chain + [s.id])
        state[s.id] = "done"
        ordered.append(s)

    for s in steps:
        visit(s, [])
    return ordered


def closure(steps: list[Step], only, path) -> set[str]:
    by_id = {s.id: s for s in steps}
    wanted, todo = set(), [_renamed(sid, by_id, f"--only {contract.shown(sid)}", path) for sid in only]
    while todo:
        sid = todo.pop()
        if sid not in by_id:
            raise UsdFaceError(f"--only {contract.shown(sid)}: the recipe has no such stage ({', '.join(by_id)})", path)
        if sid not in wanted:
            wanted.add(sid)
            todo += [r for r, _ in references(by_id[sid])]
    return wanted


def resolve_refs(value: str, outputs: Mapping[str, pathlib.Path], steps: list[Step]) -> list[str]:
    """One entry of a many-file input: ``@stage.PATTERN`` (``*``, ``?``, ``[...]``) is every product of that
    stage whose name matches, in name order (``@capture.board_*``); anything else is one file."""
    sid, _, product = value[1:].partition(".")
    if not value.startswith("@") or not any(c in product for c in "*?["):
        return [resolve_ref(value, outputs, steps)]
    step = next(s for s in steps if s.id == sid)
    products = step.stage.product_paths(outputs[sid], contract.make_params(step.stage.params, step.params))
    names = sorted(k for k in products if k != "main" and fnmatch.fnmatchcase(k, product))
    if not names:
        raise UsdFaceError(f"@{sid}.{product}: no product of stage {step.stage.name} matches "
                           f"(products: {', '.join(k for k in products if k != 'main')})")
    return [str(products[k]) for k in names]


def resolve_ref(value: str, outputs: Mapping[str, pathlib.Path], steps: list[Step]) -> str:
    if not value.startswith("@"):
        return value
    sid, _, product = value[1:].partition(".")
    step = next(s for s in steps if s.id == sid)
    products = step.stage.product_paths(outputs[sid], contract.make_params(step.stage.params, step.params))
    if (product or "main") not in products:
        raise UsdFaceError(f"@{sid}.{product}: stage {step.stage.name} writes no product {product!r} "
                           f"(products: {', '.join(k for k in products if k != 'main')})")
    return str(products[product or "main"])
