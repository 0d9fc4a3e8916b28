"""Camera timing check: are the visual angles logged late against the steering?

A camera's latency (exposure, image processing, the bus) delays the visual angles
against the steering angle and the torque. Inside the driver model a delay of the angles
is the driver's own processing delay: left in, it is taken off ``tau_p`` and, once
``tau_p`` reaches 0, pushed into ``T_N`` and the gains. The driver model cannot tell the
two apart; the vehicle can. The near angle is geometry, ``theta_near = psi_L + y_L/l_s``,
and the single-track model (the vehicle parameter set) predicts its motion from the
logged steering angle, speed and road curvature:

    beta', r' = chassis(beta, r, delta_sw, v),   psi_L' = r − v·rho,
    y_L' = v·beta + l_s·r + v·psi_L − l_s·v·rho.

The check integrates that prediction from the log's steering, puts the predicted
``psi_L`` and ``y_L/l_s`` and the logged near angle through one zero-phase band-pass (the
integration's drift and the slow road terms drop out; the three signals keep their
timing), and regresses the logged angle on the two predictions shifted by a candidate
lag (whole samples, refined by a parabola through the sums of squares, as the torque
sensor check does). The lag's uncertainty comes from the curvature of the sum of
squares with the residuals' autocorrelation folded in. It needs the road curvature
``rho`` in the log (simulators write it; a car's lane camera gives it); without it the
check is not run. On clean logs of the package's simulator and of an independent one it
finds 0–2 ms (docs/identification.md).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from mpc_share.dynamics._vehicle import chassis_rhs, road_frame_rhs
from mpc_share.identification._result import IdentWarning
from mpc_share.identification._sensor import MIN_CHECK_S, _smoothing, longest_run
from mpc_share.identification._statistics import effective_fraction
from mpc_share.logs import MIN_DRIVING_SPEED
from mpc_share.params import VehicleParams

__all__ = ["CAMERA_COLUMNS", "CameraCheck", "camera_rows", "camera_warnings",
           "check_camera_timing", "compensate_camera"]

CAMERA_COLUMNS = ("t", "v", "theta_near", "delta_sw", "rho")
CAMERA_CHANNELS = ("theta_near", "theta_far")  # what the camera measures: shifted together
MAX_LAG_S = 0.3  # s: longer than any camera pipeline on a vehicle
MIN_LAG_S = -0.1  # s: negative, the steering angle is the late one
MIN_SPEED = MIN_DRIVING_SPEED  # m/s: the single-track model holds above walking pace
# s: Savitzky–Golay windows of the band-pass (short smoothing minus long smoothing):
# about 0.5–7 Hz, where the steering's effect on the near angle dominates the road's.
_BAND_S = (0.15, 2.0)
FLOOR = 0.01  # s: what clean logs show stays below 2 ms; smaller lags are not acted on
# Share of the band-passed near angle the prediction must explain. With the log's own
# curvature clean logs reach 0.994 and more; a curvature column that is wrong (zeros on a
# winding road, half a second late) leaves 0.93–0.97 and biases the lag by 10–16 ms.
MIN_EXPLAINED = 0.98
_Z95 = 1.959963984540054


@dataclass(frozen=True)
class CameraCheck:
    """What the camera timing check found.

    Attributes
    ----------
    lag, lag_std : float
        How late the visual angles are logged against the steering angle, s, and its
        standard error.
    explained : float
        Share of the band-passed near angle the vehicle's prediction explains, -.
    samples : int
        Samples the check used.
    """

    lag: float
    lag_std: float
    explained: float
    samples: int

    @property
    def significant(self) -> bool:
        """Whether the angles are late enough to compensate: beyond :data:`FLOOR` and
        its 95 % interval, with a prediction that explains the angle (≥
        :data:`MIN_EXPLAINED`)."""
        return (self.lag > FLOOR and self.lag > _Z95 * self.lag_std
                and self.explained >= MIN_EXPLAINED)

    def describe(self) -> str:
        """One line for a report."""
        action = "moved earlier before a fit" if self.significant else "left as they are"
        return (f"visual angles {1e3 * self.lag:+.1f} ± {1e3 * _Z95 * self.lag_std:.1f} ms "
                f"late against the steering ({100 * self.explained:.1f} % of the near "
                f"angle's motion explained): {action}")

    def to_dict(self) -> dict:
        """Plain form for the result file (``lag_s``, ``lag_std_s``, ...)."""
        std = float(f"{self.lag_std:.3g}") if math.isfinite(self.lag_std) else None
        return {"lag_s": float(f"{self.lag:.4g}"), "lag_std_s": std,
                "explained": round(self.explained, 4), "samples": self.samples,
                "compensated": self.significant}


def camera_rows(log: Mapping[str, np.ndarray]) -> np.ndarray:
    """Indices of the longest run of samples where the check's columns are finite and
    the speed is above :data:`MIN_SPEED` (empty when a column is missing)."""
    if not all(c in log for c in CAMERA_COLUMNS):
        return np.zeros(0, dtype=int)
    usable = np.asarray(log["v"], dtype=float) > MIN_SPEED
    for name in CAMERA_COLUMNS:
        usable &= np.isfinite(np.asarray(log[name], dtype=float))
    return longest_run(usable)


def _vehicle_motion(delta: np.ndarray, v: np.ndarray, dt: float, pv: dict
                    ) -> tuple[np.ndarray, np.ndarray]:
    """Sideslip and yaw rate (rad, rad/s) of the single-track model driven by the steering
    angle ``delta`` (rad) at speed ``v`` (m/s), from rest; trapezoidal rule (A-stable)."""
    zero = np.zeros_like(v)
    # The model is linear in (beta, r, delta): its coefficients at every sample.
    a11, a21 = chassis_rhs(1.0, zero, zero, zero, pv, v)
    a12, a22 = chassis_rhs(zero, 1.0, zero, zero, pv, v)
    b1, b2 = chassis_rhs(zero, zero, 1.0, zero, pv, v)
    h = 0.5 * dt
    beta, r = np.zeros(v.size), np.zeros(v.size)
    x1 = x2 = 0.0
    coefficients = zip(a11.tolist(), a12.tolist(), a21.tolist(), a22.tolist(), b1.tolist(),
                       b2.tolist(), delta.tolist(), strict=True)
    previous = next(coefficients)
    for k, current in enumerate(coefficients, start=1):
        p11, p12, p21, p22, pb1, pb2, pd = previous
        c11, c12, c21, c22, cb1, cb2, cd = current
        # (I − h·A_k)·x_k = (I + h·A_{k−1})·x_{k−1} + h·(B_{k−1}·δ_{k−1} + B_k·δ_k)
        rhs1 = x1 + h * (p11 * x1 + p12 * x2 + pb1 * pd + cb1 * cd)
        rhs2 = x2 + h * (p21 * x1 + p22 * x2 + pb2 * pd + cb2 * cd)
        m11, m12, m21, m22 = 1.0 - h * c11, -h * c12, -h * c21, 1.0 - h * c22
        det = m11 * m22 - m12 * m21
        x1, x2 = (m22 * rhs1 - m12 * rhs2) / det, (m11 * rhs2 - m21 * rhs1) / det
        beta[k], r[k] = x1, x2
        previous = current
    return beta, r


def _integral(rate: np.ndarray, dt: float) -> np.ndarray:
    """Trapezoidal running integral from 0 (no half-sample shift)."""
    out = np.zeros_like(rate)
    out[1:] = np.cumsum(0.5 * (rate[1:] + rate[:-1])) * dt
    return out


def _sse(target: np.ndarray, design: np.ndarray, lag: int, margin: int) -> float:
    """Sum of squares the least-squares fit of ``target`` on ``design`` shifted by ``lag``
    samples leaves, over the samples ``margin`` away from either end."""
    n = target.size
    y = target[margin:n - margin]
    x = design[margin - lag:n - margin - lag]
    coef, *_ = np.linalg.lstsq(x, y, rcond=None)
    residual = y - x @ coef
    return float(residual @ residual)


def check_camera_timing(log: Mapping[str, np.ndarray], vehicle: VehicleParams,
                        rows: np.ndarray | None = None) -> CameraCheck | None:
    """Estimate how late the visual angles are logged against the steering angle.

    Parameters
    ----------
    log : mapping of str to numpy.ndarray
        A uniformly sampled log with ``t`` (s), ``v`` (m/s), ``theta_near``, ``delta_sw``
        (rad) and ``rho`` (1/m).
    vehicle : VehicleParams
        The single-track model's parameters and the near-point distance ``l_s``.
    rows : numpy.ndarray, optional
        Sample indices to use, consecutive (default: :func:`camera_rows`).

    Returns
    -------
    CameraCheck or None
        ``None`` when the log lacks a column or has less than
        :data:`~mpc_share.identification._sensor.MIN_CHECK_S` of usable samples.

    Examples
    --------
    A drive of the package simulator, its visual angles 60 ms late:

    >>> import numpy as np
    >>> from mpc_share import load_driver, load_track, load_vehicle, simulate
    >>> track, veh = load_track("meander"), load_vehicle()
    >>> log = simulate(track, veh, load_driver("paper:default"), 18.0, duration=40.0,
    ...                motor_noise=1.0, seed=1).log
    >>> late = np.interp(log["t"] - 0.06, log["t"], log["theta_near"])
    >>> round(check_camera_timing({**log, "theta_near": late}, veh).lag, 3)
    0.06
    """
    rows = camera_rows(log) if rows is None else np.asarray(rows)
    t = np.asarray(log["t"], dtype=float)
    if rows.size < 3:
        return None
    dt = float(np.median(np.diff(t)))
    if rows.size * dt < MIN_CHECK_S:
        return None
    pv = {name: getattr(vehicle, name) for name in VehicleParams.names()}
    v = np.asarray(log["v"], dtype=float)[rows]
    delta = np.asarray(log["delta_sw"], dtype=float)[rows]
    rho = np.asarray(log["rho"], dtype=float)[rows]
    near = np.asarray(log["theta_near"], dtype=float)[rows]
    beta, r = _vehicle_motion(delta, v, dt, pv)
    psi_rate, _ = road_frame_rhs(beta, r, 0.0, rho, pv, v)
    psi_l = _integral(psi_rate, dt)
    _, offset_rate = road_frame_rhs(beta, r, psi_l, rho, pv, v)
    offset = _integral(offset_rate, dt) / pv["l_s"]
    short, long = (_smoothing(dt, w) for w in _BAND_S)

    def band(x: np.ndarray) -> np.ndarray:
        return short(x) - long(x)

    target = band(near)
    design = np.column_stack([band(psi_l), band(offset)])
    lags = np.arange(int(math.floor(MIN_LAG_S / dt)), int(math.ceil(MAX_LAG_S / dt)) + 1)
    # The band-pass's start-up and the shifts stay out of the regression.
    margin = int(np.max(np.abs(lags))) + int(round(_BAND_S[1] / dt))
    if target.size <= 2 * margin + 10:
        return None
    sse = np.array([_sse(target, design, int(lag), margin) for lag in lags])
    k = int(np.argmin(sse))
    lag_samples = float(lags[k])
    if 0 < k < lags.size - 1:
        left, mid, right = sse[k - 1], sse[k], sse[k + 1]
        if left - 2 * mid + right > 0:
            lag_samples += 0.5 * (left - right) / (left - 2 * mid + right)
    lag = lag_samples * dt
    # Refit at the fractional lag; its standard error as the torque check's.
    index = np.arange(target.size, dtype=float)
    inner = slice(margin, target.size - margin)
    shifted = np.column_stack([np.interp(index - lag_samples, index, design[:, j])
                               for j in range(design.shape[1])])[inner]
    y = target[inner]
    coef, *_ = np.linalg.lstsq(shifted, y, rcond=None)
    fitted = shifted @ coef
    residual = y - fitted
    n = residual.size
    sigma2 = float(residual @ residual) / max(n - 3, 1)
    gradient = np.gradient(fitted, dt)
    info = float(np.mean(gradient ** 2)) * n * effective_fraction(residual) / max(sigma2,
                                                                                1e-300)
    lag_std = 1.0 / math.sqrt(info) if info > 0 else math.inf
    explained = 1.0 - float(residual @ residual) / max(float(y @ y), 1e-300)
    return CameraCheck(lag=float(lag), lag_std=lag_std, explained=explained, samples=n)


def compensate_camera(log: Mapping[str, np.ndarray], found: CameraCheck | None
                      ) -> dict[str, np.ndarray]:
    """The log with its visual angles moved earlier by the lag the check found (where it
    is :attr:`~CameraCheck.significant`); the other columns are shared with ``log``."""
    out = dict(log)
    if found is None or not found.significant:
        return out
    t = np.asarray(log["t"], dtype=float)
    for name in CAMERA_CHANNELS:
        if name in log:
            # θ_log(t) = θ(t − lag)  ⇒  θ(t) = θ_log(t + lag); the end keeps its last value.
            out[name] = np.interp(t + found.lag, t, np.asarray(log[name], dtype=float))
    return out


def camera_warnings(checks: Sequence[CameraCheck | None]) -> list[IdentWarning]:
    """A ``camera_latency`` warning for each log whose visual angles were moved earlier."""
    found = []
    for index, check in enumerate(checks):
        if check is None or not check.significant:
            continue
        where = f"log {index + 1}: " if len(checks) > 1 else ""
        found.append(IdentWarning(
            "camera_latency", f"{where}the visual angles are logged {1e3 * check.lag:.0f} ms "
            f"late against the steering (camera check, 95 % CI ±"
            f"{1e3 * _Z95 * check.lag_std:.1f} ms); moved earlier before the fit (a "
            "latency left in would be taken off the driver's delay tau_p)", ("tau_p",)))
    return found
