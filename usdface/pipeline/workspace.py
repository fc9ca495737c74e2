"""The folder a run writes into: its lock, the commit journals that make a commit all-or-nothing, and
one state file per output (``WORKSPACE/.usdface/``).

A commit writes a journal listing its renames (and the stale products to remove) atomically first,
so an interrupted commit is rolled forward by the next run, and readers see either all the old
products or all the new ones.
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import hashlib
import json
import os
import pathlib
from collections.abc import Sequence

from usdface import files
from usdface.errors import UsdFaceError


STATE_DIR = ".usdface"


#: How many folders above an output :func:`find_workspace` looks for a build's state.
WORKSPACE_DEPTH = 3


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
            except (OSError, ValueError, KeyError, TypeError, AttributeError, RecursionError):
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
        return files.remove_stale_temps(folders)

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
        """The state the last run recorded for ``output``, or None where there is none or it is not a state (not
        a JSON object: a damaged file counts as no record, so the stage runs again and writes a new one)."""
        try:
            state = json.loads(self.state_path(output).read_text())
        except (OSError, ValueError, RecursionError):
            return None
        return state if isinstance(state, dict) else None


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


def remove_empty_folders(folders) -> None:
    """Remove the product folders a run made (deepest first) when nothing else was put there."""
    for d in sorted(folders, key=lambda d: len(d.parts), reverse=True):
        with contextlib.suppress(OSError):
            d.rmdir()
