"""Experiment runners: shared-control scenarios and their comparison, the MPC timing
benchmark, and the end-to-end demo."""

from __future__ import annotations

from mpc_share.experiments._bench import (
    DEADLINES_US,
    IPOPT_OPTIONS,
    PEER_NAME,
    TimingStats,
    build_c,
    cpu_model,
    format_report,
    ipopt_peer,
    realtime_available,
    run_benchmark,
    run_c_bench,
    run_c_check,
    save_histogram,
    timing_stats,
)
from mpc_share.experiments._demo import (
    paper_validation,
    run_demo,
)
from mpc_share.experiments._scenarios import (
    BUILTIN_SCENARIOS,
    MeasurementRecorder,
    Outcome,
    Scenario,
    builtin_scenario,
    compare,
    distraction_scenario,
    format_table,
    outcomes_to_json,
    plot_outcomes,
    prediction_errors,
    run_scenario,
    standard_scenarios,
)

__all__ = [
    "Scenario",
    "Outcome",
    "standard_scenarios",
    "distraction_scenario",
    "builtin_scenario",
    "BUILTIN_SCENARIOS",
    "run_scenario",
    "compare",
    "format_table",
    "outcomes_to_json",
    "plot_outcomes",
    "prediction_errors",
    "MeasurementRecorder",
    "DEADLINES_US",
    "PEER_NAME",
    "IPOPT_OPTIONS",
    "TimingStats",
    "run_benchmark",
    "timing_stats",
    "cpu_model",
    "build_c",
    "run_c_bench",
    "run_c_check",
    "ipopt_peer",
    "realtime_available",
    "save_histogram",
    "format_report",
    "run_demo",
    "paper_validation",
]
