"""The stage registry and the runner: checks, commits, provenance, skipping, recipes.

Every stage (:mod:`usdface.contract`) runs through :func:`run_stage`, whether it is called
from the command line (``usdface fit ...``), from a recipe (``usdface build``) or from a
script. The runner, not the stage,

1. checks the parameters (types, finiteness, ranges) and the input files (they exist, are
   regular files with an accepted suffix) and the outputs (an accepted suffix, a writable
   folder, no output equal to an input) before any work starts;
2. takes a lock on the workspace folder (a second run into the same folder fails at once
   instead of racing the first), rolls forward a commit that an earlier run was killed in the
   middle of, and removes the temporary files such runs left;
3. skips the stage when its key (stage, version, parameters, the sha256 of every input) equals
   the one recorded when its products were written, and those products are unchanged;
4. runs the stage, whose files all go to temporary names (:meth:`usdface.contract.Output.temp`);
5. records provenance in the layer (parameters, inputs as paths relative to the layer plus
   sha256, metrics; timings stay out of it, so the same inputs give byte-identical layers),
   validates the layer with UsdValidation, and commits every product together: a journal
   listing the renames is written atomically first, so that an interrupted commit is rolled
   forward by the next run, and readers see either all the old products or all the new ones.

Build state lives in ``WORKSPACE/.usdface/`` (the lock, the journals, one state file per
stage output with its key, product hashes and timings).

Recipes (``pipelines/*.toml``) name stages, their inputs (files, ``@stage`` or
``@stage.product`` references to what another stage writes, ``@stage.PATTERN`` for every product
whose name matches in an input that takes many files, ``resource:NAME`` for shipped data) and
parameters; :func:`build` runs them in dependency order.
"""

from __future__ import annotations

import contextlib
import errno
import fnmatch
import fcntl
import hashlib
import importlib
import json
import os
import pathlib
import time
import tomllib
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field

from usdface import contract, files
from usdface.usd import depends
from usdface.contract import Stage, StageResult
from usdface.files import check_input_file, check_output_file
from usdface.files import file_sha256 as sha256
from usdface.errors import UsdFaceError

#: The registered stages: sub-command name -> "module:attribute" of its :class:`Stage`.
#: Importing a stage module is cheap (heavy imports happen inside ``run``).
REGISTRY: dict[str, str] = {
    "basemesh": "usdface.samples.stage:BASEMESH",
    "subject": "usdface.samples.stage:SUBJECT",
    "fit": "usdface.fit.stage:STAGE",
    "material": "usdface.material.stage:STAGE",
    "compose": "usdface.pipeline:COMPOSE",
    "shot": "usdface.render.stage:SHOT",
    "render": "usdface.render.stage:RENDER",
    "preview": "usdface.render.stage:PREVIEW",
    "eyes": "usdface.eyes.stage:EYES",
    "gaze": "usdface.eyes.stage:GAZE",
    "motion": "usdface.motion.stage:STAGE",
    "capture-sample": "usdface.samples.stage:CAPTURE_SAMPLE",
    "motion-sample": "usdface.samples.stage:MOTION_SAMPLE",
    "albedo-sample": "usdface.samples.stage:ALBEDO_SAMPLE",
    "hat": "usdface.capture.stage:HAT",
    "track": "usdface.capture.stage:TRACK",
    "board": "usdface.capture.stage:BOARD",
    "calibrate": "usdface.capture.stage:CALIBRATE",
    "camera": "usdface.capture.stage:CAMERA",
    "albedo": "usdface.albedo.stage:ALBEDO",
    "edit": "usdface.edit.stage:STAGE",
}

STATE_DIR = ".usdface"
#: How many folders above an output :func:`find_workspace` looks for a build's state.
WORKSPACE_DEPTH = 3
RESOURCE_PREFIX = "resource:"


def get_stage(name: str) -> Stage:
    """The registered :class:`Stage` called ``name``."""
    if name not in REGISTRY:
        raise UsdFaceError(f"unknown stage {contract._fmt(name)!r} (known: {', '.join(REGISTRY)})")
    module, attr = REGISTRY[name].split(":")
    return getattr(importlib.import_module(module), attr)


def stages() -> dict[str, Stage]:
    """Every registered stage by name."""
    return {name: get_stage(name) for name in REGISTRY}


# --------------------------------------------------------------------------- files and hashes

def resource_path(name: str) -> pathlib.Path:
    """A file shipped with usdface (``resource:base.usda``)."""
    return files.resource_path(*name.split("/"))


def _relative(path: pathlib.Path, folder: pathlib.Path) -> str:
    rel = os.path.relpath(path.resolve(), folder.resolve()).replace(os.sep, "/")
    return rel if rel.startswith("../") else f"./{rel}"


# --------------------------------------------------------------------------- workspace: lock, journal, state

class Workspace:
    """The folder a run writes into: its lock, commit journals and per-output state files."""

    def __init__(self, folder: os.PathLike):
        self.folder = pathlib.Path(folder)
        self.state_dir = self.folder / STATE_DIR
        self._lock_file = None
        self._depth = 0
        #: True between a commit's journal and its last rename (the temporary files then belong to the journal).
        self.committing = False

    @contextlib.contextmanager
    def locked(self):
        """Hold the workspace's lock (re-entrant within a process); fail at once if another run holds it."""
        if self._depth:
            self._depth += 1
            try:
                yield self
            finally:
                self._depth -= 1
            return
        # the folder itself must exist: a run never creates the folder it was asked to write into (build and
        # demo create theirs, a stage command refuses a missing one before this)
        files.check_output_folder(self.folder)
        for attempt in range(5):
            fresh = not self.state_dir.exists()
            try:
                self.state_dir.mkdir(exist_ok=True)
                f = open(self.state_dir / "lock", "a+")
            except FileNotFoundError:  # a failed first run removed its state folder between our two calls
                continue
            except OSError as exc:
                raise UsdFaceError(f"cannot write the build state ({exc.strerror})", self.state_dir) from None
            try:
                fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError as exc:
                f.close()
                if exc.errno in (errno.EAGAIN, errno.EACCES):
                    raise UsdFaceError("another usdface run is writing into this folder; wait for it to finish",
                                       self.folder) from None
                raise
            try:  # the lock held is the lock file's (a failed first run may have removed the one opened)
                if os.fstat(f.fileno()).st_ino == os.stat(self.state_dir / "lock").st_ino:
                    break
            except OSError:
                pass
            fcntl.flock(f, fcntl.LOCK_UN)
            f.close()
        else:
            raise UsdFaceError("cannot take the folder's lock (another run keeps replacing it)", self.folder)
        self._lock_file = f
        self._depth = 1
        try:
            self.recover()
            self.clean_temps([self.state_dir, self.state_dir / "state"])
            yield self
        finally:
            self._depth = 0
            if fresh and [p.name for p in self.state_dir.iterdir()] == ["lock"]:
                # a first run that committed nothing (it failed) leaves the folder as it found it
                with contextlib.suppress(OSError):
                    (self.state_dir / "lock").unlink()
                    self.state_dir.rmdir()
            fcntl.flock(f, fcntl.LOCK_UN)
            f.close()
            self._lock_file = None

    def journals(self) -> list[pathlib.Path]:
        return sorted(self.state_dir.glob("journal-*.json")) if self.state_dir.is_dir() else []

    def recover(self) -> list[str]:
        """Finish commits that a killed run left half done (roll forward); returns what was renamed."""
        done = []
        for journal in self.journals():
            try:
                doc = json.loads(journal.read_text())
                pairs = [(str(t), str(f)) for t, f in doc["renames"]]
                removes = [str(r) for r in doc.get("removes", [])]
            except (OSError, ValueError, KeyError, TypeError, AttributeError):
                journal.unlink(missing_ok=True)  # a journal is written atomically: unreadable means foreign
                continue
            # only names inside this workspace (a journal is ours, but never trust a path blindly)
            if any(not _inside(p) for pair in pairs for p in pair) or not all(map(_inside, removes)):
                journal.unlink(missing_ok=True)
                continue
            for tmp, final in pairs:
                tmp_p, final_p = self.folder / tmp, self.folder / final
                if tmp_p.exists():
                    try:
                        os.replace(tmp_p, final_p)
                    except OSError as exc:
                        raise UsdFaceError(f"cannot finish an interrupted commit ({exc.strerror}: {final})",
                                           self.folder) from None
                    done.append(final)
            _remove(self.folder, removes)
            journal.unlink(missing_ok=True)
        return done

    def clean_temps(self, folders) -> list[pathlib.Path]:
        """Remove temporary files of dead runs (:func:`usdface.files.stale_temps`) from ``folders``."""
        removed = []
        for folder in {pathlib.Path(f) for f in folders}:
            for tmp in files.stale_temps(folder):
                with contextlib.suppress(OSError):
                    tmp.unlink()
                    removed.append(tmp)
        return removed

    def commit(self, pairs: Sequence[tuple[pathlib.Path, pathlib.Path]], name: str,
               removes: Sequence[pathlib.Path] = ()) -> None:
        """Rename every ``(temporary, final)`` pair, then remove ``removes`` (products of the previous run
        that this one no longer writes), through a journal that survives a kill.

        Once the journal exists the commit belongs to it: if a rename fails, the temporary files stay for
        the next run's :meth:`recover` to finish, and :attr:`committing` tells the caller not to remove them.
        """
        rel = [(os.path.relpath(t, self.folder), os.path.relpath(f, self.folder)) for t, f in pairs]
        journal = self.state_dir / f"journal-{_slug(name)}.json"
        tmp = files.temp_name(journal)
        gone = [os.path.relpath(r, self.folder) for r in removes]
        tmp.write_text(json.dumps({"renames": rel, **({"removes": gone} if gone else {})}))
        with _signals_held():
            os.replace(tmp, journal)  # the journal appears whole or not at all
            self.committing = True
            try:
                for tmp, final in pairs:
                    os.replace(tmp, final)
            except OSError as exc:
                raise UsdFaceError(f"cannot commit {final.name} ({exc.strerror}); the next run finishes the "
                                   "commit", self.folder) from None
            _remove(self.folder, gone)
            journal.unlink()
            self.committing = False

    def state_path(self, output: pathlib.Path) -> pathlib.Path:
        return self.state_dir / "state" / f"{_slug(os.path.relpath(output, self.folder))}.json"

    def read_state(self, output: pathlib.Path) -> dict | None:
        try:
            return json.loads(self.state_path(output).read_text())
        except (OSError, ValueError):
            return None


def _inside(rel: str) -> bool:
    """Whether a journal's or state's relative name stays inside the workspace."""
    return bool(rel) and not os.path.isabs(rel) and ".." not in pathlib.PurePath(rel).parts


def _remove(folder: pathlib.Path, names: Sequence[str]) -> None:
    """Remove files (names relative to ``folder``), and the folders below ``folder`` they leave empty."""
    for rel in names:
        p = folder / rel
        with contextlib.suppress(FileNotFoundError):
            p.unlink()
        parent = p.parent
        while parent != folder and folder in parent.parents:
            try:
                parent.rmdir()  # only when empty
            except OSError:
                break
            parent = parent.parent


def recorded_products(state: dict | None, folder: pathlib.Path) -> dict[str, pathlib.Path]:
    """The products (name -> path) a state file recorded with their paths (runtime products included)."""
    paths = (state or {}).get("paths") or {}
    if not isinstance(paths, dict):
        return {}
    return {str(k): folder / v for k, v in paths.items() if isinstance(v, str) and _inside(v)}


@contextlib.contextmanager
def _signals_held():
    """Hold SIGINT and SIGTERM while a commit renames its files (a SIGKILL is left to the journal)."""
    import signal
    import threading

    if threading.current_thread() is not threading.main_thread():
        yield
        return
    held = {signal.SIGINT, signal.SIGTERM}
    old = signal.pthread_sigmask(signal.SIG_BLOCK, held)
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, old)


def _slug(text: str) -> str:
    """A file name for ``text``: its safe characters, with a hash of the whole (distinct texts whose safe
    characters agree, ``a/b.usda`` and ``a_b.usda``, get distinct names) and bounded in length."""
    safe = "".join(c if c.isalnum() or c in "-_." else "_" for c in str(text)).strip("._") or "output"
    digest = hashlib.sha256(str(text).encode("utf-8", "surrogateescape")).hexdigest()[:10]
    return f"{safe[:120]}-{digest}"


# --------------------------------------------------------------------------- running one stage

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


def resolve_inputs(stage: Stage, inputs: Mapping | None, where: str = "") -> dict:
    """Check the inputs against the stage's declaration; fill defaults; returns role -> path(s)."""
    inputs = dict(inputs or {})
    unknown = sorted(set(inputs) - set(stage.inputs))
    if unknown:
        raise UsdFaceError(f"{where}stage {stage.name} has no input {contract._fmt(unknown[0])!r} "
                           f"(inputs: {', '.join(stage.inputs) or 'none'})")
    out = {}
    for role, spec in stage.inputs.items():
        value = inputs.get(role)
        if spec.many and isinstance(value, (str, os.PathLike)):
            value = [value]
        if value is None or (spec.many and len(value) == 0):
            if spec.default is not None:
                value = [spec.default] if spec.many else spec.default
            elif spec.optional:
                out[role] = [] if spec.many else None
                continue
            else:
                raise UsdFaceError(f"{where}stage {stage.name} needs its input {role!r} ({spec.help})")
        values = list(value) if spec.many and not isinstance(value, (str, os.PathLike)) else [value]
        paths = []
        for v in values:
            v = os.fspath(v)
            p = resource_path(v[len(RESOURCE_PREFIX):]) if v.startswith(RESOURCE_PREFIX) else pathlib.Path(v)
            check_input_file(p, suffixes=spec.suffixes)
            paths.append(p)
        out[role] = paths if spec.many else paths[0]
    return out


def _input_record(inputs: Mapping, folder: pathlib.Path) -> tuple[dict, dict]:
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


def remove_empty_folders(folders) -> None:
    """Remove the product folders a run made (deepest first) when nothing else was put there."""
    for d in sorted(folders, key=lambda d: len(d.parts), reverse=True):
        with contextlib.suppress(OSError):
            d.rmdir()


def prepare(stage: Stage, inputs: Mapping | None, output: os.PathLike, params=None, *, where: str = "",
            create_folder: bool = False) -> Run:
    """Every check that comes before work: parameters, inputs, outputs; the stage's key."""
    from usdface.version import __version__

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
    created = []  # the companion products' folders made here: removed again if the run fails while empty
    for name, path in products.items():
        if name != "main":
            missing = [d for d in [path.parent, *path.parent.parents] if str(d) not in ("", ".") and not d.exists()]
            check_output_file(path, create_folder=True)
            created += [d for d in missing if d not in created]
    try:
        in_files = [p for v in inputs.values() if v is not None for p in (v if isinstance(v, list) else [v])]
        # every file the inputs read (a layer's sublayers, references, payloads, clips, textures, shader
        # definition), checked before USD opens any of them: no product may be written over one
        reads, named = depends.reads_and_names(in_files)
        files.check_not_an_input(products.values(), reads, named)
        hashes, record = _input_record(inputs, output.parent)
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
    # the inputs' paths too: a layer records them (a root's sublayers), so the same bytes at another path
    # make another layer
    key_doc = {"stage": stage.name, "version": __version__, "params": contract.params_record(params),
               "inputs": hashes, "input_paths": {k: v["path"] for k, v in record.items()},
               "products": {k: p.name for k, p in products.items()}}
    key = hashlib.sha256(json.dumps(key_doc, sort_keys=True, default=str).encode()).hexdigest()
    return Run(stage, inputs, output, params, products, key, hashes, record, created, reads)


def is_current(run: Run, workspace: Workspace) -> bool:
    """Whether ``run``'s products were written by the same key and are unchanged since."""
    state = workspace.read_state(run.output)
    if not state or state.get("key") != run.key:
        return False
    recorded = state.get("products", {})
    # the products added at run time (value clips) are part of what the key wrote
    wanted = {**recorded_products(state, workspace.folder), **run.products}
    for name, path in wanted.items():
        entry = recorded.get(name)
        if entry is None or not path.is_file() or sha256(path) != entry:
            return False
    return True


def find_workspace(folder: pathlib.Path) -> pathlib.Path:
    """The workspace of an output in ``folder``: the nearest folder at or above it that holds build state
    (``.usdface/``, e.g. a build folder), so that a stage run by hand inside a build shares the build's lock
    and journals; else ``folder`` itself."""
    import stat

    folder = folder if str(folder) else pathlib.Path(".")
    # a build's outputs sit at most a few folders below it (demo/subject/truth.usda): look no higher than that
    for candidate in [folder, *list(folder.resolve().parents)[:WORKSPACE_DEPTH]]:
        if candidate is not folder:
            try:
                shared = bool(candidate.stat().st_mode & stat.S_ISVTX)
            except OSError:
                shared = False
            if shared:
                # a shared temporary folder (/tmp: sticky, world-writable) is nobody's build: a stage once
                # run there must not become the workspace of every unrelated output below it
                break
        if (candidate / STATE_DIR / "lock").is_file():
            return candidate
    return folder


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
    if create_folder and str(folder) and not folder.is_dir() and not folder.exists():
        made = [d for d in [folder, *folder.parents] if str(d) not in ("", ".") and not d.exists()]
        try:
            folder.mkdir(parents=True)
        except OSError as exc:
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
            _finish(run, out, result, workspace, t0)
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


def _finish(run: Run, out: contract.Output, result: StageResult, workspace: Workspace, t0: float) -> None:
    """Provenance, validation, the state record and the commit of every product."""
    folder = run.output.parent
    companions = {k: out.temps[k] for k in out.products if k != "main" and k in out.temps}
    missing = [k for k in out.products if not (k == "main" and result.layer is not None)
               and not (k in out.temps and out.temps[k].is_file())]
    if missing:
        raise RuntimeError(f"stage {run.stage.name} did not write its products {missing}")
    if result.layer is not None:
        from usdface.usd import stage as usdstage

        outputs = {k: {"path": _relative(out.products[k], folder), "sha256": sha256(t)}
                   for k, t in companions.items()}
        usdstage.set_provenance(result.layer, run.stage.name, contract.params_record(run.params), None,
                                {**result.metrics, **({"outputs": outputs} if outputs else {})},
                                input_record=run.input_record, key=run.key)
        tmp = out.temp("main")
        usdstage.export_layer(result.layer, tmp, run.output)
        if run.stage.validate_layer:
            _validate(tmp, run.output, [(t, out.products[k]) for k, t in companions.items()])
    result.timings.setdefault("seconds", time.perf_counter() - t0)
    products = {k: sha256(out.temps[k]) for k in out.products}
    paths = {k: os.path.relpath(p, workspace.folder).replace(os.sep, "/") for k, p in out.products.items()}
    stale = _stale_products(run, out, workspace)
    state = {"stage": run.stage.name, "key": run.key, "products": products, "paths": paths,
             "added": list(out.added), "metrics": _jsonable(result.metrics),
             "timings": result.timings, "finished": time.strftime("%Y-%m-%dT%H:%M:%S%z")}
    state_path = workspace.state_path(run.output)
    state_path.parent.mkdir(parents=True, exist_ok=True)
    state_tmp = files.temp_name(state_path)
    state_tmp.write_text(json.dumps(state, indent=1, sort_keys=True, default=str))
    pairs = [(out.temps[k], out.products[k]) for k in out.products if k != "main"]
    pairs += [(out.temps["main"], out.products["main"]), (state_tmp, state_path)]
    workspace.commit(pairs, run.output.name, removes=stale)


def _stale_products(run: Run, out: contract.Output, workspace: Workspace) -> list[pathlib.Path]:
    """What the previous run of this output recorded and this one no longer writes (a shorter take's clips,
    the payload layer of a compose now run without one): removed at the commit.

    Only what is certainly nobody else's: files the same stage wrote (another stage writing this output
    leaves the old one's companions, such as a board's ``board.json``, where they are), that still hold the
    bytes it wrote, that this run does not read (``compose`` of a material layer's own shader definition)
    and that no other output of the workspace records as its product.
    """
    previous = workspace.read_state(run.output) or {}
    if previous.get("stage") != run.stage.name:
        return []
    recorded = previous.get("products", {}) if isinstance(previous.get("products"), dict) else {}
    keep = {os.path.realpath(p) for p in out.products.values()} | {os.path.realpath(r) for r in run.reads}
    own = workspace.state_path(run.output)
    for state_file in sorted((workspace.state_dir / "state").glob("*.json")):
        if state_file != own:
            try:
                other = json.loads(state_file.read_text())
            except (OSError, ValueError):
                continue
            keep |= {os.path.realpath(p) for p in recorded_products(other, workspace.folder).values()}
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


# --------------------------------------------------------------------------- the root layer (compose)

@dataclass
class ComposeParams:
    """Parameters of the root layer."""

    fps: float = contract.param(0.0, "time codes per second of the asset (0: the fastest take's rate, else 24)",
                                units="1/s", min=0.0, max=1000.0)
    offsets: str = contract.param("", "start of takes in seconds, as LAYER=SECONDS[,LAYER=SECONDS...] "
                                  "(LAYER is the file name of a sublayer)", metavar="NAME=S,...")
    name: str = contract.param("", "asset name for /Face's assetInfo (default: the root layer's file stem)")
    version: str = contract.param("", "asset version for /Face's assetInfo (default: usdface's version)")
    no_payload: bool = contract.param(False, "sublayer every layer in the root (by default the heavy layers, meshes "
                                      "and animated points, and every weaker one are behind a payload on /Face, in "
                                      "the layer <root stem>.payload.usda beside the root)", flag="--no-payload")

    def offset_map(self) -> dict[str, float]:
        out = {}
        for item in filter(None, (s.strip() for s in self.offsets.split(","))):
            name, sep, value = item.partition("=")
            try:
                seconds = float(value)
            except ValueError:
                seconds = float("nan")
            if not sep or not name.strip() or seconds != seconds or abs(seconds) > 1e6:
                raise UsdFaceError(f"offsets: {contract._fmt(item)!r} is not LAYER=SECONDS")
            if name.strip() in out:
                raise UsdFaceError(f"offsets: {contract._fmt(name.strip())!r} is given twice")
            out[name.strip()] = seconds
        return out

    def check(self):
        self.offset_map()


def _run_compose(inputs, output, params: ComposeParams) -> StageResult:
    from usdface.usd import stage as usdstage

    seen: dict[pathlib.Path, pathlib.Path] = {}
    for layer in inputs["layers"]:
        first = seen.setdefault(depends.real(layer), layer)
        if first is not layer:
            also = "" if str(first) == str(layer) else f" (as {first} and {layer})"
            raise UsdFaceError(f"is given twice{also}: name each layer once", layer)

    layer, payload, metrics = usdstage.root_layers(output.path, inputs["layers"], fps=params.fps or None,
                                                   offsets=params.offset_map(), asset_name=params.name or None,
                                                   version=params.version or None, payload=not params.no_payload)
    if payload is not None:
        final = output.add_product("payload", output.path.with_name(usdstage.payload_name(output.path)))
        usdstage.export_layer(payload, output.temp("payload"), final)
    return StageResult(layer=layer, metrics=metrics)


COMPOSE = Stage(
    name="compose", help="write a root layer that composes stage layers (strongest first) on one time base",
    params=ComposeParams,
    inputs={"layers": contract.Input("stage layers, strongest first", (".usda", ".usdc", ".usd"), many=True,
                                     positional=True)},
    output="face.usda", suffixes=(".usda", ".usdc", ".usd"), run=_run_compose)


# --------------------------------------------------------------------------- recipes and build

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


_STEP_KEYS = {"stage", "output", "inputs", "params"}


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
        if not sid or not name or sid not in steps_doc:
            raise UsdFaceError(f"--set {contract._fmt(key)}: use STAGE.NAME=VALUE with a stage of the recipe "
                               f"({', '.join(steps_doc)})", path)
        step = steps_doc[sid]
        try:
            stage = get_stage(step.get("stage", sid))
        except UsdFaceError as exc:
            raise UsdFaceError(f"stages.{sid}: {exc}", path) from None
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
        if (not isinstance(output, str) or not output.strip() or os.path.isabs(output)
                or ".." in pathlib.PurePosixPath(output).parts):
            raise UsdFaceError(f"{where}output must be a path inside the build folder, got {contract._fmt(output)!r}")
        if pathlib.PurePosixPath(output).parts[:1] == (STATE_DIR,):
            raise UsdFaceError(f"{where}output {contract._fmt(output)!r} is inside {STATE_DIR}/, the build's own "
                               "state: choose another folder")
        params = step.get("params", {})
        if not isinstance(params, dict):
            raise UsdFaceError(f"{where}params must be a table")
        contract.make_params(stage.params, params, where)  # check now, before anything runs
        inputs = {}
        for role, value in (step.get("inputs") or {}).items():
            if role not in stage.inputs:
                raise UsdFaceError(f"{where}stage {stage.name} has no input {role!r} "
                                   f"(inputs: {', '.join(stage.inputs) or 'none'})")
            inputs[role] = _recipe_input(value, stage.inputs[role], where)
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
    for sid, step in doc.get("stages", {}).items():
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
    _merge(merged, doc)
    return merged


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
            raise UsdFaceError(f"--set {contract._fmt(item)!r}: use STAGE.NAME=VALUE")
        try:
            value = tomllib.loads(f"v = {text}")["v"]
        except (tomllib.TOMLDecodeError, RecursionError):
            value = text
        out.append((key.strip(), value))
    return out


def _override_input(value, spec: contract.Input):
    """An input given with ``--set``: paths are relative to the current folder."""
    values = value if isinstance(value, list) else [value]
    resolved = [v if str(v).startswith(("@", RESOURCE_PREFIX)) else str(pathlib.Path(str(v)).absolute())
                for v in values]
    return resolved if spec.many else resolved[0]


def _recipe_input(value, spec: contract.Input, where: str):
    values = value if isinstance(value, list) else [value]
    if not spec.many and len(values) != 1:
        raise UsdFaceError(f"{where}input takes one file, got {len(values)}")
    out = []
    for v in values:
        if not isinstance(v, str) or not v:
            raise UsdFaceError(f"{where}an input must be a path, @stage or @stage.product, got {contract._fmt(v)!r}")
        out.append(v)
    return out if spec.many else out[0]


def _refs(step: Step) -> list[tuple[str, str]]:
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
        for sid, _ in _refs(s):
            if sid not in by_id:
                raise UsdFaceError(f"stages.{s.id}: refers to @{sid}, which the recipe does not define", path)
    ordered, state = [], {}

    def visit(s: Step, chain):
        if state.get(s.id) == "done":
            return
        if state.get(s.id) == "active":
            raise UsdFaceError(f"the stages depend on each other in a circle: {' -> '.join(chain + [s.id])}", path)
        state[s.id] = "active"
        for sid, _ in _refs(s):
            visit(by_id[sid], chain + [s.id])
        state[s.id] = "done"
        ordered.append(s)

    for s in steps:
        visit(s, [])
    return ordered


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
          log: Callable[[str], None] = print) -> BuildResult:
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
    out = files.check_build_folder(out_dir)
    if not isinstance(recipe, Recipe):
        recipe = load_recipe(recipe, overrides)
    steps = recipe.steps
    if only:
        wanted = _closure(steps, only, recipe.path)
        steps = [s for s in steps if s.id in wanted]
    outputs = {s.id: out / s.output for s in recipe.steps}
    _preflight(recipe, steps, outputs)  # before the folder is made: a build refused here leaves nothing
    made = [d for d in [out, *out.parents] if str(d) not in ("", ".") and not d.exists()]
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise UsdFaceError(f"cannot create the build folder ({exc.strerror})", out) from None
    try:
        return _build_steps(recipe, steps, out, outputs, force, log)
    except BaseException:
        remove_empty_folders(made)  # a build that failed (or was stopped) before it committed anything
        raise


def _build_steps(recipe: Recipe, steps: list[Step], out: pathlib.Path, outputs: Mapping[str, pathlib.Path],
                 force: bool, log: Callable[[str], None]) -> BuildResult:
    """Run ``steps`` of ``recipe`` into the build folder ``out`` under its lock (see :func:`build`)."""
    results: dict[str, StageResult] = {}
    workspace = Workspace(out)
    with workspace.locked():
        for i, step in enumerate(steps, 1):
            inputs = {}
            for role, value in step.inputs.items():
                inputs[role] = ([r for v in value for r in _resolve_refs(v, outputs, recipe.steps)]
                                if isinstance(value, list) else _resolve_ref(value, outputs, recipe.steps))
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
    """Every check of a build that needs no stage to have run, before the first one runs: each ``@stage``
    reference names a product, each file input exists with a suffix its stage reads, and no product of any
    step would be written over a file the recipe reads (an input, a layer or texture it pulls in, the
    recipe itself)."""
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
                    _resolve_refs(v, outputs, recipe.steps)  # a missing product is an error now
                    continue
                p = resource_path(v[len(RESOURCE_PREFIX):]) if v.startswith(RESOURCE_PREFIX) else pathlib.Path(v)
                try:
                    check_input_file(p, suffixes=spec.suffixes)
                except UsdFaceError as exc:
                    raise UsdFaceError(f"{where}input {role}: {exc}") from None
                reads.append(p)
    reads = depends.read_files(reads)
    for step in recipe.steps:
        suffixes = step.stage.suffixes
        if suffixes and outputs[step.id].suffix.lower() not in suffixes:
            raise UsdFaceError(f"{recipe.path.name}: stages.{step.id}: output {step.output!r} must end in one of "
                               f"{', '.join(suffixes)}")
        products = step.stage.product_paths(outputs[step.id], contract.make_params(step.stage.params, step.params))
        files.check_not_an_input(products.values(), reads)


def _closure(steps: list[Step], only, path) -> set[str]:
    by_id = {s.id: s for s in steps}
    wanted, todo = set(), list(only)
    while todo:
        sid = todo.pop()
        if sid not in by_id:
            raise UsdFaceError(f"--only {contract._fmt(sid)}: the recipe has no such stage ({', '.join(by_id)})", path)
        if sid not in wanted:
            wanted.add(sid)
            todo += [r for r, _ in _refs(by_id[sid])]
    return wanted


def _resolve_refs(value: str, outputs: Mapping[str, pathlib.Path], steps: list[Step]) -> list[str]:
    """One entry of a many-file input: ``@stage.PATTERN`` (``*``, ``?``, ``[...]``) is every product of that
    stage whose name matches, in name order (``@capture.board_*``); anything else is one file."""
    sid, _, product = value[1:].partition(".")
    if not value.startswith("@") or not any(c in product for c in "*?["):
        return [_resolve_ref(value, outputs, steps)]
    step = next(s for s in steps if s.id == sid)
    products = step.stage.product_paths(outputs[sid], contract.make_params(step.stage.params, step.params))
    names = sorted(k for k in products if k != "main" and fnmatch.fnmatchcase(k, product))
    if not names:
        raise UsdFaceError(f"@{sid}.{product}: no product of stage {step.stage.name} matches "
                           f"(products: {', '.join(k for k in products if k != 'main')})")
    return [str(products[k]) for k in names]


def _resolve_ref(value: str, outputs: Mapping[str, pathlib.Path], steps: list[Step]) -> str:
    if not value.startswith("@"):
        return value
    sid, _, product = value[1:].partition(".")
    step = next(s for s in steps if s.id == sid)
    products = step.stage.product_paths(outputs[sid], contract.make_params(step.stage.params, step.params))
    if (product or "main") not in products:
        raise UsdFaceError(f"@{sid}.{product}: stage {step.stage.name} writes no product {product!r} "
                           f"(products: {', '.join(k for k in products if k != 'main')})")
    return str(products[product or "main"])


def _summary(result: StageResult) -> str:
    m = result.metrics
    bits = [f"{k} {v:.4g}" if isinstance(v, float) else f"{k} {v}" for k, v in m.items()
            if isinstance(v, (int, float)) and not isinstance(v, bool)][:3]
    return "ran" + (f" ({', '.join(bits)})" if bits else "")
