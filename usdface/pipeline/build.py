"""``usdface build``: a recipe's steps run in dependency order into one build folder, each through
:func:`usdface.pipeline.runner.run_stage` with skipping, after the whole recipe was checked."""

from __future__ import annotations

import os
import pathlib
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass

from usdface import contract, files
from usdface.contract import StageResult
from usdface.errors import UsdFaceError, raise_if_interrupted
from usdface.files import check_input_file
from usdface.pipeline.recipe import Recipe, Step, closure, load_recipe, references, resolve_ref, resolve_refs
from usdface.pipeline.registry import RESOURCE_PREFIX, resource_path
from usdface.pipeline.runner import (input_record, key_changes, product_changes, resolve_inputs, run_key, run_stage,
                                     same_key)
from usdface.pipeline.workspace import STATE_DIR, Workspace, remove_empty_folders
from usdface.usd import depends


@dataclass
class BuildResult:
    """What :func:`build` did: per step id, the stage result (``extra["skipped"]`` when unchanged)."""

    folder: pathlib.Path
    results: dict[str, StageResult]

    @property
    def ran(self) -> list[str]:
        return [k for k, r in self.results.items() if not r.extra.get("skipped")]

    @property
    def skipped(self) -> list[str]:
        return [k for k, r in self.results.items() if r.extra.get("skipped")]


def build(recipe: os.PathLike | Recipe, out_dir: os.PathLike, overrides: Sequence[str] | Mapping | None = None,
          *, force: bool = False, only: Sequence[str] | None = None,
          log: Callable[[str], None] = print, what: str = "the build folder") -> BuildResult:
    """Run a recipe into ``out_dir``: every stage in dependency order, skipping those that are current.

    Parameters
    ----------
    recipe : path of a ``.toml`` recipe, or a :class:`Recipe`
    out_dir : the build folder (created if missing); every output path of the recipe is inside it
    overrides : ``--set`` values (see :func:`load_recipe`)
    force : rerun every stage even when it is current
    only : run only these step ids (and what they need)
    log : callable taking one line

    Returns
    -------
    BuildResult
    """
    # every check before the folder is made: a build refused here leaves nothing
    out, recipe, steps, outputs = _checked(recipe, out_dir, overrides, only, what)
    made = [d for d in [out, *out.parents] if str(d) not in ("", ".") and not d.exists()]
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise UsdFaceError(f"cannot create {what} ({exc.strerror})", out) from None
    try:
        return _build_steps(recipe, steps, out, outputs, force, log)
    except BaseException:
        remove_empty_folders(made)  # a build that failed (or was stopped) before it committed anything
        raise


def _checked(recipe, out_dir, overrides, only, what: str = "the build folder"):
    """The build folder, the recipe, the steps ``only`` selects (all by default) and every step's output,
    after every check a build makes before its first stage (:func:`_preflight`); ``what`` names the folder
    in errors."""
    out = files.check_build_folder(out_dir, what)
    if not isinstance(recipe, Recipe):
        recipe = load_recipe(recipe, overrides)
    steps = recipe.steps
    if only:
        wanted = closure(steps, only, recipe.path)
        steps = [s for s in steps if s.id in wanted]
    outputs = {s.id: out / s.output for s in recipe.steps}
    root = os.path.realpath(out)
    for s in recipe.steps:
        # through the links already in the build folder: an output stays inside it and outside its state
        rel = os.path.relpath(os.path.realpath(outputs[s.id]), root)
        if rel == ".." or rel.startswith("../") or pathlib.PurePath(rel).parts[:1] == (STATE_DIR,):
            raise UsdFaceError(f"{recipe.path.name}: stages.{s.id}: output {contract.shown(s.output)!r} leads "
                               f"through a symbolic link outside the build folder or into its {STATE_DIR}/")
    _preflight(recipe, steps, outputs)
    return out, recipe, steps, outputs


def _build_steps(recipe: Recipe, steps: list[Step], out: pathlib.Path, outputs: Mapping[str, pathlib.Path],
                 force: bool, log: Callable[[str], None]) -> BuildResult:
    """Run ``steps`` of ``recipe`` into the build folder ``out`` under its lock (see :func:`build`)."""
    results: dict[str, StageResult] = {}
    workspace = Workspace(out)
    with workspace.locked():
        for i, step in enumerate(steps, 1):
            raise_if_interrupted()  # one USD's module loader swallowed (errors.PENDING_INTERRUPTS)
            inputs = _step_inputs(step, outputs, recipe)
            where = f"{recipe.path.name}: stages.{step.id}: "
            t0 = time.perf_counter()
            result = run_stage(step.stage, inputs, outputs[step.id], step.params, log=log, workspace=workspace,
                               skip_current=not force, where=where, create_folder=True)
            results[step.id] = result
            label = f"[{i}/{len(steps)}] {step.id}"
            if result.extra.get("skipped"):
                log(f"{label}: unchanged, skipped ({outputs[step.id].relative_to(out)})")
            else:
                log(f"{label}: {_summary(result)} in {time.perf_counter() - t0:.1f} s "
                    f"-> {', '.join(str(p.relative_to(out)) for p in result.products.values())}")
    return BuildResult(out, results)


def _preflight(recipe: Recipe, steps: list[Step], outputs: Mapping[str, pathlib.Path]) -> None:
    """Every check of a build that needs no stage to have run, before the first one runs: each output's suffix,
    each ``@stage`` reference names a product of a kind its stage reads, each file input exists with a suffix
    its stage reads and passes :func:`_check_content`, no two stages write one file, every layer an input
    composes exists or is built here, and no product of any step would be written over a file the recipe reads
    (an input, a layer or texture it pulls in, the recipe itself)."""
    for step in recipe.steps:  # the outputs' own suffixes first: a reference to a wrong one is their error
        suffixes = step.stage.suffixes
        if suffixes and outputs[step.id].suffix.lower() not in suffixes:
            raise UsdFaceError(f"{recipe.path.name}: stages.{step.id}: output {step.output!r} must end in one of "
                               f"{', '.join(suffixes)}")
    reads: list[pathlib.Path] = [recipe.path]
    for step in steps:
        where = f"{recipe.path.name}: stages.{step.id}: "
        for role, spec in step.stage.inputs.items():
            if role not in step.inputs and spec.default is None and not spec.optional:
                raise UsdFaceError(f"{where}stage {step.stage.name} needs its input {role!r} ({spec.help}): give "
                                   f"it in the recipe or with --set {step.id}.{role}=FILE")
        for role, value in step.inputs.items():
            spec = step.stage.inputs[role]
            for v in value if isinstance(value, list) else [value]:
                if v.startswith("@"):
                    for ref in resolve_refs(v, outputs, recipe.steps):  # a missing product is an error now
                        if spec.suffixes and pathlib.Path(ref).suffix.lower() not in spec.suffixes:
                            raise UsdFaceError(f"{where}input {role}: {v} is {pathlib.Path(ref).name}, and stage "
                                               f"{step.stage.name} reads {'/'.join(spec.suffixes)} files there")
                    continue
                p = resource_path(v[len(RESOURCE_PREFIX):]) if v.startswith(RESOURCE_PREFIX) else pathlib.Path(v)
                try:
                    check_input_file(p, suffixes=spec.suffixes)
                    _check_content(p)
                except UsdFaceError as exc:
                    raise UsdFaceError(f"{where}input {role}: {exc}") from None
                reads.append(p)
    products = {s.id: s.stage.product_paths(outputs[s.id], contract.make_params(s.stage.params, s.params))
                for s in recipe.steps}
    owner: dict[str, str] = {}
    for sid, paths in products.items():  # no two stages write one file (a companion on another's output)
        for p in paths.values():
            other = owner.setdefault(os.path.realpath(p), sid)
            if other != sid:
                name = contract.shown(os.path.relpath(p, outputs[sid].parent))
                raise UsdFaceError(f"{recipe.path.name}: stages {other} and {sid} would both write {name}: give one "
                                   "another output")
    reads, named = depends.reads_and_names(reads)
    missing = [p for p in named if p.suffix.lower() in files.USD_READ_SUFFIXES and str(p) not in owner]
    if missing:  # a layer an input composes that neither exists nor is built here
        raise UsdFaceError(f"{recipe.path.name}: an input layer composes {contract.shown(missing[0].name)}, which "
                           f"does not exist (in {contract.shown(str(missing[0].parent))}) and no stage of the recipe "
                           "writes")
    for step in recipe.steps:
        files.check_not_an_input(products[step.id].values(), reads)


def _check_content(path: pathlib.Path) -> None:
    """The cheap checks of an input's content a stage would otherwise make only when it runs: not empty, a JSON
    file that parses, a PLY file with its magic line (the readers make the full checks)."""
    import json

    if path.stat().st_size == 0:
        raise UsdFaceError("the file is empty", path)
    suffix = path.suffix.lower()
    if suffix == ".json":
        try:
            json.loads(files.read_bytes(path, 64 << 20))
        except (ValueError, RecursionError) as exc:
            raise UsdFaceError(f"not valid JSON ({str(exc)[:80]})", path) from None
    elif suffix == ".ply":
        with open(path, "rb") as f:
            if f.read(4).rstrip(b"\r\n") != b"ply":
                raise UsdFaceError("not a PLY file (it does not begin with 'ply')", path)


def _summary(result: StageResult) -> str:
    m = result.metrics
    bits = [f"{k} {v:.4g}" if isinstance(v, float) else f"{k} {v}" for k, v in m.items()
            if isinstance(v, (int, float)) and not isinstance(v, bool)][:3]
    return "ran" + (f" ({', '.join(bits)})" if bits else "")


def _step_inputs(step: Step, outputs: Mapping[str, pathlib.Path], recipe: Recipe) -> dict:
    """The inputs of ``step`` by role, its ``@`` references resolved to the files they name."""
    return {role: ([r for v in value for r in resolve_refs(v, outputs, recipe.steps)]
                   if isinstance(value, list) else resolve_ref(value, outputs, recipe.steps))
            for role, value in step.inputs.items()}


@dataclass
class PlannedStep:
    """One step of a :func:`plan`: whether it would run, and why."""

    id: str
    output: pathlib.Path
    reasons: list[str]

    @property
    def runs(self) -> bool:
        return bool(self.reasons)


def plan(recipe: os.PathLike | Recipe, out_dir: os.PathLike, overrides: Sequence[str] | Mapping | None = None,
         *, force: bool = False, only: Sequence[str] | None = None) -> list[PlannedStep]:
    """What :func:`build` would do with the same arguments, and why, without running or writing anything
    (``usdface build --dry-run``): the recipe is checked as a build checks it, then each step, in order, runs
    when ``force``, when it was never built, when a step it reads from runs, when its key differs from the
    one recorded (the parts that differ, in words: :func:`usdface.pipeline.runner.key_changes`), or when a
    product it wrote is missing or was changed on disk.

    Returns
    -------
    list of PlannedStep, in the order the build would take them
    """
    out, recipe, steps, outputs = _checked(recipe, out_dir, overrides, only)
    workspace = Workspace(out)
    running: set[str] = set()
    planned = []
    for step in steps:
        reasons = _reasons(step, recipe, outputs, workspace, running, force)
        if reasons:
            running.add(step.id)
        planned.append(PlannedStep(step.id, outputs[step.id], reasons))
    return planned


def _reasons(step: Step, recipe: Recipe, outputs, workspace: Workspace, running: set, force: bool) -> list[str]:
    """Why ``step`` would run (empty: it is current); see :func:`plan`."""
    if force:
        return ["--force"]
    output = outputs[step.id]
    state = workspace.read_state(output) if workspace.state_dir.is_dir() else None
    if state is None:
        return ["not built yet"]
    upstream = sorted({sid for sid, _ in references(step) if sid in running})
    if upstream:
        return [f"it reads from {', '.join(upstream)}, which {'runs' if len(upstream) == 1 else 'run'}"]
    where = f"{recipe.path.name}: stages.{step.id}: "
    try:
        params = contract.make_params(step.stage.params, step.params, where)
        inputs = resolve_inputs(step.stage, _step_inputs(step, outputs, recipe), where)
    except UsdFaceError as exc:  # a product it reads is missing: the build would find it so
        return [f"its inputs cannot be read now ({exc})"]
    products = step.stage.product_paths(output, params)
    hashes, record = input_record(inputs, output.parent)
    key_doc, key = run_key(step.stage, params, hashes, record, products)
    if not same_key(step.stage, key, state):
        return key_changes(key_doc, state.get("key_doc"))
    changed = product_changes(state, products, workspace)
    return [changed] if changed else []
