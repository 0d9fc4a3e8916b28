"""Speed profiles: how a human who keeps speed control drives a track.

The paper's participants controlled speed themselves (instructed 60 km/h) while the
model steered; they slow down in tight bends. :func:`curve_speed_profile` gives such a
profile — the slower of a cruise speed and the speed at a comfortable lateral
acceleration, with bounded longitudinal acceleration — and :func:`time_profile` turns it
into the ``(t, v)`` form the simulator takes.
"""

from __future__ import annotations

import numpy as np

from mpc_share.road import FAR_SEARCH, Track

__all__ = ["curve_speed_profile", "road_speed_profile", "default_speed", "speed_text",
           "time_profile", "sinusoidal_profile",
           "ROAD_CRUISE_SPEED", "ROAD_LATERAL_ACCELERATION", "ROAD_ACCELERATION",
           "ROAD_DECELERATION", "ROAD_PREVIEW"]

# The speed a road is driven at by default (docs/tracks.md), m/s and m/s²: the cruise
# speed where the road records no limit (the paper's instructed 60 km/h), a lateral
# acceleration a driver finds comfortable (about a quarter of g, below the 3–4 m/s²
# drivers accept in tight bends), and gentle longitudinal limits.
ROAD_CRUISE_SPEED = 60 / 3.6
ROAD_LATERAL_ACCELERATION = 2.5
ROAD_ACCELERATION = 1.0
ROAD_DECELERATION = 1.5
# The look-ahead (m): the car is at a bend's speed once the bend's tightest part is this
# close, the distance over which the driver model's tangent point sees it coming (a bend
# entered faster is cut by that anticipation).
ROAD_PREVIEW = FAR_SEARCH


def curve_speed_profile(track: Track, v_cruise: float, *, a_lat: float = 3.0,
                        a_long: float = 0.8, ds: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """Speed along the track, ``(s [m], v [m/s])``.

    ``v = min(v_cruise, sqrt(a_lat/|rho|))`` (``a_lat`` in m/s²), then limited so that
    ``|dv/dt| ≤ a_long`` (m/s²) by a forward and a backward pass on ``v²``.
    """
    if not (v_cruise > 0 and a_lat > 0 and a_long > 0):
        raise ValueError("v_cruise, a_lat and a_long must be > 0")
    s = np.arange(0.0, track.length + ds / 2, ds)
    return s, _bounded(s, np.full(s.shape, float(v_cruise)), track, a_lat, a_long, a_long)


def road_speed_profile(track: Track, v_cruise: float = ROAD_CRUISE_SPEED, *,
                       a_lat: float = ROAD_LATERAL_ACCELERATION,
                       a_accel: float = ROAD_ACCELERATION,
                       a_decel: float = ROAD_DECELERATION,
                       preview: float = ROAD_PREVIEW,
                       ds: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """The speed a driver keeps along a road, ``(s [m], v [m/s])``.

    The road's speed limit (:meth:`~mpc_share.road.Track.speed_limit`; ``v_cruise`` where
    it records none), at most ``sqrt(a_lat/|rho|)`` with ``|rho|`` the tightest
    curvature within ``preview`` metres ahead, reached by accelerating at most
    ``a_accel`` and braking at most ``a_decel`` (m/s²): a lower speed ahead is reached
    where it begins.

    Examples
    --------
    >>> from mpc_share.road import load_track
    >>> s, v = road_speed_profile(load_track("meander"))  # bends down to a 55 m radius
    >>> round(float(v[0]) * 3.6), round(float(v.min()) * 3.6)  # km/h
    (60, 42)
    """
    if not (v_cruise > 0 and a_lat > 0 and a_accel > 0 and a_decel > 0 and preview >= 0):
        raise ValueError("v_cruise, a_lat, a_accel and a_decel must be > 0, preview >= 0")
    s = np.arange(0.0, track.length + ds / 2, ds)
    # A lower limit that begins between two samples already holds at the first.
    limit = np.minimum(track.speed_limit(s), track.speed_limit(np.minimum(s + ds, s[-1])))
    cap = np.where(np.isfinite(limit), limit, float(v_cruise))
    return s, _bounded(s, cap, track, a_lat, a_accel, a_decel, preview)


def default_speed(track: Track) -> float | tuple[np.ndarray, np.ndarray]:
    """The speed a run on ``track`` drives when none is given (m/s, or ``(t, v)``).

    A road read from a map (``track.speed_limits`` set: an OpenDRIVE file) is driven at
    :func:`road_speed_profile` as a time profile (a float where it is constant); any
    other track at :data:`ROAD_CRUISE_SPEED`.
    """
    if track.speed_limits is None:
        return ROAD_CRUISE_SPEED
    s, v = road_speed_profile(track)
    if np.ptp(v) < 1e-9:
        return float(v[0])
    return time_profile(s, v)


def speed_text(speed: float | tuple) -> str:
    """A speed for messages: ``60 km/h``, or a profile's range ``40–60 km/h``."""
    if isinstance(speed, tuple):
        v = np.asarray(speed[1], dtype=float) * 3.6
        low, high = float(np.min(v)), float(np.max(v))
        if round(low) != round(high):
            return f"{low:.0f}–{high:.0f} km/h"
        speed = low / 3.6
    return f"{float(speed) * 3.6:.0f} km/h"


def _bounded(s: np.ndarray, cap: np.ndarray, track: Track, a_lat: float, a_accel: float,
             a_decel: float, preview: float = 0.0) -> np.ndarray:
    """``min(cap, sqrt(a_lat/|rho|))`` with ``|rho|`` the largest within ``preview`` m
    ahead, then ``dv/dt`` within ``[−a_decel, a_accel]`` by a forward and a backward pass
    on ``v²`` (``d(v²)/ds = 2·dv/dt``)."""
    rho = np.abs(track.curvature(s))
    ahead = int(round(preview / (s[1] - s[0]))) if s.size > 1 else 0
    if ahead > 0:
        padded = np.concatenate([rho, np.full(ahead, rho[-1])])
        rho = np.lib.stride_tricks.sliding_window_view(padded, ahead + 1).max(axis=1)
    v2 = np.minimum(cap, np.sqrt(a_lat / np.maximum(rho, 1e-9))) ** 2
    ds = np.diff(s)
    for i in range(1, v2.size):  # accelerating out of bends
        v2[i] = min(v2[i], v2[i - 1] + 2 * a_accel * ds[i - 1])
    for i in range(v2.size - 2, -1, -1):  # braking before them
        v2[i] = min(v2[i], v2[i + 1] + 2 * a_decel * ds[i])
    return np.sqrt(v2)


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
