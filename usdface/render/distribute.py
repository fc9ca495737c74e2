"""Frames of a range as tasks on a Dask ``distributed`` cluster (``usdface render --workers / --scheduler``).

Dask does the scheduling: one task per frame, submitted at once; a task whose worker dies
(killed, out of memory) is rescheduled on another worker by the scheduler itself, up to its
``distributed.scheduler.allowed-failures`` (3 by default), after which the frame fails with
``KilledWorker``. usdface adds no retries of its own: a task that *raises* (a bad stage) fails the
render at once, as the serial render would.

What a task returns is small (a few numbers); the frames' pictures are written by the workers
themselves, to the temporary paths the runner gave the stage, so the workers must see the output
folder at the same path as the client (one machine for ``--workers``; a shared filesystem for
``--scheduler``). A task writes its picture under a name of its own and renames it onto the temporary
path, so an attempt killed mid-write never leaves a half-written file where the runner commits from,
and a second attempt of the same frame (Dask may run a task twice when it lost track of a worker)
writes the same pixels under the same name.

This module imports ``distributed`` only when called; the serial render never imports it.
"""

from __future__ import annotations

import os
import time
from typing import Callable, Sequence

from usdface.errors import UsdFaceError

#: Seconds to wait for an existing scheduler (``--scheduler``) to answer.
CONNECT_TIMEOUT = 10


def _client(workers: int, scheduler: str):
    """A ``distributed.Client`` on a new ``LocalCluster`` (``workers`` processes, one thread each) or on
    the scheduler at ``scheduler``; returns (client, cluster or None)."""
    import logging

    try:
        from distributed import Client, LocalCluster
    except ImportError as e:  # pragma: no cover - distributed is a dependency
        raise UsdFaceError(f"--workers/--scheduler need Dask's distributed package ({e})") from None
    if scheduler:
        try:
            return Client(scheduler, timeout=CONNECT_TIMEOUT, set_as_default=False), None
        except (OSError, TimeoutError, ValueError) as e:
            why = str(e).splitlines()[0] if str(e) else type(e).__name__
            raise UsdFaceError(f"--scheduler {scheduler}: no Dask scheduler answered ({why[:160]})") from None
    try:
        cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, dashboard_address=None,
                               silence_logs=logging.ERROR)
    except Exception as e:  # e.g. no processes can be started here
        raise UsdFaceError(f"--workers {workers}: could not start a local Dask cluster "
                           f"({type(e).__name__}: {str(e).splitlines()[0][:160] if str(e) else ''})") from None
    return Client(cluster, set_as_default=False), cluster


def run(fn: Callable, jobs: Sequence, labels: Sequence[str], *, workers: int = 0, scheduler: str = "",
        log: Callable[[str], None] = print, progress: Callable[[], None] | None = None) -> list:
    """``[fn(job) for job in jobs]``, each call a task on a Dask cluster; results in the order of ``jobs``.

    ``fn`` and the jobs must pickle (``fn`` a module-level function the workers can import). ``log``
    gets one line per finished task (``labels[i]``, the worker, the count done); ``progress`` is called
    once per finished task too (a progress bar). A task that raises re-raises here (a
    :class:`UsdFaceError` as itself) after the other tasks are cancelled; a task whose workers died
    more often than the scheduler allows is a one-line :class:`UsdFaceError`.
    """
    from distributed import as_completed
    from distributed.client import FutureCancelledError

    try:
        from distributed.scheduler import KilledWorker
    except ImportError:  # pragma: no cover - older distributed
        from distributed import KilledWorker

    client, cluster = _client(workers, scheduler)
    token = os.urandom(4).hex()  # keys of their own on a scheduler shared with other clients
    try:
        where = scheduler or f"a local cluster of {workers} worker process{'es' if workers != 1 else ''}"
        log(f"render: {len(jobs)} frame{'s' if len(jobs) != 1 else ''} on {where}")
        futures = [client.submit(fn, job, key=f"usdface-render-{token}-{i}", pure=False) for i, job in enumerate(jobs)]
        index = {f.key: i for i, f in enumerate(futures)}
        results = [None] * len(jobs)
        t0 = time.perf_counter()
        done = 0
        try:
            for fut in as_completed(futures, loop=client.loop):
                i = index[fut.key]
                try:
                    results[i] = fut.result()
                except KilledWorker:
                    raise UsdFaceError(f"{labels[i]}: its Dask workers died while rendering it, more often than "
                                       "the scheduler's allowed-failures; nothing was written") from None
                except FutureCancelledError:
                    raise UsdFaceError(f"{labels[i]}: the Dask scheduler cancelled the task (it was shut down?); "
                                       "nothing was written") from None
                done += 1
                worker = results[i].get("worker", "?") if isinstance(results[i], dict) else "?"
                log(f"render: {labels[i]} done ({done}/{len(jobs)}, {time.perf_counter() - t0:.1f} s, {worker})")
                if progress is not None:
                    progress()
        except BaseException:
            client.cancel(futures)
            raise
        return results
    finally:
        client.close()
        if cluster is not None:
            cluster.close()


def worker_name() -> str:
    """The Dask worker running this task (its address), or ``"local"`` outside one."""
    import sys

    if "distributed" not in sys.modules:  # the serial render: never import Dask for a name
        return "local"
    try:
        from distributed import get_worker

        return str(get_worker().address)
    except ValueError:
        return "local"
