"""Speed profiles: how a human who keeps speed control drives a track.

The paper's participants controlled speed themselves (instructed 60 km/h) while the
model steered; they slow down in tight bends. :func:`curve_speed_profile` gives such a
profile — the slower of a cruise speed and the speed at a comfortable lateral
acceleration, with bounded longitudinal acceleration — and :func:`time_profile` turns it
into the ``(t, v)`` form the simulator takes.
"""

from __future__ import annotations

import numpy as np

from mpc_share.road import Track

__all__ = ["curve_speed_profile", "time_profile", "sinusoidal_profile"]


def curve_speed_profile(track: Track, v_cruise: float, *, a_lat: float = 3.0,
                        a_long: float = 0.8, ds: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """Speed along the track, ``(s [m], v [m/s])``.

    ``v = min(v_cruise, sqrt(a_lat/|rho|))`` (``a_lat`` in m/s²), then limited so that
    ``|dv/dt| ≤ a_long`` (m/s²) by a forward and a backward pass on ``v²``.
    """
    if not (v_cruise > 0 and a_lat > 0 and a_long > 0):
        raise ValueError("v_cruise, a_lat and a_long must be > 0")
    s = np.arange(0.0, track.length + ds / 2, ds)
    rho = np.abs(track.curvature(s))
    v = np.minimum(v_cruise, np.sqrt(a_lat / np.maximum(rho, 1e-9)))
    v2 = v**2
    for i in range(1, v2.size):  # accelerating out of bends
        v2[i] = min(v2[i], v2[i - 1] + 2 * a_long * ds)
    for i in range(v2.size - 2, -1, -1):  # braking before them
        v2[i] = min(v2[i], v2[i + 1] + 2 * a_long * ds)
    return s, np.sqrt(v2)


def time_profile(s: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """A distance profile ``v(s)`` as a time profile ``(t [s], v [m/s])``.

    Integrates ``dt = ds/v`` along the centre line; the car's own path differs from it by
    the lateral offset only (well under 1% in length).
    """
    v_mid = 0.5 * (v[1:] + v[:-1])
    t = np.concatenate([[0.0], np.cumsum(np.diff(s) / v_mid)])
    return t, np.asarray(v, dtype=float)


def sinusoidal_profile(v_low: float, v_high: float, period: float, duration: float,
                       dt: float = 0.1) -> tuple[np.ndarray, np.ndarray]:
    """A speed sweeping between ``v_low`` and ``v_high`` (m/s) with ``period`` (s).

    Speed variation makes ``Kr`` separable from ``Kp`` and ``Kc`` in identification.
    """
    t = np.arange(0.0, duration + dt, dt)
    mid, amp = 0.5 * (v_high + v_low), 0.5 * (v_high - v_low)
    return t, mid - amp * np.cos(2 * np.pi * t / period)
