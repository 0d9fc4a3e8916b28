"""Signal helpers of ``prepare``: sensor updates in a held log, their latency, sideslip.

docs/from-your-car.md states the assumptions these implement.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence

import numpy as np

__all__ = ["UPDATE_TOLERANCE", "estimate_lag", "interpolate_updates", "sideslip", "updates"]

UPDATE_TOLERANCE = 0.0  # a sensor value that changes by more than this is a new update
MAX_LAG_S = 0.3  # the longest sensor latency searched, s
MIN_LAG_S = 0.1  # and the negative lags searched, s (a sensor cannot lead; noise can)
LAG_BLOCKS = 8  # blocks of the log whose estimates' spread gives the standard error
_MIN_BLOCK_S = 8.0  # (as many as the log holds of this length, at least 3)
_LAG_STEP_S = 0.0025
_SMOOTH_S = 0.3  # moving average applied to both signals of the lag search, s
_TREND_S = 2.0  # and the slower trend removed from both, s


def updates(columns: Sequence[np.ndarray]) -> np.ndarray:
    """Indices of the rows where a held sensor reports a new value.

    A sensor logged at a faster clock repeats its last value (or leaves the cells blank)
    between its updates; a row is an update when all ``columns`` are finite there and
    any differs from the previous finite row.
    """
    stacked = np.vstack([np.asarray(column, dtype=float) for column in columns])
    valid = np.flatnonzero(np.all(np.isfinite(stacked), axis=0))
    if valid.size == 0:
        return valid
    values = stacked[:, valid]
    changed = np.concatenate(([True], np.any(np.abs(np.diff(values, axis=1))
                                             > UPDATE_TOLERANCE, axis=0)))
    # A blank row between two equal reports still makes the second one a report.
    after_gap = np.concatenate(([True], np.diff(valid) > 1))
    return valid[changed | after_gap]


def interpolate_updates(t: np.ndarray, t_updates: np.ndarray, values: np.ndarray,
                        max_gap: float, smooth: bool = False) -> np.ndarray:
    """Cubic-spline interpolation of sensor updates onto the log's clock ``t`` (s).

    A spline, not straight lines: linear interpolation between reports at 20 Hz already
    damps the driver's 1–2 Hz corrections by a few per cent, which the neuromuscular
    time constant then absorbs. With ``smooth`` the spline is a smoothing one, its
    smoothing chosen by generalised cross-validation (scipy's
    ``make_smoothing_spline``). Samples before the first update, after the last one, or
    between two updates more than ``max_gap`` seconds apart (a dropout) are NaN; each
    stretch between dropouts has its own spline.
    """
    from scipy.interpolate import make_interp_spline, make_smoothing_spline

    out = np.full(t.shape, np.nan)
    gaps = np.flatnonzero(np.diff(t_updates) > max_gap)
    for first, last in zip(np.concatenate(([0], gaps + 1)),
                           np.concatenate((gaps + 1, [t_updates.size])), strict=True):
        knots, samples = t_updates[first:last], values[first:last]
        if knots.size < 2:
            continue
        inside = (t >= knots[0]) & (t <= knots[-1])
        if smooth and knots.size >= 5:
            spline = make_smoothing_spline(knots, samples)
        else:
            spline = make_interp_spline(knots, samples, k=min(3, knots.size - 1))
        out[inside] = spline(t[inside])
    return out


def _smoothed(signal: np.ndarray, width: int) -> np.ndarray:
    if width <= 1:
        return signal
    kernel = np.ones(width) / width
    return np.convolve(signal, kernel, mode="same")


def _band(signal: np.ndarray, dt: float) -> np.ndarray:
    """The steering band of a signal: smoothed over 0.3 s, less its 2 s average.

    A lane camera's polynomial misses the road's shape by an error that follows the
    bends (seconds long); the driver's corrections, which carry the latency, are faster.
    """
    smooth = _smoothed(signal, max(1, int(round(_SMOOTH_S / dt))))
    return smooth - _smoothed(smooth, max(1, int(round(_TREND_S / dt))))


def estimate_lag(t: np.ndarray, t_updates: np.ndarray, values: np.ndarray,
                 reference_rate: np.ndarray, max_gap: float
                 ) -> tuple[float, float, float]:
    """Latency of a sensor against a rate measured without delay (a yaw-rate gyro).

    The sensor's reports ``values`` (at ``t_updates``, s) are taken to describe the scene
    ``lag`` seconds earlier; the lag whose reconstructed signal's derivative correlates
    best with ``reference_rate`` (on the log clock ``t``) is returned, refined between the
    searched lags (every 2.5 ms from −0.1 s to 0.3 s) by a parabola. Negative lags are
    searched so that a sensor without latency is not biased upwards by the search's
    bound; the standard error comes from the spread (median absolute deviation) of the
    same estimate over up to ``LAG_BLOCKS`` consecutive blocks of the log.

    Returns
    -------
    (lag, correlation, standard_error) : float, float, float
        Latency, s, the correlation coefficient at it, and the lag's standard error, s
        (NaN each when the signals carry no usable variation).
    """
    dt = float(np.median(np.diff(t)))
    width = max(1, int(round(_TREND_S / dt)))
    reference = _band(np.nan_to_num(reference_rate - np.nanmean(reference_rate)), dt)
    lags = np.arange(-MIN_LAG_S, MAX_LAG_S + _LAG_STEP_S / 2, _LAG_STEP_S)
    usable = np.isfinite(interpolate_updates(t, t_updates, values, max_gap))
    count = int(np.clip(usable.sum() * dt // _MIN_BLOCK_S, 3, LAG_BLOCKS))
    blocks = np.array_split(np.flatnonzero(usable), count)
    scores = np.full(lags.size, np.nan)
    block_scores = np.full((count, lags.size), np.nan)
    for i, lag in enumerate(lags):
        signal = interpolate_updates(t, t_updates - lag, values, max_gap)
        rate = np.gradient(signal, t)
        finite = np.isfinite(rate) & usable
        if finite.sum() < 10 * width:
            continue
        rate = _band(np.where(finite, rate - np.mean(rate[finite]), 0.0), dt)
        scores[i] = _correlation(rate[finite], reference[finite])
        for j, rows in enumerate(blocks):
            rows = rows[finite[rows]]
            if rows.size > width:
                block_scores[j, i] = _correlation(rate[rows], reference[rows])
    if not np.any(np.isfinite(scores)):
        return math.nan, math.nan, math.nan
    best = int(np.nanargmax(scores))
    per_block = np.array([_refined(lags, row) for row in block_scores
                          if np.any(np.isfinite(row))])
    # The median absolute deviation: a block whose correlation has no clear peak lands
    # anywhere in the searched range and would dominate a standard deviation.
    spread = (float(1.4826 * np.median(np.abs(per_block - np.median(per_block)))
                    / math.sqrt(per_block.size)) if per_block.size > 2 else math.nan)
    return _refined(lags, scores), float(scores[best]), spread


def _correlation(a: np.ndarray, b: np.ndarray) -> float:
    denominator = math.sqrt(float(a @ a) * float(b @ b))
    return float(a @ b) / denominator if denominator > 0 else math.nan


def _refined(lags: np.ndarray, scores: np.ndarray) -> float:
    """The lag of the best score, refined by a parabola through it and its neighbours."""
    best = int(np.nanargmax(scores))
    lag = float(lags[best])
    if 0 < best < lags.size - 1 and np.all(np.isfinite(scores[best - 1:best + 2])):
        left, centre, right = scores[best - 1:best + 2]
        curvature = left - 2 * centre + right
        if curvature < 0:
            lag += 0.5 * _LAG_STEP_S * (left - right) / curvature
    return lag


def sideslip(log: Mapping[str, np.ndarray], vehicle: object, method: str = "dynamic"
             ) -> np.ndarray:
    """Sideslip angle at the centre of gravity from yaw rate, speed and steering angle, rad.

    The lateral equation of the single-track model (docs/model.md),
    ``beta' = a·beta + b·r + c·delta`` with the measured ``r`` (rad/s), ``v`` (m/s) and
    ``delta_sw`` (rad): ``"dynamic"`` integrates it exactly over each sample (inputs
    averaged over the step), from its steady value at the first sample; ``"steady"`` sets
    ``beta' = 0`` (the steady bicycle relation ``beta = −(b·r + c·delta)/a``). Samples with
    a non-finite input, or below 1 m/s, are NaN (the integration restarts after them).
    """
    from mpc_share.dynamics import chassis_rhs
    from mpc_share.params import VehicleParams

    pv = {name: getattr(vehicle, name) for name in VehicleParams.names()}
    v = np.asarray(log["v"], dtype=float)
    r = np.asarray(log["r"], dtype=float)
    delta = np.asarray(log["delta_sw"], dtype=float)
    moving = np.isfinite(v) & np.isfinite(r) & np.isfinite(delta) & (v >= 1.0)
    speed = np.where(moving, v, 1.0)
    zero = np.zeros_like(speed)
    # chassis_rhs is linear in (beta, r, delta): its coefficients at unit values.
    a = chassis_rhs(zero + 1.0, zero, zero, zero, pv, speed)[0]
    b = chassis_rhs(zero, zero + 1.0, zero, zero, pv, speed)[0]
    c = chassis_rhs(zero, zero, zero + 1.0, zero, pv, speed)[0]
    forcing = np.where(moving, b * r + c * delta, np.nan)
    steady = -forcing / a
    if method == "steady":
        return steady
    if method != "dynamic":
        raise ValueError(f"sideslip must be 'dynamic' or 'steady', got {method!r}")
    t = np.asarray(log["t"], dtype=float)
    beta = np.full(t.size, np.nan)
    for k in range(t.size):
        if not moving[k]:
            continue
        if k == 0 or not moving[k - 1]:
            beta[k] = steady[k]
            continue
        step = t[k] - t[k - 1]
        rate = 0.5 * (a[k] + a[k - 1])
        drive = 0.5 * (forcing[k] + forcing[k - 1])
        decay = math.exp(rate * step)
        beta[k] = decay * beta[k - 1] + (decay - 1.0) / rate * drive
    return beta
