"""Reduced workloads for ``run_all.py --check``: with ``MPC_SHARE_BENCH_SMOKE=1`` a
benchmark script runs whole on a few samples of its workload (the figures then mean
nothing; the point is that the script and its reports work)."""

from __future__ import annotations

import os

SMOKE = os.environ.get("MPC_SHARE_BENCH_SMOKE") == "1"


def reduced(full, smoke):
    """``smoke`` in a smoke run, else ``full``."""
    return smoke if SMOKE else full
