"""Track geometry (docs/tracks.md): segments, centre line, lane edges, projection, visual angles.

A track is a chain of straight / arc / clothoid segments starting at the origin heading
east. Positions are evaluated in closed form per segment (Fresnel integrals for
clothoids); a dense table of the centre line serves fast look-ups (projection, CasADi
interpolants for the simulator).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import cached_property, lru_cache
from pathlib import Path
from typing import Any

import numpy as np

from mpc_share.params import data_path, list_builtin, read_toml

__all__ = [
    "TrackError",
    "Segment",
    "Track",
    "load_track",
    "tangent_angle_on_circle",
]

SEGMENT_KINDS = ("straight", "arc", "clothoid")
TABLE_STEP = 0.1  # m, resolution of the centre-line table
FAR_SEARCH = 60.0  # m, how far ahead the tangent point is searched
MAX_CURVATURE = 0.2  # 1/m: a radius of 5 m, tighter than any road a car can follow
# Plausibility limits of a track file: the centre-line table holds one point every
# TABLE_STEP, so a 100 km track is already 10⁶ points (a few tens of MB of tables).
MAX_TRACK_LENGTH = 100_000.0  # m, a single segment or the whole track
LANE_WIDTH_RANGE = (1.0, 20.0)  # m


class TrackError(ValueError):
    """A track file or track query is invalid."""


@dataclass(frozen=True)
class Segment:
    """One track segment with linearly varying curvature (constant for straight/arc).

    Attributes
    ----------
    kind : ``straight``, ``arc`` or ``clothoid``.   length : m.
    curvature_start, curvature_end : 1/m, > 0 for a left bend.
    """

    kind: str
    length: float
    curvature_start: float = 0.0
    curvature_end: float = 0.0

    def local_pose(self, ds: np.ndarray, heading0: float) -> tuple[np.ndarray, ...]:
        """Displacement, heading and curvature at ``ds`` (m) from the segment start.

        Returns ``(dx, dy, heading, curvature)``: closed form for straights and arcs, Fresnel
        integrals for clothoids.
        """
        ds = np.asarray(ds, dtype=float)
        k0 = self.curvature_start
        c = (self.curvature_end - self.curvature_start) / self.length
        heading = heading0 + k0 * ds + 0.5 * c * ds**2
        curvature = k0 + c * ds
        if abs(c) < 1e-12:
            if abs(k0) < 1e-12:
                dx, dy = ds * math.cos(heading0), ds * math.sin(heading0)
            else:
                dx = (np.sin(heading) - math.sin(heading0)) / k0
                dy = (math.cos(heading0) - np.cos(heading)) / k0
            return dx, dy, heading, curvature
        from scipy.special import fresnel  # on use: importing scipy.special costs ~0.2 s

        # Complete the square: heading = h0 + (c/2)(ds + k0/c)² − k0²/(2c), then
        # ∫ exp(i·a·u²) du = sqrt(π/(2|a|))·[C(t) ± i S(t)], t = u·sqrt(2|a|/π), a = c/2.
        a = 0.5 * c
        scale = math.sqrt(math.pi / (2 * abs(a)))
        u0 = k0 / c
        t0, t1 = u0 / scale, (ds + u0) / scale
        s1, c1 = fresnel(t1)
        s0, c0 = fresnel(t0)
        integral = scale * ((c1 - c0) + 1j * np.sign(a) * (s1 - s0))
        rot = np.exp(1j * (heading0 - k0**2 / (2 * c)))
        z = rot * integral
        return z.real, z.imag, heading, curvature


def _parse_segment(index: int, raw: Any) -> Segment:
    where = f"segment {index + 1}"
    if not isinstance(raw, dict):
        raise TrackError(f"{where}: expected a table, got {raw!r}")
    kind = raw.get("kind")
    if kind not in SEGMENT_KINDS:
        raise TrackError(f"{where}: field 'kind' must be one of {', '.join(SEGMENT_KINDS)}, "
                         f"got {kind!r}")
    allowed = {"straight": {"kind", "length"},
               "arc": {"kind", "length", "radius"},
               "clothoid": {"kind", "length", "curvature_start", "curvature_end"}}[kind]
    unknown = sorted(set(raw) - allowed)
    if unknown:
        raise TrackError(f"{where} ({kind}): unknown field(s) {', '.join(unknown)}")

    def number(name: str) -> float:
        if name not in raw:
            raise TrackError(f"{where} ({kind}): missing field '{name}'")
        value = raw[name]
        if isinstance(value, bool) or not isinstance(value, (int, float)) \
                or not math.isfinite(value):
            raise TrackError(f"{where} ({kind}): field '{name}' must be a finite number, "
                             f"got {value!r}")
        return float(value)

    length = number("length")
    if not 0 < length <= MAX_TRACK_LENGTH:
        raise TrackError(f"{where} ({kind}): field 'length' must be > 0 and at most "
                         f"{MAX_TRACK_LENGTH:.0f} m, got {length:g}")
    if kind == "straight":
        return Segment(kind, length)
    if kind == "arc":
        radius = number("radius")
        if abs(radius) < 1 / MAX_CURVATURE:
            raise TrackError(f"{where} (arc): field 'radius' must be at least "
                             f"{1 / MAX_CURVATURE:.0f} m in magnitude (sign = side), got {radius}")
        return Segment(kind, length, 1.0 / radius, 1.0 / radius)
    k0, k1 = number("curvature_start"), number("curvature_end")
    for name, value in (("curvature_start", k0), ("curvature_end", k1)):
        if abs(value) > MAX_CURVATURE:
            raise TrackError(f"{where} (clothoid): field '{name}' = {value} 1/m is a radius "
                             f"under {1 / MAX_CURVATURE:.0f} m (curvature is 1/radius)")
    return Segment(kind, length, k0, k1)


@dataclass(frozen=True, eq=False)  # identity hash: compiled simulators are cached per track
class Track:
    """A road: segments, lane width and named markers.

    Attributes
    ----------
    name : str.   segments : tuple of :class:`Segment`.
    lane_width : lane width, m.   markers : named arc-length positions, m.
    origin : world position (m, m) and heading (rad, anticlockwise from east) where the
        first segment starts; a track file's start at the origin heading east, an
        OpenDRIVE lane's where its centre line starts.
    speed_limits : ``((s, v_max), ...)``, the road's speed limit from arc length ``s``
        on (m, m/s; ``inf`` where the road gives none), starting at ``s = 0``; ``None``
        for a track that is not read from a road map (built-in and TOML tracks). A track
        with it is driven at :func:`mpc_share.sim.road_speed_profile` when no speed is
        given.
    """

    name: str
    segments: tuple[Segment, ...]
    lane_width: float = 3.5
    markers: dict[str, float] = field(default_factory=dict)
    origin: tuple[float, float, float] = (0.0, 0.0, 0.0)
    speed_limits: tuple[tuple[float, float], ...] | None = None

    def __post_init__(self) -> None:
        if not self.segments:
            raise TrackError(f"track {self.name!r} has no segments")
        lo, hi = LANE_WIDTH_RANGE
        if not lo <= self.lane_width <= hi:
            raise TrackError(f"track {self.name!r}: lane_width must be within {lo:g}–{hi:g} m, "
                             f"got {self.lane_width:g}")
        if not self.length <= MAX_TRACK_LENGTH:
            raise TrackError(f"track {self.name!r}: total length {self.length:.0f} m exceeds "
                             f"{MAX_TRACK_LENGTH:.0f} m")
        if len(self.origin) != 3 or not all(math.isfinite(v) for v in self.origin):
            raise TrackError(f"track {self.name!r}: origin must be three finite numbers "
                             f"(x, y in m, heading in rad), got {self.origin!r}")
        if self.speed_limits is not None:
            starts = [start for start, _ in self.speed_limits]
            if not starts or starts[0] != 0 or np.any(np.diff(starts) <= 0) \
                    or not all(0 <= s <= self.length and v > 0 for s, v in self.speed_limits):
                raise TrackError(f"track {self.name!r}: speed_limits must be (s, v_max) "
                                 "pairs from s = 0 on, s increasing within the track and "
                                 f"v_max > 0, got {self.speed_limits!r}")
        for key, value in self.markers.items():
            if not 0 <= value <= self.length:  # also False for NaN
                raise TrackError(f"track {self.name!r}: marker {key} = {value} m is outside "
                                 f"the track (0–{self.length:.1f} m)")

    # -- construction ---------------------------------------------------------------
    @classmethod
    def from_dict(cls, data: dict[str, Any], source: str = "track") -> Track:
        """Build from the parsed track TOML (docs/tracks.md)."""
        unknown = sorted(set(data) - {"name", "lane_width", "segment", "markers"})
        if unknown:
            raise TrackError(f"{source}: unknown top-level field(s) {', '.join(unknown)}")
        raw_segments = data.get("segment")
        if not isinstance(raw_segments, list) or not raw_segments:
            raise TrackError(f"{source}: needs at least one [[segment]]")
        segments = tuple(_parse_segment(i, raw) for i, raw in enumerate(raw_segments))
        lane_width = data.get("lane_width", 3.5)
        if isinstance(lane_width, bool) or not isinstance(lane_width, (int, float)):
            raise TrackError(f"{source}: lane_width must be a number, got {lane_width!r}")
        markers = data.get("markers", {})
        if not isinstance(markers, dict) or not all(
                isinstance(v, (int, float)) and not isinstance(v, bool)
                for v in markers.values()):
            raise TrackError(f"{source}: [markers] must map names to positions in m")
        try:
            return cls(str(data.get("name", Path(source).stem)), segments, float(lane_width),
                       {str(k): float(v) for k, v in markers.items()})
        except TrackError as exc:
            raise TrackError(f"{source}: {exc}") from None

    # -- geometry ---------------------------------------------------------------------
    @cached_property
    def _starts(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Arc length, position and heading at the start of every segment."""
        s0, x0, y0, h0 = [0.0], [self.origin[0]], [self.origin[1]], [self.origin[2]]
        for seg in self.segments:
            dx, dy, h, _ = seg.local_pose(np.array([seg.length]), h0[-1])
            s0.append(s0[-1] + seg.length)
            x0.append(x0[-1] + float(dx[0]))
            y0.append(y0[-1] + float(dy[0]))
            h0.append(float(h[0]))
        return np.array(s0), np.array(x0), np.array(y0), np.array(h0)

    @property
    def segment_starts(self) -> np.ndarray:
        """Arc length where each segment starts, m (one more entry: the track's end)."""
        return self._starts[0]

    def first_bend_start(self) -> float:
        """Arc length where the first segment that is not a straight starts, m."""
        for start, segment in zip(self.segment_starts, self.segments, strict=False):
            if segment.kind != "straight":
                return float(start)
        return self.length

    @property
    def length(self) -> float:
        """Total length, m."""
        return float(sum(seg.length for seg in self.segments))

    def marker(self, name: str) -> float:
        """Arc length of a named marker, m."""
        if name not in self.markers:
            known = ", ".join(self.markers) or "none"
            raise TrackError(f"track {self.name!r} has no marker {name!r} (markers: {known})")
        return self.markers[name]

    def evaluate(self, s: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Exact centre line at arc length ``s`` (m, clipped to the track).

        Returns ``(x, y, heading, curvature)`` in m, m, rad, 1/m.
        """
        s = np.clip(np.asarray(s, dtype=float), 0.0, self.length)
        s0, x0, y0, h0 = self._starts
        idx = np.clip(np.searchsorted(s0, s, side="right") - 1, 0, len(self.segments) - 1)
        out = [np.empty_like(s) for _ in range(4)]
        # Points grouped by segment with one sort (a mask per segment would cost
        # segments × points: minutes for the tables of a long track of short segments).
        flat_idx, flat_s = idx.ravel(), s.ravel()
        order = np.argsort(flat_idx, kind="stable")
        sorted_idx = flat_idx[order]
        segments = np.unique(sorted_idx)
        starts = np.searchsorted(sorted_idx, segments, side="left")
        ends = np.searchsorted(sorted_idx, segments, side="right")
        flat_out = [o.reshape(-1) for o in out]
        for i, a, b in zip(segments.tolist(), starts.tolist(), ends.tolist(), strict=True):
            rows = order[a:b]
            dx, dy, h, k = self.segments[i].local_pose(flat_s[rows] - s0[i], h0[i])
            flat_out[0][rows] = x0[i] + dx
            flat_out[1][rows] = y0[i] + dy
            flat_out[2][rows] = h
            flat_out[3][rows] = k
        return out[0], out[1], out[2], out[3]

    def curvature(self, s: Any) -> np.ndarray:
        """Road curvature at ``s``, 1/m (> 0 left)."""
        return self.evaluate(s)[3]

    def speed_limit(self, s: Any) -> np.ndarray:
        """The road's speed limit at arc lengths ``s`` (m/s; ``inf`` where there is
        none, everywhere on a track without ``speed_limits``)."""
        s = np.asarray(s, dtype=float)
        if self.speed_limits is None:
            return np.full(s.shape, np.inf)
        table = np.array(self.speed_limits, dtype=float).reshape(-1, 2)
        starts, limits = table[:, 0], table[:, 1]
        return limits[np.clip(np.searchsorted(starts, s, side="right") - 1, 0, None)]

    def lane_edges(self, s: Any) -> tuple[np.ndarray, np.ndarray]:
        """Left and right lane-edge points at ``s``: two arrays of shape ``(..., 2)``, m."""
        x, y, h, _ = self.evaluate(s)
        half = 0.5 * self.lane_width
        normal = np.stack([-np.sin(h), np.cos(h)], axis=-1)
        centre = np.stack([x, y], axis=-1)
        return centre + half * normal, centre - half * normal

    @cached_property
    def table(self) -> dict[str, np.ndarray]:
        """Centre line sampled every ``TABLE_STEP`` m: ``s, x, y, heading, curvature``."""
        n = int(math.ceil(self.length / TABLE_STEP))
        s = np.linspace(0.0, self.length, n + 1)
        x, y, h, k = self.evaluate(s)
        return {"s": s, "x": x, "y": y, "heading": h, "curvature": k}

    def project(self, x: Any, y: Any, heading: Any = None, s_guess: Any = None):
        """Project world points onto the centre line.

        Parameters
        ----------
        x, y : world position, m (arrays broadcast together).
        heading : vehicle heading, rad (optional).
        s_guess : arc length near the answer, m (optional; otherwise a global search).

        Returns
        -------
        (s, offset, psi_L) : arc length (m), lateral offset left of centre (m) and heading
        error ``heading − road heading`` (rad, wrapped to (−π, π]; ``None`` without heading).
        """
        x = np.atleast_1d(np.asarray(x, dtype=float))
        y = np.atleast_1d(np.asarray(y, dtype=float))
        tab = self.table
        if s_guess is None:
            # Global nearest table point; chunked to bound memory on long tracks.
            s = np.empty(x.shape)
            flat_x, flat_y, flat_s = x.ravel(), y.ravel(), s.ravel()
            for start in range(0, flat_x.size, 256):
                sl = slice(start, start + 256)
                d2 = (flat_x[sl, None] - tab["x"]) ** 2 + (flat_y[sl, None] - tab["y"]) ** 2
                flat_s[sl] = tab["s"][np.argmin(d2, axis=1)]
            s = flat_s.reshape(x.shape)
        else:
            s = np.broadcast_to(np.asarray(s_guess, dtype=float), x.shape).copy()
        # Newton on the tangential component of (P − c(s)); converges in 2–3 steps.
        for _ in range(4):
            cx, cy, ch, ck = self.evaluate(s)
            ex, ey = x - cx, y - cy
            along = ex * np.cos(ch) + ey * np.sin(ch)
            lateral = -ex * np.sin(ch) + ey * np.cos(ch)
            s = np.clip(s + along / (1.0 - ck * lateral), 0.0, self.length)
        cx, cy, ch, _ = self.evaluate(s)
        offset = -(x - cx) * np.sin(ch) + (y - cy) * np.cos(ch)
        psi_L = None
        if heading is not None:
            psi_L = np.angle(np.exp(1j * (np.asarray(heading, dtype=float) - ch)))
        return s, offset, psi_L

    def tangent_far_angle(self, s: Any, offset: Any, search: float = FAR_SEARCH,
                          step: float = 0.25) -> np.ndarray:
        """Geometric far angle: direction of the tangent point, rad, road frame (docs/model.md).

        The tangent point is where the inside lane edge, seen from the vehicle at arc
        length ``s`` and lateral ``offset`` (m, left +), reverses its bearing: the extreme
        bearing of the edge within ``search`` m ahead (the road direction at the window's
        end standing for the edge beyond it). The angle is measured from the road direction
        at the vehicle, so it carries no heading-error term. Left bends give positive
        angles; exactly 0 on a straight; ``arccos(R/(R+d))`` on a circle.
        """
        s = np.atleast_1d(np.asarray(s, dtype=float))
        offset = np.broadcast_to(np.asarray(offset, dtype=float), s.shape)
        flat = self._tangent_angles(s.ravel(), offset.ravel()[:, None], search, step)
        return flat[:, 0].reshape(s.shape)

    def _tangent_angles(self, s: np.ndarray, offsets: np.ndarray, search: float,
                        step: float) -> np.ndarray:
        """Far angle for arc lengths ``s[n]`` and offsets ``offsets[n or 1, m]`` -> ``[n, m]``.

        The lane edges ahead depend on ``s`` only, so they are evaluated once for every
        offset column.
        """
        ahead = np.arange(step, search + step / 2, step)
        cx, cy, ch, _ = self.evaluate(s)
        s_ahead = np.minimum(s[:, None] + ahead, self.length)
        ex, ey, eh, ek = self.evaluate(s_ahead)
        half = 0.5 * self.lane_width
        beyond = s[:, None] + ahead > self.length
        offsets = np.broadcast_to(offsets, (s.size, offsets.shape[-1]))
        extreme = {}
        for side, sign in (("left", 1.0), ("right", -1.0)):
            # The inside edge of a left bend is the left one. Its window ends where the road
            # starts curving the other way (an S-bend): the tangent point of the current bend
            # is the reversal before that. The edge beyond the window end is seen in the
            # direction of the road there, which bounds the extreme bearing: the angle is
            # exactly 0 on a straight and varies continuously as a bend enters or leaves.
            other_way = (sign * ek < -1e-9) | beyond
            first = np.where(other_way.any(axis=1), np.argmax(other_way, axis=1), ahead.size)
            visible = np.arange(ahead.size)[None, :] < first[:, None]
            h_stop = np.where(first > 0, np.take_along_axis(
                eh, np.maximum(first - 1, 0)[:, None], axis=1)[:, 0], ch)
            turn = h_stop - ch
            edge_x = ex - sign * half * np.sin(eh)
            edge_y = ey + sign * half * np.cos(eh)
            values = np.empty(offsets.shape)
            for j in range(offsets.shape[1]):
                off = offsets[:, j]
                px = cx - off * np.sin(ch)
                py = cy + off * np.cos(ch)
                bearing = np.arctan2(edge_y - py[:, None], edge_x - px[:, None]) - ch[:, None]
                bearing = np.remainder(bearing + np.pi, 2 * np.pi) - np.pi
                # Left edge: its minimum bearing is the tangent point of a left bend; right
                # edge: its maximum bearing, that of a right bend.
                b = np.where(visible, sign * bearing, np.inf)
                values[:, j] = sign * np.minimum(np.min(b, axis=-1), sign * turn)
            extreme[side] = values
        # A left bend shows a positive inside (left) extreme, a right bend a negative right
        # one; on a left bend the right edge's maximum is positive and drops out, and vice
        # versa.
        result = np.maximum(extreme["left"], 0.0) + np.minimum(extreme["right"], 0.0)
        return result

    def far_angle_table(self, offsets: np.ndarray | None = None, s_step: float = 0.25):
        """Tangent far angle on a grid of (arc length, lateral offset) for fast look-ups.

        Rows every ``s_step`` m from 0 to the first multiple of ``s_step`` at or past the
        track's end. Returns ``(s_grid, offset_grid, angle[s, offset])`` in m, m, rad; the
        default grid (27 offsets across the lane and 1.5 m beyond) is cached per track in
        memory. Computed by a native kernel where a C compiler exists
        (:mod:`mpc_share.road._tangent`), else by :meth:`tangent_far_angle`'s definition.

        The default row spacing is the spacing of the lane-edge points the definition
        looks at (0.25 m): the angle jumps where the tangent point moves to the other side
        of the road, and a lookup interpolates that jump over one row. With rows every
        0.5 m a simulated driver saw a bend-entry jump up to 25 ms (at 20 m/s) earlier than
        the geometric angle, and a pose prepared from the exact geometry of the same drive
        on esmini's ``curves.xodr`` identified up to 5.1 points worse than the simulator's
        own log (3.1 with rows every 0.25 m; ``benchmarks/prepare_roundtrip.py``).
        """
        if offsets is None:
            return self._default_far_table
        from mpc_share.road._tangent import tangent_table

        offsets = np.asarray(offsets, dtype=float)
        fast = tangent_table(self, offsets, s_step, FAR_SEARCH)
        if fast is not None:
            return fast[0], offsets, fast[1]
        s_grid = np.arange(int(math.ceil(self.length / s_step - 1e-9)) + 1) * s_step
        return s_grid, offsets, self._tangent_angles(s_grid, offsets[None, :], FAR_SEARCH, 0.25)

    @cached_property
    def _default_far_table(self):
        half = 0.5 * self.lane_width
        return self.far_angle_table(np.linspace(-half - 1.5, half + 1.5, 27))


def tangent_angle_on_circle(radius: float, distance_to_edge: float) -> float:
    """Tangent-point angle on a circle, rad: ``arccos(R/(R+d))`` (docs/model.md).

    ``radius`` is the inside edge radius (m), ``distance_to_edge`` the vehicle's distance
    to it (m).
    """
    return math.acos(radius / (radius + distance_to_edge))


def load_track(spec: str | Path | Track, road_id: str | None = None,
               lane: int | None = None) -> Track:
    """Load a track by built-in name (``meander``, ``highway``, …), TOML or OpenDRIVE path.

    An OpenDRIVE road (``ROAD.xodr``, docs/tracks.md) gives the centre line of one lane:
    ``road_id`` (default the file's first road) and ``lane`` (default the first driving
    lane right of the reference line), also written ``ROAD.xodr#road=ID:lane=N``; see
    :func:`~mpc_share.road.load_opendrive`.

    The same file (unchanged) gives the same :class:`Track` object, so its tables are
    computed once per process.

    Examples
    --------
    >>> track = load_track("meander")
    >>> track.length, track.lane_width, track.marker("P2")  # m
    (2500.0, 3.5, 1250.0)
    >>> load_track("meander") is track
    True
    >>> [s.kind for s in load_track("distraction").segments]
    ['straight', 'arc']
    """
    if isinstance(spec, Track):
        if road_id is not None or lane is not None:
            raise TrackError(_opendrive_only(road_id, lane))
        return spec
    spec = str(spec)
    from mpc_share.road._opendrive import _merged, split_opendrive_spec

    if split_opendrive_spec(spec) is not None:
        path_text, road, chosen = _merged(spec, road_id, lane)
        path = Path(path_text)
        try:
            stat = path.stat()
        except FileNotFoundError:
            raise TrackError(f"track file not found: {path}") from None
        return _load_opendrive_file(str(path.resolve()), stat.st_mtime_ns, stat.st_size,
                                    road, chosen)
    if road_id is not None or lane is not None:
        raise TrackError(_opendrive_only(road_id, lane))
    path = Path(spec)
    if path.suffix.lower() != ".toml":
        if spec not in list_builtin("tracks"):
            raise TrackError(f"unknown track {spec!r}: use a built-in name "
                             f"({', '.join(list_builtin('tracks'))}), a .toml or an "
                             ".xodr file")
        path = data_path("tracks", spec)
    try:
        stat = path.stat()
    except FileNotFoundError:
        raise TrackError(f"track file not found: {path}") from None
    return _load_track_file(str(path.resolve()), stat.st_mtime_ns, stat.st_size)


@lru_cache(maxsize=32)
def _load_track_file(path_text: str, mtime_ns: int, size: int) -> Track:
    return Track.from_dict(read_toml(path_text, "track", TrackError), source=path_text)


@lru_cache(maxsize=32)
def _load_opendrive_file(path_text: str, mtime_ns: int, size: int, road_id: str | None,
                         lane: int | None) -> Track:
    from mpc_share.road._opendrive import load_opendrive

    return load_opendrive(path_text, road_id, lane)


def _opendrive_only(road_id: str | None, lane: int | None) -> str:
    from mpc_share._options import option

    given = [option(key) for key, value in (("road_id", road_id), ("lane", lane))
             if value is not None]
    verb = "choose" if len(given) > 1 else "chooses"
    return f"{' and '.join(given)} {verb} within an OpenDRIVE (.xodr) track only"
