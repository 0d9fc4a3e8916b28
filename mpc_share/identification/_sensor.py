"""Sensor check of a log's torque channel against the steering-column model.

The column obeys ``Is·δ'' = Γd + Γa − Γs − Bs·δ' − F·tanh(δ'/ε)`` with ``Is``, ``Bs`` from
the vehicle parameter set. Every term but the driver torque ``Γd`` is logged, so the
torque the column needs, ``C = Is·δ'' + Bs·δ' + Γs − Γa``, predicts the logged torque
once its sensor's imperfections are modelled:

    Γd_log(t) = C(t − lag) + offset + F·tanh(δ'(t − lag)/ε) + noise

The check regresses the logged torque on that model: for each candidate lag (a grid of
whole samples, refined to a fraction of a sample by a parabola through the sum of
squares) and each candidate ``ε``, the offset and ``F`` follow by least squares. The
uncertainty is that of least squares with the residuals' autocorrelation folded in (an
effective number of independent samples), and the lag's from the curvature of the sum
of squares. The derivatives of the logged steering angle come from a Savitzky–Golay
filter. It needs no driver model at all, which is why it can run before identification
and tell a sensor's fault apart from the driver's behaviour (docs/identification.md).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from mpc_share.identification._statistics import effective_fraction
from mpc_share.params import VehicleParams

__all__ = ["FLOOR", "MIN_CHECK_S", "SCALE_TOLERANCE", "SensorCheck", "check_torque_sensor",
           "compensate_torque_sensor", "friction_torque", "sensor_rows"]

MAX_LAG_S = 0.15  # s: longer than any torque-sensor delay seen on a vehicle bus
MIN_LAG_S = -0.05  # s: a negative lag means the angle channel is the late one
FRICTION_EPS_GRID = (0.005, 0.01, 0.02, 0.05)  # rad/s
# s: width of the smoothing. Every signal of the regression goes through the same linear,
# zero-phase filter (the angle through its derivatives), so the column relation holds
# between the filtered signals too, while the sensor noise that differentiation would
# amplify is averaged out.
_SMOOTHING_WINDOW_S = 0.25
_FRICTION_RATE_WINDOW_S = 0.07  # s: the steering rate inside the friction law
MIN_CHECK_S = 10.0  # s: shortest stretch of finite samples the check is run on
SENSOR_COLUMNS = ("delta_sw", "gamma_d", "gamma_s")
_Z95 = 1.959963984540054
# What the check finds on clean simulated logs with 1 % sensor noise stays below these
# (lag −2.5 ms, offset 0.01 N·m, friction 0.05 N·m): smaller findings are not acted on.
FLOOR = {"lag": 0.005, "offset": 0.05, "friction": 0.1}
# Share by which a column term's scale may differ from 1 before it counts: on clean logs
# of the independent generator the damping scale comes out 0.99–1.00, the aligning
# torque's 1.00 (its anti-alias filters and the smoothing).
SCALE_TOLERANCE = 0.05


@dataclass(frozen=True)
class SensorCheck:
    """What the torque-channel check found (SI units).

    Attributes
    ----------
    lag, lag_std : float
        How late the logged driver torque is, s, and its standard error.
    offset, offset_std : float
        Constant offset of the logged driver torque, N·m.
    friction, friction_std : float
        Coulomb friction level of the column, N·m.
    friction_eps : float
        Steering rate over which the friction builds up, rad/s.
    residual_rms : float
        RMS of what the column model leaves unexplained, N·m.
    explained : float
        Share of the logged torque's variance the column model explains, 0–1.
    samples : int
        Samples used.
    """

    lag: float
    lag_std: float
    offset: float
    offset_std: float
    friction: float
    friction_std: float
    friction_eps: float
    residual_rms: float
    explained: float
    samples: int
    damping_scale: float = 1.0
    damping_scale_std: float = 0.0
    aligning_scale: float = 1.0
    aligning_scale_std: float = 0.0

    def scale_off(self, name: str) -> bool:
        """Whether the column balance needs ``damping`` or ``aligning`` (the term's
        scale) other than 1: beyond :data:`SCALE_TOLERANCE` and four standard errors."""
        value, std = getattr(self, f"{name}_scale"), getattr(self, f"{name}_scale_std")
        return abs(value - 1.0) > max(SCALE_TOLERANCE, 4.0 * std)

    def significant(self, name: str) -> bool:
        """Whether ``lag``, ``offset`` or ``friction`` is worth compensating: beyond its
        95 % interval and beyond what sensor noise alone leaves in the check (:data:`FLOOR`:
        a few ms of lag, hundredths of N·m)."""
        value, std = getattr(self, name), getattr(self, f"{name}_std")
        return abs(value) > max(_Z95 * std, FLOOR[name])

    def to_dict(self) -> dict[str, Any]:
        """Plain-number form for the result file and ``inspect --json``."""
        return {"lag_s": self.lag, "lag_std_s": self.lag_std,
                "offset_nm": self.offset, "offset_std_nm": self.offset_std,
                "friction_nm": self.friction, "friction_std_nm": self.friction_std,
                "friction_eps_rad_s": self.friction_eps, "residual_rms_nm": self.residual_rms,
                "explained": self.explained, "samples": self.samples,
                "damping_scale": self.damping_scale, "damping_scale_std": self.damping_scale_std,
                "aligning_scale": self.aligning_scale,
                "aligning_scale_std": self.aligning_scale_std}

    def describe(self) -> str:
        """One line per finding, for reports."""
        def ci(value: float, std: float, scale: float, unit: str) -> str:
            return (f"{value * scale:+.3g} {unit} (95 % CI {(value - _Z95 * std) * scale:+.3g}"
                    f" … {(value + _Z95 * std) * scale:+.3g})")
        return "\n".join([
            f"torque channel lag     {ci(self.lag, self.lag_std, 1e3, 'ms')}",
            f"torque offset          {ci(self.offset, self.offset_std, 1.0, 'N·m')}",
            f"column friction        {ci(self.friction, self.friction_std, 1.0, 'N·m')}"
            f" over ±{self.friction_eps:g} rad/s",
            f"column model explains  {100 * self.explained:.1f} % of the torque variance "
            f"(residual RMS {self.residual_rms:.3g} N·m)",
            f"column balance scales  damping {self.damping_scale:.3f} "
            f"(±{_Z95 * self.damping_scale_std:.3f}), aligning torque "
            f"{self.aligning_scale:.3f} (±{_Z95 * self.aligning_scale_std:.3f})"])


def _regression(torque: np.ndarray, column: np.ndarray, friction_shape: np.ndarray,
                lag: int) -> float:
    """Mean square of what ``offset + friction·friction_shape`` leaves of the torque the
    column does not explain, at a lag of whole samples (2×2 normal equations)."""
    n = torque.size
    lo, hi = max(lag, 0), n + min(lag, 0)
    target = torque[lo:hi] - column[lo - lag:hi - lag]
    regressor = friction_shape[lo - lag:hi - lag]
    m = hi - lo
    s_x, s_xx = regressor.sum(), regressor @ regressor
    s_y, s_xy, s_yy = target.sum(), regressor @ target, target @ target
    det = m * s_xx - s_x ** 2
    if det <= 0:
        return (s_yy - s_y ** 2 / m) / m
    offset = (s_xx * s_y - s_x * s_xy) / det
    friction = (m * s_xy - s_x * s_y) / det
    return (s_yy - offset * s_y - friction * s_xy) / m


def sensor_rows(log: Mapping[str, np.ndarray]) -> np.ndarray:
    """Indices of the longest run of samples where the check's columns are all finite
    (empty when a column is missing)."""
    if not all(c in log for c in SENSOR_COLUMNS):
        return np.zeros(0, dtype=int)
    finite = np.ones(np.asarray(log["t"]).size, dtype=bool)
    for name in SENSOR_COLUMNS + (("gamma_a",) if "gamma_a" in log else ()):
        finite &= np.isfinite(np.asarray(log[name], dtype=float))
    return longest_run(finite)


def longest_run(mask: np.ndarray) -> np.ndarray:
    """Indices of the longest run of consecutive true samples of ``mask`` (empty when
    there is none)."""
    edges = np.flatnonzero(np.diff(np.concatenate(([0], np.asarray(mask).astype(np.int8),
                                                   [0]))))
    if edges.size == 0:
        return np.zeros(0, dtype=int)
    lengths = edges[1::2] - edges[::2]
    k = int(np.argmax(lengths))
    return np.arange(edges[2 * k], edges[2 * k + 1])


def check_torque_sensor(log: Mapping[str, np.ndarray], vehicle: VehicleParams,
                        rows: slice | np.ndarray | None = None,
                        rate: np.ndarray | None = None) -> SensorCheck:
    """Estimate the torque channel's lag, offset and the column's friction from a log.

    Parameters
    ----------
    log : mapping of str to numpy.ndarray
        A log with ``t`` (s), ``delta_sw`` (rad), ``gamma_d`` and ``gamma_s`` (N·m) and
        optionally ``gamma_a`` (N·m); uniformly sampled, finite over ``rows``.
    vehicle : VehicleParams
        Supplies the column inertia ``Is`` and damping ``Bs``.
    rows : slice or boolean mask, optional
        Samples to use (default: all).
    rate : numpy.ndarray, optional
        Steering rate (rad/s) at every sample of the log, finite over ``rows``, for the
        friction law (default: differentiated from ``delta_sw``). A rate from a fitted
        model is free of the differentiated sensor noise, which near a reversal is
        larger than the friction's rate scale and blunts the law.

    Returns
    -------
    SensorCheck

    Examples
    --------
    A torque logged 30 ms late with a +0.2 N·m offset, on a synthetic column:

    >>> import numpy as np
    >>> from mpc_share.params import VehicleParams
    >>> veh = VehicleParams()
    >>> t = np.arange(0, 60, 0.01)
    >>> delta = 0.2 * np.sin(0.7 * t) + 0.05 * np.sin(3.1 * t)
    >>> rate, accel = np.gradient(delta, t), np.gradient(np.gradient(delta, t), t)
    >>> gamma_s = 2.0 * delta
    >>> torque = veh.Is * accel + veh.Bs * rate + gamma_s
    >>> late = np.interp(t - 0.03, t, torque) + 0.2
    >>> found = check_torque_sensor({"t": t, "delta_sw": delta, "gamma_d": late,
    ...                              "gamma_s": gamma_s}, veh)
    >>> round(found.lag, 3), round(found.offset, 2)
    (0.03, 0.2)
    """
    t = np.asarray(log["t"], dtype=float)
    select = slice(None) if rows is None else rows
    given_rate = None if rate is None else np.asarray(rate, dtype=float)[select]
    t = t[select]
    dt = float(np.median(np.diff(t)))
    delta = np.asarray(log["delta_sw"], dtype=float)[select]
    torque = np.asarray(log["gamma_d"], dtype=float)[select]
    gamma_s = np.asarray(log["gamma_s"], dtype=float)[select]
    gamma_a = np.asarray(log.get("gamma_a", np.zeros(len(log["t"]))), dtype=float)[select]
    # One filter on every term and its derivatives on the angle (_balance_smoothing).
    smooth = _balance_smoothing(dt)
    rate, accel = smooth(delta, 1), smooth(delta, 2)
    torque = smooth(torque)
    # The column balance's terms: inertia, damping, and the wheel's torques.
    inertia, damping = vehicle.Is * accel, vehicle.Bs * rate
    wheel = smooth(gamma_s) - smooth(gamma_a)
    column = inertia + damping + wheel
    # The friction law acts on the actual rate, then goes through the same smoothing as
    # everything else: smooth(tanh(rate/ε)), with the rate from a lighter smoothing (the
    # heavy one would blunt the law and bias ε up and the level down).
    light_rate = (_smoothing(dt, _FRICTION_RATE_WINDOW_S)(delta, 1) if given_rate is None
                  else given_rate)
    shapes = {eps: smooth(np.tanh(light_rate / eps)) for eps in FRICTION_EPS_GRID}

    lags = np.arange(int(math.floor(MIN_LAG_S / dt)), int(math.ceil(MAX_LAG_S / dt)) + 1)
    best = None
    for eps in FRICTION_EPS_GRID:
        sse = np.array([_regression(torque, column, shapes[eps], int(lag)) for lag in lags])
        k = int(np.argmin(sse))
        if best is None or sse[k] < best[0][best[1]]:
            best = (sse, k, eps)
    sse, k, eps = best
    lag_samples, curvature = float(lags[k]), 0.0
    if 0 < k < lags.size - 1:
        # Parabola through the three sums of squares around the minimum.
        left, mid, right = sse[k - 1], sse[k], sse[k + 1]
        curvature = left - 2 * mid + right
        if curvature > 0:
            lag_samples += 0.5 * (left - right) / curvature
    lag = float(lag_samples * dt)
    # Refit at the fractional lag by interpolating the column torque.
    frac_column = np.interp(t - lag, t, column, left=np.nan, right=np.nan)
    frac_shape = np.interp(t - lag, t, shapes[eps], left=np.nan, right=np.nan)
    valid = np.isfinite(frac_column)
    design = np.column_stack([np.ones(valid.sum()), frac_shape[valid]])
    target = torque[valid] - frac_column[valid]
    coef, *_ = np.linalg.lstsq(design, target, rcond=None)
    residual = target - design @ coef
    n = residual.size
    sigma2 = float(residual @ residual) / max(n - 3, 1)
    n_eff_fraction = effective_fraction(residual)
    cov = sigma2 * np.linalg.pinv(design.T @ design) / n_eff_fraction
    # Lag: SSE(τ)/n ≈ σ² + ½·S''·(τ − τ̂)², S'' per sample² from the parabola; the score of
    # the mean-square error has variance 4σ²·(mean squared gradient)/n_eff.
    gradient = np.interp(t - lag, t, np.gradient(column, dt))[valid]
    info = float(np.mean(gradient ** 2)) * n * n_eff_fraction / sigma2
    lag_std = 1.0 / math.sqrt(info) if info > 0 else math.inf
    explained = 1.0 - float(np.var(residual)) / max(float(np.var(torque[valid])), 1e-300)
    scales, scales_std = _column_scales(torque, [damping, wheel, inertia], shapes[eps], t, lag)
    return SensorCheck(
        lag=lag, lag_std=lag_std, offset=float(coef[0]), offset_std=float(np.sqrt(cov[0, 0])),
        friction=float(coef[1]), friction_std=float(np.sqrt(cov[1, 1])), friction_eps=eps,
        residual_rms=float(np.sqrt(np.mean(residual ** 2))), explained=explained, samples=n,
        damping_scale=scales[0], damping_scale_std=scales_std[0],
        aligning_scale=scales[1], aligning_scale_std=scales_std[1])


def _column_scales(torque: np.ndarray, terms: list[np.ndarray], friction_shape: np.ndarray,
                   t: np.ndarray, lag: float) -> tuple[list[float], list[float]]:
    """The logged torque regressed on each term of the column balance with a free scale
    (and the offset and friction), at the found lag: the scales and their standard
    errors (autocorrelation-corrected).

    On a log that matches the vehicle file every scale is 1. A torque sensor's gain
    scales all of them alike; a steering-angle gain (another steering ratio) or a
    damping unlike the vehicle file's scales the damping term ``Bs·δ'`` alone; an
    aligning torque from a vehicle model unlike the car scales ``Γs`` alone. The
    inertia term is small and blurred by the smoothing: its scale is estimated (so it
    does not bias the others) but not read.
    """
    shifted = [np.interp(t - lag, t, x, left=np.nan, right=np.nan)
               for x in (*terms, friction_shape)]
    valid = np.all(np.isfinite(shifted), axis=0)
    design = np.column_stack([x[valid] for x in shifted] + [np.ones(valid.sum())])
    target = torque[valid]
    coef, *_ = np.linalg.lstsq(design, target, rcond=None)
    residual = target - design @ coef
    sigma2 = float(residual @ residual) / max(residual.size - design.shape[1], 1)
    cov = sigma2 * np.linalg.pinv(design.T @ design) / effective_fraction(residual)
    return ([float(coef[0]), float(coef[1])],
            [float(np.sqrt(cov[0, 0])), float(np.sqrt(cov[1, 1]))])


def _savitzky_golay(window: int, order: int, deriv: int, dt: float) -> np.ndarray:
    """Convolution kernel of a Savitzky–Golay filter (the centre value of a local
    least-squares polynomial of ``order`` over ``window`` samples, or its ``deriv``-th
    derivative); numpy only, so that the check does not import scipy.signal."""
    half = window // 2
    offsets = np.arange(-half, half + 1, dtype=float)
    design = offsets[:, None] ** np.arange(order + 1)[None, :]
    coefficients = np.linalg.pinv(design)[deriv] * math.factorial(deriv) / dt ** deriv
    return coefficients[::-1]


def _smoothing(dt: float, window_s: float = _SMOOTHING_WINDOW_S):
    """``smooth(values, deriv=0)``: the check's zero-phase Savitzky–Golay filter (cubic,
    over ``window_s``) at sample time ``dt``; the ends are mirrored."""
    window = max(5, int(round(window_s / dt)) | 1)
    return _convolver({d: _savitzky_golay(window, 3, d, dt) for d in (0, 1, 2)}, dt)


def _balance_smoothing(dt: float, window_s: float = _SMOOTHING_WINDOW_S):
    """``smooth(values, deriv=0)``: a Gaussian of standard deviation ``window_s/4`` and
    its exact first and second derivatives, the ends mirrored.

    The column balance is regressed between filtered signals, so the filter of the
    angle's rate and acceleration must be the derivatives of the filter of the torques:
    then the balance holds between them at every frequency. The Savitzky–Golay
    derivative kernels are not the derivatives of its smoothing kernel (a window with
    corners has none); where a drive's torque is mostly fast noise (at 35 km/h) that
    mismatch read the damping 8 % low, and the smoothed second difference instead lets
    so much differentiated sensor noise through that it moved the lag by a sample. The
    Gaussian's derivatives exist and fall off fast: neither happens.
    """
    sigma = 0.25 * window_s
    half = max(2, int(math.ceil(4.0 * sigma / dt)))
    x = np.arange(-half, half + 1) * dt
    g = np.exp(-0.5 * (x / sigma) ** 2)
    g /= g.sum()
    first, second = -x / sigma ** 2 * g, (x ** 2 / sigma ** 4 - 1.0 / sigma ** 2) * g
    # Exact on a ramp and a parabola despite the truncation and sampling.
    first /= float(np.sum(-x * first))
    second -= second.mean()
    second /= float(0.5 * np.sum(x ** 2 * second))
    return _convolver({0: g, 1: first, 2: second}, dt)


def _convolver(kernels: Mapping[int, np.ndarray], dt: float):
    """``smooth(values, deriv=0)``: ``values`` convolved with ``kernels[deriv]`` (odd
    length, centred), the ends mirrored about the end values; signals no longer than a
    kernel fall back to plain differences."""
    size = kernels[0].size
    half = size // 2

    def smooth(values: np.ndarray, deriv: int = 0) -> np.ndarray:
        values = np.asarray(values, dtype=float)
        if values.size <= size:
            return np.gradient(values, dt) if deriv == 1 else (
                np.gradient(np.gradient(values, dt), dt) if deriv == 2 else values.copy())
        padded = np.concatenate([2 * values[0] - values[half:0:-1], values,
                                 2 * values[-1] - values[-2:-half - 2:-1]])
        return np.convolve(padded, kernels[deriv], mode="valid")

    return smooth


def friction_torque(log: Mapping[str, np.ndarray], found: SensorCheck,
                    rate: np.ndarray | None = None) -> np.ndarray:
    """The friction torque ``F·tanh(δ'/ε)`` the check found, along the log, N·m (δ' from
    the smoothed steering angle, or ``rate`` (rad/s) where that is finite; 0 where the
    angle is not finite)."""
    t = np.asarray(log["t"], dtype=float)
    delta = np.asarray(log["delta_sw"], dtype=float)
    finite = np.isfinite(delta)
    smoothed = np.zeros(t.size)
    if finite.sum() > 5:
        filled = np.interp(t, t[finite], delta[finite])
        smoothed = _smoothing(float(np.median(np.diff(t))), _FRICTION_RATE_WINDOW_S)(filled, 1)
    if rate is not None:
        smoothed = np.where(np.isfinite(rate), rate, smoothed)
    return np.where(finite, found.friction * np.tanh(smoothed / found.friction_eps), 0.0)


def compensate_torque_sensor(log: Mapping[str, np.ndarray], found: SensorCheck
                             ) -> dict[str, np.ndarray]:
    """The log with its driver torque moved back by the lag and its offset removed.

    Only what is significant (95 %) is compensated; the friction is not a sensor fault and
    stays in the torque (identification models it in the column instead).

    Returns
    -------
    dict of str to numpy.ndarray
        A new log; the other columns are shared with ``log``.
    """
    out = dict(log)
    torque = np.asarray(log["gamma_d"], dtype=float)
    if found.significant("lag"):
        t = np.asarray(log["t"], dtype=float)
        # Γd_log(t) = Γd(t − lag)  ⇒  Γd(t) = Γd_log(t + lag); the end keeps its last value.
        torque = np.interp(t + found.lag, t, torque)
    if found.significant("offset"):
        torque = torque - found.offset
    out["gamma_d"] = torque
    return out
