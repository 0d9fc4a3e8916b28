"""The engine of every batch: independent tasks on a process pool or a Dask cluster.

Batch identification (:mod:`mpc_share.identification._batch`) and simulation sweeps
(:mod:`mpc_share.sweep`) hand it a module-level function and one argument tuple per task;
it yields the results as they complete, in completion order. The callers keep what
makes their batches resumable (results written as they arrive, done tasks skipped).

Interruptions: the tasks run in worker processes (one even for ``jobs = 1``) that ignore
SIGINT, so Ctrl-C reaches only the parent, which terminates them (closing the iterator
does it too). Workers poll their parent and exit within :data:`ORPHAN_POLL_S` seconds when
it dies (even by SIGKILL), so none is left behind. :class:`SigintFlag` remembers a SIGINT
that native code swallowed.
"""

from __future__ import annotations

import os
import signal
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from typing import Any

from mpc_share._options import option

__all__ = ["ORPHAN_POLL_S", "DASK_CONNECT_TIMEOUT_S", "TaskRunner", "task_runner",
           "dask_client", "SigintFlag"]

# How often a worker checks that its parent is alive, s.
ORPHAN_POLL_S = 0.5
# How long to wait for a Dask scheduler before giving up, s.
DASK_CONNECT_TIMEOUT_S = 5

# run(function, tasks) -> results as they complete (a generator: close() stops the workers).
TaskRunner = Callable[[Callable[..., Any], Sequence[tuple]], Iterator[Any]]


def _watch_parent(parent: int) -> None:
    while True:
        time.sleep(ORPHAN_POLL_S)
        if os.getppid() != parent:
            os._exit(1)  # the parent died: nobody will read our result


def _worker_init(parent: int) -> None:
    """Pool worker set-up: SIGINT is the parent's to handle (it terminates the workers),
    and a watchdog thread ends the worker when its parent is gone (even by SIGKILL)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    threading.Thread(target=_watch_parent, args=(parent,), daemon=True,
                     name="mpc-share-parent-watch").start()


def _terminate(pool: ProcessPoolExecutor) -> None:
    processes = list(getattr(pool, "_processes", {}).values())
    for process in processes:
        if process.is_alive():
            process.terminate()
    for process in processes:
        process.join(timeout=5)
    pool.shutdown(wait=False, cancel_futures=True)


def _local_runner(jobs: int) -> TaskRunner:
    def run(function: Callable[..., Any], tasks: Sequence[tuple]) -> Iterator[Any]:
        if not tasks:
            return
        # Even one job runs in a worker process: the parent alone handles SIGINT and ends
        # the tasks by terminating their processes, so that an interruption never reaches
        # native code (IPOPT would turn it into a failed fit and a warning on stderr).
        pool = ProcessPoolExecutor(max_workers=max(jobs, 1), initializer=_worker_init,
                                   initargs=(os.getpid(),))
        try:
            pending: set[Future] = {pool.submit(function, *task) for task in tasks}
            while pending:
                done, pending = wait(pending, return_when=FIRST_COMPLETED)
                for future in done:
                    yield future.result()
        except BaseException:
            _terminate(pool)
            raise
        pool.shutdown(wait=True)
    return run


def dask_client(address: str, jobs: int):
    """A connected Dask client and its local cluster (``None`` for a remote scheduler).

    ``address`` is ``"local"`` (a ``LocalCluster`` of ``jobs`` single-threaded worker
    processes) or a scheduler address; ``ValueError`` when Dask is missing or the scheduler
    is unreachable within :data:`DASK_CONNECT_TIMEOUT_S` s.
    """
    try:
        from distributed import Client, LocalCluster
    except ImportError:
        raise ValueError(f"{option('dask')} needs the optional extra: pip install "
                         "'mpc-share[dask]'") from None
    if address == "local":
        import logging

        # Workers that lose the scheduler while the cluster shuts down log a heartbeat
        # error with a traceback: noise once the results are in.
        cluster = LocalCluster(n_workers=max(jobs, 1), threads_per_worker=1,
                               processes=True, dashboard_address=None,
                               silence_logs=logging.CRITICAL)
        return Client(cluster), cluster
    try:
        return Client(address, timeout=f"{DASK_CONNECT_TIMEOUT_S}s"), None
    except (OSError, TimeoutError, ValueError, TypeError) as exc:
        raise ValueError(f"{option('dask')} {address}: cannot reach a Dask scheduler there within "
                         f"{DASK_CONNECT_TIMEOUT_S} s ({type(exc).__name__}); give "
                         "'local' or a reachable address like tcp://HOST:8786") from None


def _dask_runner(client, cluster) -> TaskRunner:
    def run(function: Callable[..., Any], tasks: Sequence[tuple]) -> Iterator[Any]:
        from distributed import as_completed

        try:
            futures = [client.submit(function, *task, pure=False) for task in tasks]
            for future in as_completed(futures):
                yield future.result()
        finally:
            client.close()
            if cluster is not None:
                cluster.close()
    return run


def task_runner(jobs: int = 1, client=None, cluster=None) -> TaskRunner:
    """The runner of a batch: a local pool of ``jobs`` processes, or the Dask ``client``
    (from :func:`dask_client`; closed, with its ``cluster``, when the run ends).

    A task that needs process settings (the identification's solver threads) sets them
    itself, explicitly: the workers' environment is the parent's.
    """
    if client is not None:
        return _dask_runner(client, cluster)
    return _local_runner(jobs)


class SigintFlag:
    """Remembers a SIGINT even when the code it interrupted swallowed the exception
    (IPOPT turns a ``KeyboardInterrupt`` in its callbacks into a failed solve).

    Use as a context manager around the loop over a runner's results; check ``seen``.
    """

    def __init__(self) -> None:
        self.seen = False
        self._previous: Any = None

    def __enter__(self) -> SigintFlag:
        if threading.current_thread() is threading.main_thread():
            self._previous = signal.getsignal(signal.SIGINT)
            signal.signal(signal.SIGINT, self._handle)
        return self

    def _handle(self, signum: int, frame: Any) -> None:
        self.seen = True
        if callable(self._previous):  # e.g. the CLI's, which remembers it too
            self._previous(signum, frame)
        raise KeyboardInterrupt

    def __exit__(self, *exc: object) -> None:
        if self._previous is not None:
            signal.signal(signal.SIGINT, self._previous)
