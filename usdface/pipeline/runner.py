"""Running one stage through the contract (:func:`run_stage`): every check before work, the lock,
the stage's run into temporary files, provenance, validation, the journalled commit, skipping.

The runner, not the stage,

1. checks the parameters (types, finiteness, ranges) and the input files (they exist, are
   regular files with an accepted suffix, and no product would be written over one of them or
   over anything they pull in) and the outputs (an accepted suffix, a writable folder);
2. takes the workspace's lock (:mod:`usdface.pipeline.workspace`), rolling forward a commit an
   earlier run was killed in the middle of;
3. skips the stage when its key (stage, version, parameters, the sha256 of every input) equals
   the one recorded when its products were written, and those products are unchanged;
4. runs the stage, whose files all go to temporary names (:meth:`usdface.contract.Output.temp`);
5. records provenance in the layer (parameters, inputs as paths relative to the layer plus
   sha256, metrics; timings stay out of it, so the same inputs give byte-identical layers),
   validates the layer with UsdValidation, and commits every product together.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import pathlib
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field

from usdface import contract, files
from usdface.contract import Stage, StageResult
from usdface.errors import UsdFaceError, raise_if_interrupted
from usdface.files import check_input_file, check_output_file
from usdface.files import file_sha256 as sha256
from usdface.pipeline.registry import RESOURCE_PREFIX, get_stage, resource_path
from usdface.pipeline.workspace import Workspace, find_workspace, recorded_products, remove_empty_folders
from usdface.usd import depends


def _relative(path: pathlib.Path, folder: pathlib.Path) -> str:
    rel = os.path.relpath(path.resolve(), folder.resolve()).replace(os.sep, "/")
    return rel if rel.startswith("../") else f"./{rel}"


@dataclass
class Run:
    """How a stage was asked to run (what the runner checked), before it runs."""

    stage: Stage
    inputs: dict
    output: pathlib.Path
    params: object
    products: dict
    key: str
    input_hashes: dict
    input_record: dict
    created_folders: list = field(default_factory=list)
    #: Real paths of every file the inputs read (:func:`usdface.usd.depends.read_files`).
    reads: list = field(default_factory=list)
    #: What the key is the sha256 of (:func:`run_key`): recorded in the state, for the plan's reasons.
    key_doc: dict = field(default_factory=dict)


def resolve_inputs(stage: Stage, inputs: Mapping | None, where: str = "") -> dict:
    """Check the inputs against the stage's declaration; fill defaults; returns role -> path(s)."""
    inputs = contract.renamed_keys(
        dict(inputs or {}), lambda k, warn=True: contract.current_role(stage.inputs, k, where, warn),
        lambda new, old: f"{where}stage {stage.name}: input {new!r} given twice ({old!r} is its old name)")
    unknown = sorted(set(inputs) - set(stage.inputs))
    if unknown:
        raise UsdFaceError(f"{where}stage {stage.name} has no input {contract.shown(unknown[0])!r} "
                           f"(inputs: {', '.join(stage.inputs) or 'none'})")
    out = {}
    for role, spec in stage.inputs.items():
        value = inputs.get(role)
        if spec.several and isinstance(value, (str, os.PathLike)):
            value = [value]
        if value is None or (spec.several and len(value) == 0):
            if spec.default is not None:
                value = [spec.default] if spec.many else spec.default
            elif spec.optional:
                out[role] = [] if spec.many else None
                continue
            else:
                raise UsdFaceError(f"{where}stage {stage.name} needs its input {role!r} ({spec.help})")
        values = list(value) if spec.several and not isinstance(value, (str, os.PathLike)) else [value]
        paths = []
        for v in values:
            v = os.fspath(v)
            p = resource_path(v[len(RESOURCE_PREFIX):]) if v.startswith(RESOURCE_PREFIX) else pathlib.Path(v)
            check_input_file(p, suffixes=spec.suffixes)
            if spec.layers and any(os.path.realpath(p) == os.path.realpath(q) for q in paths):
                raise UsdFaceError(f"{where}stage {stage.name}: input {role!r} names the layer {p} twice (each layer "
                                   "composes once)")
            paths.append(p)
        out[role] = spec.shaped(paths)
    return out


def input_record(inputs: Mapping, folder: pathlib.Path) -> tuple[dict, dict]:
    """(hashes by role for the key, {role: {path, sha256}} for provenance, paths relative to ``folder``)."""
    hashes, record = {}, {}
    for role, value in inputs.items():
        if value is None:
            continue
        items = value if isinstance(value, list) else [value]
        shas = [sha256(p) for p in items]
        paths = [_input_name(p, folder) for p in items]
        hashes[role] = shas if isinstance(value, list) else shas[0]
        if isinstance(value, list):
            for i, (p, s) in enumerate(zip(paths, shas)):
                record[f"{role}{i}"] = {"path": p, "sha256": s}
        else:
            record[role] = {"path": paths[0], "sha256": shas[0]}
    return hashes, record


def _input_name(path: pathlib.Path, folder: pathlib.Path) -> str:
    """An input's name for provenance: ``resource:NAME`` for shipped data, else relative to the layer."""
    try:
        return RESOURCE_PREFIX + path.resolve().relative_to(files.resource_path().resolve()).as_posix()
    except ValueError:
        return _relative(path, folder)


def prepare(stage: Stage, inputs: Mapping | None, output: os.PathLike, params=None, *, where: str = "",
            create_folder: bool = False) -> Run:
    """Every check that comes before work: parameters, inputs, outputs; the stage's key."""
    if params is None:
        params = stage.params()
    elif isinstance(params, Mapping):
        params = contract.make_params(stage.params, params, where)
    else:
        params = contract.check_params(params, where)
    inputs = resolve_inputs(stage, inputs, where)
    output = pathlib.Path(output)
    check_output_file(output, stage.suffixes, f"the output must be a {'/'.join(stage.suffixes)} file",
                      create_folder=create_folder)
    products = stage.product_paths(output, params)
    seen: dict[str, str] = {}
    for name, path in products.items():  # -o o/clicks.json would write the truth and the clicks to one file
        other = seen.setdefault(os.path.realpath(path), name)
        if other != name:
            what = "the output" if other == "main" else f"its {other}"
            raise UsdFaceError(f"{what} and its {name} would be the same file {path.name}: choose another -o", output)
    created = []  # the companion products' folders made here: removed again if the run fails while empty
    try:
        for name, path in products.items():
            if name != "main":
                missing = [d for d in [path.parent, *path.parent.parents]
                           if str(d) not in ("", ".") and not d.exists()]
                check_output_file(path, create_folder=True)  # a later companion's failure removes the earlier's
                created += [d for d in missing if d not in created]
        in_files = [p for v in inputs.values() if v is not None for p in (v if isinstance(v, list) else [v])]
        # every file the inputs read (a layer's sublayers, references, payloads, clips, textures, shader
        # definition), checked before USD opens any of them: no product may be written over one
        reads, named = depends.reads_and_names(in_files)
        files.check_not_an_input(products.values(), reads, named)
        hashes, record = input_record(inputs, output.parent)
        for role, spec in stage.inputs.items():
            if spec.distinct and isinstance(hashes.get(role), list):
                first: dict[str, pathlib.Path] = {}
                for p, h in zip(inputs[role], hashes[role]):
                    if first.setdefault(h, p) is not p:
                        raise UsdFaceError(f"holds the same bytes as {first[h]}: each of the {role} must be a "
                                           f"different file (a copy counts as a second view of the same one)", p)
    except BaseException:
        remove_empty_folders(created)
        raise
    key_doc, key = run_key(stage, params, hashes, record, products)
    return Run(stage, inputs, output, params, products, key, hashes, record, created, reads, key_doc)


def _digest(key_doc: Mapping) -> str:
    """The sha256 of a key's document (:func:`run_key`)."""
    return hashlib.sha256(json.dumps(key_doc, sort_keys=True, default=str).encode()).hexdigest()


def run_key(stage: Stage, params, hashes: Mapping, record: Mapping, products: Mapping) -> tuple[dict, str]:
    """What a stage's products depend on, and its sha256: the stage, usdface's version, the parameters,
    the sha256 of every input and the inputs' paths (a layer records them, a root its sublayers: the same
    bytes at another path make another layer), and the products' names."""
    from usdface.version import __version__

    key_doc = {"stage": stage.name, "version": __version__, "params": contract.params_record(params),
               "inputs": dict(hashes), "input_paths": {k: v["path"] for k, v in record.items()},
               "products": {k: p.name for k, p in products.items()}}
    return key_doc, _digest(key_doc)


def same_key(stage: Stage, key: str, state: Mapping | None) -> bool:
    """Whether the key a state records is ``key``: the same sha256, or the same once the recorded document's
    renamed parameters and input roles (``renamed_from``) take their new names, so that a rename alone re-runs
    nothing (the products keep the old names in their provenance)."""
    if not state:
        return False
    if state.get("key") == key:
        return True
    doc = state.get("key_doc")
    if not isinstance(doc, dict) or not isinstance(doc.get("params"), dict):
        return False
    fields = {f.name: f for f in contract.param_fields(stage.params)}
    params = {}
    for name, value in doc["params"].items():
        params[contract.current_name(stage.params, name, warn=False) if name not in fields else name] = value
    mapped = {**doc, "params": params}
    def role(k: str) -> str:  # input_paths names a many-file input's files ROLE0, ROLE1, ...
        base = k.rstrip("0123456789") if k not in stage.inputs else k
        return contract.current_role(stage.inputs, base, warn=False) + k[len(base):]

    for part in ("inputs", "input_paths"):
        if isinstance(doc.get(part), dict):
            mapped[part] = {role(r): v for r, v in doc[part].items()}
    return _digest(mapped) == key


def key_changes(now: Mapping, then: Mapping | None) -> list[str]:
    """Why a key differs from the one recorded: the parts of ``now`` (:func:`run_key`'s document) that differ
    from ``then``, in words (``parameter level 3 -> 2``, ``input scan changed``, ``usdface 0.1 -> 0.2``)."""
    if not then:
        return ["the key it was built with is not recorded (built by an older usdface)"]
    out = []
    if now.get("stage") != then.get("stage"):
        out.append(f"another stage wrote it ({then.get('stage')})")
    if now.get("version") != then.get("version"):
        out.append(f"usdface {then.get('version')} -> {now.get('version')}")
    p_now, p_then = now.get("params") or {}, then.get("params") or {}
    for name in sorted(set(p_now) | set(p_then)):
        if p_now.get(name) != p_then.get(name):
            out.append(f"parameter {name} {shown(p_then.get(name, '(none)'))} -> {shown(p_now.get(name, '(none)'))}")
    i_now, i_then = now.get("inputs") or {}, then.get("inputs") or {}
    for role in sorted(set(i_now) | set(i_then)):
        if role not in i_then:
            out.append(f"input {role} given")
        elif role not in i_now:
            out.append(f"input {role} no longer given")
        elif i_now[role] != i_then[role]:
            out.append(f"input {role} changed")
    if now.get("input_paths") != then.get("input_paths") and not any(r.startswith("input ") for r in out):
        out.append("an input is read from another path")
    if now.get("products") != then.get("products"):
        out.append("it writes other products")
    return out or ["its key changed"]


def shown(value) -> str:
    """A recorded value as the plan shows it."""
    return contract.shown(tuple(value) if isinstance(value, list) else value)


def is_current(run: Run, workspace: Workspace) -> bool:
    """Whether ``run``'s products were written by the same key and are unchanged since."""
    state = workspace.read_state(run.output)
    return same_key(run.stage, run.key, state) and not product_changes(state, run.products, workspace)


def product_changes(state: dict, products: Mapping, workspace: Workspace) -> str:
    """Why the products ``state`` recorded (and ``products``, the run's declared ones) are not as that run
    wrote them (``its product main is missing``, ``... was changed on disk``), or "" when they are."""
    recorded = state.get("products") or {}
    # the products added at run time (value clips) are part of what the key wrote
    wanted = {**recorded_products(state, workspace.folder), **products}
    missing = [k for k, p in wanted.items() if not p.is_file()]
    if missing:
        more = f" (and {len(missing) - 1} more)" if len(missing) > 1 else ""
        return f"its product {missing[0]} is missing{more}"
    changed = next((k for k, p in wanted.items() if recorded.get(k) is None or recorded[k] != sha256(p)), None)
    return f"its product {changed} was changed on disk" if changed else ""


def run_stage(stage: Stage | str, inputs: Mapping | None, output: os.PathLike, params=None, *,
              log: Callable[[str], None] = print, workspace: os.PathLike | Workspace | None = None,
              skip_current: bool = False, where: str = "", create_folder: bool = False) -> StageResult:
    """Run one stage through the contract: check, run, record provenance, validate, commit.

    Parameters
    ----------
    stage : Stage or str
        The stage or its registered name.
    inputs : mapping of role to path (or list of paths)
    output : path of the primary output
    params : the stage's ``Params``, a mapping of name to value, or None for the defaults
    log : callable taking one line
    workspace : folder (or Workspace) holding the lock and build state; default :func:`find_workspace`
    skip_current : return without running when the products are current (``build`` does this)

    Returns
    -------
    StageResult
        With ``products`` (final paths); ``extra["skipped"]`` is True when it did not run.
    """
    if isinstance(stage, str):
        stage = get_stage(stage)
    folder = pathlib.Path(output).parent
    made = []  # the output's folders made here (a build's): removed again when the run fails
    try:
        if create_folder and str(folder) and not folder.is_dir() and not folder.exists():
            made = [d for d in [folder, *folder.parents] if str(d) not in ("", ".") and not d.exists()]
            folder.mkdir(parents=True)
    except OSError as exc:  # a name too long (is_dir raises it too), a file on the way, no permission
        raise UsdFaceError(f"cannot create the folder ({exc.strerror})", folder) from None
    try:
        return _run_stage_locked(stage, inputs, output, params, log, workspace, skip_current, where, create_folder)
    except BaseException:
        remove_empty_folders(made)
        raise


def _run_stage_locked(stage: Stage, inputs, output, params, log, workspace, skip_current: bool, where: str,
                      create_folder: bool) -> StageResult:
    """:func:`run_stage` once the output's folder exists: under the workspace's lock."""
    folder = pathlib.Path(output).parent
    if workspace is None:
        check_output_file(output)  # the output's folder exists (a stage command never creates it) and is usable
    if not isinstance(workspace, Workspace):
        workspace = Workspace(workspace if workspace is not None else find_workspace(folder))
    with workspace.locked():
        # checks and input hashes under the lock, after an interrupted commit was finished
        run = prepare(stage, inputs, output, params, where=where, create_folder=create_folder)
        others = other_outputs(workspace, run.output)  # read once: nothing else writes under the lock
        owner = others.products.get(os.path.realpath(run.output))
        if owner is not None and owner[1] != "main":  # -o naming another output's companion
            remove_empty_folders(run.created_folders)
            raise UsdFaceError(f"is the {owner[1]} of {owner[0]} (another output of this folder): choose another -o",
                               run.output)
        previous = workspace.read_state(run.output)
        workspace.clean_temps({p.parent for p in [*run.products.values(),
                                                   *recorded_products(previous, workspace.folder).values()]})
        if skip_current and is_current(run, workspace):
            state = workspace.read_state(run.output) or {}
            products = {**dict(run.products), **{k: v for k, v in recorded_products(state, workspace.folder).items()
                                                 if k not in run.products}}
            return StageResult(metrics=state.get("metrics", {}), products=products, extra={"skipped": True})
        out = contract.Output(run.output, run.products, log, reads=run.reads)
        t0 = time.perf_counter()
        try:
            result = stage.run(run.inputs, out, run.params)
            if not isinstance(result, StageResult):
                raise TypeError(f"stage {stage.name} returned {type(result).__name__}, not StageResult")
            result.products = dict(out.products)
            raise_if_interrupted()  # an interrupt USD's module loader swallowed mid-stage: commit nothing
            _finish(run, out, result, workspace, t0, others, previous)
        except BaseException:
            if not workspace.committing:  # once the journal exists, its temporary files are the next run's
                for tmp in out.temps.values():
                    with contextlib.suppress(OSError):
                        tmp.unlink()
                remove_empty_folders(run.created_folders)
            raise
    for note in result.notes:
        log(f"{stage.name}: {note}")
    return result


def _finish(run: Run, out: contract.Output, result: StageResult, workspace: Workspace, t0: float,
            others: Others, previous: dict | None) -> None:
    """Provenance, validation, the state record and the commit of every product; ``others`` is
    :func:`other_outputs` of the workspace, ``previous`` this output's state before the run."""
    folder = run.output.parent
    companions = {k: out.temps[k] for k in out.products if k != "main" and k in out.temps}
    missing = [k for k in out.products if not (k == "main" and result.layer is not None)
               and not (k in out.temps and out.temps[k].is_file())]
    if missing:
        raise RuntimeError(f"stage {run.stage.name} did not write its products {missing}")
    digests = {k: sha256(t) for k, t in companions.items()}  # each product hashed once (textures are large)
    _check_unowned(run, out, workspace, others, previous, digests)  # before the validation reads their places
    if result.layer is not None:
        from usdface.usd import stage as usdstage

        outputs = {k: {"path": _relative(out.products[k], folder), "sha256": digests[k]} for k in companions}
        usdstage.set_provenance(result.layer, run.stage.name, contract.params_record(run.params), None,
                                {**result.metrics, **({"outputs": outputs} if outputs else {})},
                                input_record=run.input_record, key=run.key)
        tmp = out.temp("main")
        usdstage.export_layer(result.layer, tmp, run.output)
        if run.stage.validate_layer:
            _validate(tmp, run.output, [(t, out.products[k]) for k, t in companions.items()])
    result.timings.setdefault("seconds", time.perf_counter() - t0)
    digests["main"] = sha256(out.temps["main"])
    _check_others(run, out, workspace, others.products, digests)
    products = {k: digests[k] for k in out.products}
    paths = {k: os.path.relpath(p, workspace.folder).replace(os.sep, "/") for k, p in out.products.items()}
    stale = _stale_products(run, out, workspace, others, previous)
    state = {"stage": run.stage.name, "key": run.key, "key_doc": run.key_doc, "products": products, "paths": paths,
             "added": list(out.added), "metrics": _jsonable(result.metrics),
             "timings": result.timings, "finished": time.strftime("%Y-%m-%dT%H:%M:%S%z")}
    state_path = workspace.state_path(run.output)
    state_path.parent.mkdir(parents=True, exist_ok=True)
    state_tmp = files.temp_name(state_path)
    state_tmp.write_text(json.dumps(state, indent=1, sort_keys=True, default=str))
    pairs = [(out.temps[k], out.products[k]) for k in out.products if k != "main"]
    pairs += [(out.temps["main"], out.products["main"]), (state_tmp, state_path)]
    workspace.commit(pairs, run.output.name, removes=stale)


@dataclass
class Others:
    """What the workspace's other outputs recorded (:func:`other_outputs`)."""

    #: real path of each product of an output that exists -> (the output's name, the product's key)
    products: dict
    #: real paths of the files those outputs read
    reads: set
    #: real paths of every product any state records, a removed output's included (files usdface wrote)
    written: set


def other_outputs(workspace: Workspace, output: pathlib.Path) -> Others:
    """What the workspace's other outputs recorded; ``output``'s own state is left out."""
    own = workspace.state_path(output)
    products, reads, written = {}, set(), set()
    for state_file in sorted((workspace.state_dir / "state").glob("*.json")):
        if state_file == own:
            continue
        try:
            other = json.loads(state_file.read_text())
        except (OSError, ValueError, RecursionError):
            continue
        if not isinstance(other, dict):
            continue
        mine = recorded_products(other, workspace.folder)
        written |= {os.path.realpath(p) for p in mine.values()}
        if "main" not in mine or not mine["main"].is_file():
            continue  # an output removed since: its companions are nobody's now
        name = os.path.relpath(mine["main"], workspace.folder)
        products.update({os.path.realpath(p): (name, k) for k, p in mine.items()})
        key_doc = other.get("key_doc")
        paths = key_doc.get("input_paths") if isinstance(key_doc, dict) else None
        if isinstance(paths, dict):
            base = mine["main"].parent
            reads |= {os.path.realpath(base / v) for v in paths.values()
                      if isinstance(v, str) and not v.startswith(RESOURCE_PREFIX)}
    return Others(products, reads, written)


def _check_others(run: Run, out: contract.Output, workspace: Workspace, products: Mapping,
                  digests: Mapping[str, str]) -> None:
    """Refuse to change a file that another output of the workspace records as its product: a companion
    landing on it (``face.usda`` and ``face.usdc`` share ``face.payload.usda``; ``render -o board.exr`` writes
    ``board.png``). Writing the bytes it holds already is no change (two material layers share one shader
    definition). ``products``: :attr:`Others.products`; ``digests``: the sha256 of each product's temporary."""
    for k, final in out.products.items():
        owner = products.get(os.path.realpath(final))
        if owner is None or not final.is_file() or digests[k] == sha256(final):
            continue
        what = "" if owner[1] == "main" else f"the {owner[1]} of "
        raise UsdFaceError(f"would change {os.path.relpath(final, workspace.folder)}, {what}{owner[0]} (another "
                           f"output of this folder): choose another -o", run.output)


def _check_unowned(run: Run, out: contract.Output, workspace: Workspace, others: Others,
                   previous: dict | None, digests: Mapping[str, str]) -> None:
    """Refuse to replace a file that no usdface run recorded with a companion product the user did not name
    (``render -o frame.exr`` over a hand-made ``frame.png``, ``hat -o front.json`` over ``front.png``). A
    companion may replace what this output's previous run or any other state recorded (another existing
    output's products are :func:`_check_others`'), a file that holds its bytes already, or, in a folder
    whose state is gone, the file the existing main layer's provenance records with the same sha256 (the
    layer's own companion). ``digests``: the sha256 of each companion's temporary."""
    written = {os.path.realpath(p) for p in recorded_products(previous, workspace.folder).values()} | others.written
    recorded_here = None
    for k, final in out.products.items():
        if k != "main" and final.is_symlink():  # usdface writes files: a link there is the user's (dangling too)
            raise UsdFaceError(f"would replace the link {os.path.relpath(final, workspace.folder)} (the {k} of this "
                               "output) with a file: move it away or choose another -o", run.output)
        if k == "main" or not final.is_file() or os.path.realpath(final) in written:
            continue
        digest = sha256(final)
        if digest == digests[k]:
            continue
        if recorded_here is None:
            recorded_here = _provenance_outputs(run.output)
        if recorded_here.get(os.path.realpath(final)) == digest:
            continue
        raise UsdFaceError(f"would replace {os.path.relpath(final, workspace.folder)} (the {k} of this output), "
                           "which no usdface run in this folder wrote: move it away or choose another -o", run.output)


def _provenance_outputs(output: pathlib.Path) -> dict[str, str]:
    """Real path -> sha256 of the companions the existing layer ``output`` records in its provenance (empty
    when it is missing, not a layer, or records none)."""
    if not output.is_file() or output.suffix not in files.USD_READ_SUFFIXES:
        return {}
    try:
        from usdface.usd import stage as usdstage

        recorded = usdstage.read_provenance(output).get("metrics", {}).get("outputs", {})
        return {os.path.realpath(output.parent / v["path"]): v["sha256"] for v in recorded.values()
                if isinstance(v, dict) and isinstance(v.get("path"), str) and isinstance(v.get("sha256"), str)}
    except Exception:  # an unreadable old layer records nothing this check can trust
        return {}


def _stale_products(run: Run, out: contract.Output, workspace: Workspace, others: Others,
                    previous: dict | None) -> list[pathlib.Path]:
    """What the previous run of this output recorded and this one no longer writes (a shorter take's clips,
    the payload layer of a compose now run without one): removed at the commit.

    Only what is certainly nobody else's: files the same stage wrote (another stage writing this output
    leaves the old one's companions, such as a board's ``board.json``, where they are), that still hold the
    bytes it wrote, that this run does not read (``compose`` of a material layer's own shader definition)
    and that no other output of the workspace records as its product or reads (a root composed over this
    output's payload layer, a calibration from its board photographs). ``previous``: this output's state
    before the run.
    """
    previous = previous or {}
    if previous.get("stage") != run.stage.name:
        return []
    recorded = previous.get("products", {}) if isinstance(previous.get("products"), dict) else {}
    products, reads = others.products, others.reads
    keep = ({os.path.realpath(p) for p in out.products.values()} | {os.path.realpath(r) for r in run.reads}
            | set(products) | reads)
    return [p for k, p in recorded_products(previous, workspace.folder).items()
            if os.path.realpath(p) not in keep and p.is_file() and recorded.get(k) == sha256(p)]


def _validate(tmp: pathlib.Path, final: pathlib.Path, companions=()) -> None:
    """UsdValidation of the layer about to be committed.

    Its companions (a shader definition, textures) are still at their temporary names; the ones
    that do not exist yet are hard-linked at their final names while the validators resolve them,
    so relative references in the layer resolve as they will after the commit.
    """
    from usdface.usd import validate

    linked = []
    try:
        for t, f in companions:
            if not f.exists():
                with contextlib.suppress(OSError):
                    os.link(t, f)
                    linked.append(f)
        errors = [p for p in validate.check_file(tmp) if p.severity == validate.ERROR]
    finally:
        for f in linked:
            with contextlib.suppress(OSError):
                f.unlink()
    if errors:
        raise UsdFaceError(f"the layer written does not validate: {errors[0]}"
                           + (f" (and {len(errors) - 1} more)" if len(errors) > 1 else ""), final)


def _jsonable(value):
    return json.loads(json.dumps(value, default=lambda v: v.item() if hasattr(v, "item") else str(v)))
