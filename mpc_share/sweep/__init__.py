"""Simulation sweeps over driver populations (docs/sweep.md).

A plan (``PLAN.toml``) names drivers (paper sets, identified JSONs, or N drivers sampled
from a parameter distribution), tracks, speeds, events and assist modes; their Cartesian
product runs on a process pool or Dask (:mod:`mpc_share._pool`, the engine of the batch
identification), one metrics row per run in ``OUT/sweep.parquet``, resumable, summarised
per (event, mode) with confidence intervals and drawn as distributions.
"""

from __future__ import annotations

from mpc_share.sweep._plan import (
    EVENT_KINDS,
    Event,
    PlanError,
    Run,
    SweepPlan,
    load_plan,
    sample_drivers,
)
from mpc_share.sweep._run import (
    RUNS_DIR,
    TABLE_NAME,
    SweepInterrupted,
    read_table,
    run_one,
    run_sweep,
)
from mpc_share.sweep._summary import format_statistics, group_statistics, wilson_interval

__all__ = [
    "EVENT_KINDS", "Event", "PlanError", "Run", "SweepPlan", "load_plan", "sample_drivers",
    "RUNS_DIR", "TABLE_NAME", "SweepInterrupted", "read_table", "run_one", "run_sweep",
    "format_statistics", "group_statistics", "wilson_interval",
]
