"""A GNSS pose map-matched onto a road, smoothed with the yaw rate (docs/from-your-car.md)."""

from __future__ import annotations

import numpy as np

__all__ = ["smooth_road_frame"]


def smooth_road_frame(t: np.ndarray, v: np.ndarray, r: np.ndarray, beta: np.ndarray,
                      rho: np.ndarray, fixes: np.ndarray, offset: np.ndarray,
                      psi_l: np.ndarray | None, position_sigma: float, heading_sigma: float,
                      yaw_rate_sigma: float) -> tuple[np.ndarray, np.ndarray]:
    """Heading error and offset of the centre of gravity on the log's clock, smoothed.

    A Rauch–Tung–Striebel smoother of the car's kinematics relative to the road,
    ``psi_L' = r − rho·v·cos(psi_L + beta)/(1 − rho·y_cg)`` and
    ``y_cg' = v·sin(psi_L + beta)`` (the road-frame model of docs/model.md without its
    small-angle and small-offset approximations, which drift by centimetres in a few
    seconds of a tight bend), driven by the
    measured yaw rate ``r`` (rad/s) and speed ``v`` (m/s), with the map-matched fixes as
    measurements: ``offset`` (m, noise ``position_sigma``) and, when the log has a
    heading, ``psi_l`` (rad, noise ``heading_sigma``) at the rows ``fixes``.
    ``yaw_rate_sigma`` (rad/s) is the gyro's noise, the process noise of the heading error.

    Returns
    -------
    (psi_l, y_cg) : numpy.ndarray, numpy.ndarray
        rad, m, on every row of ``t``; NaN where an input is not finite.
    """
    n = t.size
    step = np.diff(t, prepend=t[0])
    yaw = np.nan_to_num(r)
    curvature = np.nan_to_num(rho)
    slip = np.nan_to_num(beta)
    speed = np.nan_to_num(v)
    measured = np.full(n, False)
    measured[fixes] = True
    z_offset = np.full(n, np.nan)
    z_offset[fixes] = offset
    z_heading = np.full(n, np.nan)
    if psi_l is not None:
        z_heading[fixes] = psi_l
    mean_pred = np.zeros((n, 2))
    cov_pred = np.zeros((n, 2, 2))
    mean = np.zeros((n, 2))
    cov = np.zeros((n, 2, 2))
    transition = np.zeros((n, 2, 2))
    first = int(fixes[0])
    state = np.array([0.0 if psi_l is None else float(z_heading[first]), float(z_offset[first])])
    covariance = np.diag([0.05**2 if psi_l is None else heading_sigma**2, position_sigma**2])
    for k in range(n):
        if k > 0:
            h = step[k]
            # Inputs averaged over the step (trapezoidal): Euler steps drift measurably.
            u_v, u_r, u_rho, u_beta = (0.5 * (a[k - 1] + a[k])
                                       for a in (speed, yaw, curvature, slip))
            f = np.array([[1.0, 0.0], [h * u_v, 1.0]])
            psi, offset_now = state
            course = psi + 0.5 * h * (u_r - u_rho * u_v) + u_beta  # at the step's middle
            along = u_v * np.cos(course) / (1.0 - u_rho * offset_now)
            state = state + h * np.array([u_r - u_rho * along, u_v * np.sin(course)])
            q = yaw_rate_sigma**2 * h
            covariance = f @ covariance @ f.T + np.array([[q, 0.5 * h * u_v * q],
                                                          [0.5 * h * u_v * q,
                                                           (h * u_v) ** 2 * q / 3]])
            transition[k] = f
        mean_pred[k], cov_pred[k] = state, covariance
        if measured[k] and k >= first:
            for row, value, sigma in ((1, z_offset[k], position_sigma),
                                      (0, z_heading[k], heading_sigma)):
                if not np.isfinite(value):
                    continue
                gain = covariance[:, row] / (covariance[row, row] + sigma**2)
                state = state + gain * (value - state[row])
                covariance = covariance - np.outer(gain, covariance[row, :])
        mean[k], cov[k] = state, covariance
    for k in range(n - 2, -1, -1):  # backward pass
        f = transition[k + 1]
        smoother_gain = cov[k] @ f.T @ np.linalg.inv(cov_pred[k + 1])
        mean[k] = mean[k] + smoother_gain @ (mean[k + 1] - mean_pred[k + 1])
        cov[k] = cov[k] + smoother_gain @ (cov[k + 1] - cov_pred[k + 1]) @ smoother_gain.T
    bad = ~(np.isfinite(r) & np.isfinite(v) & np.isfinite(rho))
    mean[bad] = np.nan
    return mean[:, 0], mean[:, 1]
