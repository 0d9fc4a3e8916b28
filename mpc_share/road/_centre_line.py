"""Roads given by their curvature or by a surveyed centre line (docs/from-your-car.md).

Two ways to get a road that vehicles' logs refer to:

- :func:`track_from_curvature` chains clothoids through a curvature profile: the road a
  lane camera's polynomial describes ahead of the car, or the shape of a surveyed centre
  line. The tangent point (docs/model.md) depends on the shape of the road ahead only, not
  on where the road lies in the world, so such a track gives the far angle exactly as the
  simulator computes it on its own tracks.
- :class:`CentreLine` is a polyline of world points (a map's centre line), smoothed, that
  positions are projected onto; its far angle comes from the track of its curvature.
"""

from __future__ import annotations

import csv
import math
import os
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np

from mpc_share.road._track import (
    FAR_SEARCH,
    LANE_WIDTH_RANGE,
    MAX_CURVATURE,
    Segment,
    Track,
    TrackError,
)

__all__ = ["MEASURED_STRAIGHT", "CentreLine", "load_centre_line", "track_from_curvature"]

CENTRE_LINE_STEP = 0.25  # m, spacing of the smoothed centre line's table
PROFILE_STEP = 1.0  # m, knot spacing of the curvature profile of a centre line
# 1/m: a measured road bending less than this (a radius over 5 km) is taken as straight.
MEASURED_STRAIGHT = 2e-4


def track_from_curvature(s: Sequence[float] | np.ndarray, curvature: Sequence[float] | np.ndarray,
                         lane_width: float = 3.5, name: str = "profile",
                         straight_below: float = 0.0) -> Track:
    """A track whose curvature varies linearly between the given knots (clothoids).

    Parameters
    ----------
    s : array-like
        Arc length of the knots, m, strictly increasing (shifted so that the track starts
        at the first knot).
    curvature : array-like
        Curvature at the knots, 1/m (> 0 left), clipped to the tracks' limit of a 5 m
        radius.
    lane_width : float
        Lane width, m.
    name : str
        Name of the track.
    straight_below : float
        Curvatures smaller in magnitude than this (1/m) are taken as 0. A measured
        profile scatters about 0 on a straight, and the tangent point's search stops where
        the road turns the other way (docs/model.md): without this, every sign change of
        the scatter would cut it short.

    Returns
    -------
    Track
        Starting at the origin heading east, one segment per interval between knots.

    Raises
    ------
    TrackError
        If there are fewer than two knots, ``s`` does not increase or a value is not finite.

    Examples
    --------
    >>> track = track_from_curvature([0.0, 50.0, 100.0], [0.0, 0.01, 0.01])
    >>> [segment.kind for segment in track.segments], track.length
    (['clothoid', 'arc'], 100.0)
    """
    s = np.asarray(s, dtype=float)
    curvature = np.clip(np.asarray(curvature, dtype=float), -MAX_CURVATURE, MAX_CURVATURE)
    curvature = np.where(np.abs(curvature) < straight_below, 0.0, curvature)
    if s.ndim != 1 or s.shape != curvature.shape or s.size < 2:
        raise TrackError("a curvature profile needs at least two knots (s and curvature "
                         "of one length)")
    if not (np.all(np.isfinite(s)) and np.all(np.isfinite(curvature))):
        raise TrackError("a curvature profile must be finite")
    lengths = np.diff(s)
    if not np.all(lengths > 0):
        raise TrackError("the knots of a curvature profile must have increasing s")
    segments = []
    for length, k0, k1 in zip(lengths.tolist(), curvature[:-1].tolist(),
                              curvature[1:].tolist(), strict=True):
        if k0 == k1:
            kind = "straight" if k0 == 0.0 else "arc"
        else:
            kind = "clothoid"
        segments.append(Segment(kind, length, k0, k1))
    return Track(name, tuple(segments), float(lane_width))


class CentreLine:
    """A road given as a polyline of its centre line in world coordinates.

    The points are smoothed by a cubic smoothing spline (``smoothing`` is the expected
    scatter of the points about the true line, m), tabulated every 0.25 m; positions are
    projected onto that table. Far angles come from :attr:`track`, the road rebuilt from the
    table's curvature (so its arc length is that of the centre line).

    Parameters
    ----------
    x, y : array-like
        Centre-line points in driving order, m (at least 4, no repeated points).
    lane_width : float
        Lane width, m.
    smoothing : float
        Scatter of the points about the centre line, m (0 interpolates them).
    name : str
        Name of the road.

    Attributes
    ----------
    table : dict of str to numpy.ndarray
        ``s, x, y, heading, curvature`` every 0.25 m (m, m, m, rad, 1/m).
    length : float
        Length along the smoothed line, m.
    lane_width : float
        Lane width, m.
    """

    def __init__(self, x: Sequence[float] | np.ndarray, y: Sequence[float] | np.ndarray, *,
                 lane_width: float = 3.5, smoothing: float = 0.05, name: str = "centre line"):
        from scipy.interpolate import UnivariateSpline

        x = np.asarray(x, dtype=float)
        y = np.asarray(y, dtype=float)
        lo, hi = LANE_WIDTH_RANGE
        if not lo <= lane_width <= hi:
            raise TrackError(f"{name}: lane_width must be within {lo:g}–{hi:g} m, "
                             f"got {lane_width:g}")
        if x.shape != y.shape or x.ndim != 1 or x.size < 4:
            raise TrackError(f"{name}: a centre line needs at least 4 points")
        if not (np.all(np.isfinite(x)) and np.all(np.isfinite(y))):
            raise TrackError(f"{name}: centre-line points must be finite")
        chord = np.hypot(np.diff(x), np.diff(y))
        if not np.all(chord > 0):
            row = int(np.flatnonzero(~(chord > 0))[0]) + 2
            raise TrackError(f"{name}: point {row} repeats the one before it")
        u = np.concatenate(([0.0], np.cumsum(chord)))
        factor = x.size * smoothing**2
        spline_x = UnivariateSpline(u, x, k=3, s=factor)
        spline_y = UnivariateSpline(u, y, k=3, s=factor)
        fine = np.linspace(0.0, u[-1], int(math.ceil(u[-1] / CENTRE_LINE_STEP)) + 1)
        dx, dy = spline_x.derivative(1)(fine), spline_y.derivative(1)(fine)
        ddx, ddy = spline_x.derivative(2)(fine), spline_y.derivative(2)(fine)
        px, py = spline_x(fine), spline_y(fine)
        # True arc length of the smoothed line (the chord parameter is only close to it).
        s = np.concatenate(([0.0], np.cumsum(np.hypot(np.diff(px), np.diff(py)))))
        speed = np.hypot(dx, dy)
        self.table = {"s": s, "x": px, "y": py, "heading": np.unwrap(np.arctan2(dy, dx)),
                      "curvature": (dx * ddy - dy * ddx) / speed**3}
        self.length = float(s[-1])
        self.lane_width = float(lane_width)
        self.name = name

    @property
    def track(self) -> Track:
        """The road rebuilt from the centre line's curvature, knots every 1 m."""
        if not hasattr(self, "_track"):
            knots = np.linspace(0.0, self.length, int(math.ceil(self.length / PROFILE_STEP)) + 1)
            self._track = track_from_curvature(knots, self.curvature(knots), self.lane_width,
                                               self.name, MEASURED_STRAIGHT)
        return self._track

    def curvature(self, s: np.ndarray | float) -> np.ndarray:
        """Curvature at arc length ``s``, 1/m (> 0 left)."""
        return np.interp(s, self.table["s"], self.table["curvature"])

    def project(self, x: np.ndarray, y: np.ndarray, heading: np.ndarray | None = None
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
        """Project world points onto the centre line, like :meth:`Track.project`.

        Returns ``(s, offset, psi_L)``: arc length (m), lateral offset left of the centre
        line (m) and heading error ``heading − road heading`` (rad, wrapped to (−π, π];
        None without ``heading``).
        """
        x = np.atleast_1d(np.asarray(x, dtype=float))
        y = np.atleast_1d(np.asarray(y, dtype=float))
        tab = self.table
        nearest = np.empty(x.size, dtype=int)
        for start in range(0, x.size, 256):  # chunked to bound memory on long roads
            part = slice(start, start + 256)
            distance = (x[part, None] - tab["x"]) ** 2 + (y[part, None] - tab["y"]) ** 2
            nearest[part] = np.argmin(distance, axis=1)
        s = tab["s"][nearest]
        for _ in range(2):  # along-track correction on the interpolated table
            cx, cy, ch = (np.interp(s, tab["s"], tab[key]) for key in ("x", "y", "heading"))
            along = (x - cx) * np.cos(ch) + (y - cy) * np.sin(ch)
            s = np.clip(s + along, 0.0, self.length)
        cx, cy, ch = (np.interp(s, tab["s"], tab[key]) for key in ("x", "y", "heading"))
        offset = -(x - cx) * np.sin(ch) + (y - cy) * np.cos(ch)
        psi_L = None
        if heading is not None:
            psi_L = np.angle(np.exp(1j * (np.asarray(heading, dtype=float) - ch)))
        return s, offset, psi_L

    def tangent_far_angle(self, s: np.ndarray, offset: np.ndarray) -> np.ndarray:
        """Tangent-point far angle at arc length ``s`` and lateral ``offset`` (m), rad.

        :meth:`Track.tangent_far_angle` on :attr:`track` (docs/model.md).
        """
        return self.track.tangent_far_angle(s, offset, search=FAR_SEARCH)


def load_centre_line(path: str | os.PathLike[str], lane_width: float = 3.5,
                     smoothing: float = 0.05,
                     transform: Callable[[np.ndarray, np.ndarray],
                                         tuple[np.ndarray, np.ndarray]] | None = None
                     ) -> CentreLine:
    """Read a centre-line polyline from a CSV file with columns ``x`` and ``y`` (m), or
    ``lat`` and ``lon`` (deg) with a ``transform`` to the pose's frame.

    Parameters
    ----------
    path : path-like
        Comma-separated file with a header row naming ``x`` and ``y`` (other columns are
        ignored), points in driving order in the same world frame as the log's pose.
    lane_width : float
        Lane width, m.
    smoothing : float
        Scatter of the points about the centre line, m.
    transform : callable, optional
        ``transform(lat, lon) -> (x, y)`` (deg to m): used when the file has ``lat`` and
        ``lon`` columns instead of ``x`` and ``y``.

    Returns
    -------
    CentreLine

    Raises
    ------
    TrackError
        If the file cannot be read, lacks a column or holds a non-numeric value.
    """
    path = Path(path)
    try:
        with path.open(newline="", encoding="utf-8-sig") as handle:
            rows = list(csv.DictReader(handle))
    except OSError as exc:
        raise TrackError(f"{path}: cannot read ({exc.strerror or exc})") from None
    header = set(rows[0]) if rows else set()
    names = ("x", "y") if {"x", "y"} <= header else ("lat", "lon")
    if not set(names) <= header or (names[0] == "lat" and transform is None):
        raise TrackError(f"{path}: a centre-line CSV needs columns x and y (m)"
                         + (", or lat and lon with a pose in latitude/longitude"
                            if transform is None else " or lat and lon (deg)"))
    try:
        first, second = (np.array([float(row[name]) for row in rows]) for name in names)
    except (TypeError, ValueError):
        raise TrackError(f"{path}: non-numeric {names[0]} or {names[1]}") from None
    x, y = transform(first, second) if names[0] == "lat" else (first, second)
    return CentreLine(x, y, lane_width=lane_width, smoothing=smoothing, name=str(path))
