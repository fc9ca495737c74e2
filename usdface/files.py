"""Files of every kind: atomic writes, hashes, output checks, the data shipped with the package.

The lowest floor with :mod:`usdface.errors`: it imports nothing else of usdface,
so that readers and writers of any format (USD layers, images, PLY, JSON) share
one way to write a file without ever leaving half of it behind.
"""

from __future__ import annotations

import contextlib
import errno
import hashlib
import importlib.resources
import os
import pathlib
import stat
from collections.abc import Iterable

from usdface.errors import UsdFaceError

#: The suffixes of USD layers usdface reads and writes (a usdz package is read by the commands that
#: render or package an asset: :data:`USD_READ_SUFFIXES`).
USD_SUFFIXES = (".usda", ".usdc", ".usd")
USD_READ_SUFFIXES = (*USD_SUFFIXES, ".usdz")


def resource_path(*parts: str) -> pathlib.Path:
    """Path of a data file shipped in the package, below ``usdface/resources/``.

    Found with :mod:`importlib.resources`, so it works from a wheel as from a
    source checkout, e.g. ``resource_path("base.usda")``.
    """
    return pathlib.Path(os.fspath(importlib.resources.files("usdface").joinpath("resources", *parts)))


def check_output_folder(folder: str | os.PathLike) -> pathlib.Path:
    """Check that ``folder`` (``""`` is the current folder) exists and is writable; return it."""
    folder = pathlib.Path(folder) if str(folder) else pathlib.Path(".")
    if not folder.is_dir():
        raise UsdFaceError("the folder does not exist", folder)
    if not os.access(folder, os.W_OK):
        raise UsdFaceError("the folder is not writable", folder)
    return folder


def check_build_folder(folder: str | os.PathLike, what: str = "the build folder") -> pathlib.Path:
    """Check a folder a command creates (``build -o``, ``demo -o``) before anything is made: a name that is
    not empty, no part of it longer than the file system allows, and not an existing file; return it."""
    if not str(folder).strip():  # "" is the current folder to pathlib: a build would write its state there
        raise UsdFaceError(f"-o: {what}'s name is empty")
    if any(c in str(folder) for c in "\n\r\x00"):
        raise UsdFaceError(f"-o: {what}'s name must be one line")
    folder = pathlib.Path(folder)
    if os.path.realpath(folder) == os.path.realpath(os.sep) or str(folder).startswith("//"):
        # "//" is the root to the file system but a network path to some libraries (USD could not write there)
        raise UsdFaceError(f"{what} must not be the file system's root", folder)
    real = pathlib.Path(os.path.realpath(folder))
    if ".usdface" in (*folder.parts, *real.parts):
        raise UsdFaceError(f"{what} is inside a .usdface/ folder, a build's own state: choose another folder",
                           folder)
    try:
        limit = os.pathconf(".", "PC_NAME_MAX")
    except (OSError, ValueError):
        limit = 255
    long = [part for part in folder.parts if len(os.fsencode(part)) > limit]
    if long:
        raise UsdFaceError(f"{what}'s name is too long ({len(os.fsencode(long[0]))} bytes in one part; at most "
                           f"{limit})", folder)
    try:
        exists, is_dir = folder.exists(), folder.is_dir()
    except OSError as exc:
        raise UsdFaceError(f"cannot use this name for {what} ({exc.strerror})", folder) from None
    if folder.is_symlink() and not exists:
        raise UsdFaceError(f"{what} is a symbolic link to nothing (or a loop of links)", folder)
    if exists and not is_dir:
        raise UsdFaceError(f"{what} is a file", folder)
    return folder


def check_output_file(path: str | os.PathLike, suffixes: Iterable[str] | None = None,
                      wrong_suffix: str | None = None, create_folder: bool = False) -> pathlib.Path:
    """Check an output file name before anything is computed: its suffix, that it is not a folder or a
    read-only file, and its folder (see :func:`check_output_folder`; created first with ``create_folder``).

    Parameters
    ----------
    suffixes : iterable of str, optional
        Allowed suffixes (``".usda"``, ...), compared case-insensitively; any when None.
    wrong_suffix : str, optional
        The message when the suffix is not allowed (default: the list of suffixes).
    """
    path = pathlib.Path(path)
    if suffixes is not None:
        suffixes = tuple(suffixes)
        if suffixes and path.suffix.lower() not in suffixes:
            raise UsdFaceError(wrong_suffix or f"the file name must end in one of {', '.join(suffixes)}", path)
    # The temporary file beside the output (temp_name) must fit the file system's name limit too.
    # the longest name written beside it: the journal's temporary name (journal-NAME.json + the temp mark)
    longest = len(os.fsencode(path.name)) + len(TEMP_MARK) + 40
    try:
        limit = os.pathconf(path.parent if str(path.parent) and path.parent.is_dir() else ".", "PC_NAME_MAX")
    except (OSError, ValueError):
        limit = 255
    if longest > limit:
        raise UsdFaceError(f"the file name is too long ({len(os.fsencode(path.name))} bytes; at most "
                           f"{limit - len(TEMP_MARK) - 40} leave room for the temporary files written beside it)", path)
    try:
        st = os.stat(path)  # through links: what a write would replace
    except FileNotFoundError:
        st = None  # a new file (or a link to one)
    except OSError as exc:
        if exc.errno == errno.ELOOP:
            raise UsdFaceError("is a symbolic link that loops: choose another output name", path) from None
        raise UsdFaceError(f"cannot use this output name ({exc.strerror})", path) from None
    if st is not None and stat.S_ISDIR(st.st_mode):
        raise UsdFaceError("the output is a folder, not a file name", path)
    if st is not None and not stat.S_ISREG(st.st_mode):
        kind = "a FIFO (named pipe)" if stat.S_ISFIFO(st.st_mode) else "a device or socket"
        raise UsdFaceError(f"the output is {kind}, not a regular file: usdface writes files (choose another "
                           "output name)", path)
    if create_folder and str(path.parent):
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise UsdFaceError(f"cannot create the folder ({exc.strerror})", path.parent) from None
    check_output_folder(path.parent)
    if path.exists() and not os.access(path, os.W_OK):
        raise UsdFaceError("the output exists and cannot be replaced (read-only)", path)
    return path



def same_file(a, b) -> bool:
    """Whether writing ``a`` would replace the file ``b`` (the same real path, or a hard link to it)."""
    if os.path.realpath(os.fspath(a)) == os.path.realpath(os.fspath(b)):
        return True
    try:
        return os.path.samefile(a, b)
    except (OSError, ValueError):
        return False


def check_not_an_input(outputs: Iterable, reads: Iterable, named: Iterable = ()) -> None:
    """Refuse to write any of ``outputs`` over a file of ``reads`` (every file a command reads: its inputs
    and what they pull in), symlinks and hard links seen through, or where an input names a file that does
    not exist yet (``named``: the product would be read by what it is made from).

    Raises
    ------
    UsdFaceError
        Naming the output and the input it would overwrite.
    """
    reads = list(reads)
    real = {os.path.realpath(os.fspath(r)): r for r in reads}
    inodes = None  # (device, inode) of every file read, made once when an existing output needs it
    for out in outputs:
        hit = real.get(os.path.realpath(os.fspath(out)))
        if hit is None and os.path.exists(out):  # a hard link has another path: compare the inodes
            if inodes is None:
                inodes = {}
                for r in reads:
                    with contextlib.suppress(OSError, ValueError):
                        st = os.stat(r)
                        inodes[(st.st_dev, st.st_ino)] = r
            with contextlib.suppress(OSError, ValueError):
                st = os.stat(out)
                hit = inodes.get((st.st_dev, st.st_ino))
        if hit is not None:
            raise UsdFaceError(f"the output would overwrite the input {hit} (a file this command reads; "
                               f"choose another output name)", out)
    names = {os.path.realpath(os.fspath(n)) for n in named}
    for out in outputs:
        if os.path.realpath(os.fspath(out)) in names:
            raise UsdFaceError("an input names this file, which does not exist yet: written here, it would be read "
                               "by the input it is made from (a cycle); choose another output name", out)

#: The largest input file read without the caller raising the cap (``max_bytes``): readers
#: hold a file in memory, and a file this large is far beyond any face scan.
DEFAULT_MAX_BYTES = 4 << 30


def fmt_bytes(n: int) -> str:
    """A byte count for messages: ``812 bytes``, ``3.2 MB``, ``4.3 GB``."""
    n = int(n)
    if n < 1000:
        return f"{n} byte{'s' if n != 1 else ''}"
    for unit, scale in (("kB", 1e3), ("MB", 1e6), ("GB", 1e9), ("TB", 1e12)):
        if n < scale * 1000 or unit == "TB":
            return f"{n / scale:.3g} {unit}"
    raise AssertionError  # unreachable


def _check_stat(st: os.stat_result, path, max_bytes: int | None) -> None:
    mode = st.st_mode
    if stat.S_ISDIR(mode):
        raise UsdFaceError("is a folder, not a file", path)
    if stat.S_ISFIFO(mode):
        raise UsdFaceError("is a FIFO (named pipe), not a regular file: save the data to a file first", path)
    if stat.S_ISCHR(mode) or stat.S_ISBLK(mode):
        raise UsdFaceError("is a device, not a regular file", path)
    if stat.S_ISSOCK(mode):
        raise UsdFaceError("is a socket, not a regular file", path)
    if not stat.S_ISREG(mode):
        raise UsdFaceError("is not a regular file", path)
    # USDFACE_ALLOW_LARGE=1 (usdface.contract.ALLOW_LARGE_ENV) lifts every size limit deliberately.
    lifted = os.environ.get("USDFACE_ALLOW_LARGE") == "1"
    cap = None if lifted else DEFAULT_MAX_BYTES if max_bytes is None else int(max_bytes)
    if cap is None:
        return
    if st.st_size > cap:
        raise UsdFaceError(f"the file is {fmt_bytes(st.st_size)}, over the {fmt_bytes(cap)} limit for this input "
                           f"(set USDFACE_ALLOW_LARGE=1 to read it anyway)", path)


def _os_error(e: OSError, path) -> UsdFaceError:
    if isinstance(e, FileNotFoundError):
        return UsdFaceError("no such file", path)
    if isinstance(e, IsADirectoryError):
        return UsdFaceError("is a folder, not a file", path)
    if isinstance(e, PermissionError):
        return UsdFaceError("cannot read the file: permission denied", path)
    return UsdFaceError(f"cannot read the file: {e.strerror or e}", path)


def check_input_file(path: str | os.PathLike, max_bytes: int | None = None, *,
                     suffixes: Iterable[str] = ()) -> os.stat_result:
    """Check that ``path`` is a regular, readable file of at most ``max_bytes`` bytes (with one of
    ``suffixes``, lower case with the dot, when given), before anything reads it.

    For inputs that another library opens (USD, OpenImageIO): it stats the path without
    opening it, so a FIFO never blocks and a device is never read.

    Parameters
    ----------
    path : str or os.PathLike
    max_bytes : int or None
        The size cap; None is :data:`DEFAULT_MAX_BYTES`. A caller that expects larger
        files raises it deliberately.
    suffixes : iterable of str, optional

    Returns
    -------
    os.stat_result
        The file's status (size in ``st_size``).

    Raises
    ------
    UsdFaceError
        Missing, a folder, FIFO, device or socket, unreadable, or over the cap.
    """
    try:
        st = os.stat(path)
    except (OSError, ValueError) as e:      # ValueError: a NUL byte in the path
        raise (_os_error(e, path) if isinstance(e, OSError) else UsdFaceError("invalid file name", path)) from None
    _check_stat(st, path, max_bytes)
    if not os.access(path, os.R_OK):
        raise UsdFaceError("cannot read the file: permission denied", path)
    suffixes = tuple(suffixes)
    if suffixes and pathlib.Path(path).suffix.lower() not in suffixes:
        raise UsdFaceError(f"must be a {'/'.join(suffixes)} file", path)
    return st


def read_bytes(path: str | os.PathLike, max_bytes: int | None = None) -> bytes:
    """A regular file's bytes, after the checks of :func:`check_input_file`.

    The file is opened without blocking and checked on the open descriptor (so a FIFO
    does not hang, a device such as ``/dev/zero`` is not read, and a file swapped after
    the check is still checked), then read up to the size it had.
    """
    try:
        fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK | os.O_NOCTTY | getattr(os, "O_CLOEXEC", 0))
    except ValueError:
        raise UsdFaceError("invalid file name", path) from None
    except OSError as e:
        raise _os_error(e, path) from None
    try:
        st = os.fstat(fd)
        _check_stat(st, path, max_bytes)
        with os.fdopen(fd, "rb", closefd=False) as f:
            return f.read(st.st_size)
    except OSError as e:
        raise _os_error(e, path) from None
    finally:
        os.close(fd)


#: Marks usdface's temporary files: ``.NAME.usdface~PID-RANDOM.SUFFIX``.
TEMP_MARK = ".usdface~"


def temp_name(final: str | os.PathLike) -> pathlib.Path:
    """A temporary file name beside ``final``: hidden, the same suffix (USD and OpenImageIO choose the
    format by suffix), with the writer's process id so that a later run can remove what a killed
    one left (see :func:`stale_temps`)."""
    final = pathlib.Path(final)
    return final.with_name(f".{final.stem}{TEMP_MARK}{os.getpid()}-{os.urandom(4).hex()}{final.suffix}")


def stale_temps(folder: str | os.PathLike) -> list[pathlib.Path]:
    """usdface's temporary files in ``folder`` whose writing process is gone."""
    folder = pathlib.Path(folder)
    out = []
    if not folder.is_dir():
        return out
    for tmp in folder.glob(f".*{TEMP_MARK}*"):
        pid = tmp.name.split(TEMP_MARK, 1)[1].split("-", 1)[0]
        if pid.isdigit() and int(pid) != os.getpid() and _alive(int(pid)):
            continue
        out.append(tmp)
    return out


def remove_stale_temps(folders) -> list[pathlib.Path]:
    """Remove :func:`stale_temps` (temporary files of dead runs) from each of ``folders``; returns what went."""
    removed = []
    for folder in {pathlib.Path(f) for f in folders}:
        for tmp in stale_temps(folder):
            with contextlib.suppress(OSError):
                tmp.unlink()
                removed.append(tmp)
    return removed


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike):
    """Yield a temporary file name beside ``path`` (same extension); rename it onto ``path`` on success.

    On any exception (including KeyboardInterrupt) the temporary file is
    removed and ``path`` is left as it was.
    """
    path = pathlib.Path(path)
    tmp = temp_name(path)
    try:
        yield pathlib.Path(tmp)
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise


def file_sha256(path: str | os.PathLike) -> str:
    """SHA-256 of a file's bytes, as hex."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()
