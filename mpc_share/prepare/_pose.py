"""A GNSS pose map-matched onto a road, fused with the car's own signals (docs/from-your-car.md).

The fixes are slow and noisy; the yaw rate and speed are fast and clean. A
Rauch–Tung–Striebel smoother of the car's motion relative to the road carries the car
between the fixes and averages their noise over as long as the kinematics allow.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

__all__ = ["GYRO_BIAS_PRIOR", "MODEL_NOISE", "SPEED_NOISE", "SPEED_SCALE_PRIOR", "PoseSmoothing",
           "gyro_noise", "smooth_pose"]

# Process noise the gyro's own noise does not cover: the sideslip model's error and the
# road's curvature between its table points, rad/s/√Hz.
MODEL_NOISE = 2e-4
SPEED_NOISE = 0.02  # noise density of the logged speed, m/s/√Hz
SPEED_SCALE_PRIOR = 0.05  # a wheel-speed scale is known to within this share before the fixes
GYRO_BIAS_PRIOR = 0.01  # and a gyro's bias to within this, rad/s
_BIAS_WALK = 1e-5  # drift of the gyro bias, rad/s/√s
_SCALE_WALK = 1e-5  # drift of the speed scale, 1/√s
_EM_ROUNDS = 4  # rounds of estimating the fixes' noise from the smoothed residuals
_S, _PSI, _Y, _BIAS, _SCALE = range(5)


@dataclass(frozen=True)
class PoseSmoothing:
    """The smoothed road-frame states and what the smoother estimated.

    Attributes
    ----------
    s, psi_l, y_cg : numpy.ndarray
        Arc length (m), heading error (rad) and offset of the centre of gravity (m) on
        every row of the log; NaN where an input is not finite.
    position_sigma : float
        Noise of the fixes' positions, m (each axis): estimated, or as given.
    heading_sigma : float or None
        Noise of the fixes' headings, rad (None: the log has no heading).
    yaw_rate_noise : float
        Process noise of the heading error used, rad/s/√Hz.
    gyro_bias : float
        Estimated bias of the yaw rate, rad/s (subtracted).
    speed_scale : float
        Estimated scale of the logged speed (the true speed is this times it).
    offset_sigma : float
        The smoother's own standard deviation of ``y_cg``, m (rms over the rows): what
        the fixes leave unknown of the offset.
    log_likelihood : float
        Log-likelihood of the fixes under the smoother's model and the noise used (the
        forward filter's innovations), nats: how well fixes placed at a given latency
        fit the motion the yaw rate and the speed describe.
    """

    s: np.ndarray
    psi_l: np.ndarray
    y_cg: np.ndarray
    position_sigma: float
    heading_sigma: float | None
    yaw_rate_noise: float
    gyro_bias: float
    speed_scale: float
    offset_sigma: float
    log_likelihood: float = math.nan


def gyro_noise(t: np.ndarray, r: np.ndarray) -> float:
    """White-noise density of a yaw-rate signal, rad/s/√Hz (NaN if it cannot be told).

    From the second differences of ``r`` (rad/s, on the clock ``t``, s): the car's own
    yaw rate barely changes between two samples, white noise of standard deviation
    ``σ`` gives second differences of ``√6·σ``. A robust spread (median absolute
    deviation), so that the steps of a held or quantised signal do not dominate it.
    """
    r = np.asarray(r, dtype=float)
    second = np.diff(r, 2)
    second = second[np.isfinite(second)]
    if second.size < 20:
        return math.nan
    sigma = 1.4826 * float(np.median(np.abs(second - np.median(second)))) / math.sqrt(6.0)
    return sigma * math.sqrt(float(np.median(np.diff(t))))


def smooth_pose(t: np.ndarray, v: np.ndarray, r: np.ndarray, beta: np.ndarray,
                rows: np.ndarray, delay: np.ndarray, s_fix: np.ndarray, offset: np.ndarray,
                psi_fix: np.ndarray | None, curvature: Callable[[np.ndarray], np.ndarray],
                position_sigma: float | None, heading_sigma: float | None,
                yaw_rate_noise: float, s_guess: np.ndarray) -> PoseSmoothing:
    """Arc length, heading error and offset on the log's clock from fixes and the car's signals.

    The state is the arc length ``s``, the heading error ``psi_L``, the offset ``y_cg``,
    the gyro's bias ``b`` and the speed's scale ``k``; the model, without small-angle or
    small-offset approximations (a tight bend makes those drift by centimetres within
    seconds), is ::

        s'     = k·v·cos(psi_L + beta)/(1 − rho(s)·y_cg)
        psi_L' = r − b − rho(s)·s'
        y_cg'  = k·v·sin(psi_L + beta)

    driven by the logged speed ``v`` (m/s), yaw rate ``r`` (rad/s) and sideslip ``beta``
    (rad), with ``rho(s)`` the road's ``curvature`` (1/m) linearised about the smoothed
    arc length (two passes, the first about ``s_guess``). A forward extended Kalman
    filter and a Rauch–Tung–Striebel backward pass; the fixes are measurements at their
    own time: fix ``i`` describes the car ``delay[i]`` seconds (≥ 0, under one sample)
    before row ``rows[i]``, as arc length ``s_fix`` and offset ``offset`` (m, noise
    ``position_sigma`` on each axis) and, with a heading, heading error ``psi_fix``
    (rad, noise ``heading_sigma``, plus the road's turn over the along-track error,
    which the filter models as correlated with the arc length's error).

    ``position_sigma`` or ``heading_sigma`` None: estimated from the data, by
    expectation–maximisation on the smoothed residuals of the fixes. ``yaw_rate_noise``
    (rad/s/√Hz) is the process noise of the heading error.

    Returns
    -------
    PoseSmoothing
    """
    estimate_position, estimate_heading = position_sigma is None, heading_sigma is None
    sigma_p = 0.3 if estimate_position else float(position_sigma)
    sigma_h = None if psi_fix is None else (0.01 if estimate_heading else float(heading_sigma))
    good = np.isfinite(v) & np.isfinite(r) & np.isfinite(beta)
    inputs = [np.nan_to_num(a) for a in (v, r, beta)]
    nominal = np.asarray(s_guess, dtype=float)
    rounds = _EM_ROUNDS if (estimate_position or (estimate_heading and psi_fix is not None)) else 1
    for round_ in range(rounds + 1):
        rho_nom, slope = _linearised(curvature, nominal)
        mean, cov, residuals, log_likelihood = _smooth(
            t, *inputs, rows, delay, s_fix, offset, psi_fix, rho_nom, slope, nominal, sigma_p,
            sigma_h, yaw_rate_noise)
        nominal = mean[:, _S]
        if round_ == rounds:
            break
        if estimate_position:
            sigma_p = math.sqrt(residuals["position"])
        if estimate_heading and sigma_h is not None:
            sigma_h = math.sqrt(max(residuals["heading"], 1e-8))
    mean[~good] = np.nan
    offset_sigma = math.sqrt(float(np.mean(cov[rows[0]:, _Y, _Y])))
    return PoseSmoothing(mean[:, _S], mean[:, _PSI], mean[:, _Y], sigma_p, sigma_h,
                         yaw_rate_noise, float(np.nanmedian(mean[:, _BIAS])),
                         float(np.nanmedian(mean[:, _SCALE])), offset_sigma, log_likelihood)


def _linearised(curvature: Callable[[np.ndarray], np.ndarray], s: np.ndarray
                ) -> tuple[np.ndarray, np.ndarray]:
    """Curvature and its slope along the road (1/m, 1/m²) at arc lengths ``s``."""
    step = 0.5  # m: shorter than the road's features, longer than its table's spacing
    s = np.nan_to_num(s)
    ahead, behind = curvature(s + step), curvature(s - step)
    return np.asarray(curvature(s), dtype=float), (ahead - behind) / (2 * step)


def _rates(x: np.ndarray, v: float, r: float, beta: float, rho: float, slope: float
           ) -> tuple[np.ndarray, np.ndarray]:
    """Time derivative of the state and its Jacobian."""
    s_rate_per = 1.0 / (1.0 - rho * x[_Y])
    course = x[_PSI] + beta
    c, s_ = math.cos(course), math.sin(course)
    g = x[_SCALE] * v
    along = g * c * s_rate_per
    rate = np.array([along, r - x[_BIAS] - rho * along, g * s_, 0.0, 0.0])
    a = np.zeros((5, 5))
    d_along = np.array([g * c * x[_Y] * slope * s_rate_per**2, -g * s_ * s_rate_per,
                        g * c * rho * s_rate_per**2, 0.0, v * c * s_rate_per])
    a[_S] = d_along
    a[_PSI] = -rho * d_along
    a[_PSI, _S] -= slope * along
    a[_PSI, _BIAS] = -1.0
    a[_Y, _PSI], a[_Y, _SCALE] = g * c, v * s_
    return rate, a


def _smooth(t, v, r, beta, rows, delay, s_fix, offset, psi_fix, rho_nom, slope, nominal,
            sigma_p, sigma_h, yaw_rate_noise):
    """One extended Kalman filter and RTS pass; the mean residual powers of the fixes and
    their log-likelihood (the filter's innovations)."""
    n = t.size
    step = np.diff(t, prepend=t[0])
    fix_at = np.full(n, -1)
    fix_at[rows] = np.arange(rows.size)
    q_continuous = np.diag([SPEED_NOISE**2, yaw_rate_noise**2, 0.0, _BIAS_WALK**2,
                            _SCALE_WALK**2])
    first = int(rows[0])
    state = np.array([s_fix[0], 0.0 if psi_fix is None else psi_fix[0], offset[0], 0.0, 1.0])
    covariance = np.diag([sigma_p**2, (0.05 if sigma_h is None else sigma_h)**2,
                          sigma_p**2, GYRO_BIAS_PRIOR**2, SPEED_SCALE_PRIOR**2])
    mean_pred = np.zeros((n, 5))
    cov_pred = np.zeros((n, 5, 5))
    mean = np.zeros((n, 5))
    cov = np.zeros((n, 5, 5))
    transition = np.zeros((n, 5, 5))
    eye = np.eye(5)
    log_likelihood = 0.0
    for k in range(first, n):
        if k > first:
            h = step[k]
            u = [0.5 * (a[k - 1] + a[k]) for a in (v, r, beta)]
            rho_k = 0.5 * (rho_nom[k - 1] + rho_nom[k])
            slope_k = 0.5 * (slope[k - 1] + slope[k])
            rho_here = rho_k + slope_k * (state[_S] - 0.5 * (nominal[k - 1] + nominal[k]))
            # Midpoint (second-order) step: Euler steps drift measurably in a bend.
            rate, a = _rates(state, *u, rho_here, slope_k)
            middle = state + 0.5 * h * rate
            rate, a = _rates(middle, *u, rho_here + 0.5 * h * slope_k * rate[_S], slope_k)
            state = state + h * rate
            f = eye + h * a + 0.5 * (h * a) @ (h * a)
            q = (q_continuous * h + 0.5 * h * h * (a @ q_continuous + q_continuous @ a.T)
                 + h**3 / 3.0 * a @ q_continuous @ a.T)
            covariance = f @ covariance @ f.T + q
            transition[k] = f
        mean_pred[k], cov_pred[k] = state, covariance
        i = fix_at[k]
        if i >= 0:
            state, covariance, term = _update(state, covariance, i, delay, s_fix, offset,
                                              psi_fix, v[k], rho_nom[k], sigma_p, sigma_h)
            log_likelihood += term
        mean[k], cov[k] = state, covariance
    for k in range(first):  # rows before the first fix: the first fix's estimate
        mean[k], cov[k] = mean[first], cov[first]
    for k in range(n - 2, first - 1, -1):
        f = transition[k + 1]
        gain = np.linalg.solve(cov_pred[k + 1], f @ cov[k]).T
        mean[k] = mean[k] + gain @ (mean[k + 1] - mean_pred[k + 1])
        cov[k] = cov[k] + gain @ (cov[k + 1] - cov_pred[k + 1]) @ gain.T
    return mean, cov, _residual_powers(mean, cov, rows, delay, s_fix, offset, psi_fix, v,
                                       rho_nom, sigma_p), log_likelihood


def _measurement(i, delay, s_fix, offset, psi_fix, v_row, rho, sigma_p, sigma_h):
    """Fix ``i`` carried to its row (``delay`` s later), its matrix and its noise."""
    lead = delay[i] * v_row
    z = [s_fix[i] + lead, offset[i]]
    rows = [_S, _Y]
    if psi_fix is not None:
        z[1] += lead * math.sin(psi_fix[i])
        # The road's heading at the fix's own (noisy) arc length: its along-track error
        # turns into a heading error of −rho times it.
        z.append(psi_fix[i])
        rows.append(_PSI)
    z = np.array(z)
    matrix = np.zeros((z.size, 5))
    matrix[np.arange(z.size), rows] = 1.0
    noise = np.diag([sigma_p**2, sigma_p**2] + ([] if psi_fix is None else
                                                 [sigma_h**2 + (rho * sigma_p) ** 2]))
    if psi_fix is not None:
        noise[0, 2] = noise[2, 0] = -rho * sigma_p**2
    return z, matrix, noise


def _update(state, covariance, i, delay, s_fix, offset, psi_fix, v_row, rho, sigma_p,
            sigma_h):
    """Measurement update by fix ``i``; also the fix's log-likelihood term, nats."""
    z, matrix, noise = _measurement(i, delay, s_fix, offset, psi_fix, v_row, rho, sigma_p,
                                    sigma_h)
    innovation_cov = matrix @ covariance @ matrix.T + noise
    innovation = z - matrix @ state
    gain = np.linalg.solve(innovation_cov, matrix @ covariance).T
    state = state + gain @ innovation
    covariance = (np.eye(5) - gain @ matrix) @ covariance
    _, log_det = np.linalg.slogdet(innovation_cov)
    term = -0.5 * (log_det + innovation @ np.linalg.solve(innovation_cov, innovation)
                   + innovation.size * math.log(2.0 * math.pi))
    return state, 0.5 * (covariance + covariance.T), float(term)


def _residual_powers(mean, cov, rows, delay, s_fix, offset, psi_fix, v, rho, sigma_p):
    """Expected squared residuals of the fixes about the smoothed states (the M step)."""
    position, heading = [], []
    for i, k in enumerate(rows):
        z, matrix, _ = _measurement(i, delay, s_fix, offset, psi_fix, v[k], rho[k], 1.0, 1.0)
        residual = z - matrix @ mean[k]
        spread = np.diag(matrix @ cov[k] @ matrix.T)
        power = residual**2 + spread
        position.append(0.5 * (power[0] + power[1]))
        if psi_fix is not None:
            # The heading's own noise: less the along-track error's share.
            heading.append(power[2] - (rho[k] * sigma_p) ** 2)
    return {"position": float(np.mean(position)),
            "heading": float(np.mean(heading)) if heading else math.nan}
