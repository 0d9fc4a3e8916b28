"""The engagement detector's innovation level, measured on an identification log.

An identified driver model explains its driver's torque only so well, and the
engagement detector (:mod:`mpc_share.mpc._engagement`) has to know how well before the
first bend, or it takes the model's error there for a lapse. :func:`innovation_calibration`
replays the detector — the driver-state estimator's filters on the measured angles, the
neuromuscular lag of the model torque, the blanking at far-angle jumps — on the logs the
model was identified from, at the control period, and returns the RMS and the largest
innovation over the samples that carry evidence (:class:`InnovationCalibration`).
:func:`~mpc_share.identification.identify` stores it as the result's ``innovation`` block;
:func:`~mpc_share.mpc.controller_model` reads it back for the controller.

The replay takes the log's assist torque ``gamma_a`` where the log has one (a drive with
an assist on): the model's error in the driver's response to the assist is then part of
the level, as it is in the assisted runs the detector will judge.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import replace
from pathlib import Path

import numpy as np

from mpc_share.dynamics import DVR_STATES, pade_time_constant, visual_command
from mpc_share.mpc._engagement import EngagementDetector, EngagementSettings
from mpc_share.mpc._estimator import foh_lowpass
from mpc_share.mpc._innovation import InnovationCalibration
from mpc_share.params import DriverParams, ParameterError

__all__ = ["replay_innovation", "innovation_calibration", "calibration_from_log"]

_SLOTS = {name: DVR_STATES.slot(name) for name in ("x1", "x2", "delta", "gamma_d")}
_COLUMNS = ("t", "v", "theta_near", "theta_far", "delta_sw", "gamma_s", "gamma_d")


def replay_innovation(log: Mapping[str, np.ndarray], driver: DriverParams,
                      settings: EngagementSettings | None = None, period: float = 0.04
                      ) -> tuple[np.ndarray, np.ndarray]:
    """The detector's innovation on ``log`` (docs/log-format.md columns, ``gamma_a``
    optional) with the model ``driver``, at the control instants ``period`` (s) apart.

    Returns the innovation (N·m) and a mask of the samples that carry evidence (not
    blanked after a far-angle jump, finite). A non-finite sample restarts the filters.
    The detector never flags in the replay (its threshold is out of reach), so that every
    sample is judged by the same model torque.
    """
    st = settings or EngagementSettings()
    st = replace(st, threshold=np.inf, g_max=np.inf)
    t = np.asarray(log["t"], dtype=float)
    if t.size < 2:
        return np.zeros(0), np.zeros(0, dtype=bool)
    step = max(1, int(round(period / float(np.median(np.diff(t))))))
    rows = np.arange(0, t.size, step)
    cols = {c: np.asarray(log[c], dtype=float)[rows] for c in _COLUMNS}
    gamma_a = (np.asarray(log["gamma_a"], dtype=float) if "gamma_a" in log
               else np.zeros(t.size))
    # The assist torque applied over the period before each instant.
    applied = gamma_a[np.maximum(rows - 1, 0)]
    pd = driver.as_dict()
    T_pade = pade_time_constant(pd["tau_p"])
    detector = EngagementDetector(driver, st)
    innovation = np.full(rows.size, np.nan)
    evidence = np.zeros(rows.size, dtype=bool)
    x0 = np.zeros(len(DVR_STATES))
    started = False
    x1 = x2 = t_prev = near_prev = w_prev = 0.0
    for k in range(rows.size):
        m = {c: cols[c][k] for c in _COLUMNS}
        if not all(np.isfinite(list(m.values()))) or not np.isfinite(applied[k]):
            started = False
            continue
        v, near, far = m["v"], m["theta_near"], m["theta_far"]
        first = not started
        if first:
            detector.reset()
            x1 = near
            w = visual_command(x1, near, far, pd, v)
            x2, h = w, period
            started = True
        else:
            h = m["t"] - t_prev
            x1 = foh_lowpass(x1, near_prev, near, pd["T_I"], h)
            w = visual_command(x1, near, far, pd, v)
            x2 = foh_lowpass(x2, w_prev, w, T_pade, h)
        t_prev, near_prev, w_prev = m["t"], near, w
        x0[_SLOTS["x1"]], x0[_SLOTS["x2"]] = x1, x2
        x0[_SLOTS["delta"]], x0[_SLOTS["gamma_d"]] = m["delta_sw"], m["gamma_d"]
        detector.update(x0, v=v, theta_near=near, theta_far=far, gamma_s=m["gamma_s"],
                        gamma_a=float(applied[k]), h=h)
        innovation[k] = detector.innovation
        # The first sample has no model torque of its own (it starts at the driver's).
        evidence[k] = not detector.blanked and not first
    return innovation, evidence & np.isfinite(innovation)


def innovation_calibration(logs: Sequence[Mapping[str, np.ndarray]], driver: DriverParams,
                           settings: EngagementSettings | None = None, period: float = 0.04
                           ) -> InnovationCalibration | None:
    """RMS and largest innovation (N·m) of the detector on ``logs`` with ``driver``
    (:func:`replay_innovation`); ``None`` when no sample carries evidence or a log lacks
    a column the detector needs."""
    values = []
    for log in logs:
        if not all(c in log for c in _COLUMNS):
            return None
        nu, evidence = replay_innovation(log, driver, settings, period)
        values.append(nu[evidence])
    nu = np.concatenate(values) if values else np.zeros(0)
    if not nu.size:
        return None
    return InnovationCalibration(rms=float(np.sqrt(np.mean(nu**2))),
                                 peak=float(np.max(np.abs(nu))), samples=int(nu.size),
                                 period=float(period))


def calibration_from_log(path: str | Path, driver: DriverParams, period: float = 0.04
                         ) -> InnovationCalibration:
    """The detector's innovation level with ``driver`` on the log file ``path``
    (docs/log-format.md; ``gamma_a`` optional), for a controller whose model has no
    identification result of its own: a paper driver, or the fallback when a fit did not
    converge. Raises :class:`~mpc_share.params.ParameterError` (one line) for a log that
    cannot be read or has no sample carrying evidence."""
    from mpc_share.logs import LogError, read_log

    try:
        log = read_log(path)
    except (LogError, OSError) as exc:
        raise ParameterError(f"calibration log {path}: {' '.join(str(exc).split())}") from None
    calibration = innovation_calibration([log], driver, period=period)
    if calibration is None:
        raise ParameterError(f"calibration log {path}: no sample the engagement detector "
                             "can judge (every one blanked or not finite)")
    return calibration
