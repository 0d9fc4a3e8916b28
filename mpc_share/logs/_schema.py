"""The log format's columns, units and limits, and the errors of log handling
(docs/log-format.md)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["OPTIONAL_COLUMNS", "RAW_COLUMNS", "REQUIRED_COLUMNS", "SCHEMA", "STATE_COLUMNS",
           "UNITS",
           "ColumnSpec", "LogError", "LogWarning", "FILL_MODES", "MIN_RANGE_S", "MIN_RATE_HZ",
           "MAX_RATE_HZ"]

Log = dict[str, np.ndarray]


class LogError(ValueError):
    """A log, a column mapping or a requested range is unusable (one-line message)."""


class LogWarning(UserWarning):
    """A log was repaired while reading (gaps interpolated, samples resampled)."""


@dataclass(frozen=True)
class ColumnSpec:
    """One column of the log schema (docs/log-format.md).

    Attributes
    ----------
    name : str
        Column name in a log.
    unit : str
        SI unit of the values.
    meaning : str
        What the column holds.
    required : bool
        Whether identification needs it.
    """

    name: str
    unit: str
    meaning: str
    required: bool


_SCHEMA_ROWS = (
    ("t", "s", "time, strictly increasing", True),
    ("v", "m/s", "speed", True),
    ("theta_near", "rad", "near angle (docs/model.md)", True),
    ("theta_far", "rad", "far angle (docs/model.md)", True),
    ("delta_sw", "rad", "steering wheel angle", True),
    ("gamma_s", "N·m", "self-aligning torque at the wheel", True),
    ("gamma_d", "N·m", "driver torque", True),
    ("gamma_a", "N·m", "assist torque (0 when absent)", False),
    ("y_cg", "m", "lateral offset of the centre of gravity", False),
    ("psi_l", "rad", "heading error", False),
    ("rho", "1/m", "road curvature", False),
    ("s", "m", "distance along the track", False),
    ("x", "m", "world position, east", False),
    ("y", "m", "world position, north", False),
    ("heading", "rad", "world heading", False),
    ("f_w", "N", "lateral wind force", False),
)

SCHEMA: dict[str, ColumnSpec] = {row[0]: ColumnSpec(*row) for row in _SCHEMA_ROWS}
"""The log-schema columns in schema order; other columns pass through unchecked."""

REQUIRED_COLUMNS: tuple[str, ...] = tuple(name for name, spec in SCHEMA.items() if spec.required)
OPTIONAL_COLUMNS: tuple[str, ...] = tuple(
    name for name, spec in SCHEMA.items() if not spec.required
)

STATE_COLUMNS: dict[str, ColumnSpec] = {
    "beta": ColumnSpec("beta", "rad", "sideslip angle at the centre of gravity", False),
    "r": ColumnSpec("r", "rad/s", "yaw rate", False),
}
"""Vehicle states a log may carry so that :func:`compute_gamma_s` can derive ``gamma_s``."""

def _raw_rows() -> dict[str, ColumnSpec]:
    rows = {}
    for prefix, what in (("lane", "lane centre line"), ("lane_left", "left lane marking"),
                         ("lane_right", "right lane marking")):
        for power, unit in enumerate(("m", "rad", "1/m", "1/m²")):
            rows[f"{prefix}_c{power}"] = ColumnSpec(
                f"{prefix}_c{power}", unit, f"{what}, vehicle frame: coefficient of x^{power}",
                False)
    rows["lane_confidence"] = ColumnSpec("lane_confidence", "–",
                                         "confidence of the lane camera, 0–1", False)
    rows["lat"] = ColumnSpec("lat", "deg", "latitude (WGS 84)", False)
    rows["lon"] = ColumnSpec("lon", "deg", "longitude (WGS 84)", False)
    return rows


RAW_COLUMNS: dict[str, ColumnSpec] = _raw_rows()
"""What vehicles log instead of the visual angles, read by ``mpc-share prepare``
(docs/from-your-car.md): lane polynomials ``y(x) = c0 + c1·x + c2·x² + c3·x³`` in the
vehicle frame, the camera's confidence, and a GNSS position."""

_KNOWN_COLUMNS: dict[str, ColumnSpec] = {**SCHEMA, **STATE_COLUMNS, **RAW_COLUMNS}

UNITS: dict[str, tuple[float, str]] = {
    "rad": (1.0, "rad"),
    "deg": (math.pi / 180.0, "rad"),
    "rad/s": (1.0, "rad/s"),
    "deg/s": (math.pi / 180.0, "rad/s"),
    "m/s": (1.0, "m/s"),
    "km/h": (1.0 / 3.6, "m/s"),
    "mph": (0.44704, "m/s"),
    "Nm": (1.0, "N·m"),
    "N·m": (1.0, "N·m"),
    "N": (1.0, "N"),
    "m": (1.0, "m"),
    "1/m": (1.0, "1/m"),
    "1/m²": (1.0, "1/m²"),
    "1/m^2": (1.0, "1/m²"),
    "s": (1.0, "s"),
    "ms": (1e-3, "s"),
}
"""Unit shortcuts of a column mapping: name → (factor to SI, SI unit)."""

MIN_RATE_HZ = 10.0
MAX_RATE_HZ = 1000.0
MAX_JITTER = 0.01  # max |dt − median dt| / median dt for "uniform" sampling
MIN_RANGE_S = 2.0
FILL_MODES = (None, "interpolate", "split")
# Plausibility limits that catch degrees or km/h in columns that must be rad or m/s.
ANGLE_LIMIT_RAD = 1.6  # a visual angle or heading error above ~92° is not driving
STEERING_LIMIT_RAD = 4.0 * math.pi  # two full turns of the wheel each way
SPEED_MEDIAN_LIMIT = 50.0  # m/s, i.e. 180 km/h: faster is no lane-keeping log
# With a distance column ``s``, the logged speed must match the distance travelled within
# this ratio (km/h read as m/s gives 3.6, mph 2.24).
SPEED_DISTANCE_RATIO = 1.5
_ANGLE_LIMITS = {
    "theta_near": ANGLE_LIMIT_RAD,
    "theta_far": ANGLE_LIMIT_RAD,
    "psi_l": ANGLE_LIMIT_RAD,
    "delta_sw": STEERING_LIMIT_RAD,
}
_READERS_HINT = (".csv, .parquet, .mf4, .mdf, .mat, .mcap, .db3 (or a ROS 2 bag folder), "
                 ".blf, .asc, .log, .trc")

def _one_line(exc: BaseException) -> str:
    return " ".join(str(exc).split()) or type(exc).__name__
