"""Is the logged speed in m/s? A check from the self-aligning torque.

Reading a log cannot tell a 40 km/h drive logged in km/h from a 144 km/h drive in m/s
when the log has no distance or position column. The vehicle model can: the
self-aligning torque the tyres return for a given steering angle grows steeply with
speed (about ×7 from 11 to 40 m/s for the default vehicle), so the logged ``gamma_s``
against ``delta_sw`` says which of the two speeds the car was driving at, well beyond
the uncertainty of the vehicle's cornering stiffness.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from mpc_share.dynamics import chassis_rhs, self_aligning_torque
from mpc_share.params import VehicleParams

__all__ = ["KMH_PER_MPS", "aligning_gain_steady", "speed_unit_problem"]

KMH_PER_MPS = 3.6
# The fitted scale between logged and predicted aligning torque must lie within this
# factor of 1 for a speed hypothesis to be accepted; the km/h reading is reported only
# when it is inside and the m/s reading outside (a vehicle set that is wrong by 2× in
# cornering stiffness still passes).
_SCALE_FACTOR = 2.5
_WINDOW_S = 1.0  # low-pass window: the steady-state relation holds below ~0.5 Hz
_MIN_STEER_RAD = 0.005  # RMS steering below this carries no evidence (straight road)


def aligning_gain_steady(vehicle: VehicleParams, v: np.ndarray) -> np.ndarray:
    """Steady-state self-aligning torque per steering-wheel angle, N·m/rad.

    The single-track model of :mod:`mpc_share.dynamics` in steady cornering (constant
    steering, ``beta' = r' = 0``) at each speed of ``v`` (m/s). The chassis equations
    are linear in ``(beta, r, delta)``, so their coefficients are read by evaluating them
    at unit values.
    """
    pv = {name: getattr(vehicle, name) for name in VehicleParams.names()}
    v = np.asarray(v, dtype=float)
    zero = np.zeros_like(v)
    (a11, a21), (a12, a22), (b1, b2) = (
        chassis_rhs(zero + beta, zero + r, zero + delta, zero, pv, v)
        for beta, r, delta in ((1, 0, 0), (0, 1, 0), (0, 0, 1)))
    det = a11 * a22 - a12 * a21
    beta = -(a22 * b1 - a12 * b2) / det
    r = -(a11 * b2 - a21 * b1) / det
    return self_aligning_torque(beta, r, 1.0, pv, v)


def _smoothed(signal: np.ndarray, width: int) -> np.ndarray:
    kernel = np.ones(width) / width
    return np.convolve(signal, kernel, mode="valid")


def _scale(gamma_s: np.ndarray, predicted: np.ndarray) -> float:
    """Least-squares factor ``c`` of ``gamma_s ≈ c·predicted``."""
    denominator = float(predicted @ predicted)
    return float(gamma_s @ predicted) / denominator if denominator > 0 else np.nan


def speed_unit_problem(log: Mapping[str, np.ndarray], vehicle: VehicleParams) -> str | None:
    """Say whether column ``v`` of ``log`` looks like km/h; ``None`` when it reads as m/s.

    Parameters
    ----------
    log : mapping of str to ndarray
        A validated log: ``t`` (s), ``v`` (m/s), ``delta_sw`` (rad), ``gamma_s`` (N·m).
    vehicle : VehicleParams
        The vehicle the log was driven with.

    Returns
    -------
    str or None
        A one-line problem, or ``None`` when the speed is consistent with the
        self-aligning torque in m/s or the log steers too little to tell.
    """
    t, v = np.asarray(log["t"], float), np.asarray(log["v"], float)
    delta, gamma_s = np.asarray(log["delta_sw"], float), np.asarray(log["gamma_s"], float)
    ok = np.isfinite(t) & np.isfinite(v) & np.isfinite(delta) & np.isfinite(gamma_s) & (v > 0.5)
    if ok.sum() < 10:
        return None
    dt = float(np.median(np.diff(t)))
    width = max(1, int(round(_WINDOW_S / dt))) if dt > 0 else 1
    v, delta, gamma_s = (x[ok] for x in (v, delta, gamma_s))
    if v.size <= width or float(np.sqrt(np.mean(delta**2))) < _MIN_STEER_RAD:
        return None
    measured = _smoothed(gamma_s, width)
    scales = {}
    for unit, factor in (("m/s", 1.0), ("km/h", 1.0 / KMH_PER_MPS)):
        predicted = _smoothed(aligning_gain_steady(vehicle, v * factor) * delta, width)
        scales[unit] = _scale(measured, predicted)

    def plausible(c: float) -> bool:
        return bool(np.isfinite(c)) and 1 / _SCALE_FACTOR <= c <= _SCALE_FACTOR

    if plausible(scales["km/h"]) and not plausible(scales["m/s"]):
        median = float(np.median(v))
        return (f"column 'v' looks like km/h (median {median:.4g}): the self-aligning torque "
                f"is {scales['m/s']:.2g}× what the vehicle returns at that speed in m/s and "
                f"{scales['km/h']:.2g}× at {median / KMH_PER_MPS:.3g} m/s; convert it or map "
                "it with unit = \"km/h\"")
    return None
