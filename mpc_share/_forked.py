"""Two or more independent byte-producing tasks at once, in this process and in forked
children (POSIX), for short jobs where a worker pool would cost more to start than the
work itself: the identification command draws its two figures this way, and the window
check refits its windows.

A child inherits everything already imported and computed, runs its tasks, writes the
bytes to a pipe and leaves with ``os._exit`` (no cleanup handlers of the parent run in
it). A child that fails, or a platform without ``fork``, only costs time: its tasks are
run again here, so the results are the same either way. With other Python threads alive
the tasks run one after another (see :func:`can_fork`).
"""

from __future__ import annotations

import contextlib
import os
import pickle
import signal
import threading
import warnings
from collections.abc import Callable, Iterator, Mapping

__all__ = ["MAX_TASKS", "can_fork", "run_forked", "Prepared", "Started", "start_forked"]

MAX_TASKS = 255
"""Most tasks one :func:`run_forked` call takes (a task's number is one byte of its
queue)."""


def run_forked(tasks: Mapping[str, Callable[[], bytes]]) -> dict[str, bytes]:
    """Run ``tasks`` (name → callable returning bytes) concurrently; same order back.

    This process and one forked child per further CPU (no more processes than tasks)
    take the tasks, in the order given, from one queue, each the next one as soon as it
    is free: give the longest first. Where the platform cannot fork or has one CPU they
    run here one after another. Only for tasks that touch no shared resource (files,
    sockets, threads' locks).

    One queue rather than a child per task: on a machine with fewer cores than tasks,
    processes beyond the cores only add forks, copied pages and switches between them
    (six window refits and their information shares took 0.2 s of CPU more, one child
    each, than one after another; 2 cores).
    """
    names = list(tasks)
    if len(names) > MAX_TASKS:
        raise ValueError(f"run_forked: {len(names)} tasks, at most {MAX_TASKS}")
    workers = min(len(names), os.cpu_count() or 1)
    if workers < 2 or not can_fork():
        return {name: tasks[name]() for name in names}
    # The queue: a pipe holding each task's number, one byte each, written whole before
    # any process reads it (a pipe's buffer holds far more than MAX_TASKS bytes). A read
    # of one byte from a pipe is atomic: each number is taken by one process only.
    queue, feed = os.pipe()
    try:
        os.write(feed, bytes(range(len(names))))
    finally:
        os.close(feed)
    ordered = [tasks[name] for name in names]
    children: list[tuple[int, int]] = []
    results: dict[int, bytes] = {}
    try:
        for _ in range(workers - 1):
            children.append(_fork(lambda: pickle.dumps(
                {k: ordered[k]() for k in _taken(queue)})))
        for k in _taken(queue):
            results[k] = ordered[k]()
        while children:
            pid, fd = children.pop()
            done = _collected(pid, fd)
            if done:
                results.update(pickle.loads(done))
    finally:
        os.close(queue)
        for pid, fd in children:  # this process's task failed: leave nothing behind
            os.close(fd)
            _end(pid)
    # What a failed child had taken is run here.
    return {name: results[k] if k in results else ordered[k]()
            for k, name in enumerate(names)}


def _taken(queue: int) -> Iterator[int]:
    """The task numbers this process takes from ``queue``, one at a time, until none is
    left."""
    while taken := os.read(queue, 1):
        yield taken[0]


def _collected(pid: int, fd: int) -> bytes | None:
    """The bytes the child ``pid`` wrote to ``fd`` (then reaped), None if it failed."""
    try:
        with os.fdopen(fd, "rb") as pipe:
            data = pipe.read()
    finally:
        _, status = os.waitpid(pid, 0)
    return data if os.waitstatus_to_exitcode(status) == 0 else None


class Started:
    """A task started in a forked child (or to be run here when it cannot be): its
    :meth:`result` waits for it. Other work goes on in this process meanwhile."""

    def __init__(self, task: Callable[[], bytes]) -> None:
        self._task = task
        self._child = _fork(task) if can_fork() else None

    def result(self) -> bytes:
        """The task's bytes: the child's, or (no child, or it failed) run here now."""
        if self._child is None:
            return self._task()
        pid, fd = self._child
        self._child = None
        data = _collected(pid, fd)
        return data if data is not None else self._task()

    def cancel(self) -> None:
        """End the child without its result (nothing is left behind)."""
        if self._child is not None:
            pid, fd = self._child
            self._child = None
            os.close(fd)
            _end(pid)


class Prepared:
    """A forked child that gets ready now and serves one request later.

    The child runs ``prepare()`` at once (e.g. imports and warm-ups that take a core for
    a while), then waits for the request bytes; :meth:`request` sends them and returns
    ``serve(request)`` as the child computed it. Where the platform cannot fork, or the
    child fails, ``serve`` runs here instead: the result is the same either way.
    Call :meth:`cancel` when no request will come (it ends the child).
    """

    def __init__(self, prepare: Callable[[], None], serve: Callable[[bytes], bytes]) -> None:
        self._serve = serve
        self._child: tuple[int, int, int] | None = None
        self._request: bytes | None = None
        if not can_fork():
            return
        request_r, request_w = os.pipe()
        result_r, result_w = os.pipe()
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", DeprecationWarning)  # as in _fork
            pid = os.fork()
        if pid == 0:
            code = 1
            try:
                os.close(request_w)
                os.close(result_r)
                prepare()
                with os.fdopen(request_r, "rb") as pipe:
                    request = pipe.read()
                if request:  # empty: the parent closed the pipe without a request
                    with os.fdopen(result_w, "wb") as pipe:
                        pipe.write(serve(request))
                code = 0
            finally:
                os._exit(code)
        os.close(request_r)
        os.close(result_w)
        self._child = (pid, request_w, result_r)

    def request(self, data: bytes) -> bytes:
        """``serve(data)``, computed by the prepared child (or here, without one)."""
        self.send(data)
        return self.receive()

    def send(self, data: bytes) -> None:
        """Give the child its request (it starts on it at once); :meth:`receive` collects
        the answer. Other work goes on here meanwhile."""
        if self._request is not None:
            raise RuntimeError("Prepared: a request was already sent")
        self._request = data
        if self._child is not None:
            # A child that is gone breaks the pipe: :meth:`receive` then serves here. (The
            # file object closes the descriptor, however the block ends.)
            with contextlib.suppress(OSError), os.fdopen(self._child[1], "wb") as pipe:
                pipe.write(data)

    def receive(self) -> bytes:
        """The answer to the request :meth:`send` gave."""
        if self._request is None:
            raise RuntimeError("Prepared: no request was sent")
        data, self._request = self._request, None
        if self._child is None:
            return self._serve(data)
        pid, _, result_r = self._child
        self._child = None
        result = b""
        try:
            with contextlib.suppress(OSError), os.fdopen(result_r, "rb") as pipe:
                result = pipe.read()
        finally:
            _, status = os.waitpid(pid, 0)
        return result if result and os.waitstatus_to_exitcode(status) == 0 \
            else self._serve(data)

    def cancel(self) -> None:
        """End the child without a request (nothing is left behind)."""
        if self._child is not None:
            pid, request_w, result_r = self._child
            self._child = None
            # The request's end is already closed once a request was sent.
            for fd in (result_r,) if self._request is not None else (request_w, result_r):
                with contextlib.suppress(OSError):
                    os.close(fd)
            _end(pid)


def _end(pid: int) -> None:
    """Kill the child ``pid`` and reap it (nothing to do for one already collected)."""
    try:
        os.kill(pid, signal.SIGKILL)
        os.waitpid(pid, 0)
    except (ProcessLookupError, ChildProcessError):
        pass


def start_forked(task: Callable[[], bytes]) -> Started:
    """Start ``task`` (a callable returning bytes) in a forked child where
    :func:`can_fork`; :meth:`Started.result` collects it (or runs it here)."""
    return Started(task)


def can_fork() -> bool:
    """Whether :func:`run_forked` runs its tasks concurrently here: POSIX, ≥ 2 CPUs, and
    no other Python thread (one could hold a lock, of matplotlib's font cache say, that
    the child would then wait for forever; a notebook kernel has such threads)."""
    return (hasattr(os, "fork") and (os.cpu_count() or 1) >= 2
            and threading.active_count() == 1)


def _fork(task: Callable[[], bytes]) -> tuple[int, int]:
    """(pid, read end of its pipe) of a child running ``task``."""
    read_fd, write_fd = os.pipe()
    with warnings.catch_warnings():
        # Python 3.12+ warns on any fork of a process with threads (here: idle solver
        # threads); the child only runs ``task`` and never waits on their locks.
        warnings.simplefilter("ignore", DeprecationWarning)
        pid = os.fork()
    if pid == 0:
        code = 1
        try:
            os.close(read_fd)
            data = task()
            with os.fdopen(write_fd, "wb") as pipe:
                pipe.write(data)
            code = 0
        finally:
            os._exit(code)
    os.close(write_fd)
    return pid, read_fd
