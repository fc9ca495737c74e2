"""A fork server for the tests' command-line runs (tests/conftest.py ``run_cli``): ``python -m usdface.cli``
costs about 0.7 s of start-up a call (importing pxr, numpy, scipy and every stage to build the parser), and the
suite runs the command line a couple of hundred times. This process imports, once, what every ``usdface`` run
imports before it reads its arguments (``usdface.cli`` and its parser, numpy) and what every command then
imports (pxr's Usd, Sdf and UsdGeom), and forks one child per run: each child is a process of its own (its own
globals, signal handlers, file descriptors, exit status), so a run sees what a fresh ``python -m usdface.cli
ARGS`` sees, less the start-up. What a fork cannot give a run: what Python and pxr read from the environment
at their start-up (``PYTHON*`` variables such as ``PYTHONHASHSEED``, so every child has the server's hash
seed; ``PXR_PLUGINPATH_NAME``) is the server's, from the worker's environment when it started. A test that
needs those, or compares two runs for hash-order effects, runs ``forkcli.subprocess_run``.

Protocol: one JSON request a line on stdin (``argv``, ``cwd``, ``env``, ``stdout`` and ``stderr`` file paths,
``timeout`` seconds); one JSON reply a line on stdout (``returncode``, negative for a signal as in
:mod:`subprocess`, or ``timeout``: true, the child killed). End of stdin ends the server.
"""

from __future__ import annotations

import json
import os
import select
import signal
import sys


#: The child's status when it could not set itself up (folder, files): the client raises instead of reporting
#: a run that never happened.
SETUP_FAILED = 197


def _child(req: dict) -> None:
    """In the forked child: the request's environment, folder and files, then ``usdface.cli.main``; never
    returns (``os._exit`` with the status a Python process would exit with)."""
    code = SETUP_FAILED
    try:
        os.environ.clear()
        os.environ.update(req["env"])
        import tempfile

        tempfile.tempdir = None  # re-read TMPDIR from the request's environment
        os.chdir(req["cwd"])
        null = os.open(os.devnull, os.O_RDONLY)
        out = os.open(req["stdout"], os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
        err = os.open(req["stderr"], os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
        for fd, target in ((null, 0), (out, 1), (err, 2)):
            os.dup2(fd, target)
            os.close(fd)
        # fresh text streams on the new descriptors, as a new interpreter makes them
        sys.stdin = sys.__stdin__ = open(0, "r", closefd=False)
        sys.stdout = sys.__stdout__ = open(1, "w", buffering=-1, closefd=False)
        sys.stderr = sys.__stderr__ = open(2, "w", buffering=1, errors="backslashreplace", closefd=False)
        sys.argv = [cli.__file__, *req["argv"]]
        sys.path[0] = os.getcwd()  # `python -m` puts the current folder first
        code = 1
        try:
            code = cli.main(req["argv"])
            code = 0 if code is None else code
        except SystemExit as exc:  # argparse's exit, or a sys.exit in a stage: what the interpreter does with it
            if exc.code is None:
                code = 0
            elif isinstance(exc.code, int):
                code = exc.code
            else:
                print(exc.code, file=sys.stderr)
                code = 1
        except BaseException:  # an uncaught exception: the interpreter's traceback and status 1
            import traceback

            traceback.print_exc()
            code = 1
        import atexit
        import threading

        threading._shutdown()  # the interpreter joins non-daemon threads, then runs the exit functions
        atexit._run_exitfuncs()
    finally:
        try:
            sys.stdout.flush()
            sys.stderr.flush()
        finally:
            os._exit(int(code) & 0xFF)


def _serve() -> None:
    reply = sys.stdout
    for line in sys.stdin:
        req = json.loads(line)
        pid = os.fork()
        if pid == 0:
            _child(req)
        fd = os.pidfd_open(pid)
        ready, _, _ = select.select([fd], [], [], float(req["timeout"]))
        timed_out = not ready
        if timed_out:
            os.kill(pid, signal.SIGKILL)
        _, status = os.waitpid(pid, 0)
        os.close(fd)
        code = os.waitstatus_to_exitcode(status)
        reply.write(json.dumps({"returncode": code, "timeout": timed_out}) + "\n")
        reply.flush()


if __name__ == "__main__":
    from usdface import cli

    cli.build_parser()  # imports every stage's module, as each run's parser does before it reads its arguments
    from pxr import Sdf, Usd, UsdGeom  # noqa: F401  (every command's first use of USD)
    sys.stdout.write("ready\n")
    sys.stdout.flush()
    _serve()
