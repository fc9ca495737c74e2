"""The hermetic guard: a test may touch only its temporary folders, the repository, the installed environment
and the system's read-only files (tests/conftest.py installs it for every test).

Python's audit hooks (``sys.addaudithook``) see every ``open`` of the interpreter, and the calls that create,
rename or remove files, whatever code makes them and however the path was built at run time. The C++
libraries open files without an audit event; the entry points of theirs that tests and usdface call with a
path are checked first: ``Usd.Stage.Open``/``OpenMasked``/``CreateNew``/``Export``,
``Sdf.Layer.FindOrOpen``/``Find``/``OpenAsAnonymous``/``CreateNew``/``Export``, OpenImageIO's
``ImageInput.open`` and ``ImageOutput.create``. What they open in turn (a layer's sublayers, references,
payloads, textures), ``oiio.ImageBuf(path)``, ``os.stat``/``listdir`` and the subprocesses (the CLI, bpy) are
not seen. A path outside the allowed roots raises :class:`OutsideError` at the call (not an ``OSError``, which
code under test may catch) and is recorded, so the test fails even where the error was swallowed.

Paths are judged by where they really are (symlinks and ``..`` resolved, relative names through their
``dir_fd``). Allowed:
- reading and writing below pytest's temporary root of this run (every worker's ``tmp_path`` and
  ``tmp_path_factory`` folders; :data:`tempfile.tempdir` is moved below it, so ``tempfile`` stays inside);
- reading and writing below the repository and the virtual environment (pytest's cache, ``__pycache__``);
- the libraries' declared caches (matplotlib's, fontconfig's, Dr.Jit's kernel cache, numba's);
- reading the interpreter's installation and the system's files (``/usr``, ``/etc``, ``/proc``, ``/sys``,
  ``/dev``...), never writing there (``/dev/null``, the terminals and ``__pycache__`` folders aside).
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

#: The audit events that change the file system: for each, its path arguments as (index, index of the
#: ``dir_fd`` a relative path is relative to, or None; written or read). A symlink's or link's target is
#: neither read nor written: only the new name is.
WRITE_EVENTS = {
    "os.mkdir": ((0, 2, True),), "os.rename": ((0, 2, True), (1, 3, True)), "os.remove": ((0, 1, True),),
    "os.rmdir": ((0, 1, True),), "os.symlink": ((1, 2, True),), "os.link": ((1, 3, True),),
    "os.truncate": ((0, None, True),), "os.chmod": ((0, 2, True),), "os.chown": ((0, 3, True),),
    "os.utime": ((0, 3, True),), "shutil.copyfile": ((0, None, False), (1, None, True)),
    "shutil.copytree": ((0, None, False), (1, None, True)), "shutil.rmtree": ((0, None, True),),
    "shutil.move": ((0, None, True), (1, None, True)), "shutil.make_archive": ((0, None, True),),
    "shutil.unpack_archive": ((0, None, False), (1, None, True))}


class OutsideError(RuntimeError):
    """A test touched a path outside the folders it may use."""


def _roots(paths) -> tuple[str, ...]:
    """The real paths of ``paths`` (symlinks resolved), empty ones left out."""
    return tuple(sorted({os.path.realpath(str(p)) for p in paths if p}))


def _where(path, dir_fd=None) -> str | None:
    """Where ``path`` (str, bytes or PathLike; relative to ``dir_fd`` or the current folder) really is, or None
    when that cannot be known (a file descriptor, an unreadable ``dir_fd``)."""
    if path is None or isinstance(path, int):
        return None
    try:
        p = os.fsdecode(os.fspath(path))
    except TypeError:
        return None
    if not p:
        return None
    if not os.path.isabs(p) and isinstance(dir_fd, int) and dir_fd >= 0:
        try:
            p = os.path.join(os.readlink(f"/proc/self/fd/{dir_fd}"), p)
        except OSError:
            return None
    return os.path.realpath(p)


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
        paths = sysconfig.get_paths()
        # the virtual environment is the tests'; the interpreter's own installation is only read
        env = {sys.prefix, *(paths[k] for k in ("purelib", "platlib", "scripts", "data") if k in paths)}
        interpreter = {sys.base_prefix, sys.exec_prefix, *paths.values()}
        self.write_roots = _roots([temp_root, repo, *env, *declared_caches()])
        self.read_roots = _roots([*SYSTEM_READ, *interpreter, *self.write_roots])
        self.device_roots = _roots(DEVICE_WRITE)
        self.active = False
        self.violations: list[str] = []
        #: Shared session builds (tests/shared.py): read-only once built, writable while being built.
        self.read_only: set[str] = set()
        self.building: set[str] = set()
        #: The system's temporary folder before :func:`install` moved ``tempfile`` below ``temp_root``.
        self.system_temp = tempfile.gettempdir()

    def check(self, path, write: bool, what: str, dir_fd=None) -> None:
        """Refuse ``path`` when it is outside the roots (a file descriptor passes)."""
        if not self.active:
            return
        full = _where(path, dir_fd)
        if full is None:
            return
        if write:
            allowed = _under(full, self.write_roots + self.device_roots) or (
                "__pycache__" in full.split(os.sep) and _under(full, self.read_roots))
        else:
            allowed = _under(full, self.read_roots)
        if allowed:
            shared = tuple(self.read_only - self.building)
            if not (write and shared and _under(full, shared)) or _under(full, tuple(self.building)):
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
            if isinstance(path, (str, bytes)) and not os.path.isabs(path) and not _under(
                    os.path.realpath(os.getcwd()), self.read_roots):
                return  # os.open(name, dir_fd=...) (shutil.rmtree's) has no dir_fd in its event: unknowable here
            self.check(path, write, "open")
        elif event in WRITE_EVENTS:
            for i, fd_index, write in WRITE_EVENTS[event]:
                if i >= len(args) or not isinstance(args[i], (str, bytes, os.PathLike)):
                    continue
                dir_fd = args[fd_index] if fd_index is not None and fd_index < len(args) else None
                if event == "os.mkdir" and os.path.isdir(_where(args[i], dir_fd) or ""):
                    continue  # makedirs(exist_ok=True) over a folder that is there changes nothing
                self.check(args[i], write, event, dir_fd)


def _wrap(owner, name: str, guard: Guard, write: bool, arg: int = 0, static: bool = True) -> None:
    """Put a check of argument ``arg`` (a path) in front of ``owner.name``, a C++ entry point (a static
    method, or an instance method whose ``self`` is argument 0)."""
    original = getattr(owner, name, None)
    if original is None or getattr(original, "_hermetic", False):
        return

    def checked(*args, **kwargs):
        if len(args) > arg and isinstance(args[arg], (str, bytes, os.PathLike)):
            guard.check(args[arg], write, f"{getattr(owner, '__name__', owner)}.{name}")
        return original(*args, **kwargs)

    checked._hermetic = True
    checked.__doc__ = getattr(original, "__doc__", None)
    setattr(owner, name, staticmethod(checked) if static else checked)


def wrap_native(guard: Guard) -> None:
    """Checks in front of the C++ readers and writers that take a path without an audit event."""
    from pxr import Sdf, Usd

    for name in ("Open", "OpenMasked"):
        _wrap(Usd.Stage, name, guard, False)
    _wrap(Usd.Stage, "CreateNew", guard, True)
    _wrap(Usd.Stage, "Export", guard, True, arg=1, static=False)
    for name in ("FindOrOpen", "OpenAsAnonymous", "Find"):
        _wrap(Sdf.Layer, name, guard, False)
    _wrap(Sdf.Layer, "CreateNew", guard, True)
    _wrap(Sdf.Layer, "Export", guard, True, arg=1, static=False)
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
    os.chmod(scratch, 0o1777)  # sticky like /tmp (pipeline.find_workspace stops at sticky folders)
    tempfile.tempdir = scratch
    os.environ["TMPDIR"] = scratch  # the subprocesses' tempfile too
    sys.addaudithook(guard.audit)
    wrap_native(guard)
    return guard
