"""Measurements of the engagement detector, the adaptive authority and the online
identification on closed-loop logs (docs/mpc.md, ``benchmarks/assist_comparison.py``).

All of them read the log columns that :class:`~mpc_share.mpc.AdaptiveSharedControlMPC`
adds (``engagement_flag``, ``innovation_z``, ``param_*``, ``ident_update_ms``,
``step_ms``) at the control instants (one row per control period).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from mpc_share.mpc import EngagementSettings
from mpc_share.params import DRIVER_PARAMETERS, DriverParams

__all__ = ["detection_report", "conflict_energy_between", "identification_report",
           "step_timing", "RECOVERY_ALLOWANCE"]

# After an event ends the driver needs a moment to be the model's driver again (catching
# up with the road): flags within this many seconds of the end are not false alarms.
RECOVERY_ALLOWANCE = 3.0


def _rising(flag: np.ndarray) -> np.ndarray:
    """Indices where the flag goes from 0 to 1 (the first sample counts if it starts at 1)."""
    on = flag > 0.5
    return np.flatnonzero(on & ~np.concatenate(([False], on[:-1])))


def detection_report(log: Mapping[str, np.ndarray], events: Sequence[Any] = (),
                     settings: EngagementSettings | None = None) -> dict[str, float]:
    """Detection delay and false alarms of the engagement detector on one run.

    Parameters
    ----------
    log : a run of ``mpc-adaptive`` (``t``, ``engagement_flag``, ``innovation_z``).
    events : the distractions / hands-off periods (``t0``, ``duration``, s); empty for a
        nominal run.
    settings : the detector's tuning (its drift ``kappa`` defines the first evidence).

    Returns
    -------
    dict with ``alarms`` (flag episodes), ``false_alarms`` (episodes starting outside
    every event and its :data:`RECOVERY_ALLOWANCE`), ``false_alarm_rate_per_h``, and for
    the first event ``delay_s`` (from its start to the first flag raised at or after it,
    ``nan`` if missed or if the flag was already up when it started: a detection
    cannot be measured then), ``flagged_at_start`` (1 when the flag was up at the
    event's start, an alarm raised before it), ``evidence_s`` (from its start to the
    first sample whose normalised innovation exceeds ``kappa``: before it the torque
    carries no evidence) and ``delay_after_evidence_s``.
    """
    st = settings or EngagementSettings()
    t = np.asarray(log["t"], dtype=float)
    flag = np.asarray(log["engagement_flag"], dtype=float)
    z = np.asarray(log["innovation_z"], dtype=float)
    starts = _rising(np.nan_to_num(flag))
    allowed = np.zeros(t.shape, dtype=bool)
    for ev in events:
        allowed |= (t >= ev.t0) & (t < ev.t0 + ev.duration + RECOVERY_ALLOWANCE)
    false = int(np.sum(~allowed[starts]))
    hours = max(float(t[-1] - t[0]), 1e-9) / 3600.0
    out = {"alarms": float(starts.size), "false_alarms": float(false),
           "false_alarm_rate_per_h": false / hours}
    if events:
        ev = events[0]
        window = (t >= ev.t0) & (t < ev.t0 + ev.duration + RECOVERY_ALLOWANCE)
        inside = np.flatnonzero(window)
        up_at_start = bool(inside.size and flag[inside[0]] > 0.5)
        rising = starts[window[starts]]
        evidence = np.flatnonzero(window & (z > st.kappa))
        out["flagged_at_start"] = float(up_at_start)
        out["delay_s"] = (float(t[rising[0]] - ev.t0) if rising.size and not up_at_start
                          else float("nan"))
        out["evidence_s"] = float(t[evidence[0]] - ev.t0) if evidence.size else float("nan")
        out["delay_after_evidence_s"] = out["delay_s"] - out["evidence_s"]
    return out


def conflict_energy_between(log: Mapping[str, np.ndarray], t_from: float,
                            t_to: float = np.inf) -> float:
    """Conflict energy ∫ max(0, −gamma_a·gamma_d) dt over ``t_from ≤ t < t_to``, N²·m²·s
    (the metric of docs/metrics.md over a part of the run)."""
    t = np.asarray(log["t"], dtype=float)
    dt = np.diff(t, append=t[-1] + (t[-1] - t[-2]))
    inside = (t >= t_from) & (t < t_to)
    power = np.maximum(0.0, -np.asarray(log["gamma_a"]) * np.asarray(log["gamma_d"]))
    return float(np.sum(power[inside] * dt[inside]))


def identification_report(log: Mapping[str, np.ndarray], truth: DriverParams,
                          tolerance: float = 0.1,
                          identifiable: Mapping[str, bool] | None = None
                          ) -> dict[str, Any]:
    """How the online estimate (``param_*`` columns) approaches ``truth``.

    A parameter is within tolerance when its relative error is at most ``tolerance``; for
    a true value of 0 (``tau_p`` of the paper's sets) the error is taken relative to the
    parameter's typical size (``DRIVER_PARAMETERS[name].scale``).

    Returns
    -------
    dict with ``converged_s`` (first time from which every parameter of ``identifiable``
    (default: all) stays within tolerance to the end, ``nan`` if never), per parameter
    ``final`` (estimate at the end), ``error`` (relative, at the end) and ``max_error_after``
    (largest relative error after ``converged_s``).
    """
    t = np.asarray(log["t"], dtype=float)
    names = DriverParams.names()
    true = truth.to_vector()
    errors = {}
    for i, name in enumerate(names):
        ref = abs(true[i]) if true[i] != 0 else DRIVER_PARAMETERS[name].scale
        errors[name] = np.abs(np.asarray(log[f"param_{name}"]) - true[i]) / ref
    used = [n for n in names if identifiable is None or identifiable.get(n, False)]
    bad = np.zeros(t.shape, dtype=bool)
    for name in used:
        bad |= ~(errors[name] <= tolerance)
    last_bad = np.flatnonzero(bad)
    if not last_bad.size:
        converged = float(t[0])
    elif last_bad[-1] + 1 < t.size:
        converged = float(t[last_bad[-1] + 1])
    else:
        converged = float("nan")
    after = t >= converged if np.isfinite(converged) else np.zeros(t.shape, dtype=bool)
    params = {name: {"final": float(np.asarray(log[f"param_{name}"])[-1]),
                     "error": float(errors[name][-1]),
                     "max_error_after": float(np.max(errors[name][after]))
                     if after.any() else float("nan"),
                     "identifiable": name in used}
              for name in names}
    return {"converged_s": converged, "params": params}


def step_timing(log: Mapping[str, np.ndarray], period: float = 0.04) -> dict[str, float]:
    """Times of an ``mpc-adaptive`` run, ms: per control step, wall (``step_ms``: median,
    p99, max, and the number of steps longer than the control ``period``, s) and thread
    CPU (``step_cpu_ms``: the same), per identification slice (``ident_update_ms``) and
    per completed identification update (``ident_window_ms``, ``ident_window_cpu_ms``:
    the work on one window, logged at the step that publishes it). On a shared machine
    the wall times include the waits for a core; the CPU times do not."""
    t = np.asarray(log["t"], dtype=float)
    per_step = max(1, int(round(period / float(t[1] - t[0]))))

    def column(name: str) -> np.ndarray:
        values = np.asarray(log[name])[::per_step]
        return values[np.isfinite(values)]

    out: dict[str, float] = {}
    for name in ("step_ms", "step_cpu_ms"):
        if name in log:
            step = column(name)
            out |= {f"{name}_median": float(np.median(step)),
                    f"{name}_p99": float(np.percentile(step, 99)),
                    f"{name}_max": float(np.max(step)),
                    f"{name}_over_period": float(np.sum(step > 1e3 * period))}
    if "ident_update_ms" in log:
        slices = column("ident_update_ms")
        out |= {"slice_ms_median": float(np.median(slices)),
                "slice_ms_p99": float(np.percentile(slices, 99)),
                "slice_ms_max": float(np.max(slices))}
    for name, key in (("ident_window_ms", "update_ms"), ("ident_window_cpu_ms", "update_cpu_ms")):
        if name in log:
            windows = column(name)
            if windows.size:
                out |= {f"{key}_median": float(np.median(windows)),
                        f"{key}_p99": float(np.percentile(windows, 99)),
                        f"{key}_max": float(np.max(windows)), "updates": float(windows.size)}
    return out
