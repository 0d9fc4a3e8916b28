"""Where and how a timed benchmark runs: CPU model, core pinning, SCHED_FIFO."""

from __future__ import annotations

import os
import platform
from pathlib import Path

__all__ = ["PAUSE_US", "REALTIME_PRIORITY", "Pinned", "cpu_model", "first_cores",
           "realtime_available", "schedule"]


def cpu_model() -> str:
    """The CPU model name from ``/proc/cpuinfo`` (else :func:`platform.processor`)."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.lower().startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def first_cores(count: int) -> set[int]:
    """The first ``count`` cores this process may run on."""
    allowed = sorted(os.sched_getaffinity(0))
    return set(allowed[:count])


REALTIME_PRIORITY = 10
# Slept after every timed step (Python and C), as a periodic controller leaves the core
# to other work between steps; it also keeps a SCHED_FIFO run under the kernel's
# real-time throttling (95 % of each second), which would otherwise stall it for 50 ms.
PAUSE_US = 1000


def realtime_available() -> bool:
    """Whether this process may switch itself to ``SCHED_FIFO`` (root or CAP_SYS_NICE)."""
    try:
        saved = os.sched_getscheduler(0), os.sched_getparam(0)
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(REALTIME_PRIORITY))
        os.sched_setscheduler(0, saved[0], saved[1])
        return True
    except (OSError, AttributeError):
        return False


def schedule(cores: set[int], realtime: bool) -> None:
    """Pin this process to ``cores`` and, with ``realtime``, switch it to ``SCHED_FIFO``."""
    os.sched_setaffinity(0, cores)
    if realtime:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(REALTIME_PRIORITY))


class Pinned:
    """Context manager: run this process on ``cores`` only (optionally ``SCHED_FIFO``),
    then restore the affinity and the scheduling policy."""

    def __init__(self, cores: set[int], realtime: bool = False) -> None:
        self.cores = cores
        self.realtime = realtime
        self._saved: tuple = ()

    def __enter__(self) -> Pinned:
        self._saved = (os.sched_getaffinity(0), os.sched_getscheduler(0),
                       os.sched_getparam(0))
        schedule(self.cores, self.realtime)
        return self

    def __exit__(self, *exc: object) -> None:
        affinity, policy, param = self._saved
        if self.realtime:
            os.sched_setscheduler(0, policy, param)
        os.sched_setaffinity(0, affinity)
