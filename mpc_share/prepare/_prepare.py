"""``prepare_log``: from what vehicles log to the log format (docs/from-your-car.md).

Two sources:

- ``"lanes"``: a lane camera's polynomial of the lane centre (or of both markings) in the
  vehicle frame, held at the camera's rate;
- ``"pose"``: a world pose (``x``, ``y``, ``heading``, or ``lat``/``lon``) map-matched onto
  a road (track TOML, centre-line CSV, or any road :func:`mpc_share.road.load_track`
  reads).

Both give ``y_cg``, ``psi_l``, ``rho``, the near angle and the tangent-point far angle as
docs/model.md defines them; ``gamma_s`` comes from the vehicle model when the log has no
aligning torque.
"""

from __future__ import annotations

import math
import os
import warnings
from collections.abc import Mapping
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from mpc_share.prepare._lanes import lane_geometry, shift_polynomial
from mpc_share.prepare._pose import MODEL_NOISE, gyro_noise, smooth_pose
from mpc_share.prepare._signals import (
    MAX_LAG_S,
    estimate_lag,
    interpolate_updates,
    sideslip,
    updates,
)

__all__ = ["PrepareOptions", "PrepareReport", "PreparedLog", "prepare_log", "SOURCES"]

SOURCES = ("lanes", "pose")
LANE_COLUMNS = tuple(f"lane_c{k}" for k in range(4))
MARKING_COLUMNS = {side: tuple(f"lane_{side}_c{k}" for k in range(4)) for side in ("left", "right")}
MIN_SPEED = 1.0  # m/s: slower rows carry no steering model (NaN in the output)
# A sensor this slow leaves the driver's 0.5–2 Hz of steering poorly sampled.
SLOW_SENSOR_HZ = 15.0
SLOW_FIX_HZ = 5.0  # pose fixes: the yaw rate carries the car between them
# A latency estimate whose correlation is below this is not trusted (not applied).
MIN_LAG_CORRELATION = 0.5
# A latency this large (s) changes tau_p by as much when not compensated.
LATENCY_WARNING_S = 0.015
# A latency estimate is applied when it exceeds this many of its standard errors.
LAG_SIGNIFICANCE = 2.0
# Pose: twice the log-likelihood the fixes must gain from a latency over none (χ²(1) at
# 1 %). Fixes placed at the wrong time disagree with the yaw rate in every bend by the
# latency times the yaw rate (a heading error of 2.7 mrad for 15 ms at 0.18 rad/s),
# which turns into centimetres of offset error: the smoother's own likelihood tells that
# far more sharply than the correlation of the heading with the yaw rate does.
LATENCY_LIKELIHOOD_RATIO = 6.63
LIKELIHOOD_LAG_STEP = 0.001  # s: the pose latency's search stops at this precision
LIKELIHOOD_SEARCH_STEPS = 4  # and after at most this many parabola steps
# Where the heading's correlation puts the latency at or below zero (it scatters by tens
# of milliseconds), the search starts from this lag instead, s: a GNSS receiver's typical
# latency, the size of lag whose effect on the fixes is plain.
LIKELIHOOD_PROBE_S = 0.05
# Process noise of the heading error when the yaw rate is the heading's derivative (its
# noise cannot be told from the signal), rad/s/√Hz.
DERIVED_YAW_RATE_NOISE = 5e-4
# m: the pose's offset averaged over the log, known to less than this, biases no driver
# parameter by more than a few percent (docs/from-your-car.md: on esmini's curves.xodr a
# common offset error of 1 cm moves Kc by about 20 % and Kp by 13 %).
MEAN_OFFSET_LIMIT = 0.002


_AUTO = ("position_sigma", "heading_sigma", "yaw_rate_sigma")  # options that take "auto"


@dataclass(frozen=True)
class PrepareOptions:
    """How ``prepare`` derives the log format's columns (docs/from-your-car.md).

    Attributes
    ----------
    source : {"lanes", "pose"}
        What the log holds. Default ``"lanes"``.
    camera_x : float
        Lanes: the polynomials are about a point this far ahead of the centre of gravity
        (the camera), m. Default 0 (about the centre of gravity).
    lane_width : float
        Lane width, m, when the log has no marking polynomials (and for a centre-line
        road). Default 3.5.
    view_range : float
        Lanes: how far ahead the polynomial describes the road, m. Default 50.
    min_confidence : float
        Lanes: reports whose ``lane_confidence`` (0–1) is below this are dropped. Default 0.5.
    smooth : bool
        Lanes: pass a smoothing spline through the reports' offset, heading error and
        curvature (its smoothing chosen by generalised cross-validation) instead of an
        interpolating one. A camera's scatter in the near angle is noise in an input of
        the fit, which biases the neuromuscular time constant. Default True.
    latency : "auto" or float
        Sensor latency, s, removed from the lane or pose reports: ``"auto"`` estimates it
        against the yaw rate and applies it when the estimate is clear. Default ``"auto"``.
    max_gap : float
        Longest interval between two sensor reports bridged by interpolation, s; longer
        ones are dropouts (NaN rows, which ``identify`` splits at). Default 0.5.
    sideslip : {"dynamic", "steady"}
        How ``beta`` (for ``gamma_s``) is computed from yaw rate, speed and steering angle
        (:func:`~mpc_share.prepare.sideslip`). Default ``"dynamic"``.
    position_sigma : "auto" or float
        Pose: noise of the fixes' positions, m (each axis): ``"auto"`` estimates it from
        the fixes' residuals about the smoothed track. Default ``"auto"``.
    heading_sigma : "auto" or float
        Pose: noise of the fixes' headings, rad (``"auto"``: estimated likewise). Default
        ``"auto"``.
    yaw_rate_sigma : "auto" or float
        Pose: process noise of the heading error, rad/s/√Hz: ``"auto"`` takes the gyro's
        white-noise density from the yaw rate's second differences and adds the model's
        own error (:data:`~mpc_share.prepare.MODEL_NOISE`). Default ``"auto"``.
    road_smoothing : float
        Pose on a centre-line CSV: the scatter of its points about the true line, m
        (the smoothing spline's tolerance). Default 0.05.
    heading_reference : {"east", "north"}
        Pose: ``heading`` counted from east anticlockwise (the log format) or a compass
        heading from north clockwise. Default ``"east"``.
    """

    source: str = "lanes"
    camera_x: float = 0.0
    lane_width: float = 3.5
    view_range: float = 50.0
    min_confidence: float = 0.5
    smooth: bool = True
    latency: str | float = "auto"
    max_gap: float = 0.5
    sideslip: str = "dynamic"
    position_sigma: str | float = "auto"
    heading_sigma: str | float = "auto"
    yaw_rate_sigma: str | float = "auto"
    road_smoothing: float = 0.05
    heading_reference: str = "east"

    def __post_init__(self) -> None:
        from mpc_share.logs import LogError

        if self.source not in SOURCES:
            raise LogError(f"source must be lanes or pose, got {self.source!r}")
        if self.sideslip not in ("dynamic", "steady"):
            raise LogError(f"sideslip must be dynamic or steady, got {self.sideslip!r}")
        if self.heading_reference not in ("east", "north"):
            raise LogError(f"heading reference must be east or north, "
                           f"got {self.heading_reference!r}")
        if self.latency != "auto" and not (isinstance(self.latency, int | float)
                                           and 0 <= self.latency <= 1.0):
            raise LogError(f"latency must be 'auto' or 0–1 s, got {self.latency!r}")
        for name, low, high in (("lane_width", 1.0, 20.0), ("view_range", 5.0, 200.0),
                                ("min_confidence", 0.0, 1.0), ("max_gap", 0.01, 10.0),
                                ("position_sigma", 1e-3, 50.0), ("heading_sigma", 1e-4, 1.0),
                                ("yaw_rate_sigma", 1e-5, 1.0), ("camera_x", -5.0, 10.0),
                                ("road_smoothing", 0.0, 20.0)):
            value = getattr(self, name)
            if value == "auto" and name in _AUTO:
                continue
            if not (isinstance(value, int | float) and low <= value <= high):
                auto = "'auto' or " if name in _AUTO else ""
                raise LogError(f"{name.replace('_', ' ')} must be {auto}within "
                               f"{low:g}–{high:g}, got {value!r}")


@dataclass
class PrepareReport:
    """What ``prepare`` derived and what to be wary of.

    Attributes
    ----------
    source : str
        ``"lanes"`` or ``"pose"``.
    sensor_rate_hz : float
        Median rate of the lane or pose reports, Hz.
    latency_s : float or None
        Latency removed from the reports, s (None: none removed).
    latency_estimate_s : float or None
        Latency estimated against the yaw rate, s (None: not estimated).
    latency_correlation : float or None
        Correlation of that estimate (1 = the two signals agree perfectly).
    latency_error_s : float or None
        Standard error of that estimate, s (from its spread over blocks of the log); an
        estimate under two of them is not applied (lanes).
    latency_likelihood_s : float or None
        Pose: the latency at which the smoother's likelihood of the fixes peaks, s (None:
        not searched, for the estimate against the yaw rate was not positive and clear).
    latency_likelihood_ratio : float or None
        Pose: twice the log-likelihood the fixes gain at that latency over none; the
        latency is removed when it exceeds :data:`LATENCY_LIKELIHOOD_RATIO`.
    dropout_s : float
        Time not covered by the reports (NaN rows of the derived columns), s.
    dropouts : int
        Number of dropouts.
    low_confidence_share : float or None
        Share of lane reports dropped for low confidence.
    gamma_s : str
        Where ``gamma_s`` comes from: ``"log"`` or ``"vehicle model (<sideslip>)"``.
    road : str or None
        The road map-matched onto (pose).
    options : dict
        The :class:`PrepareOptions` used.
    warnings : list of str
        What may bias an identification from this log.
    position_sigma : float or None
        Pose: noise of the fixes' positions, m (each axis), used by the smoother:
        estimated from the fixes' residuals or as given (``options`` says which).
    heading_sigma : float or None
        Pose: noise of the fixes' headings, rad, likewise (None: no heading).
    yaw_rate_noise : float or None
        Pose: process noise of the heading error, rad/s/√Hz.
    gyro_bias : float or None
        Pose: the yaw rate's bias estimated by the smoother, rad/s (removed).
    speed_scale : float or None
        Pose: the scale of the logged speed estimated by the smoother (true speed over
        logged).
    offset_sigma : float or None
        Pose: the smoother's standard deviation of the offset ``y_cg``, m (rms over the
        log): its error reaches the near angle divided by the near-point distance.
    offset_mean_sigma : float or None
        Pose: the standard deviation of the offset's error averaged over the log, m: the
        fixes' noise over the square root of their number (white fixes; a GNSS whose
        error drifts slowly does worse). Over :data:`MEAN_OFFSET_LIMIT` a warning says
        what it does to an identification.
    """

    source: str
    sensor_rate_hz: float
    latency_s: float | None
    latency_estimate_s: float | None
    latency_correlation: float | None
    latency_error_s: float | None
    dropout_s: float
    dropouts: int
    low_confidence_share: float | None
    gamma_s: str
    road: str | None
    options: dict[str, Any]
    warnings: list[str] = field(default_factory=list)
    position_sigma: float | None = None
    heading_sigma: float | None = None
    yaw_rate_noise: float | None = None
    gyro_bias: float | None = None
    speed_scale: float | None = None
    offset_sigma: float | None = None
    latency_likelihood_s: float | None = None
    latency_likelihood_ratio: float | None = None
    offset_mean_sigma: float | None = None

    def to_dict(self) -> dict[str, Any]:
        """The report as a JSON-serialisable dict."""
        return asdict(self)

    def describe(self, warnings: bool = True) -> str:
        """A few lines for a terminal (with the warnings unless ``warnings`` is False)."""
        latency = ("none removed" if self.latency_s is None
                   else f"{1000 * self.latency_s:.0f} ms removed")
        if self.latency_estimate_s is not None:
            spread = ("" if self.latency_error_s is None or not math.isfinite(self.latency_error_s)
                      else f" ± {1000 * self.latency_error_s:.0f}")
            likelihood = ("" if self.latency_likelihood_s is None else
                          f"; the fixes' likelihood peaks at "
                          f"{1000 * self.latency_likelihood_s:.0f} ms, log-likelihood ratio "
                          f"{self.latency_likelihood_ratio:.1f} over none")
            latency += (f" (estimated {1000 * self.latency_estimate_s:.0f}{spread} ms against "
                        f"the yaw rate, correlation {self.latency_correlation:.2f}"
                        f"{likelihood})")
        lines = [f"source: {self.source}" + (f" on road {self.road}" if self.road else ""),
                 f"sensor reports: {self.sensor_rate_hz:.1f} Hz; latency: {latency}",
                 f"dropouts: {self.dropouts} ({self.dropout_s:.1f} s of NaN rows)",
                 f"gamma_s: {self.gamma_s}"]
        if self.position_sigma is not None:
            options = self.options or {}

            def how(name: str) -> str:
                return "estimated" if options.get(name, "auto") == "auto" else "given"

            heading = ("" if self.heading_sigma is None else
                       f", headings {1000 * self.heading_sigma:.1f} mrad "
                       f"({how('heading_sigma')})")
            lines.append(f"pose noise: positions {self.position_sigma:.3f} m "
                         f"({how('position_sigma')}){heading}; yaw-rate process noise "
                         f"{self.yaw_rate_noise:.1e} rad/s/√Hz ({how('yaw_rate_sigma')})")
            lines.append(f"smoother: gyro bias {1000 * self.gyro_bias:+.2f} mrad/s, speed "
                         f"scale {self.speed_scale:.4f}, offset known to "
                         f"±{100 * self.offset_sigma:.1f} cm"
                         + ("" if self.offset_mean_sigma is None else
                            f", its mean over the log to ±{1000 * self.offset_mean_sigma:.1f} "
                            "mm"))
        if self.low_confidence_share is not None:
            lines.append(f"low-confidence lane reports dropped: "
                         f"{100 * self.low_confidence_share:.1f} %")
        if warnings:
            lines += [f"warning: {message}" for message in self.warnings]
        return "\n".join(lines)


@dataclass
class PreparedLog:
    """The result of :func:`prepare_log`.

    Attributes
    ----------
    log : dict of str to numpy.ndarray
        A log in the log format (docs/log-format.md), SI units; NaN rows at dropouts.
    report : PrepareReport
        What was derived and the warnings.
    """

    log: dict[str, np.ndarray]
    report: PrepareReport


def _read(raw: str | os.PathLike[str] | Mapping[str, Any], mapping: Any, rate: float | None
          ) -> tuple[dict[str, np.ndarray], str]:
    from mpc_share.logs import LogError, read_log

    if isinstance(raw, Mapping):
        if mapping is not None:
            raise LogError("a column mapping applies to a file; rename the columns of a dict")
        table = {name: np.asarray(values, dtype=float) for name, values in raw.items()}
        return table, "<log>"
    return read_log(raw, mapping=mapping, required=("v", "delta_sw", "gamma_d"), fill="split",
                    rate=rate), str(raw)


def _lane_coefficients(table: Mapping[str, np.ndarray], where: str
                       ) -> tuple[np.ndarray, np.ndarray | None]:
    """Centre-line coefficients ``(n, 4)`` and the lane width per row (None: not logged)."""
    from mpc_share.logs import LogError

    def stacked(names: tuple[str, ...]) -> np.ndarray:
        n = table["t"].size
        return np.column_stack([table[name] if name in table else np.zeros(n)
                                for name in names])

    if all(name in table for name in LANE_COLUMNS[:3]):
        return stacked(LANE_COLUMNS), None
    if all(name in table for side in MARKING_COLUMNS.values() for name in side[:3]):
        left, right = stacked(MARKING_COLUMNS["left"]), stacked(MARKING_COLUMNS["right"])
        return 0.5 * (left + right), left[:, 0] - right[:, 0]
    raise LogError(f"{where}: a lane log needs columns lane_c0, lane_c1, lane_c2 (lane_c3 "
                   "optional), or lane_left_c0..c2 and lane_right_c0..c2 (map them with a "
                   "column mapping)")


def _latency(options: PrepareOptions, t: np.ndarray, t_reports: np.ndarray,
             values: np.ndarray, reference: np.ndarray | None, what: str,
             warnings_out: list[str]
             ) -> tuple[float | None, float | None, float | None, float | None]:
    """Latency applied, its estimate, the estimate's correlation and standard error."""
    estimate = correlation = error = None
    if reference is not None and np.sum(np.isfinite(reference)) > 10:
        lag, score, spread = estimate_lag(t, t_reports, values, reference, options.max_gap)
        if math.isfinite(lag):
            estimate, correlation = lag, score
            error = spread if math.isfinite(spread) else None
    if options.latency != "auto":
        return float(options.latency), estimate, correlation, error
    if estimate is None:
        warnings_out.append(f"the {what} latency could not be estimated (no yaw rate r): "
                            "it adds to tau_p; give the latency if you know it")
        return None, None, None, None
    if correlation < MIN_LAG_CORRELATION:
        warnings_out.append(f"the {what} latency estimate ({1000 * estimate:.0f} ms) is "
                            f"unclear (correlation {correlation:.2f} with the yaw rate) and "
                            "was not applied: tau_p includes the sensor's latency")
        return None, estimate, correlation, error
    # An estimate within its noise of zero is noise: removing it would shift tau_p.
    if estimate <= 0.0 or (error is not None and estimate < LAG_SIGNIFICANCE * error):
        return None, estimate, correlation, error
    warnings_out += _limit_note(what, estimate, 0.01)
    return estimate, estimate, correlation, error


def _limit_note(what: str, latency: float | None, resolution: float) -> list[str]:
    """The note for a latency within ``resolution`` (s, the search's) of the end of the
    searched range (:data:`MAX_LAG_S`)."""
    if latency is None or latency < MAX_LAG_S - resolution:
        return []
    return [f"the {what} latency reaches the searched limit ({1000 * MAX_LAG_S:.0f} ms): "
            "tau_p may include the rest of it"]


def _dropouts(t: np.ndarray, derived: np.ndarray) -> tuple[int, float]:
    from mpc_share.logs import mask_runs

    runs = mask_runs(~np.isfinite(derived))
    step = float(np.median(np.diff(t)))
    return len(runs), float(sum(b - a for a, b in runs) * step)


def _from_lanes(table: dict[str, np.ndarray], options: PrepareOptions, vehicle: Any,
                where: str, notes: list[str]) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    from mpc_share.dynamics import near_angle, near_point_offset

    t = table["t"]
    coefficients, width = _lane_coefficients(table, where)
    columns = [coefficients[:, k] for k in range(4)]
    reports = updates(columns)
    low_share = None
    if "lane_confidence" in table and reports.size:
        confident = table["lane_confidence"][reports] >= options.min_confidence
        low_share = float(1.0 - np.mean(confident))
        if low_share > 0.05:
            notes.append(f"{100 * low_share:.0f} % of the lane reports have a confidence "
                         f"under {options.min_confidence:g} and were dropped")
        reports = reports[confident]
    if reports.size < 10:
        from mpc_share.logs import LogError

        raise LogError(f"{where}: fewer than 10 usable lane reports")
    polynomials = coefficients[reports]
    if options.camera_x:
        polynomials = shift_polynomial(polynomials, options.camera_x)
    lane_width = (np.full(reports.size, options.lane_width) if width is None
                  else np.clip(width[reports], 1.0, 20.0))
    geometry = lane_geometry(polynomials, lane_width, options.view_range)
    t_reports = t[reports]
    reference = None
    if "r" in table:
        rho_now = interpolate_updates(t, t_reports, geometry.rho, options.max_gap)
        reference = table["r"] - table["v"] * rho_now
    latency, estimate, correlation, error = _latency(options, t, t_reports, geometry.psi_l,
                                                     reference, "lane camera", notes)
    shifted = t_reports - (latency or 0.0)
    derived = {name: interpolate_updates(t, shifted, getattr(geometry, name), options.max_gap,
                                         options.smooth)
               for name in ("y_cg", "psi_l", "rho")}
    derived["theta_far"] = _far_angle_between_reports(t, table["v"], shifted, geometry.roads,
                                                      derived["y_cg"])
    l_s = vehicle.l_s
    derived["theta_near"] = near_angle(derived["psi_l"],
                                       near_point_offset(derived["y_cg"], derived["psi_l"], l_s),
                                       l_s)
    info = {"t_reports": t_reports, "latency": latency, "estimate": estimate,
            "correlation": correlation, "error": error, "low_share": low_share, "road": None}
    return derived, info


def _far_angle_between_reports(t: np.ndarray, v: np.ndarray, t_reports: np.ndarray,
                               roads: list, y_cg: np.ndarray) -> np.ndarray:
    """The far angle on every row: on the road of the last report, as far along it as the
    car has driven since, at the row's offset; continuous across reports.

    Per row rather than per report: the tangent point moves quickly where a bend comes
    into view or the road turns the other way, faster than a camera's reports follow.
    Where a report takes over, the angle on its road differs from the angle on the last
    one by the reports' noise; that step is spread over the interval before the report
    (the log is offline), since steps at the camera's rate read as a held, delayed
    signal.
    """
    from mpc_share.prepare._lanes import TRAVEL

    distance = np.concatenate(([0.0], np.cumsum(0.5 * (v[1:] + v[:-1]) * np.diff(t))))
    at_report = np.interp(t_reports, t, distance)
    latest = np.searchsorted(t_reports, t, side="right") - 1
    theta_far = np.full(t.size, np.nan)
    usable = (latest >= 0) & np.isfinite(y_cg)
    order = np.flatnonzero(usable)
    reports = np.unique(latest[order])
    step = np.zeros(t_reports.size)  # per report: its angle less the last road's, there
    first_row = {}
    for report in reports:
        rows = order[latest[order] == report]
        travelled = np.clip(distance[rows] - at_report[report], 0.0, TRAVEL)
        theta_far[rows] = roads[report].tangent_far_angle(travelled, y_cg[rows])
        first_row[report] = rows[0]
    for report in reports:
        previous = report - 1
        if previous not in first_row or t_reports[report] - t_reports[previous] <= 0:
            continue
        row = first_row[report]
        travelled = np.clip(distance[row] - at_report[previous], 0.0, TRAVEL)
        before = roads[previous].tangent_far_angle(np.array([travelled]),
                                                   np.array([y_cg[row]]))[0]
        step[report] = theta_far[row] - before
    for report in reports:
        nxt = report + 1
        if nxt >= t_reports.size or step[nxt] == 0.0:
            continue
        rows = order[latest[order] == report]
        share = (t[rows] - t_reports[report]) / (t_reports[nxt] - t_reports[report])
        theta_far[rows] += np.clip(share, 0.0, 1.0) * step[nxt]
    return theta_far


def road_angles(road: Any, s: np.ndarray, y_cg: np.ndarray, psi_l: np.ndarray, l_s: float
                ) -> tuple[np.ndarray, np.ndarray]:
    """The near and far angles (rad) of a car at arc length ``s`` (m) of ``road`` (a
    :class:`~mpc_share.road.Track` or centre line), ``y_cg`` (m) to the left of its lane
    centre and ``psi_l`` (rad) off its heading, as the model defines them (docs/model.md):
    the near point ``l_s`` (m) ahead, the tangent point of the lane edge. ``nan`` where
    ``s`` or ``y_cg`` is not finite."""
    from mpc_share.dynamics import near_angle, near_point_offset

    s, y_cg = np.asarray(s, dtype=float), np.asarray(y_cg, dtype=float)
    covered = np.isfinite(s) & np.isfinite(y_cg)
    theta_far = np.full(s.shape, np.nan)
    theta_far[covered] = road.tangent_far_angle(s[covered], y_cg[covered])
    return near_angle(psi_l, near_point_offset(y_cg, psi_l, l_s), l_s), theta_far


def _road(road: Any, transform: Any, options: PrepareOptions) -> tuple[Any, str]:
    """The road a pose is map-matched onto, and its name for the report."""
    from mpc_share.road import CentreLine, Track, load_centre_line, load_track

    if isinstance(road, Track | CentreLine):
        return road, getattr(road, "name", "road")
    path = Path(road)
    if path.suffix.lower() == ".csv":
        return load_centre_line(path, lane_width=options.lane_width,
                                smoothing=options.road_smoothing, transform=transform), str(path)
    return load_track(road), str(road)


def _projection(table: Mapping[str, np.ndarray]):
    """A local transverse Mercator projection about the first fix (needs pyproj)."""
    try:
        from pyproj import Transformer
    except ImportError as exc:  # an optional dependency, only for latitude/longitude
        from mpc_share.logs import LogError

        raise LogError("latitude/longitude need pyproj: pip install mpc-share[geo]") from exc
    lat, lon = table["lat"], table["lon"]
    first = int(np.flatnonzero(np.isfinite(lat) & np.isfinite(lon))[0])
    local = (f"+proj=tmerc +lat_0={lat[first]:.9f} +lon_0={lon[first]:.9f} +k=1 "
             "+ellps=WGS84 +units=m")
    transformer = Transformer.from_crs("EPSG:4326", local, always_xy=True)

    def transform(latitude: np.ndarray, longitude: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        east, north = transformer.transform(np.asarray(longitude), np.asarray(latitude))
        return np.asarray(east, dtype=float), np.asarray(north, dtype=float)

    return transform


def _from_pose(table: dict[str, np.ndarray], options: PrepareOptions, road: Any,
               vehicle: Any, where: str, notes: list[str]
               ) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    from mpc_share.logs import LogError

    if road is None:
        raise LogError("a pose log needs a road to map-match onto (a track TOML, a "
                       "centre-line CSV or an OpenDRIVE file)")
    t = table["t"]
    transform = None
    if "x" not in table and {"lat", "lon"} <= set(table):
        transform = _projection(table)
        table["x"], table["y"] = transform(table["lat"], table["lon"])
    if not {"x", "y"} <= set(table):
        raise LogError(f"{where}: a pose log needs columns x and y (m) or lat and lon (deg)")
    road, road_name = _road(road, transform, options)
    heading = table.get("heading")
    if heading is not None and options.heading_reference == "north":
        heading = 0.5 * math.pi - heading
    columns = [table["x"], table["y"]] + ([heading] if heading is not None else [])
    given = set(table)
    fixes = updates(columns)
    if fixes.size < 10:
        raise LogError(f"{where}: fewer than 10 position fixes")
    s_fix, offset, psi_fix = road.project(table["x"][fixes], table["y"][fixes],
                                          None if heading is None else heading[fixes])
    if "r" not in table:
        if heading is None:
            raise LogError(f"{where}: a pose log needs a yaw rate r or a heading")
        notes.append("no yaw rate r: it is taken from the heading's derivative")
        smooth = interpolate_updates(t, t[fixes], np.unwrap(heading[fixes]), options.max_gap)
        table["r"] = np.gradient(smooth, t)
    t_fix = t[fixes]
    latency = estimate = correlation = error = None
    lag_notes: list[str] = []  # the correlation's, unless the fixes' likelihood decides
    if heading is not None:
        latency, estimate, correlation, error = _latency(
            options, t, t_fix, np.unwrap(heading[fixes]), table["r"], "pose", lag_notes)
    elif options.latency != "auto":
        latency = float(options.latency)
    else:
        notes.append("the pose latency cannot be estimated without a heading: it adds to "
                      "tau_p; give the latency if you know it")
    if "beta" not in table:
        table["beta"] = sideslip(table, vehicle, options.sideslip)
    yaw_rate_noise = _yaw_rate_noise(options, t, table["r"], derived_r="r" not in given)

    given_noise = tuple(None if getattr(options, name) == "auto" else getattr(options, name)
                        for name in ("position_sigma", "heading_sigma"))

    def smoothed_at(lag: float, noise: tuple = given_noise) -> tuple[Any, np.ndarray]:
        """The smoother with each fix describing the car ``lag`` s before its row (fixes'
        noise ``noise``, None: estimated), and the fixes' times so shifted (s)."""
        shifted_ = t_fix - lag
        rows = np.clip(np.searchsorted(t, shifted_), 0, t.size - 1)
        s_guess = interpolate_updates(t, shifted_, s_fix, options.max_gap)
        return smooth_pose(
            t, table["v"], table["r"], table["beta"], rows,
            np.maximum(t[rows] - shifted_, 0.0), s_fix, offset, psi_fix, road.curvature,
            *noise, yaw_rate_noise, np.nan_to_num(s_guess)), shifted_

    peak = ratio = None
    if options.latency == "auto" and estimate is not None:
        latency, peak, ratio, (smoothed, shifted) = _latency_by_likelihood(estimate,
                                                                           smoothed_at)
        notes += _limit_note("pose", latency, LIKELIHOOD_LAG_STEP)
    else:
        notes.extend(lag_notes)
        smoothed, shifted = smoothed_at(latency or 0.0)
    s_reported = interpolate_updates(t, shifted, s_fix, options.max_gap)
    covered = np.isfinite(s_reported) & np.isfinite(smoothed.s)
    s = np.where(covered, smoothed.s, np.nan)
    rho = np.full(t.size, np.nan)
    rho[covered] = road.curvature(s[covered])
    psi_l = np.where(covered, smoothed.psi_l, np.nan)
    y_cg = np.where(covered, smoothed.y_cg, np.nan)
    theta_near, theta_far = road_angles(road, s, y_cg, psi_l, vehicle.l_s)
    derived = {"y_cg": y_cg, "psi_l": psi_l, "rho": rho, "theta_far": theta_far, "s": s,
               "theta_near": theta_near}
    # The gyro and the heading measure the offset's derivatives only: averaged over the
    # log it keeps the fixes' averaged noise, which no smoother removes and which the
    # identification cannot tell from the driver (docs/from-your-car.md).
    mean_sigma = smoothed.position_sigma / math.sqrt(fixes.size)
    if mean_sigma > MEAN_OFFSET_LIMIT:
        notes.append(
            f"the offset averaged over the log is known to about ±{1000 * mean_sigma:.1f} mm "
            f"only ({fixes.size} fixes of {smoothed.position_sigma:.3f} m): on a winding "
            "road each millimetre of a common offset error can move Kc by 2 % and Kp by "
            "1.3 %; a longer drive or a more precise pose (RTK) brings it down")
    for name in ("x", "y"):
        derived[name] = interpolate_updates(t, shifted, table[name][fixes], options.max_gap)
    if heading is not None:
        derived["heading"] = interpolate_updates(t, shifted, np.unwrap(heading[fixes]),
                                                 options.max_gap)
    info = {"t_reports": t_fix, "latency": latency, "estimate": estimate,
            "correlation": correlation, "error": error, "low_share": None, "road": road_name,
            "pose": smoothed, "likelihood": (peak, ratio), "offset_mean_sigma": mean_sigma}
    return derived, info


def _latency_by_likelihood(estimate: float, smoothed_at: Any
                           ) -> tuple[float | None, float, float, tuple[Any, np.ndarray]]:
    """The pose latency the fixes bear out: the lag at which the smoother's likelihood of
    the fixes peaks, or none.

    The correlation of the heading with the yaw rate sees the heading's timing only, and
    its ``estimate`` (s) scatters by ten milliseconds and more; the smoother sees every
    fix against the yaw rate and speed. Fixes placed at a wrong time contradict the gyro
    in every bend, so the likelihood peaks sharply at the latency.
    The search (parabolas through the best lags, starting from none, half the estimate
    and the estimate, or :data:`LIKELIHOOD_PROBE_S` where the estimate is not positive)
    holds the fixes' noise at its estimate without a latency; the latency found is
    removed when the fixes gain more than :data:`LATENCY_LIKELIHOOD_RATIO` over none.

    Returns
    -------
    (latency, peak, ratio, (smoothing, shifted)) : float or None, float, float, tuple
        Latency removed (s, None: none), the lag of the likelihood's peak (s), twice the
        log-likelihood it gains over none, and the smoothing and shifted fix times at
        the latency removed.
    """
    without = smoothed_at(0.0)
    noise = (without[0].position_sigma, without[0].heading_sigma)
    best, gain = _likelihood_peak(estimate, lambda lag: smoothed_at(lag, noise)[0].log_likelihood)
    if best > 0.0 and 2.0 * gain > LATENCY_LIKELIHOOD_RATIO:
        return best, best, 2.0 * gain, smoothed_at(best)
    return None, best, 2.0 * gain, without


def _likelihood_peak(estimate: float, log_likelihood: Any) -> tuple[float, float]:
    """The lag (s, within 0 and the searched limit) where ``log_likelihood(lag)`` peaks,
    and its gain over lag 0 (nats).

    Parabolas through the three best lags evaluated, from 0, ``estimate``/2 and
    ``estimate`` (:data:`LIKELIHOOD_PROBE_S` for an estimate not positive), until a new
    lag lands within :data:`LIKELIHOOD_LAG_STEP` of one evaluated: near its peak the
    likelihood of a lag error is quadratic.
    """
    start = estimate if estimate > 2.0 * LIKELIHOOD_LAG_STEP else LIKELIHOOD_PROBE_S
    values = {lag: log_likelihood(lag) for lag in (0.0, 0.5 * start, start)}
    for _ in range(LIKELIHOOD_SEARCH_STEPS):
        lags = np.array(sorted(sorted(values, key=values.get)[-3:]))
        a, b, _ = np.polyfit(lags, [values[lag] for lag in lags], 2)
        if a >= 0.0:  # not concave: the best lag evaluated stands
            break
        peak = float(np.clip(-b / (2.0 * a), 0.0, MAX_LAG_S))
        if min(abs(peak - lag) for lag in values) < LIKELIHOOD_LAG_STEP:
            break
        values[peak] = log_likelihood(peak)
    best = max(values, key=values.get)
    return best, values[best] - values[0.0]


def _pose_report(smoothed: Any) -> dict[str, float | None]:
    if smoothed is None:
        return {}
    return {"position_sigma": smoothed.position_sigma, "heading_sigma": smoothed.heading_sigma,
            "yaw_rate_noise": smoothed.yaw_rate_noise, "gyro_bias": smoothed.gyro_bias,
            "speed_scale": smoothed.speed_scale, "offset_sigma": smoothed.offset_sigma}


def _yaw_rate_noise(options: PrepareOptions, t: np.ndarray, r: np.ndarray,
                    derived_r: bool) -> float:
    """Process noise of the heading error, rad/s/√Hz: as given, or the gyro's noise
    (from the yaw rate's second differences) with the model's own error added."""
    if options.yaw_rate_sigma != "auto":
        return float(options.yaw_rate_sigma)
    density = math.nan if derived_r else gyro_noise(t, r)
    if not math.isfinite(density):
        return DERIVED_YAW_RATE_NOISE
    return math.hypot(density, MODEL_NOISE)


def prepare_log(
    raw: str | os.PathLike[str] | Mapping[str, Any],
    options: PrepareOptions | None = None,
    *,
    road: Any = None,
    vehicle: Any = None,
    mapping: Any = None,
    rate: float | None = None,
) -> PreparedLog:
    """Turn what a vehicle logs into the log format (docs/from-your-car.md).

    Parameters
    ----------
    raw : path-like or mapping of str to array-like
        The vehicle's log: any format :func:`~mpc_share.logs.read_log` reads, or columns
        in SI units. It needs ``t``, ``v``, ``delta_sw`` and ``gamma_d`` (``gamma_a``
        optional), a yaw rate ``r`` (rad/s) for ``gamma_s`` when it has none, and either
        lane polynomials ``lane_c0 … lane_c3`` (or ``lane_left_c*``/``lane_right_c*``;
        ``lane_confidence`` optional) or a pose ``x``, ``y`` (m, optional ``heading``,
        rad) or ``lat``, ``lon`` (deg).
    options : PrepareOptions, optional
        How to derive the columns; default ``PrepareOptions()`` (lanes).
    road : path-like, Track or CentreLine, optional
        Pose: the road — a track TOML or built-in name, a centre-line CSV (columns ``x``,
        ``y`` in the pose's frame, or ``lat``, ``lon``), or any file
        :func:`~mpc_share.road.load_track` reads.
    vehicle : VehicleParams, optional
        The vehicle (``l_s`` of the near angle, the single-track model of ``gamma_s``);
        default vehicle when omitted.
    mapping : ColumnMapping or path-like, optional
        Column mapping applied while reading ``raw`` (docs/column-mappings.md).
    rate : float, optional
        Resample the raw log onto this rate, Hz (see :func:`~mpc_share.logs.read_log`).

    Returns
    -------
    PreparedLog
        ``log`` (``t``, ``v``, ``theta_near``, ``theta_far``, ``delta_sw``, ``gamma_s``,
        ``gamma_d``, ``gamma_a`` when logged, ``y_cg``, ``psi_l``, ``rho``, ``r``,
        ``beta`` and, from a pose, ``s``, ``x``, ``y``, ``heading``) and ``report``.

    Raises
    ------
    LogError
        If the log lacks what the source needs, or cannot be read.

    Examples
    --------
    >>> import numpy as np
    >>> t = np.arange(0.0, 20.0, 0.01)
    >>> frame = np.floor(t * 20.0)  # a 20 Hz camera held in a 100 Hz log
    >>> raw = {"t": t, "v": np.full(t.size, 20.0), "delta_sw": np.zeros(t.size),
    ...        "gamma_d": np.zeros(t.size), "r": np.zeros(t.size),
    ...        "lane_c0": -0.2 + 1e-3 * np.sin(frame), "lane_c1": np.zeros(t.size),
    ...        "lane_c2": np.zeros(t.size)}
    >>> prepared = prepare_log(raw, PrepareOptions(latency=0.0))
    >>> round(float(prepared.log["y_cg"][1000]), 2)  # the lane centre is 0.2 m to the right
    0.2
    >>> round(prepared.report.sensor_rate_hz)
    20
    """
    from mpc_share.logs import LogError, compute_gamma_s
    from mpc_share.params import load_vehicle

    options = options or PrepareOptions()
    vehicle = load_vehicle() if vehicle is None else vehicle
    table, where = _read(raw, mapping, rate)
    missing = [name for name in ("t", "v", "delta_sw", "gamma_d") if name not in table]
    if missing:
        raise LogError(f"{where}: missing column(s) {', '.join(missing)}")
    notes: list[str] = []
    beta_logged = "beta" in table
    if options.source == "lanes":
        derived, info = _from_lanes(table, options, vehicle, where, notes)
    else:
        derived, info = _from_pose(table, options, road, vehicle, where, notes)
    t = table["t"]
    log: dict[str, np.ndarray] = {"t": t, "v": table["v"]}
    moving = table["v"] >= MIN_SPEED
    if not np.all(moving):
        notes.append(f"{100 * np.mean(~moving):.0f} % of the rows are slower than "
                     f"{MIN_SPEED:g} m/s: NaN in the output")
    if "gamma_s" in table:
        gamma_s, gamma_s_source = table["gamma_s"], "log"
    else:
        if "r" not in table:
            raise LogError(f"{where}: no gamma_s and no yaw rate r to compute it from the "
                           "vehicle model (map the log's yaw rate to r)")
        if "beta" not in table:
            table["beta"] = sideslip(table, vehicle, options.sideslip)
        usable = moving & np.isfinite(table["beta"])
        gamma_s = np.full(t.size, np.nan)
        gamma_s[usable] = compute_gamma_s({name: table[name][usable] for name in
                                           ("delta_sw", "v", "beta", "r")}, vehicle)
        gamma_s_source = ("vehicle model (logged beta)" if beta_logged
                          else f"vehicle model ({options.sideslip} sideslip)")
    for name in ("theta_near", "theta_far"):
        log[name] = np.where(moving, derived[name], np.nan)
    log["delta_sw"], log["gamma_s"], log["gamma_d"] = table["delta_sw"], gamma_s, table["gamma_d"]
    if "gamma_a" in table:
        log["gamma_a"] = table["gamma_a"]
    for name in ("y_cg", "psi_l", "rho", "s", "x", "y", "heading"):
        if name in derived:
            log[name] = derived[name]
    for name in ("r", "beta"):
        if name in table:
            log[name] = table[name]
    # Rows before the first report or after the last one (shifted by the latency) are
    # not known at all: dropped rather than left as NaN, which inspect would flag.
    known = np.flatnonzero(np.isfinite(log["theta_near"]) & np.isfinite(log["theta_far"]))
    if known.size == 0:
        raise LogError(f"{where}: no row has both angles (no moving row between reports)")
    log = {name: values[known[0]:known[-1] + 1] for name, values in log.items()}
    t = log["t"]
    t_reports = info["t_reports"]
    sensor_rate = float(1.0 / np.median(np.diff(t_reports)))
    what = "lane camera" if options.source == "lanes" else "pose"
    if options.source == "lanes" and sensor_rate < SLOW_SENSOR_HZ:
        notes.append(f"the lane camera reports at {sensor_rate:.1f} Hz: the angles between "
                     "its reports are interpolated, which smooths fast steering (T_L, tau_p)")
    elif options.source == "pose" and sensor_rate < SLOW_FIX_HZ:
        notes.append(f"the pose reports at {sensor_rate:.1f} Hz: between fixes the offset is "
                     "dead-reckoned from the yaw rate and speed, and drifts")
    latency = info["latency"]
    # Where the fixes' likelihood decided, it found the latency (or none) far more
    # sharply than the correlation's estimate: nothing is left to warn of.
    likelihood_peak, likelihood_ratio = info.get("likelihood", (None, None))
    decided = likelihood_ratio is not None
    if latency is None and not decided and info["estimate"] is not None \
            and info["estimate"] > LATENCY_WARNING_S:
        spread = "" if info["error"] is None else f" ± {1000 * info['error']:.0f}"
        notes.append(f"a {what} latency of about {1000 * info['estimate']:.0f}{spread} ms may "
                     "be left in the angles (not removed): tau_p includes it")
    dropouts, dropout_s = _dropouts(t, log["theta_near"])
    if dropout_s > 0.05 * (t[-1] - t[0]):
        notes.append(f"{dropout_s:.1f} s of dropouts ({dropouts}): NaN rows, which identify "
                     "splits its ranges at")
    report = PrepareReport(
        source=options.source, sensor_rate_hz=sensor_rate, latency_s=latency,
        latency_estimate_s=info["estimate"], latency_correlation=info["correlation"],
        latency_error_s=info["error"],
        dropout_s=dropout_s, dropouts=dropouts, low_confidence_share=info["low_share"],
        gamma_s=gamma_s_source, road=info["road"], options=asdict(options), warnings=notes,
        latency_likelihood_s=likelihood_peak, latency_likelihood_ratio=likelihood_ratio,
        offset_mean_sigma=info.get("offset_mean_sigma"), **_pose_report(info.get("pose")))
    from mpc_share.logs import LogWarning

    for message in notes:
        warnings.warn(message, LogWarning, stacklevel=2)
    return PreparedLog(log, report)
