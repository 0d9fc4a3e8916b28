"""What a production car would have logged of a simulated drive (docs/from-your-car.md).

The simulator's log holds the model's visual angles, which no car measures. These
functions turn it into what a car logs — a lane camera's polynomial, or a GNSS pose — so
that ``prepare`` can be checked against the simulator's own angles (the round trip of
``benchmarks/prepare_roundtrip.py``).
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

__all__ = ["CAR_SIGNALS", "gnss_pose_log", "lane_camera_log", "yaw_rate"]

CAR_SIGNALS = ("t", "v", "delta_sw", "gamma_d", "gamma_a")
"""Columns a car logs as they are (speed, steering angle, torques)."""
# The camera's fit weighs the road by exp(−x / (NEAR_WEIGHT·view_range)): it sees the
# markings near the car best.
NEAR_WEIGHT = 0.15


def yaw_rate(log: Mapping[str, np.ndarray]) -> np.ndarray:
    """Yaw rate of a simulated log, rad/s: the derivative of its world ``heading``."""
    return np.gradient(np.unwrap(log["heading"]), log["t"])


def _held(t: np.ndarray, rate: float) -> tuple[np.ndarray, np.ndarray]:
    """Report times of a sensor at ``rate`` (Hz) and, per row of ``t``, the last report."""
    reports = np.arange(t[0], t[-1], 1.0 / rate)
    latest = np.clip(np.searchsorted(reports, t + 1e-9, side="right") - 1, 0, reports.size - 1)
    return reports, latest


def _base(log: Mapping[str, np.ndarray], gyro_sigma: float,
          generator: np.random.Generator) -> dict[str, np.ndarray]:
    raw = {name: np.asarray(log[name], dtype=float).copy() for name in CAR_SIGNALS
           if name in log}
    raw["r"] = yaw_rate(log) + gyro_sigma * generator.standard_normal(log["t"].size)
    return raw


def lane_camera_log(log: Mapping[str, np.ndarray], track, *, rate: float = 20.0,
                    latency: float = 0.05, view_range: float = 30.0,
                    noise: tuple[float, float, float, float] = (0.02, 1e-3, 1e-5, 1e-7),
                    gyro_sigma: float = 0.002, seed: int | None = None
                    ) -> dict[str, np.ndarray]:
    """A lane camera's log of a simulated drive.

    Every ``1/rate`` seconds the camera reports the lane centre ``latency`` seconds
    earlier as a cubic ``y(x) = c0 + c1·x + c2·x² + c3·x³`` in the vehicle frame (a
    least-squares fit of the track's centre line over ``0–view_range`` m ahead, weighted
    towards the near range), with
    Gaussian noise of ``noise`` (m, rad, 1/m, 1/m²) on the coefficients; the log holds each
    report until the next. The yaw rate ``r`` gets gyro noise ``gyro_sigma`` (rad/s); there
    is no ``gamma_s`` (cars do not measure it).

    Parameters
    ----------
    log : mapping of str to numpy.ndarray
        A simulated log (with ``x``, ``y``, ``heading``, ``s``).
    track : Track
        The track it was driven on.

    Returns
    -------
    dict of str to numpy.ndarray
        ``t``, ``v``, ``delta_sw``, ``gamma_d``, ``gamma_a``, ``r`` and ``lane_c0 …
        lane_c3``, on the simulated log's clock.
    """
    generator = np.random.default_rng(seed)
    t = np.asarray(log["t"], dtype=float)
    raw = _base(log, gyro_sigma, generator)
    reports, latest = _held(t, rate)
    scene = np.clip(reports - latency, t[0], t[-1])
    x0, y0, s0 = (np.interp(scene, t, log[name]) for name in ("x", "y", "s"))
    h0 = np.interp(scene, t, np.unwrap(log["heading"]))
    ahead = np.linspace(-5.0, view_range + 15.0, 120)
    cx, cy, _, _ = track.evaluate(s0[:, None] + ahead)
    dx, dy = cx - x0[:, None], cy - y0[:, None]
    forward = dx * np.cos(h0)[:, None] + dy * np.sin(h0)[:, None]
    left = -dx * np.sin(h0)[:, None] + dy * np.cos(h0)[:, None]
    coefficients = np.empty((reports.size, 4))
    for i in range(reports.size):
        inside = (forward[i] >= 0.0) & (forward[i] <= view_range)
        # Weighted towards the near range, which the camera sees best.
        weight = np.exp(-forward[i, inside] / (NEAR_WEIGHT * view_range))
        coefficients[i] = np.polynomial.polynomial.polyfit(forward[i, inside],
                                                           left[i, inside], 3, w=weight)
    coefficients += np.asarray(noise) * generator.standard_normal(coefficients.shape)
    for k in range(4):
        raw[f"lane_c{k}"] = coefficients[latest, k]
    return raw


def gnss_pose_log(log: Mapping[str, np.ndarray], *, rate: float = 10.0, latency: float = 0.0,
                  position_sigma: float = 0.1, heading_sigma: float = 0.005,
                  gyro_sigma: float = 0.002, seed: int | None = None) -> dict[str, np.ndarray]:
    """A GNSS receiver's log of a simulated drive.

    Every ``1/rate`` seconds a fix of the pose ``latency`` seconds earlier, with Gaussian
    noise ``position_sigma`` (m, each axis) and ``heading_sigma`` (rad), held until the
    next; the yaw rate ``r`` gets gyro noise ``gyro_sigma`` (rad/s); no ``gamma_s``.

    Returns
    -------
    dict of str to numpy.ndarray
        ``t``, ``v``, ``delta_sw``, ``gamma_d``, ``gamma_a``, ``r``, ``x``, ``y``,
        ``heading`` on the simulated log's clock.
    """
    generator = np.random.default_rng(seed)
    t = np.asarray(log["t"], dtype=float)
    raw = _base(log, gyro_sigma, generator)
    reports, latest = _held(t, rate)
    scene = np.clip(reports - latency, t[0], t[-1])
    for name, sigma in (("x", position_sigma), ("y", position_sigma),
                        ("heading", heading_sigma)):
        values = np.interp(scene, t, np.unwrap(log[name]) if name == "heading" else log[name])
        values = values + sigma * generator.standard_normal(values.size)
        raw[name] = values[latest]
    return raw
