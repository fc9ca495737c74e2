"""The hermetic guard: a test may touch only its temporary folders, the repository, the installed environment
and the system's read-only files (tests/conftest.py installs it for every test).

Python's audit hooks (``sys.addaudithook``) see every ``open`` of the interpreter, and the calls that create,
rename or remove files, whatever code makes them and however the path was built at run time; the C++
libraries open files without an audit event, so their entry points that take a path (``Usd.Stage.Open``,
``Sdf.Layer.FindOrOpen``, OpenImageIO's readers and writers, ...) raise one of ours first. A path outside the
allowed roots raises :class:`OutsideError` at the call (not an ``OSError``, which code under test may catch)
and is recorded, so the test fails at its end even where the error was swallowed.

Allowed:
- reading and writing below pytest's temporary root of this run (every worker's ``tmp_path`` and
  ``tmp_path_factory`` folders; :data:`tempfile.tempdir` is moved below it, so ``tempfile`` stays inside);
- reading and writing below the repository and the virtual environment (pytest's cache, ``__pycache__``);
- the libraries' declared caches (matplotlib's, fontconfig's, Dr.Jit's kernel cache, numba's), and the
  interpreter's own installation;
- reading the system's files (``/usr``, ``/etc``, ``/proc``, ``/sys``, ``/dev``...), never writing there
  (``/dev/null`` and the terminals aside).
A path in the temporary folder outside this run's root, or in HOME outside the declared caches, is refused.
"""

from __future__ import annotations

import os
import sys
import sysconfig
import tempfile

#: The system's read-only roots: a test may read there (libraries, fonts, time zones, CPU facts).
SYSTEM_READ = ("/usr", "/lib", "/lib64", "/etc", "/proc", "/sys", "/dev", "/opt", "/var/lib", "/var/cache/fontconfig",
               "/run")
#: Written files that are not files: a test may write these.
DEVICE_WRITE = ("/dev/null", "/dev/tty", "/dev/shm", "/dev/stdout", "/dev/stderr", "/proc/self/fd")

#: The audit events that change the file system, and for each which of its arguments are written (the others
#: that are paths are read).
WRITE_EVENTS = {"os.mkdir": (0,), "os.rename": (0, 1), "os.remove": (0,), "os.rmdir": (0,), "os.symlink": (1,),
                "os.link": (1,), "os.truncate": (0,), "os.chmod": (0,), "os.chown": (0,), "os.utime": (0,),
                "shutil.copyfile": (1,), "shutil.copytree": (1,), "shutil.rmtree": (0,), "shutil.move": (0, 1),
                "shutil.make_archive": (0,), "shutil.unpack_archive": (1,)}


class OutsideError(RuntimeError):
    """A test touched a path outside the folders it may use."""


def _norm(path: str) -> str:
    return os.path.normpath(os.path.abspath(path))


def _roots(paths) -> tuple[str, ...]:
    out = set()
    for p in paths:
        if p:
            out.add(_norm(str(p)))
            out.add(os.path.realpath(str(p)))
    return tuple(sorted(out))


def _under(path: str, roots: tuple[str, ...]) -> bool:
    return any(path == r or path.startswith(r.rstrip("/") + "/") for r in roots)


def declared_caches() -> list[str]:
    """The caches the libraries declare (folders they write below HOME or XDG_CACHE_HOME by design)."""
    home = os.path.expanduser("~")
    cache = os.environ.get("XDG_CACHE_HOME") or os.path.join(home, ".cache")
    config = os.environ.get("XDG_CONFIG_HOME") or os.path.join(home, ".config")
    out = [os.path.join(cache, "matplotlib"), os.path.join(config, "matplotlib"),
           os.path.join(cache, "fontconfig"), os.path.join(home, ".fontconfig"),
           os.path.join(home, ".drjit"), os.path.join(cache, "drjit"),
           os.environ.get("MPLCONFIGDIR", ""), os.environ.get("NUMBA_CACHE_DIR", ""),
           os.path.join(cache, "mesa_shader_cache"), os.path.join(cache, "mesa_shader_cache_db")]
    return [p for p in out if p]


class Guard:
    """The allowed roots and what each test did outside them."""

    def __init__(self, temp_root, repo):
        env = {sys.prefix, sys.base_prefix, sys.exec_prefix, *sysconfig.get_paths().values()}
        self.write_roots = _roots([temp_root, repo, *env, *declared_caches()])
        self.read_roots = _roots([*SYSTEM_READ, *self.write_roots])
        self.device_roots = _roots(DEVICE_WRITE)
        self.active = False
        self.violations: list[str] = []
        #: Shared session builds (tests/shared.py): read-only once built, writable while being built.
        self.read_only: set[str] = set()
        self.building: set[str] = set()
        #: The system's temporary folder before :func:`install` moved ``tempfile`` below ``temp_root``.
        self.system_temp = tempfile.gettempdir()

    def check(self, path, write: bool, what: str) -> None:
        """Refuse ``path`` (str, bytes or PathLike; a file descriptor passes) when it is outside the roots."""
        if not self.active or path is None or isinstance(path, int):
            return
        try:
            p = os.fsdecode(os.fspath(path))
        except TypeError:
            return
        if not p:
            return
        full = _norm(p)
        roots = self.write_roots + self.device_roots if write else self.read_roots
        if _under(full, roots) or _under(os.path.realpath(full), roots):
            if not (write and self.read_only):
                return
            shared = tuple(self.read_only - self.building)
            if not _under(full, shared) or _under(full, tuple(self.building)):
                return
            message = f"{what} writes {full}, inside a shared session build (tests/shared.py), which tests " \
                      "only read: copy it first"
        else:
            message = f"{what} {'writes' if write else 'reads'} {full}, outside the test's temporary " \
                      "folders, the repository and the installed environment"
        self.violations.append(message)
        raise OutsideError(message)

    def audit(self, event: str, args) -> None:
        if not self.active:
            return
        if event == "open":
            path, mode, flags = (tuple(args) + (None, None))[:3]
            write = bool(mode and any(c in mode for c in "wax+")) or bool(
                isinstance(flags, int) and flags & (os.O_WRONLY | os.O_RDWR | os.O_CREAT | os.O_TRUNC | os.O_APPEND))
            self.check(path, write, "open")
        elif event in WRITE_EVENTS:
            written = WRITE_EVENTS[event]
            for i, a in enumerate(args[:2]):
                if isinstance(a, (str, bytes, os.PathLike)):
                    # a symlink's or link's target is neither read nor written: only a named file is
                    if i in written or event in ("shutil.copyfile", "shutil.copytree"):
                        self.check(a, i in written, event)


def _wrap(owner, name: str, guard: Guard, write: bool, arg: int = 0) -> None:
    """Put a check of argument ``arg`` (a path) in front of the static method ``owner.name`` (a C++ entry
    point)."""
    original = getattr(owner, name, None)
    if original is None or getattr(original, "_hermetic", False):
        return

    def checked(*args, **kwargs):
        if len(args) > arg and isinstance(args[arg], (str, bytes, os.PathLike)):
            guard.check(args[arg], write, f"{getattr(owner, '__name__', owner)}.{name}")
        return original(*args, **kwargs)

    checked._hermetic = True
    checked.__doc__ = getattr(original, "__doc__", None)
    setattr(owner, name, staticmethod(checked))  # each wrapped entry point is a static method


def wrap_native(guard: Guard) -> None:
    """Checks in front of the C++ readers and writers that take a path without an audit event."""
    from pxr import Sdf, Usd

    for name in ("Open", "OpenMasked"):
        _wrap(Usd.Stage, name, guard, False)
    _wrap(Usd.Stage, "CreateNew", guard, True)
    for name in ("FindOrOpen", "OpenAsAnonymous", "Find"):
        _wrap(Sdf.Layer, name, guard, False)
    _wrap(Sdf.Layer, "CreateNew", guard, True)
    try:
        import OpenImageIO as oiio
    except ImportError:
        return
    _wrap(oiio.ImageInput, "open", guard, False)
    _wrap(oiio.ImageOutput, "create", guard, True)


def install(temp_root, repo) -> Guard:
    """Install the guard (once per process: an audit hook cannot be removed) and keep ``tempfile`` inside
    ``temp_root``; returns the guard, inactive until a test starts."""
    guard = Guard(temp_root, repo)
    # xdist's workers inherit the controller's TMPDIR, already moved: the system's is passed on beside it
    guard.system_temp = os.environ.setdefault("USDFACE_TEST_SYSTEM_TEMP", tempfile.gettempdir())
    scratch = os.path.join(str(temp_root), "tempfile")
    os.makedirs(scratch, exist_ok=True)
    tempfile.tempdir = scratch
    os.environ["TMPDIR"] = scratch  # the subprocesses' tempfile too
    sys.addaudithook(guard.audit)
    wrap_native(guard)
    return guard
