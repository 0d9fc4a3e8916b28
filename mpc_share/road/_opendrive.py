"""OpenDRIVE roads as tracks (docs/tracks.md): the centre line of one lane.

Reads ASAM OpenDRIVE 1.4–1.8 files (``.xodr``) with the standard library's XML parser:
the Python OpenDRIVE readers on PyPI either need a newer Python than the package supports
or sample the geometry into polylines instead of evaluating it.

What is read: the plan view (``line``, ``spiral``, ``arc``, ``poly3`` and ``paramPoly3``
with ``pRange`` ``arcLength`` or ``normalized``), the lane offset and the lane widths of
every lane section, lane links between sections and road links between roads, and the
speed limits (the road's ``<type>`` and each lane's ``<speed>`` records).
Elevation, superelevation, lane heights and road marks are ignored: a track is planar.

The chosen lane's centre line is evaluated exactly (closed forms for lines, arcs and
clothoids; the cubics through their arc length) and turned into the chain of
straight / arc / clothoid segments every :class:`~mpc_share.road.Track` is: the lane
centre's curvature, linear between nodes placed where that is accurate to
``CURVATURE_TOLERANCE``, with a node at every geometry, lane-section, width and
lane-offset record so that a step in curvature stays a step.
"""

from __future__ import annotations

import math
import re
import warnings
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from mpc_share.road._track import (
    LANE_WIDTH_RANGE,
    MAX_CURVATURE,
    MAX_TRACK_LENGTH,
    Segment,
    Track,
    TrackError,
)

__all__ = ["load_opendrive", "opendrive_spec", "split_opendrive_spec"]

# Linear interpolation of the lane centre's curvature between nodes is kept within this
# (1/m): a heading drift of at most 1e-4 rad per km even if every error had one sign.
CURVATURE_TOLERANCE = 1e-7
MAX_NODE_SPACING = 20.0  # m, the longest segment of a curving lane centre
FINE_STEP = 0.25  # m, spacing of the samples that check the interpolation
# A planView whose pieces do not join within these is reported (the track follows the
# curvature, so a gap or a heading step moves the rest of the track off the file's).
JOIN_TOLERANCE = (0.01, 1e-3)  # m, rad
# The lane centre of the next lane section or road must start within this of where the
# lane ended (m), else the lane has ended: the track ends there.
LANE_CONTINUES = 0.05
_GAUSS = np.polynomial.legendre.leggauss(5)
CHOICE_SEPARATOR = "#"


class _Cubic:
    """``a + b·ds + c·ds² + d·ds³`` records starting at ``starts`` (road s, m)."""

    def __init__(self, starts: list[float], coefficients: list[tuple[float, ...]],
                 before_first_zero: bool):
        order = np.argsort(starts, kind="stable")
        self.starts = np.asarray(starts, dtype=float)[order]
        self.coefficients = np.asarray(coefficients, dtype=float).reshape(-1, 4)[order]
        self.before_first_zero = before_first_zero

    def __call__(self, s: np.ndarray, record_at: float | None = None,
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Value, first and second derivative at road ``s``, by the record in force at
        ``s`` or, given, at ``record_at`` for every point (a piece's ends by its own)."""
        where = s if record_at is None else np.full_like(s, record_at)
        index = np.clip(np.searchsorted(self.starts, where, side="right") - 1, 0, None)
        a, b, c, d = self.coefficients[index].T
        ds = np.maximum(s - self.starts[index], 0.0)
        value = a + ds * (b + ds * (c + ds * d))
        first = b + ds * (2 * c + 3 * d * ds)
        second = 2 * c + 6 * d * ds
        if self.before_first_zero:
            before = where < self.starts[0]
            value, first, second = (np.where(before, 0.0, v) for v in (value, first, second))
        return value, first, second


@dataclass
class _Geometry:
    """One planView record. ``evaluate(ds)`` gives the reference line at ``ds`` from its start.

    Returned: ``x, y, heading`` (m, m, rad) and the derivatives along the road's s of the
    heading (``dh``, 1/m; ``ddh``, 1/m²) and of the position (its length ``w``, 1 along
    an arc-length parametrised line).
    """

    s: float
    x: float
    y: float
    hdg: float
    length: float
    kind: str
    curvature: tuple[float, float] = (0.0, 0.0)  # line, arc, spiral: at start and end
    u: tuple[float, ...] = (0.0, 1.0, 0.0, 0.0)  # poly3 / paramPoly3: local u(p), v(p)
    v: tuple[float, ...] = (0.0, 0.0, 0.0, 0.0)
    p_max: float | None = None  # paramPoly3's parameter range; poly3: by arc length
    _arc: tuple[np.ndarray, np.ndarray, float] | None = field(default=None, repr=False)

    def evaluate(self, ds: np.ndarray) -> dict[str, np.ndarray]:
        if self.kind in ("line", "arc", "spiral"):
            k0, k1 = self.curvature
            segment = Segment("clothoid", self.length, k0, k1)
            dx, dy, heading, curvature = segment.local_pose(ds, self.hdg)
            rate = (k1 - k0) / self.length
            return {"x": self.x + dx, "y": self.y + dy, "h": heading, "dh": curvature,
                    "ddh": np.full_like(ds, rate), "w": np.ones_like(ds)}
        return self._evaluate_cubic(ds)

    # -- poly3 and paramPoly3 ---------------------------------------------------------
    def _derivatives(self, p: np.ndarray) -> tuple[np.ndarray, ...]:
        au, bu, cu, du = self.u
        av, bv, cv, dv = self.v
        u = au + p * (bu + p * (cu + p * du))
        v = av + p * (bv + p * (cv + p * dv))
        u1, v1 = bu + p * (2 * cu + 3 * du * p), bv + p * (2 * cv + 3 * dv * p)
        u2, v2 = 2 * cu + 6 * du * p, 2 * cv + 6 * dv * p
        return u, v, u1, v1, u2, v2, 6 * du, 6 * dv

    def _speed(self, p: np.ndarray) -> np.ndarray:
        _, _, u1, v1, *_ = self._derivatives(p)
        return np.hypot(u1, v1)

    def _arc_table(self) -> tuple[np.ndarray, np.ndarray, float]:
        """Arc length of the curve at a grid of its parameter: ``(p, sigma, scale)``.

        ``scale`` is the curve's length per metre of road s: the curve over its whole
        parameter range is stretched onto the record's length (1 for poly3, whose range
        is where the arc length reaches the length).
        """
        if self._arc is None:
            p_hi = self.length if self.p_max is None else self.p_max
            cells = max(32, int(math.ceil(self.length / 0.5)))
            p = np.linspace(0.0, p_hi, cells + 1)
            sigma = np.concatenate([[0.0], np.cumsum(_integral(self._speed, p[:-1], p[1:]))])
            if self.p_max is None:
                scale = 1.0  # |r'(u)| ≥ 1: the arc length reaches the length by u = length
            else:
                if not sigma[-1] > 0:
                    raise TrackError(f"paramPoly3 at s = {self.s:g} m has zero length")
                scale = sigma[-1] / self.length
            self._arc = (p, sigma, scale)
        return self._arc

    def _parameter(self, ds: np.ndarray) -> np.ndarray:
        """The curve parameter whose arc length is ``ds`` (scaled; Newton from a table)."""
        p_grid, sigma, scale = self._arc_table()
        target = np.clip(ds, 0.0, self.length) * scale
        p = np.interp(target, sigma, p_grid)
        cell = np.clip(np.searchsorted(sigma, target, side="right") - 1, 0, p_grid.size - 2)
        for _ in range(4):
            reached = sigma[cell] + _integral(self._speed, p_grid[cell], p)
            p = p - (reached - target) / self._speed(p)
        return p

    def _evaluate_cubic(self, ds: np.ndarray) -> dict[str, np.ndarray]:
        _, _, scale = self._arc_table()
        p = self._parameter(ds)
        u, v, u1, v1, u2, v2, u3, v3 = self._derivatives(p)
        speed2 = u1 * u1 + v1 * v1
        speed = np.sqrt(speed2)
        cross, dot = u1 * v2 - v1 * u2, u1 * u2 + v1 * v2
        dh_dp = cross / speed2
        ddh_dp = ((u1 * v3 - v1 * u3) * speed2 - 2 * cross * dot) / speed2**2
        # Road s runs along the curve's arc length (scaled): dp/ds = scale/|r'(p)|, and
        # d²p/ds² = −scale²·(r'·r'')/|r'|⁴.
        p1 = scale / speed
        p2 = -scale**2 * dot / speed2**2
        cos_h, sin_h = math.cos(self.hdg), math.sin(self.hdg)
        return {"x": self.x + cos_h * u - sin_h * v, "y": self.y + sin_h * u + cos_h * v,
                "h": self.hdg + np.arctan2(v1, u1), "dh": dh_dp * p1,
                "ddh": ddh_dp * p1**2 + dh_dp * p2, "w": np.full_like(ds, scale)}


def _integral(function, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """∫ function over [a, b] elementwise, 5-point Gauss–Legendre."""
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    nodes, weights = _GAUSS
    half, mid = 0.5 * (b - a), 0.5 * (b + a)
    total = np.zeros(np.broadcast(a, b).shape)
    for node, weight in zip(nodes, weights, strict=True):
        total = total + weight * function(mid + half * node)
    return total * half


@dataclass
class _Lane:
    id: int
    type: str
    width: _Cubic | None
    predecessor: int | None
    successor: int | None
    speed: list[tuple[float, float]] = field(default_factory=list)  # (road s m, m/s)


@dataclass
class _Section:
    s: float
    end: float
    lanes: dict[int, _Lane]


@dataclass
class _Link:
    element_type: str
    element_id: str
    contact: str | None


@dataclass
class _Road:
    id: str
    rule: str  # RHT | LHT
    geometries: list[_Geometry]
    lane_offset: _Cubic | None
    sections: list[_Section]
    predecessor: _Link | None
    successor: _Link | None
    speed: list[tuple[float, float]] = field(default_factory=list)  # (road s m, m/s)

    @property
    def length(self) -> float:
        last = self.geometries[-1]
        return last.s + last.length

    def reference(self, s: np.ndarray, record_at: float | None = None,
                  ) -> dict[str, np.ndarray]:
        """The reference line at road ``s`` (see :meth:`_Geometry.evaluate`), by the
        geometry at ``s`` or at ``record_at``."""
        starts = np.array([g.s for g in self.geometries])
        where = s if record_at is None else np.full_like(s, record_at)
        index = np.clip(np.searchsorted(starts, where, side="right") - 1, 0, len(starts) - 1)
        out = {key: np.empty_like(s) for key in ("x", "y", "h", "dh", "ddh", "w")}
        for i in np.unique(index):
            rows = index == i
            geometry = self.geometries[i]
            values = geometry.evaluate(np.clip(s[rows] - geometry.s, 0.0, geometry.length))
            for key, value in values.items():
                out[key][rows] = value
        return out

    def lane_offset_at(self, section: _Section, lane_id: int, s: np.ndarray,
                       record_at: float | None = None,
                       ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Lateral position of the lane's centre left of the reference line at ``s``.

        Returns ``(t, dt/ds, d²t/ds², width)`` (m, -, 1/m, m).
        """
        t, t1, t2 = (np.zeros_like(s) for _ in range(3))
        if self.lane_offset is not None:
            t, t1, t2 = self.lane_offset(s, record_at)
        side = 1 if lane_id > 0 else -1
        width = None
        for inner in range(1, abs(lane_id) + 1):
            lane = section.lanes.get(side * inner)
            if lane is None or lane.width is None:
                what = "missing" if lane is None else "without a <width>"
                raise TrackError(f"road {self.id!r}: lane {side * inner} is {what} in the lane "
                                 f"section at s = {section.s:g} m")
            w, w1, w2 = lane.width(s, record_at)
            share = 0.5 if inner == abs(lane_id) else 1.0
            t, t1, t2 = t + side * share * w, t1 + side * share * w1, t2 + side * share * w2
            width = w
        return t, t1, t2, width

    def breakpoints(self, section: _Section, lane_id: int) -> np.ndarray:
        """Road s where a record of the lane's centre line starts, within the section."""
        points = [section.s, section.end] + [g.s for g in self.geometries]
        if self.lane_offset is not None:
            points += list(self.lane_offset.starts)
        side = 1 if lane_id > 0 else -1
        for inner in range(1, abs(lane_id) + 1):
            lane = section.lanes.get(side * inner)
            if lane is not None and lane.width is not None:
                points += list(lane.width.starts)
        points = np.unique(np.clip(points, section.s, section.end))
        keep = np.concatenate([[True], np.diff(points) > 1e-6])
        points = points[keep]
        points[-1] = section.end
        return points


def _lane_centre(road: _Road, section: _Section, lane_id: int, s: np.ndarray,
                 record_at: float | None = None) -> dict[str, np.ndarray]:
    """The lane centre at road ``s``: ``x, y, heading, curvature, speed, width``.

    Every record is the one in force at ``record_at`` when given (a piece between
    breakpoints evaluates its ends by its own records).

    ``speed`` is dσ/ds, the lane centre's arc length σ per metre of road s. With the
    reference line r(s) (heading h, |r'| = w) and the lane centre q = r + t·n:
    q' = (w − t·h')·T + t'·n, so the heading is h + atan2(t', w − t·h') and the
    curvature its derivative per metre of σ.
    """
    ref = road.reference(s, record_at)
    t, t1, t2, width = road.lane_offset_at(section, lane_id, s, record_at)
    along = ref["w"] - t * ref["dh"]
    along1 = -t1 * ref["dh"] - t * ref["ddh"]  # w' = 0 for every geometry kind
    speed2 = along * along + t1 * t1
    if np.any(along <= 0):
        raise TrackError(f"road {road.id!r}: lane {lane_id} is farther from the reference "
                         "line than its radius of curvature (the lane centre folds over)")
    speed = np.sqrt(speed2)
    heading = ref["h"] + np.arctan2(t1, along)
    turn = ref["dh"] + (along * t2 - t1 * along1) / speed2
    return {"x": ref["x"] - t * np.sin(ref["h"]), "y": ref["y"] + t * np.cos(ref["h"]),
            "heading": heading, "curvature": turn / speed, "speed": speed, "width": width}


# -- reading the file ---------------------------------------------------------------------
def _tag(element: ET.Element) -> str:
    """Tag without an XML namespace (OpenDRIVE 1.8 files may declare one)."""
    return element.tag.rsplit("}", 1)[-1]


def _children(element: ET.Element, name: str) -> list[ET.Element]:
    return [child for child in element if _tag(child) == name]


def _child(element: ET.Element | None, name: str) -> ET.Element | None:
    if element is None:
        return None
    found = _children(element, name)
    return found[0] if found else None


def _number(element: ET.Element, name: str, where: str, default: float | None = None,
            ) -> float:
    text = element.get(name)
    if text is None:
        if default is not None:
            return default
        raise TrackError(f"{where}: <{_tag(element)}> has no attribute {name!r}")
    try:
        value = float(text)
    except ValueError:
        raise TrackError(f"{where}: <{_tag(element)}> attribute {name}={text!r} is not a "
                         "number") from None
    if not math.isfinite(value):
        raise TrackError(f"{where}: <{_tag(element)}> attribute {name}={text!r} is not finite")
    return value


def _cubic_records(elements: list[ET.Element], start_name: str, where: str, offset: float,
                   before_first_zero: bool) -> _Cubic | None:
    if not elements:
        return None
    starts = [offset + _number(e, start_name, where, 0.0) for e in elements]
    coefficients = [tuple(_number(e, key, where, 0.0) for key in "abcd") for e in elements]
    return _Cubic(starts, coefficients, before_first_zero)


def _parse_geometry(element: ET.Element, road_id: str) -> _Geometry | None:
    where = f"road {road_id!r}"
    s = _number(element, "s", where)
    where = f"road {road_id!r}, geometry at s = {s:g} m"
    x, y = _number(element, "x", where), _number(element, "y", where)
    hdg, length = _number(element, "hdg", where), _number(element, "length", where)
    if length < 0:
        raise TrackError(f"{where}: negative length {length:g} m")
    if length < 1e-9:
        return None  # a zero-length record moves nothing
    shapes = [child for child in element if _tag(child) in
              ("line", "arc", "spiral", "poly3", "paramPoly3")]
    if len(shapes) != 1:
        kinds = ", ".join(_tag(child) for child in element) or "nothing"
        raise TrackError(f"{where}: expected one of line, arc, spiral, poly3, paramPoly3, "
                         f"found {kinds}")
    shape = shapes[0]
    kind = _tag(shape)
    base = {"s": s, "x": x, "y": y, "hdg": hdg, "length": length, "kind": kind}
    if kind == "line":
        return _Geometry(**base)
    if kind == "arc":
        k = _number(shape, "curvature", where)
        return _Geometry(**base, curvature=(k, k))
    if kind == "spiral":
        return _Geometry(**base, curvature=(_number(shape, "curvStart", where),
                                            _number(shape, "curvEnd", where)))
    if kind == "poly3":
        return _Geometry(**base, v=tuple(_number(shape, key, where, 0.0) for key in "abcd"))
    p_range = shape.get("pRange", "normalized")
    if p_range not in ("arcLength", "normalized"):
        raise TrackError(f"{where}: paramPoly3 pRange must be arcLength or normalized, "
                         f"got {p_range!r}")
    return _Geometry(**base, u=tuple(_number(shape, f"{key}U", where, 0.0) for key in "abcd"),
                     v=tuple(_number(shape, f"{key}V", where, 0.0) for key in "abcd"),
                     p_max=length if p_range == "arcLength" else 1.0)


# OpenDRIVE's speed units (e_unitSpeed), in m/s; a record without a unit is in m/s.
_SPEED_UNITS = {"m/s": 1.0, "km/h": 1 / 3.6, "mph": 0.44704}
_NO_LIMIT = ("no limit", "undefined")


def _speed_max(speed: ET.Element, where: str) -> float:
    """A ``<speed max unit>`` record's limit (m/s; ``inf`` for "no limit"/"undefined")."""
    text = (speed.get("max") or "").strip()
    if text.lower() in _NO_LIMIT:
        return math.inf
    unit = (speed.get("unit") or "m/s").strip()
    if unit not in _SPEED_UNITS:
        raise TrackError(f"{where}: <speed> unit {unit!r} is not one of "
                         f"{', '.join(_SPEED_UNITS)}")
    value = _number(speed, "max", where)
    if not value > 0:
        raise TrackError(f"{where}: <speed> max={text!r} is not a speed above 0")
    return value * _SPEED_UNITS[unit]


def _road_speeds(element: ET.Element, where: str) -> list[tuple[float, float]]:
    """The road's ``<type>`` records as ``(s, limit)``: from ``s`` on (m), ``limit`` (m/s;
    ``inf`` where a type gives no speed)."""
    records = []
    for record in _children(element, "type"):
        speed = _child(record, "speed")
        records.append((_number(record, "s", where),
                        math.inf if speed is None else _speed_max(speed, where)))
    return sorted(records, key=lambda r: r[0])


def _lane_link(lane: ET.Element, which: str, where: str) -> int | None:
    found = _child(_child(lane, "link"), which)
    return None if found is None else int(_number(found, "id", where))


def _parse_road(element: ET.Element) -> _Road:
    road_id = element.get("id", "")
    where = f"road {road_id!r}"
    plan_view = _child(element, "planView")
    geometries = [] if plan_view is None else [
        g for g in (_parse_geometry(e, road_id) for e in _children(plan_view, "geometry"))
        if g is not None]
    if not geometries:
        raise TrackError(f"{where} has no planView geometry")
    geometries.sort(key=lambda g: g.s)
    link = _child(element, "link")
    links = {}
    for which in ("predecessor", "successor"):
        found = _child(link, which)
        links[which] = None if found is None else _Link(
            found.get("elementType", "road"), found.get("elementId", ""),
            found.get("contactPoint"))
    lanes_element = _child(element, "lanes")
    if lanes_element is None:
        raise TrackError(f"{where} has no <lanes>")
    lane_offset = _cubic_records(_children(lanes_element, "laneOffset"), "s", where, 0.0,
                                 before_first_zero=True)
    section_elements = _children(lanes_element, "laneSection")
    if not section_elements:
        raise TrackError(f"{where} has no <laneSection>")
    starts = [_number(e, "s", where) for e in section_elements]
    order = np.argsort(starts, kind="stable")
    road_end = geometries[-1].s + geometries[-1].length
    sections = []
    for rank, index in enumerate(order):
        section_element, s0 = section_elements[index], starts[index]
        end = starts[order[rank + 1]] if rank + 1 < len(order) else road_end
        at = f"{where}, lane section at s = {s0:g} m"
        if section_element.get("singleSide", "false") == "true":
            raise TrackError(f"{at}: singleSide lane sections are not supported")
        lanes = {}
        for side in ("left", "center", "right"):
            side_element = _child(section_element, side)
            for lane in [] if side_element is None else _children(side_element, "lane"):
                lane_id = int(_number(lane, "id", at))
                widths = _children(lane, "width")
                if not widths and _children(lane, "border") and lane_id != 0:
                    raise TrackError(f"{at}: lane {lane_id} gives <border> records instead "
                                     "of <width>: not supported")
                speeds = sorted((s0 + _number(record, "sOffset", at, 0.0),
                                 _speed_max(record, at))
                                for record in _children(lane, "speed"))
                lanes[lane_id] = _Lane(
                    lane_id, lane.get("type", "none"),
                    _cubic_records(widths, "sOffset", at, s0, before_first_zero=False),
                    _lane_link(lane, "predecessor", at), _lane_link(lane, "successor", at),
                    speeds)
        if end - s0 > 1e-6:
            sections.append(_Section(s0, end, lanes))
    if not sections:
        raise TrackError(f"{where}: no lane section lies on its planView")
    rule = element.get("rule", "RHT")
    return _Road(road_id, "LHT" if rule == "LHT" else "RHT",
                 geometries, lane_offset, sections, links["predecessor"], links["successor"],
                 _road_speeds(element, where))


def _read_roads(path: Path) -> list[ET.Element]:
    """The ``<road>`` elements of an OpenDRIVE file (revision 1.x)."""
    try:
        root = ET.parse(path).getroot()
    except ET.ParseError as exc:
        raise TrackError(f"{path}: not an OpenDRIVE file (XML error: {exc})") from None
    except UnicodeDecodeError:
        raise TrackError(f"{path}: not an OpenDRIVE file (not XML text)") from None
    if _tag(root) != "OpenDRIVE":
        raise TrackError(f"{path}: not an OpenDRIVE file (root element <{_tag(root)}>, "
                         "expected <OpenDRIVE>)")
    header = _child(root, "header")
    if header is not None and header.get("revMajor", "1").strip() != "1":
        raise TrackError(f"{path}: OpenDRIVE revision {header.get('revMajor')}."
                         f"{header.get('revMinor', '?')} is not supported (1.x is)")
    roads = _children(root, "road")
    if not roads:
        raise TrackError(f"{path}: the OpenDRIVE file has no <road>")
    return roads


# -- the path through the file: roads, lane sections, lanes ------------------------------
@dataclass(frozen=True)
class _Leg:
    road: _Road
    section: _Section
    lane: int
    direction: int  # +1 along the road's s, −1 against it


def _travel_direction(road: _Road, lane_id: int) -> int:
    """+1 where the lane's traffic runs along s: right lanes in right-hand traffic."""
    on_right = lane_id < 0
    return 1 if on_right == (road.rule == "RHT") else -1


def _first_lane(road: _Road, lane: int | None) -> int:
    """The chosen lane, or the first driving lane right of the reference line (in the
    lane section where that side's traffic starts)."""
    if lane is not None:
        if lane == 0:
            raise TrackError(f"road {road.id!r}: lane 0 is the reference line, not a lane "
                             "(right lanes are -1, -2, …; left lanes 1, 2, …)")
        start = road.sections[0 if _travel_direction(road, lane) > 0 else -1]
        if lane not in start.lanes:
            known = ", ".join(str(i) for i in sorted(start.lanes) if i != 0) or "none"
            raise TrackError(f"road {road.id!r} has no lane {lane} where its traffic starts "
                             f"(lane section at s = {start.s:g} m; lanes: {known})")
        return lane
    section = road.sections[0 if _travel_direction(road, -1) > 0 else -1]
    right = sorted((i for i in section.lanes if i < 0), reverse=True)
    for lane_id in right:
        if section.lanes[lane_id].type == "driving":
            return lane_id
    known = ", ".join(f"{i} ({section.lanes[i].type})" for i in right) or "none"
    raise TrackError(f"road {road.id!r} has no driving lane right of the reference line "
                     f"(right lanes: {known}); choose one with "
                     f"{_option('lane')}")


def _option(name: str) -> str:
    from mpc_share._options import option

    return option(name)


def _legs(roads: _Roads, first: _Road, lane: int, follow_links: bool,
          ) -> list[_Leg]:
    """Lane sections in driving order, across lane links and (when simple) road links.

    A road link is followed when it names a road (not a junction) that the path has not
    visited, through the lane's own link or, without one, the same lane.
    """
    legs: list[_Leg] = []
    road, direction = first, _travel_direction(first, lane)
    index = 0 if direction > 0 else len(road.sections) - 1
    visited = {road.id}
    while True:
        section = road.sections[index]
        if lane not in section.lanes:
            break  # the lane ends at the section boundary
        legs.append(_Leg(road, section, lane, direction))
        entry = section.lanes[lane]
        linked = entry.successor if direction > 0 else entry.predecessor
        nxt = index + direction
        if 0 <= nxt < len(road.sections):
            index, lane = nxt, linked if linked is not None else lane
            if lane == 0:
                break
            continue
        link = road.successor if direction > 0 else road.predecessor
        if not follow_links or link is None or link.element_type != "road" \
                or link.element_id not in roads or link.element_id in visited \
                or link.contact not in ("start", "end"):
            break
        road = roads[link.element_id]
        visited.add(road.id)
        new_direction = 1 if link.contact == "start" else -1
        if linked is not None:
            lane = linked
        elif new_direction != direction:
            lane = -lane  # meeting end to end: the same lane is on the other side
        direction = new_direction
        index = 0 if direction > 0 else len(road.sections) - 1
        if lane == 0 or sum(leg.road.length for leg in legs) > MAX_TRACK_LENGTH:
            break
    return legs


# -- the lane centre as segments ----------------------------------------------------------
@dataclass
class _Nodes:
    """Nodes of one piece in driving order: arc length steps and the exact lane centre."""

    sigma_steps: np.ndarray  # m, between consecutive nodes
    x: np.ndarray
    y: np.ndarray
    heading: np.ndarray
    curvature: np.ndarray
    width: np.ndarray  # lane width at the fine samples, m
    s: np.ndarray  # road s of the nodes, m


def _piece_nodes(leg: _Leg, a: float, b: float) -> _Nodes:
    """Nodes on road s ∈ [a, b] where the curvature is linear in arc length within
    ``CURVATURE_TOLERANCE`` (checked at samples every ``FINE_STEP``)."""
    road, section, lane = leg.road, leg.section, leg.lane
    m = max(8, int(math.ceil((b - a) / FINE_STEP)))
    fine = np.linspace(a, b, m + 1)
    middle = 0.5 * (a + b)
    centre = _lane_centre(road, section, lane, fine, middle)
    speed = lambda s: _lane_centre(road, section, lane, s, middle)["speed"]  # noqa: E731
    steps = _integral(speed, fine[:-1], fine[1:])
    sigma = np.concatenate([[0.0], np.cumsum(steps)])
    kappa = centre["curvature"]
    if np.ptp(kappa) <= 1e-12:
        chosen = np.array([0, m])
    else:
        n = max(1, int(math.ceil((b - a) / MAX_NODE_SPACING)))
        while True:
            chosen = np.unique(np.round(np.linspace(0, m, n + 1)).astype(int))
            error = np.abs(kappa - np.interp(sigma, sigma[chosen], kappa[chosen]))
            if chosen.size == m + 1 or np.max(error) <= CURVATURE_TOLERANCE:
                break
            n *= 2
    order = chosen if leg.direction > 0 else chosen[::-1]
    flip = leg.direction < 0
    return _Nodes(np.abs(np.diff(sigma[order])), centre["x"][order], centre["y"][order],
                  centre["heading"][order] + (math.pi if flip else 0.0),
                  -kappa[order] if flip else kappa[order], centre["width"], fine[order])


def _leg_pieces(leg: _Leg) -> list[_Nodes]:
    """The nodes of a lane section's pieces between breakpoints, in driving order."""
    points = leg.road.breakpoints(leg.section, leg.lane)
    spans = list(zip(points[:-1], points[1:], strict=True))
    if leg.direction < 0:
        spans.reverse()
    pieces = []
    for a, b in spans:
        nodes = _piece_nodes(leg, float(a), float(b))
        bad = np.abs(nodes.curvature) > MAX_CURVATURE
        if np.any(bad):
            where = int(np.argmax(bad))
            raise TrackError(
                f"road {leg.road.id!r}, lane {leg.lane}: curvature "
                f"{float(nodes.curvature[where]):.3g} 1/m at s = {float(nodes.s[where]):.1f} m, "
                f"a radius under {1 / MAX_CURVATURE:.0f} m (tighter than a car follows)")
        pieces.append(nodes)
    return pieces


def _median_width(pieces: list[_Nodes]) -> float:
    """The lane's median width along its length (m): a track has one lane width."""
    widths = np.concatenate([nodes.width for nodes in pieces])
    weights = np.concatenate([np.full(nodes.width.size, abs(nodes.s[-1] - nodes.s[0])
                                      / nodes.width.size) for nodes in pieces])
    order = np.argsort(widths)
    half = np.searchsorted(np.cumsum(weights[order]), 0.5 * np.sum(weights))
    return float(widths[order][min(half, widths.size - 1)])


def _segments(nodes: _Nodes) -> list[Segment]:
    segments = []
    for length, k0, k1 in zip(nodes.sigma_steps, nodes.curvature[:-1], nodes.curvature[1:],
                              strict=True):
        if length <= 0:
            continue
        if k0 == 0 and k1 == 0:
            segments.append(Segment("straight", float(length)))
        elif k0 == k1:
            segments.append(Segment("arc", float(length), float(k0), float(k0)))
        else:
            segments.append(Segment("clothoid", float(length), float(k0), float(k1)))
    return segments


def _leg_speed(leg: _Leg, s: float) -> float:
    """The speed limit at road ``s`` of a leg (m/s, ``inf`` for none): the lane's
    ``<speed>`` record in force, else the road's ``<type>`` record."""
    for records in (leg.section.lanes[leg.lane].speed, leg.road.speed):
        in_force = [limit for start, limit in records if start <= s]
        if in_force:
            return in_force[-1]
    return math.inf


def _speed_limits(pieces: list[tuple[_Leg, _Nodes]]) -> tuple[tuple[float, float], ...]:
    """The speed limits along the track: ``((s, limit), ...)`` from ``s`` on (m of the
    track's arc length, m/s; ``inf`` where the file gives none), starting at 0."""
    limits: list[tuple[float, float]] = []
    sigma0 = 0.0
    for leg, nodes in pieces:
        road_s = nodes.s if leg.direction > 0 else nodes.s[::-1]
        sigma = sigma0 + np.concatenate([[0.0], np.cumsum(nodes.sigma_steps)])
        if leg.direction < 0:
            sigma = sigma[::-1]
        a, b = float(road_s[0]), float(road_s[-1])
        starts = [start for records in (leg.section.lanes[leg.lane].speed, leg.road.speed)
                  for start, _ in records if a < start < b]
        cuts = np.unique([a, b, *starts])
        spans = [(float(np.interp(lo, road_s, sigma)), _leg_speed(leg, 0.5 * (lo + hi)))
                 for lo, hi in zip(cuts[:-1], cuts[1:], strict=True)]
        if leg.direction < 0:  # driven against s: a span begins where its road s ends
            spans = [(float(np.interp(hi, road_s, sigma)), limit) for (_, limit), hi
                     in zip(spans, cuts[1:], strict=True)][::-1]
        for start, limit in spans:
            if not limits or limit != limits[-1][1]:
                limits.append((start, limit))
        sigma0 += float(np.sum(nodes.sigma_steps))
    return tuple((round(max(start, 0.0), 6), limit) for start, limit in limits) \
        or ((0.0, math.inf),)


def _check_joins(road: _Road) -> None:
    """Warn when planView records do not join: the track keeps to the curvature."""
    for before, after in zip(road.geometries[:-1], road.geometries[1:], strict=True):
        end = before.evaluate(np.array([before.length]))
        gap = math.hypot(float(end["x"][0]) - after.x, float(end["y"][0]) - after.y)
        step = abs(math.remainder(float(end["h"][0]) - after.hdg, 2 * math.pi))
        if gap > JOIN_TOLERANCE[0] or step > JOIN_TOLERANCE[1]:
            warnings.warn(f"road {road.id!r}: the planView jumps {gap:.3g} m and "
                          f"{step:.3g} rad at s = {after.s:g} m; the track follows the "
                          "curvature and drifts off the file's later positions",
                          stacklevel=3)


class _Roads:
    """Roads by id, each parsed on first use."""

    def __init__(self, elements: dict[str, ET.Element]):
        self.elements, self.parsed = elements, {}

    def __contains__(self, road_id: str) -> bool:
        return road_id in self.elements

    def __getitem__(self, road_id: str) -> _Road:
        if road_id not in self.parsed:
            self.parsed[road_id] = _parse_road(self.elements[road_id])
        return self.parsed[road_id]


def _build(path: Path, road_id: str | None, lane: int | None, follow_links: bool) -> Track:
    elements = {}
    for element in _read_roads(path):
        elements.setdefault(element.get("id", ""), element)
    if road_id is None:
        road_id = next(iter(elements))
    if road_id not in elements:
        known = ", ".join(list(elements)[:12]) + (", …" if len(elements) > 12 else "")
        raise TrackError(f"{path}: no road {road_id!r} (roads: {known})")
    # Roads are read when the path reaches them: a defect elsewhere in the file is not
    # this track's.
    roads = _Roads(elements)
    try:
        first = roads[road_id]
        lane_id = _first_lane(first, lane)
        legs = _legs(roads, first, lane_id, follow_links)
    except TrackError as exc:
        raise TrackError(f"{path}: {exc}") from None
    segments: list[Segment] = []
    pieces: list[tuple[_Leg, _Nodes]] = []
    markers: dict[str, float] = {}
    sigma = 0.0
    for leg in legs:
        try:
            leg_pieces = _leg_pieces(leg)
        except TrackError as exc:
            raise TrackError(f"{path}: {exc}") from None
        if pieces:
            # The next lane section or road continues this lane only where it starts:
            # a lane that ends (a missing or wrong link) would jump sideways.
            last, nxt = pieces[-1][1], leg_pieces[0]
            if math.hypot(last.x[-1] - nxt.x[0], last.y[-1] - nxt.y[0]) > LANE_CONTINUES:
                break
        markers.setdefault(f"road_{_marker_name(leg.road.id)}", sigma)
        for nodes in leg_pieces:
            segments += _segments(nodes)
            pieces.append((leg, nodes))
            sigma += float(np.sum(nodes.sigma_steps))
    if not segments:
        raise TrackError(f"{path}: road {road_id!r}, lane {lane_id} has zero length")
    for driven in dict.fromkeys(leg.road.id for leg, _ in pieces):
        _check_joins(roads[driven])
    width = _median_width([nodes for _, nodes in pieces])
    lo, hi = LANE_WIDTH_RANGE
    if not lo <= width <= hi:
        raise TrackError(f"{path}: road {road_id!r}, lane {lane_id} is {width:.2f} m wide; a "
                         f"track's lane is {lo:g}–{hi:g} m wide (choose another with "
                         f"{_option('lane')})")
    total = float(sum(seg.length for seg in segments))
    markers.update({"start": 0.0, "end": total})
    first_nodes = pieces[0][1]
    origin = (float(first_nodes.x[0]), float(first_nodes.y[0]),
              float(math.remainder(first_nodes.heading[0], 2 * math.pi)))
    name = f"{path.stem} road {road_id} lane {lane_id}"
    try:
        track = Track(name, tuple(segments), round(width, 3), markers, origin=origin,
                      speed_limits=_speed_limits(pieces))
    except TrackError as exc:
        raise TrackError(f"{path}: {exc}") from None
    return track


def _marker_name(text: str) -> str:
    """A road id usable in a marker name (``--ident-range start:road_5``)."""
    return re.sub(r"[^A-Za-z0-9_.-]", "_", text) or "_"


# -- the public loader --------------------------------------------------------------------
def opendrive_spec(spec: str | Path, road_id: str | None = None, lane: int | None = None,
                   ) -> str:
    """The one-string form of an OpenDRIVE track: ``ROAD.xodr#road=ID:lane=N``.

    ``spec`` is a path or already such a string; ``road_id`` and ``lane`` are added to
    it (:class:`TrackError` if it names another). Every place that takes a track name
    takes this string (a sweep plan, ``compare --tracks``).

    Examples
    --------
    >>> opendrive_spec("roads/curves.xodr", road_id="1", lane=-1)
    'roads/curves.xodr#road=1:lane=-1'
    >>> opendrive_spec("curves.xodr#lane=-2", road_id="1")
    'curves.xodr#road=1:lane=-2'
    >>> opendrive_spec("curves.xodr")
    'curves.xodr'
    """
    path, road_id, lane = _merged(str(spec), road_id, lane)
    parts = ([f"road={road_id}"] if road_id is not None else []) + (
        [f"lane={lane}"] if lane is not None else [])
    return path + (CHOICE_SEPARATOR + ":".join(parts) if parts else "")


def split_opendrive_spec(spec: str) -> tuple[str, str | None, int | None] | None:
    """``(path, road_id, lane)`` of an OpenDRIVE track string, ``None`` for other tracks.

    Accepts ``ROAD.xodr`` and ``ROAD.xodr#road=ID:lane=N`` (either key optional).
    """
    head, sep, fragment = spec.rpartition(CHOICE_SEPARATOR)
    if not sep or not head.lower().endswith(".xodr"):
        return (spec, None, None) if spec.lower().endswith(".xodr") else None
    road_id, lane = None, None
    for item in filter(None, fragment.split(":")):
        key, equals, value = item.partition("=")
        if not equals or key not in ("road", "lane") or not value:
            raise TrackError(f"track {spec!r}: expected ROAD.xodr#road=ID:lane=N, "
                             f"got {item!r}")
        if key == "road":
            road_id = value
        else:
            lane = _lane_number(value, spec)
    return head, road_id, lane


def _lane_number(value: object, spec: str) -> int:
    try:
        number = float(value)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        number = math.nan
    if isinstance(value, bool) or not number.is_integer():
        raise TrackError(f"track {spec!r}: a lane is a whole number (-1, -2, … right of "
                         f"the reference line), got {value!r}")
    return int(number)


def _merged(spec: str, road_id: str | None, lane: int | None,
            ) -> tuple[str, str | None, int | None]:
    """``split_opendrive_spec`` with a road and lane given besides the string."""
    parsed = split_opendrive_spec(spec)
    if parsed is None:
        raise TrackError(f"track {spec!r} is not an OpenDRIVE (.xodr) file")
    path, written_road, written_lane = parsed
    if lane is not None:
        lane = _lane_number(lane, spec)
    road_id = None if road_id is None else str(road_id)
    for name, written, given in (("road", written_road, road_id), ("lane", written_lane, lane)):
        if written is not None and given is not None and written != given:
            raise TrackError(f"track {spec!r} names {name} {written}, and {given} is "
                             "given besides: give one")
    return (path, written_road if road_id is None else road_id,
            written_lane if lane is None else lane)


def load_opendrive(path: str | Path, road_id: str | None = None, lane: int | None = None,
                   *, follow_links: bool = True) -> Track:
    """The centre line of one lane of an OpenDRIVE road as a :class:`Track`.

    Parameters
    ----------
    path : str or pathlib.Path
        An ``.xodr`` file (ASAM OpenDRIVE 1.4–1.8), or ``ROAD.xodr#road=ID:lane=N``.
    road_id : str, optional
        The road's ``id``; default the file's first road.
    lane : int, optional
        Lane id (negative right of the reference line, positive left); default the
        first lane of type ``driving`` on the right (-1, -2, … in that order).
    follow_links : bool
        Continue onto the road the road links to (a road, not a junction, not yet
        visited), through the lane's links; the track ends where the lane does (no lane
        onwards, or one that does not start where this one ends).

    Returns
    -------
    Track
        Driven in the lane's direction of traffic (right lanes along the road's s in
        right-hand traffic), starting at the lane centre's first point (``origin``);
        arc length along the lane centre (m); ``lane_width`` the lane's median
        width (m); markers ``start``, ``end`` and ``road_ID`` where each road begins.
        Elevation and superelevation are ignored.

    Raises
    ------
    TrackError
        The file is not OpenDRIVE, the road or lane does not exist, a record is invalid,
        or the lane curves tighter than a 5 m radius.
    """
    text, road_id, lane = _merged(str(path), road_id, lane)
    path = Path(text)
    if not path.is_file():
        raise TrackError(f"track file not found: {path}")
    return _build(path, road_id, lane, follow_links)
