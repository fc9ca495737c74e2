"""The client of tests/cli_server.py: ``run(args, cwd)`` is ``python -m usdface.cli ARGS`` in a fresh process,
forked from a server that has already imported what every run imports (about 0.7 s saved a call).

The child gets this process's environment and the given folder; stdin is empty; its stdout and stderr come
back decoded as :func:`subprocess.run` with ``text=True`` decodes them. ``USDFACE_TEST_SUBPROCESS=1`` runs
every call as a real ``python -m usdface.cli`` instead (tests/test_forkcli.py checks the two agree).
"""

from __future__ import annotations

import atexit
import itertools
import json
import locale
import os
import pathlib
import subprocess
import sys
import threading

_HERE = pathlib.Path(__file__).resolve().parent
_lock = threading.Lock()
_server: subprocess.Popen | None = None
_count = itertools.count()


def _start(folder: pathlib.Path) -> subprocess.Popen:
    proc = subprocess.Popen([sys.executable, str(_HERE / "cli_server.py")], stdin=subprocess.PIPE,
                            stdout=subprocess.PIPE, stderr=None, text=True, cwd=str(folder), bufsize=1)
    line = proc.stdout.readline()
    if line.strip() != "ready":
        proc.kill()
        raise RuntimeError(f"tests/cli_server.py did not start: {line!r}")
    atexit.register(_stop, proc)
    return proc


def _stop(proc: subprocess.Popen) -> None:
    try:
        proc.stdin.close()
        proc.wait(timeout=10)
    except Exception:
        proc.kill()


def subprocess_run(args, cwd, timeout: float) -> subprocess.CompletedProcess:
    """``python -m usdface.cli ARGS`` as a real new process."""
    return subprocess.run([sys.executable, "-m", "usdface.cli", *map(str, args)], capture_output=True, text=True,
                          cwd=cwd, timeout=timeout)


def run(args, cwd, timeout: float, scratch: pathlib.Path) -> subprocess.CompletedProcess:
    """``python -m usdface.cli ARGS`` in ``cwd``, forked from the server; ``scratch`` is a folder for the
    child's captured output (this process's own, removed file by file). Raises
    :class:`subprocess.TimeoutExpired` as :func:`subprocess.run` does."""
    global _server
    argv = [str(a) for a in args]
    if os.environ.get("USDFACE_TEST_SUBPROCESS") == "1":
        return subprocess_run(argv, cwd, timeout)
    with _lock:
        if _server is None or _server.poll() is not None:
            scratch.mkdir(parents=True, exist_ok=True)
            _server = _start(scratch)
        n = next(_count)
        out, err = scratch / f"{os.getpid()}-{n}.out", scratch / f"{os.getpid()}-{n}.err"
        req = {"argv": argv, "cwd": str(cwd), "env": dict(os.environ), "stdout": str(out), "stderr": str(err),
               "timeout": float(timeout)}
        _server.stdin.write(json.dumps(req) + "\n")
        _server.stdin.flush()
        reply = _server.stdout.readline()
    if not reply:
        raise RuntimeError("tests/cli_server.py ended without a reply")
    reply = json.loads(reply)
    encoding = locale.getpreferredencoding(False)
    texts = []
    for path in (out, err):
        text = path.read_bytes().decode(encoding) if path.exists() else ""
        texts.append(text.replace("\r\n", "\n").replace("\r", "\n"))  # text mode's universal newlines
        path.unlink(missing_ok=True)
    full = [sys.executable, "-m", "usdface.cli", *argv]
    if reply["returncode"] == 197 and not any(texts):  # cli_server.SETUP_FAILED: the run never started
        raise RuntimeError(f"tests/cli_server.py could not start {argv!r} in {cwd} (a missing folder?)")
    if reply["timeout"]:
        raise subprocess.TimeoutExpired(full, timeout, output=texts[0], stderr=texts[1])
    return subprocess.CompletedProcess(full, reply["returncode"], texts[0], texts[1])
