"""Linear analysis of the driver–vehicle loop at one speed: poles, margins, Bode data."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np

from mpc_share._options import option
from mpc_share.dynamics._driver import DRIVER_INPUTS, DRIVER_LINEAR_OUTPUTS, linearize_driver
from mpc_share.dynamics._dvr import linearize
from mpc_share.dynamics._model import DVR_STATES
from mpc_share.params import DriverParams, VehicleParams

if TYPE_CHECKING:
    import control

__all__ = ["analyze", "open_loop_at_driver_torque", "unstable_speed"]


def unstable_speed(vehicle: VehicleParams, driver: DriverParams,
                   speeds: np.ndarray) -> tuple[float, complex] | None:
    """The first speed at which the linear closed loop is unstable, with its worst pole.

    Parameters
    ----------
    vehicle, driver : VehicleParams, DriverParams
        The pair to check.
    speeds : array_like
        Speeds to check, m/s.

    Returns
    -------
    tuple of (float, complex) or None
        ``(v, pole)`` with ``v`` in m/s and the pole (rad/s) of largest real part when
        that real part is positive; ``None`` when the loop is stable at every speed.
    """
    for v in np.unique(np.asarray(speeds, dtype=float)):
        poles = linearize(vehicle, driver, float(v)).poles()
        worst = poles[int(np.argmax(poles.real))]
        if worst.real > 0:
            return float(v), complex(worst)
    return None


def open_loop_at_driver_torque(vehicle: VehicleParams, driver: DriverParams,
                               v: float) -> control.StateSpace:
    """Loop transfer with the DVR loop broken where the driver torque enters the column.

    Input: a torque applied to the column in place of ``gamma_d`` (N·m); output: the
    driver's torque response (N·m). The loop closes with positive feedback, so the
    returned system is ``L = −G`` for control's negative-feedback margin convention.
    """
    import control  # slow to import: only the linear analysis needs it

    model = linearize(vehicle, driver, v)
    i_dd, i_g = DVR_STATES.slot("delta_dot"), DVR_STATES.slot("gamma_d")
    A = model.A.copy()
    B = np.zeros((A.shape[0], 1))
    B[i_dd, 0] = A[i_dd, i_g]  # 1/Is: where gamma_d drove the column
    A[i_dd, i_g] = 0.0
    C = np.zeros((1, A.shape[0]))
    C[0, i_g] = -1.0
    return control.ss(A, B, C, np.zeros((1, 1)))


# The frequencies a Bode plot may span, Hz: the driver model's dynamics lie within
# 0.01–10 Hz, and frequencies beyond these bounds only give under- or overflowing values.
BODE_RANGE_HZ = (1e-6, 1e4)
MAX_BODE_POINTS = 10000


def check_bode(f_min: float, f_max: float, points: int) -> None:
    """A ValueError naming the option if the Bode range (Hz) or ``points`` is not usable."""
    lo, hi = BODE_RANGE_HZ
    for name, value in (("f_min", f_min), ("f_max", f_max)):
        if isinstance(value, (str, bytes, bool)) or not lo <= value <= hi:  # NaN, inf fail
            raise ValueError(f"{option(name)} must be within {lo:g}–{hi:g} Hz, got {value!r}")
    if not f_min < f_max:
        raise ValueError(f"need {option('f_min')} < {option('f_max')}, got {f_min:g}, "
                         f"{f_max:g}")
    if isinstance(points, bool) or not isinstance(points, (int, np.integer)) \
            or not 2 <= points <= MAX_BODE_POINTS:
        raise ValueError(f"{option('points')} must be a whole number within "
                         f"2–{MAX_BODE_POINTS}, got {points!r}")


def analyze(vehicle: VehicleParams, driver: DriverParams, v: float, *, f_min: float = 0.01,
            f_max: float = 10.0, points: int = 60) -> dict[str, Any]:
    """Linear analysis at speed ``v`` (m/s), linear far angle (docs/model.md).

    Returns a JSON-ready dict: ``poles`` ([re, im] in 1/s, sorted), ``damping``,
    ``natural_frequency`` (rad/s), ``stable``, ``margins`` of the loop broken at the driver
    torque, and ``bode``: frequency (Hz), magnitude (dB) and phase (deg) of the driver's
    transfers from ``theta_far`` and ``theta_near`` to ``gamma_d`` (N·m/rad), with the
    wheel held (``delta = gamma_s = gamma_a = 0``).

    Raises
    ------
    ValueError
        ``f_min``, ``f_max`` outside 1e-6–1e4 Hz or not increasing, ``points`` not a whole
        number within 2–10000.
    """
    check_bode(f_min, f_max, points)
    import control  # slow to import: only the linear analysis needs it

    model = linearize(vehicle, driver, v)
    poles = model.poles()
    wn = np.abs(poles)
    damping = np.where(wn > 0, -poles.real / np.where(wn > 0, wn, 1.0), 1.0)
    gm, pm, _, wpc, wgc, _ = control.stability_margins(
        open_loop_at_driver_torque(vehicle, driver, v), returnall=False)

    A, B, C, D = linearize_driver(driver, v)
    freq_hz = np.logspace(np.log10(f_min), np.log10(f_max), points)
    omega = 2 * np.pi * freq_hz
    bode: dict[str, Any] = {"frequency_hz": freq_hz.tolist()}
    out = DRIVER_LINEAR_OUTPUTS.slot("gamma_d")
    for name in ("theta_far", "theta_near"):
        j = DRIVER_INPUTS.slot(name)
        sys = control.ss(A, B[:, [j]], C[[out], :], D[[out], [j]].reshape(1, 1))
        response = sys.frequency_response(omega)
        mag = np.asarray(response.magnitude).ravel()
        phase = np.unwrap(np.asarray(response.phase).ravel())
        bode[f"{name}_to_gamma_d"] = {"magnitude_db": (20 * np.log10(mag)).tolist(),
                                      "phase_deg": np.degrees(phase).tolist()}

    def finite(x: float) -> float | None:
        return float(x) if np.isfinite(x) else None

    return {
        "driver": driver.name, "vehicle": vehicle.name, "speed": float(v),
        "poles": [[float(p.real), float(p.imag)] for p in poles],
        "damping": damping.tolist(), "natural_frequency": wn.tolist(),
        "stable": bool(np.all(poles.real < 0)),
        "states": list(DVR_STATES),
        "margins": {
            "gain_margin_db": finite(20 * np.log10(gm)) if gm and np.isfinite(gm) else None,
            "phase_margin_deg": finite(pm),
            "gain_crossover_rad_s": finite(wpc), "phase_crossover_rad_s": finite(wgc),
        },
        "bode": bode,
    }
