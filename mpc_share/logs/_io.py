"""Driving logs: reading, writing, validation and column mappings (SPEC §7).

A log is a plain ``dict`` of equally long 1-D ``float64`` numpy arrays, one per column,
in SI units (s, m, m/s, rad, N, N·m) and with the column names of SPEC §7. Files with
other names or units are read through a :class:`ColumnMapping`.

Rows in error messages are counted from 1 over the data samples (the CSV header is not
a row). Every problem with the input raises :class:`LogError` with a one-line message;
automatic repairs (gap interpolation, resampling) are reported with :class:`LogWarning`.
"""

from __future__ import annotations

import csv
import math
import os
import tomllib
import warnings
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from mpc_share._atomic import temporary_sibling

__all__ = [
    "OPTIONAL_COLUMNS",
    "REQUIRED_COLUMNS",
    "SCHEMA",
    "STATE_COLUMNS",
    "UNITS",
    "ColumnMap",
    "ColumnMapping",
    "ColumnSpec",
    "LogError",
    "LogWarning",
    "check_ranges",
    "compute_gamma_s",
    "describe_log",
    "format_description",
    "load_mapping",
    "read_log",
    "resample",
    "write_log",
]

Log = dict[str, np.ndarray]


class LogError(ValueError):
    """A log, a column mapping or a requested range is unusable (one-line message)."""


class LogWarning(UserWarning):
    """A log was repaired while reading (gaps interpolated, samples resampled)."""


@dataclass(frozen=True)
class ColumnSpec:
    """One column of the SPEC §7 log schema.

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
    ("theta_near", "rad", "near angle (SPEC §4)", True),
    ("theta_far", "rad", "far angle (SPEC §4)", True),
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
"""The SPEC §7 columns in SPEC order; other columns pass through unchecked."""

REQUIRED_COLUMNS: tuple[str, ...] = tuple(name for name, spec in SCHEMA.items() if spec.required)
OPTIONAL_COLUMNS: tuple[str, ...] = tuple(
    name for name, spec in SCHEMA.items() if not spec.required
)

STATE_COLUMNS: dict[str, ColumnSpec] = {
    "beta": ColumnSpec("beta", "rad", "sideslip angle at the centre of gravity", False),
    "r": ColumnSpec("r", "rad/s", "yaw rate", False),
}
"""Vehicle states a log may carry so that :func:`compute_gamma_s` can derive ``gamma_s``."""

_KNOWN_COLUMNS: dict[str, ColumnSpec] = {**SCHEMA, **STATE_COLUMNS}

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
SPEED_MEDIAN_LIMIT = 70.0  # m/s, i.e. 252 km/h
_ANGLE_LIMITS = {
    "theta_near": ANGLE_LIMIT_RAD,
    "theta_far": ANGLE_LIMIT_RAD,
    "psi_l": ANGLE_LIMIT_RAD,
    "delta_sw": STEERING_LIMIT_RAD,
}
_READERS_HINT = ".csv, .parquet, .mf4, .mdf, .mat"


# --------------------------------------------------------------------------- mappings


@dataclass(frozen=True)
class ColumnMap:
    """How one SPEC column is read from a file column.

    Attributes
    ----------
    target : str
        SPEC §7 column name produced.
    column : str
        Column name in the file.
    factor : float
        Multiplier from file values to SI values (unit factor or scale, times sign).
    """

    target: str
    column: str
    factor: float = 1.0


@dataclass(frozen=True)
class ColumnMapping:
    """A set of :class:`ColumnMap` entries applied when a log is read.

    Attributes
    ----------
    columns : tuple of ColumnMap
        One entry per mapped SPEC column.
    source : str
        Where the mapping came from (for messages).
    """

    columns: tuple[ColumnMap, ...]
    source: str = "<mapping>"

    @classmethod
    def from_dict(cls, data: Mapping[str, Any], source: str = "<mapping>") -> ColumnMapping:
        """Build a mapping from the parsed TOML structure shown in :func:`load_mapping`.

        Raises
        ------
        LogError
            On unknown keys, unknown target columns, unknown or mismatched units, a sign
            other than ±1 or a non-finite or zero scale.
        """
        extra = sorted(set(data) - {"columns"})
        if extra:
            raise LogError(f"{source}: unknown top-level key(s) {', '.join(extra)}; "
                           "expected [columns.NAME] tables")
        columns = data.get("columns", {})
        if not isinstance(columns, Mapping) or not columns:
            raise LogError(f"{source}: no [columns.NAME] tables")
        return cls(tuple(_parse_column_map(target, entry, source)
                         for target, entry in columns.items()), source)

    def sources(self) -> set[str]:
        """Return the file column names the mapping reads."""
        return {entry.column for entry in self.columns}


def _parse_column_map(target: str, entry: Any, source: str) -> ColumnMap:
    where = f"{source}: [columns.{target}]"
    if target not in _KNOWN_COLUMNS:
        raise LogError(f"{where}: unknown column {target!r}; known: {', '.join(_KNOWN_COLUMNS)}")
    if not isinstance(entry, Mapping):
        raise LogError(f"{where}: must be a table with a 'column' key")
    extra = sorted(set(entry) - {"column", "scale", "unit", "sign"})
    if extra:
        raise LogError(f"{where}: unknown key(s) {', '.join(extra)}; "
                       "allowed: column, scale, unit, sign")
    column = entry.get("column")
    if not isinstance(column, str) or not column:
        raise LogError(f"{where}: 'column' must be a non-empty string")
    if "scale" in entry and "unit" in entry:
        raise LogError(f"{where}: give either 'scale' or 'unit', not both")
    factor = 1.0
    if "unit" in entry:
        unit = entry["unit"]
        if unit not in UNITS:
            raise LogError(f"{where}: unknown unit {unit!r}; known: {', '.join(UNITS)}")
        factor, si_unit = UNITS[unit]
        expected = _KNOWN_COLUMNS[target].unit
        if si_unit != expected:
            raise LogError(f"{where}: unit {unit!r} converts to {si_unit} "
                           f"but {target} is in {expected}")
    if "scale" in entry:
        factor = _number(entry["scale"], f"{where}: 'scale'")
        if factor == 0.0:
            raise LogError(f"{where}: 'scale' must not be 0")
    if "sign" in entry:
        sign = _number(entry["sign"], f"{where}: 'sign'")
        if sign not in (1.0, -1.0):
            raise LogError(f"{where}: 'sign' must be 1 or -1, got {entry['sign']!r}")
        factor *= sign
    return ColumnMap(target, column, factor)


def _number(value: Any, what: str) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise LogError(f"{what} must be a finite number, got {value!r}")
    return float(value)


def load_mapping(path: str | os.PathLike[str]) -> ColumnMapping:
    """Load a column mapping from a TOML file.

    The file has one table per SPEC §7 column (or vehicle state ``beta``, ``r``)::

        [columns.t]
        column = "Time"
        [columns.v]
        column = "Speed_kmh"
        unit = "km/h"          # or scale = 0.2777777778 (file value × scale = SI value)
        [columns.delta_sw]
        column = "SWA_deg"
        unit = "deg"
        sign = -1              # optional flip (the log's left must be positive)

    Parameters
    ----------
    path : path-like
        TOML file.

    Returns
    -------
    ColumnMapping
        The parsed mapping; see :data:`UNITS` for the unit shortcuts.

    Raises
    ------
    LogError
        If the file cannot be read or parsed, or an entry is invalid.
    """
    path = Path(path)
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except OSError as exc:
        raise LogError(f"{path}: cannot read mapping ({exc.strerror or exc})") from exc
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise LogError(f"{path}: invalid TOML ({_one_line(exc)})") from exc
    return ColumnMapping.from_dict(data, source=str(path))


# --------------------------------------------------------------------------- reading


@dataclass
class _RawTable:
    """Columns as read from a file, before numeric conversion and mapping.

    ``columns`` values are numpy arrays of any dtype or lists of cells; ``unusable``
    names columns that cannot be samples at all (with the reason).
    """

    columns: dict[str, Any]
    unusable: dict[str, str]


def _one_line(exc: BaseException) -> str:
    return " ".join(str(exc).split()) or type(exc).__name__


def _unique_names(names: Sequence[str], where: str) -> None:
    seen: set[str] = set()
    for position, name in enumerate(names, 1):
        if not name:
            raise LogError(f"{where}: column {position} has an empty name")
        if name in seen:
            raise LogError(f"{where}: duplicated column name {name!r}")
        seen.add(name)


def _read_csv(path: Path, rate: float | None) -> _RawTable:
    try:
        with path.open(newline="", encoding="utf-8-sig") as handle:
            reader = csv.reader(handle)
            header = [name.strip() for name in next(reader, [])]
            if not header:
                raise LogError(f"{path}: empty file")
            if len(header) == 1 and (";" in header[0] or "\t" in header[0]):
                raise LogError(f"{path}: the header has a single column {header[0]!r}; "
                               "SPEC §7 logs are comma separated")
            _unique_names(header, str(path))
            rows = []
            for row in reader:
                if not row:  # blank line
                    continue
                if len(row) != len(header):
                    raise LogError(f"{path}: line {reader.line_num} has {len(row)} fields, "
                                   f"the header has {len(header)}")
                rows.append(row)
    except OSError as exc:
        raise LogError(f"{path}: cannot read ({exc.strerror or exc})") from exc
    except UnicodeDecodeError as exc:
        raise LogError(f"{path}: not UTF-8 text ({_one_line(exc)})") from exc
    except csv.Error as exc:
        raise LogError(f"{path}: malformed CSV ({_one_line(exc)})") from exc
    if not rows:
        raise LogError(f"{path}: header only, no data rows")
    cells = list(zip(*rows, strict=True))
    return _RawTable({name: list(cells[i]) for i, name in enumerate(header)}, {})


def _read_parquet(path: Path, rate: float | None) -> _RawTable:
    import pyarrow as pa
    import pyarrow.compute as pc
    import pyarrow.parquet as pq

    try:
        table = pq.read_table(path)
    except OSError as exc:
        raise LogError(f"{path}: cannot read Parquet ({_one_line(exc)})") from exc
    except pa.ArrowException as exc:
        raise LogError(f"{path}: invalid Parquet ({_one_line(exc)})") from exc
    _unique_names(table.column_names, str(path))
    if table.num_columns == 0:
        raise LogError(f"{path}: empty file")
    columns: dict[str, Any] = {}
    for name, column in zip(table.column_names, table.columns, strict=True):
        kind = column.type
        if pa.types.is_integer(kind) or pa.types.is_floating(kind) or pa.types.is_boolean(kind):
            as_float = pc.fill_null(column.cast(pa.float64()), math.nan)
            columns[name] = as_float.to_numpy()
        else:
            columns[name] = column.to_pylist()
    return _RawTable(columns, {})


def _read_mat(path: Path, rate: float | None) -> _RawTable:
    import scipy.io

    try:
        data = scipy.io.loadmat(path, squeeze_me=False)
    except NotImplementedError as exc:  # MATLAB v7.3 files are HDF5
        raise LogError(f"{path}: MATLAB v7.3 files are not supported; "
                       f"save with -v7 ({_one_line(exc)})") from exc
    except OSError as exc:
        raise LogError(f"{path}: cannot read ({_one_line(exc)})") from exc
    except (ValueError, TypeError) as exc:
        raise LogError(f"{path}: invalid MAT file ({_one_line(exc)})") from exc
    columns: dict[str, Any] = {}
    unusable: dict[str, str] = {}
    for name, value in data.items():
        if name.startswith("__"):
            continue
        array = np.asarray(value)
        if array.ndim == 2 and 1 in array.shape and array.size > 1:
            array = array.ravel()
        if array.ndim != 1 or array.dtype.kind not in "biuf":
            unusable[name] = f"not a numeric vector (shape {array.shape}, dtype {array.dtype})"
        else:
            columns[name] = array
    if not columns and not unusable:
        raise LogError(f"{path}: no variables")
    return _RawTable(columns, unusable)


def _read_mdf(path: Path, rate: float | None) -> _RawTable:
    try:
        from asammdf import MDF
    except ImportError as exc:
        raise LogError(f"{path}: reading MDF files needs asammdf: "
                       "pip install mpc-share[mdf]") from exc
    try:
        with MDF(path) as mdf:
            signals = list(mdf.iter_channels(skip_master=True))
    except OSError as exc:
        raise LogError(f"{path}: cannot read ({_one_line(exc)})") from exc
    except Exception as exc:  # asammdf reports corrupt files with assorted exception types
        raise LogError(f"{path}: invalid MDF file ({_one_line(exc)})") from exc
    if not signals:
        raise LogError(f"{path}: no channels")
    # The master (time) channel becomes column t; data channels keep their names.
    _unique_names(["t", *[signal.name for signal in signals]], str(path))
    time = np.asarray(signals[0].timestamps, dtype=np.float64)
    same_base = all(signal.timestamps.shape == time.shape
                    and np.array_equal(signal.timestamps, time) for signal in signals)
    if not same_base:
        if rate is None:
            raise LogError(f"{path}: channels are sampled on different time bases; "
                           "pass --rate HZ to resample them onto one")
        start = max(float(signal.timestamps[0]) for signal in signals if signal.timestamps.size)
        stop = min(float(signal.timestamps[-1]) for signal in signals if signal.timestamps.size)
        grid = _uniform_grid(start, stop, rate)
        warnings.warn(f"{path}: channels resampled onto one {rate:g} Hz time base",
                      LogWarning, stacklevel=3)
    columns: dict[str, Any] = {"t": time if same_base else grid}
    unusable: dict[str, str] = {}
    for signal in signals:
        samples = np.asarray(signal.samples)
        if samples.ndim != 1 or samples.dtype.kind not in "biuf":
            unusable[signal.name] = (f"not a numeric scalar channel "
                                     f"(shape {samples.shape}, dtype {samples.dtype})")
        elif same_base:
            columns[signal.name] = samples
        else:
            columns[signal.name] = np.interp(grid, signal.timestamps, samples.astype(float))
    return _RawTable(columns, unusable)


_READERS: dict[str, Callable[[Path, float | None], _RawTable]] = {
    ".csv": _read_csv,
    ".parquet": _read_parquet,
    ".mf4": _read_mdf,
    ".mdf": _read_mdf,
    ".mat": _read_mat,
}


def _to_float(values: Any, where: str, strict: bool) -> np.ndarray | None:
    """Convert cells to float64; empty cells become NaN.

    Returns None (with a warning) for a non-numeric column that is not ``strict``.
    """
    if isinstance(values, np.ndarray) and values.dtype.kind in "biuf":
        return values.astype(np.float64)
    cells = ["" if cell is None else str(cell).strip() for cell in values]
    try:
        return np.array([cell or "nan" for cell in cells], dtype=np.float64)
    except ValueError:
        pass
    out = np.empty(len(cells))
    for row, cell in enumerate(cells, 1):
        try:
            out[row - 1] = float(cell or "nan")
        except ValueError:
            shown = cell if len(cell) <= 40 else cell[:37] + "..."
            if strict:
                raise LogError(f"{where} row {row}: non-numeric value {shown!r}") from None
            warnings.warn(f"{where} is not numeric (row {row}: {shown!r}); column dropped",
                          LogWarning, stacklevel=4)
            return None
    return out


def _convert(raw: _RawTable, mapping: ColumnMapping | None, where: str) -> Log:
    """Numeric conversion, length check and column mapping of a raw table."""
    entries = mapping.columns if mapping is not None else ()
    sources = mapping.sources() if mapping is not None else set()
    for entry in entries:
        if entry.column not in raw.columns and entry.column not in raw.unusable:
            raise LogError(f"{where}: mapping {mapping.source} reads column {entry.column!r} "
                           f"for {entry.target}, but the file has no such column")
        if entry.target in raw.columns and entry.target not in sources:
            raise LogError(f"{where}: mapping {mapping.source} maps {entry.column!r} to "
                           f"{entry.target!r}, but the file already has a column {entry.target!r}")
    mapped_targets = {entry.target for entry in entries}
    strict = sources | (set(_KNOWN_COLUMNS) - mapped_targets)

    def label(name: str) -> str:
        targets = [entry.target for entry in entries
                   if entry.column == name and entry.target != name]
        mapped = f" (mapped to {', '.join(targets)})" if targets else ""
        return f"{where}: column {name!r}{mapped}"

    for name, reason in raw.unusable.items():
        if name in strict:
            raise LogError(f"{label(name)}: {reason}")
        warnings.warn(f"{label(name)}: {reason}; column dropped", LogWarning, stacklevel=3)
    converted: Log = {}
    for name, values in raw.columns.items():
        array = _to_float(values, label(name), name in strict)
        if array is not None:
            converted[name] = array
    if not converted:
        raise LogError(f"{where}: no numeric columns")
    time_source = next((entry.column for entry in entries if entry.target == "t"), "t")
    reference = time_source if time_source in converted else next(iter(converted))
    n_samples = converted[reference].size
    for name in list(converted):
        size = converted[name].size
        if size != n_samples:
            reason = f"has {size} samples, {reference!r} has {n_samples}"
            if name in strict:
                raise LogError(f"{label(name)}: {reason}")
            warnings.warn(f"{label(name)}: {reason}; column dropped", LogWarning, stacklevel=3)
            del converted[name]
    if n_samples == 0:
        raise LogError(f"{where}: no data rows")
    log = {name: array for name, array in converted.items() if name not in sources}
    for entry in entries:
        log[entry.target] = converted[entry.column] * entry.factor
    return log


def read_log(
    path: str | os.PathLike[str],
    *,
    mapping: ColumnMapping | str | os.PathLike[str] | None = None,
    required: Iterable[str] = REQUIRED_COLUMNS,
    fill: str | None = None,
    rate: float | None = None,
    max_gap: int = 10,
    vehicle: SteeringVehicle | None = None,
    validate: bool = True,
    max_gap_s: float | None = None,
) -> Log:
    """Read and validate a driving log (SPEC §7).

    Parameters
    ----------
    path : path-like
        ``.csv`` (comma separated, header row), ``.parquet``, ``.mf4``/``.mdf`` (needs
        the optional ``asammdf``; the master channel becomes ``t``) or ``.mat``
        (variables as columns, vectors only).
    mapping : ColumnMapping or path-like, optional
        Column mapping, or a TOML file for :func:`load_mapping`, applied while reading.
    required : iterable of str
        Columns that must be present (default: those identification needs). ``t`` is
        always required.
    fill : {None, "interpolate", "split"}
        ``"interpolate"`` fills interior runs of NaN/inf of at most ``max_gap`` samples
        in the schema's columns by linear interpolation in time (with a
        :class:`LogWarning`); ``"split"`` leaves them in place (``t`` must still be
        finite) for :func:`~mpc_share.identification.identify`, which splits its ranges
        into separate segments at them. Without it non-finite values are an error.
    rate : float, optional
        Sampling rate, Hz. When given, a log whose sampling is not uniform (jitter above
        1 %) or not at this rate is resampled onto a uniform grid by linear interpolation
        (with a :class:`LogWarning`). Without it such a log is an error.
    max_gap : int
        Longest gap, in samples, that ``fill="interpolate"`` repairs.
    max_gap_s : float, optional
        The same in seconds (converted with the log's sampling); overrides ``max_gap``.
    vehicle : object, optional
        Vehicle parameters (see :func:`compute_gamma_s`); when given and the log has no
        ``gamma_s`` but has ``delta_sw``, ``v``, ``beta`` and ``r``, ``gamma_s`` is computed.
    validate : bool
        With False only the file structure is checked (readable, unique numeric columns
        of equal length, mapping applicable): for :func:`describe_log`.

    Returns
    -------
    dict of str to numpy.ndarray
        Columns as 1-D float64 arrays in SI units, SPEC columns first in SPEC order.
        Columns outside the schema pass through unchecked (they may hold NaN); a
        non-numeric one is dropped with a :class:`LogWarning`.

    Raises
    ------
    LogError
        On any unusable input: unknown extension, unreadable or empty file, duplicated
        or missing columns, non-numeric cells, NaN/inf, time not strictly increasing,
        non-uniform sampling, a rate outside 10–1000 Hz, degrees or km/h where radians or
        m/s are expected, negative speed.
    """
    path = Path(path)
    reader = _READERS.get(path.suffix.lower())
    if reader is None:
        raise LogError(f"{path}: unknown log format {path.suffix or '(no extension)'!r}; "
                       f"expected one of {_READERS_HINT}")
    if fill not in FILL_MODES:
        raise LogError(f"fill must be one of {', '.join(map(str, FILL_MODES))}, got {fill!r}")
    if max_gap_s is not None and not (math.isfinite(max_gap_s) and max_gap_s > 0):
        raise LogError(f"max_gap must be a positive number of seconds, got {max_gap_s:g}")
    if rate is not None and not MIN_RATE_HZ <= rate <= MAX_RATE_HZ:
        raise LogError(f"--rate {rate:g} Hz is outside {MIN_RATE_HZ:g}–{MAX_RATE_HZ:g} Hz")
    if isinstance(mapping, str | os.PathLike):
        mapping = load_mapping(mapping)
    if not path.is_file():
        raise LogError(f"{path}: no such file")
    log = _convert(reader(path, rate), mapping, str(path))
    if vehicle is not None and "gamma_s" not in log and {"beta", "r"} <= set(log):
        log["gamma_s"] = compute_gamma_s(log, vehicle)
    if validate:
        if max_gap_s is not None and log["t"].size > 1:
            step = float(np.median(np.diff(log["t"])))
            max_gap = max(1, int(math.floor(max_gap_s / step + 1e-9))) if step > 0 else max_gap
        log = _validated(log, tuple(required), fill, max_gap, rate, str(path))
    return _ordered(log)


# --------------------------------------------------------------------------- validation


def _missing_columns(log: Log, required: Sequence[str]) -> str | None:
    missing = [name for name in dict.fromkeys(("t", *required)) if name not in log]
    if not missing:
        return None
    message = f"missing required column(s): {', '.join(missing)}"
    if "gamma_s" in missing and {"beta", "r", "delta_sw", "v"} <= set(log):
        message += " (gamma_s can be computed from beta and r given vehicle parameters)"
    return message


def _nonfinite_runs(values: np.ndarray) -> list[tuple[int, int]]:
    """Return the runs of non-finite values as (start, stop) sample indices."""
    bad = np.concatenate(([0], (~np.isfinite(values)).astype(np.int8), [0]))
    edges = np.flatnonzero(np.diff(bad))
    return list(zip(edges[::2].tolist(), edges[1::2].tolist(), strict=True))


def _checked_columns(log: Log) -> list[str]:
    return [name for name in _KNOWN_COLUMNS if name in log]


def _nonfinite_problems(log: Log) -> list[str]:
    problems = []
    for name in _checked_columns(log):
        runs = _nonfinite_runs(log[name])
        if runs:
            start, stop = runs[0]
            kind = "NaN" if np.isnan(log[name][start]) else "infinite"
            count = sum(b - a for a, b in runs)
            problems.append(f"column {name!r} row {start + 1}: {kind} value "
                            f"({count} non-finite sample(s) in {len(runs)} gap(s)); "
                            "fill them (--fill interpolate, with --max-gap) or split the "
                            "log at them (--fill split)")
    return problems


def _fill_gaps(log: Log, max_gap: int, where: str) -> Log:
    """Linearly interpolate short interior non-finite runs (t first, by sample index)."""
    filled = dict(log)
    n_samples = len(log["t"])
    index = np.arange(n_samples, dtype=np.float64)
    for name in _checked_columns(log):
        runs = _nonfinite_runs(log[name])
        if not runs:
            continue
        for start, stop in runs:
            if start == 0 or stop == n_samples:
                end = "start" if start == 0 else "end"
                raise LogError(f"{where}: column {name!r} row {start + 1}: non-finite values "
                               f"at the {end} of the log cannot be interpolated")
            if stop - start > max_gap:
                raise LogError(f"{where}: column {name!r} rows {start + 1}–{stop}: gap of "
                               f"{stop - start} samples is longer than max_gap={max_gap} "
                               "samples; raise it (--max-gap SECONDS) or split the log at "
                               "gaps (--fill split)")
        values = log[name]
        good = np.isfinite(values)
        base = index if name == "t" else filled["t"]
        filled[name] = np.where(good, values, np.interp(base, base[good], values[good]))
        warnings.warn(f"{where}: column {name!r}: interpolated {len(runs)} gap(s) of "
                      f"{int((~good).sum())} sample(s)", LogWarning, stacklevel=4)
    return filled


def _time_problem(time: np.ndarray) -> str | None:
    steps = np.diff(time)
    bad = np.flatnonzero(~(steps > 0))
    if bad.size == 0:
        return None
    row = int(bad[0]) + 1
    return (f"column 't' is not strictly increasing at row {row + 1} "
            f"(t = {time[row]:g} s after {time[row - 1]:g} s)")


def _sampling(time: np.ndarray) -> tuple[float, float]:
    """Return (rate in Hz from the median step, relative jitter max|dt − median|/median)."""
    steps = np.diff(time)
    if steps.size == 0:
        return math.nan, math.nan
    median = float(np.median(steps))
    if not median > 0:
        return math.nan, math.inf
    return 1.0 / median, float(np.max(np.abs(steps - median)) / median)


def _sampling_problems(rate_hz: float, jitter: float) -> list[str]:
    problems = []
    if not jitter <= MAX_JITTER:
        problems.append(f"non-uniform sampling: jitter {100 * jitter:.3g} % of the median "
                        f"period (> {100 * MAX_JITTER:g} %); pass --rate HZ to resample")
    if not MIN_RATE_HZ <= rate_hz <= MAX_RATE_HZ:
        problems.append(f"sampling rate {rate_hz:.4g} Hz is outside {MIN_RATE_HZ:g}–"
                        f"{MAX_RATE_HZ:g} Hz; pass --rate HZ to resample")
    return problems


def _unit_problems(log: Log) -> list[str]:
    problems = []
    finite = {name: log[name][np.isfinite(log[name])] for name in (*_ANGLE_LIMITS, "v")
              if name in log}
    for name, limit in _ANGLE_LIMITS.items():
        if name in finite and finite[name].size:
            peak = float(np.max(np.abs(finite[name])))
            if peak > limit:
                problems.append(f"column {name!r} looks like degrees (max |value| {peak:.4g} "
                                f"> {limit:.3g} rad); convert it or map it with unit = \"deg\"")
    if "v" in finite and finite["v"].size:
        speed = log["v"]
        median = float(np.median(finite["v"]))
        if median > SPEED_MEDIAN_LIMIT:
            problems.append(f"column 'v' looks like km/h (median {median:.4g} > "
                            f"{SPEED_MEDIAN_LIMIT:g} m/s); convert it or map it with "
                            "unit = \"km/h\"")
        negative = np.flatnonzero(np.isfinite(speed) & (speed < 0))
        if negative.size:
            row = int(negative[0])
            problems.append(f"column 'v' row {row + 1}: negative speed {speed[row]:.4g} m/s")
    return problems


def _validated(log: Log, required: Sequence[str], fill: str | None, max_gap: int,
               rate: float | None, where: str) -> Log:
    def fail(problem: str | None) -> None:
        if problem:
            raise LogError(f"{where}: {problem}")

    fail(_missing_columns(log, required))
    if log["t"].size < 2:
        fail(f"only {log['t'].size} sample; a log needs at least 2")
    if fill == "interpolate":
        log = _fill_gaps(log, max_gap, where)
    nonfinite = _nonfinite_problems(log)
    if fill == "split":
        nonfinite = [p for p in nonfinite if p.startswith("column 't'")]
    for problem in (*nonfinite, _time_problem(log["t"]), *_unit_problems(log)):
        fail(problem)
    rate_hz, jitter = _sampling(log["t"])
    if rate is not None:
        if jitter > MAX_JITTER or abs(rate_hz - rate) > 1e-6 * rate:
            warnings.warn(f"{where}: resampled from {rate_hz:.4g} Hz (jitter "
                          f"{100 * jitter:.3g} %) to {rate:g} Hz", LogWarning, stacklevel=3)
            log = resample(log, rate)
            if log["t"].size < 2:
                fail(f"too short to resample at {rate:g} Hz")
        return log
    for problem in _sampling_problems(rate_hz, jitter):
        fail(problem)
    return log


def _uniform_grid(start: float, stop: float, rate_hz: float) -> np.ndarray:
    count = int(math.floor((stop - start) * rate_hz * (1 + 1e-12))) + 1
    return start + np.arange(max(count, 0)) / rate_hz


def resample(log: Log, rate_hz: float) -> Log:
    """Resample every column onto a uniform grid by linear interpolation in time.

    Parameters
    ----------
    log : dict of str to numpy.ndarray
        Log with a strictly increasing ``t`` (s).
    rate_hz : float
        New sampling rate, Hz. The grid starts at ``t[0]`` and does not pass ``t[-1]``.

    Returns
    -------
    dict of str to numpy.ndarray
        New log with the same columns.
    """
    time = log["t"]
    grid = _uniform_grid(float(time[0]), float(time[-1]), rate_hz)
    return {name: grid if name == "t" else np.interp(grid, time, values)
            for name, values in log.items()}


def _ordered(log: Log) -> Log:
    order = [name for name in _KNOWN_COLUMNS if name in log]
    order += [name for name in log if name not in _KNOWN_COLUMNS]
    return {name: log[name] for name in order}


def check_ranges(log: Mapping[str, np.ndarray], ranges: Iterable[tuple[float, float]]) -> None:
    """Check that time ranges lie inside a log and are long enough for identification.

    Parameters
    ----------
    log : mapping of str to numpy.ndarray
        Log with a ``t`` column, s.
    ranges : iterable of (float, float)
        (start, end) in the log's time, s; each must last at least 2 s.

    Raises
    ------
    LogError
        For the first range that is empty, shorter than 2 s or not inside the log.
    """
    time = np.asarray(log["t"], dtype=np.float64)
    start_log, end_log = float(time[0]), float(time[-1])
    step = float(np.median(np.diff(time))) if time.size > 1 else 0.0
    span = f"the log covers t = {start_log:g}–{end_log:g} s (duration {end_log - start_log:g} s)"
    for start, end in ranges:
        name = f"range [{start:g}, {end:g}] s"
        if not end > start:
            raise LogError(f"{name}: end must be after start")
        if end - start < MIN_RANGE_S:
            raise LogError(f"{name} lasts {end - start:g} s; at least {MIN_RANGE_S:g} s needed")
        tolerance = 0.5 * step
        if start < start_log - tolerance or end > end_log + tolerance:
            raise LogError(f"{name} is outside the log: {span}")


class SteeringVehicle(Protocol):
    """The vehicle parameters :func:`compute_gamma_s` reads (SPEC §2 names and units)."""

    mu: float  # road adhesion, –
    cf0: float  # front cornering stiffness per tyre, N/rad
    eta_t: float  # tyre contact length, m
    Km: float  # manual steering gain, –
    Rs: float  # steering ratio, –
    lf: float  # CoG to front axle, m


def compute_gamma_s(log: Mapping[str, np.ndarray], vehicle: SteeringVehicle) -> np.ndarray:
    """Self-aligning torque from the vehicle states, SPEC §2.

    ``gamma_s = T_sb·(delta_sw/Rs − beta − lf·r/v)`` with ``T_sb = 2·Km·cf·eta_t/Rs`` and
    ``cf = mu·cf0``.

    Parameters
    ----------
    log : mapping of str to numpy.ndarray
        Needs ``delta_sw`` (rad), ``v`` (m/s, > 0), ``beta`` (rad) and ``r`` (rad/s).
    vehicle : object
        Any object with attributes ``mu``, ``cf0`` (N/rad), ``eta_t`` (m), ``Km``, ``Rs``
        and ``lf`` (m).

    Returns
    -------
    numpy.ndarray
        ``gamma_s``, N·m.

    Raises
    ------
    LogError
        If a column is missing or the speed is not positive.
    """
    missing = [name for name in ("delta_sw", "v", "beta", "r") if name not in log]
    if missing:
        raise LogError(f"cannot compute gamma_s: missing column(s) {', '.join(missing)}")
    speed = np.asarray(log["v"], dtype=np.float64)
    stopped = np.flatnonzero(~(speed > 0))
    if stopped.size:
        raise LogError(f"cannot compute gamma_s: column 'v' row {stopped[0] + 1} is not > 0")
    from mpc_share.dynamics._vehicle import self_aligning_torque

    steering = {name: getattr(vehicle, name) for name in ("mu", "cf0", "eta_t", "Km", "Rs", "lf")}
    return self_aligning_torque(np.asarray(log["beta"]), np.asarray(log["r"]),
                                np.asarray(log["delta_sw"]), steering, speed)


# --------------------------------------------------------------------------- writing


def _write_csv(target: Path, log: Log) -> None:
    with target.open("w", newline="", encoding="utf-8") as handle:
        writer = csv.writer(handle)
        writer.writerow(log)
        # repr() is the shortest text that reads back to the same float64
        rows = zip(*(values.tolist() for values in log.values()), strict=True)
        writer.writerows([repr(value) for value in row] for row in rows)


def _write_parquet(target: Path, log: Log) -> None:
    import pyarrow as pa
    import pyarrow.parquet as pq

    pq.write_table(pa.table({name: pa.array(values, pa.float64())
                             for name, values in log.items()}), target)


_WRITERS: dict[str, Callable[[Path, Log], None]] = {
    ".csv": _write_csv,
    ".parquet": _write_parquet,
}


def write_log(path: str | os.PathLike[str], log: Mapping[str, Any]) -> None:
    """Write a log as CSV or Parquet, atomically.

    The data go to a temporary file in the target's directory that replaces the target
    only once complete, so a failure leaves neither a partial file nor a changed target.

    Parameters
    ----------
    path : path-like
        ``.csv`` or ``.parquet``.
    log : mapping of str to array-like
        Equally long 1-D numeric columns (SI units); written SPEC columns first in SPEC
        order, then the others in the given order.

    Raises
    ------
    LogError
        On an unknown extension, a missing directory, or columns that are not 1-D numeric
        arrays of one length — all before anything is written.
    """
    path = Path(path)
    writer = _WRITERS.get(path.suffix.lower())
    if writer is None:
        raise LogError(f"{path}: cannot write {path.suffix or '(no extension)'!r}; "
                       f"expected one of {', '.join(_WRITERS)}")
    if not path.parent.is_dir():
        raise LogError(f"{path}: directory {path.parent} does not exist")
    if not log:
        raise LogError(f"{path}: no columns to write")
    columns: Log = {}
    for name, values in log.items():
        try:
            array = np.asarray(values, dtype=np.float64)
        except (TypeError, ValueError) as exc:
            raise LogError(f"{path}: column {name!r} is not numeric ({_one_line(exc)})") from exc
        if array.ndim != 1:
            raise LogError(f"{path}: column {name!r} is not 1-D (shape {array.shape})")
        columns[str(name)] = array
    lengths = {name: values.size for name, values in columns.items()}
    if len(set(lengths.values())) > 1:
        summary = ", ".join(f"{name}: {size}" for name, size in lengths.items())
        raise LogError(f"{path}: columns differ in length ({summary})")
    with temporary_sibling(path) as temp:
        writer(temp, _ordered(columns))


# --------------------------------------------------------------------------- inspection


def describe_log(log: Mapping[str, np.ndarray],
                 required: Iterable[str] = REQUIRED_COLUMNS) -> dict[str, Any]:
    """Summarise a log and say whether identification can use it.

    Meant for a log read with ``read_log(path, validate=False)``; it runs the checks of
    :func:`read_log` and reports their findings instead of raising.

    Parameters
    ----------
    log : mapping of str to numpy.ndarray
        Columns as 1-D float arrays.
    required : iterable of str
        Columns identification needs.

    Returns
    -------
    dict
        JSON-serialisable: ``columns`` (names), ``n_samples``, ``rate_hz`` (Hz, from the
        median step), ``duration_s`` (s), ``jitter`` (max |dt − median dt| / median dt),
        ``stats`` (per column ``min``, ``max``, ``mean`` over finite values, ``unit``,
        ``nonfinite`` count), ``gaps`` (runs of NaN/inf: ``column``, ``first_row``
        counted from 1, ``length`` in samples), ``missing_required``,
        ``usable_for_identification`` and ``reasons`` (why not; empty when usable).
        Unknown quantities are None.
    """
    log = {name: np.asarray(values, dtype=np.float64) for name, values in log.items()}
    required = tuple(required)
    n_samples = len(next(iter(log.values()))) if log else 0
    missing = [name for name in dict.fromkeys(("t", *required)) if name not in log]
    missing_problem = _missing_columns(log, required)
    reasons = [missing_problem] if missing_problem else []
    reasons += _nonfinite_problems(log)
    rate_hz = duration = jitter = None
    if "t" in log and n_samples >= 2:
        time = log["t"]
        if time_problem := _time_problem(time):
            reasons.append(time_problem)
        finite_time = time[np.isfinite(time)]
        if finite_time.size >= 2:
            duration = float(finite_time[-1] - finite_time[0])
            rate_hz, jitter = _sampling(finite_time)
            reasons += _sampling_problems(rate_hz, jitter)
            if duration < MIN_RANGE_S:
                reasons.append(f"duration {duration:g} s is shorter than {MIN_RANGE_S:g} s")
    elif "t" in log:
        reasons.append(f"only {n_samples} sample; a log needs at least 2")
    reasons += _unit_problems(log)
    stats = {}
    for name, values in log.items():
        finite = values[np.isfinite(values)]
        spec = _KNOWN_COLUMNS.get(name)
        stats[name] = {
            "min": float(finite.min()) if finite.size else None,
            "max": float(finite.max()) if finite.size else None,
            "mean": float(finite.mean()) if finite.size else None,
            "unit": spec.unit if spec else None,
            "nonfinite": int(values.size - finite.size),
        }
    gaps = [{"column": name, "first_row": start + 1, "length": stop - start}
            for name, values in log.items() for start, stop in _nonfinite_runs(values)]
    return {
        "columns": list(log),
        "n_samples": n_samples,
        "rate_hz": _finite_or_none(rate_hz),
        "duration_s": duration,
        "jitter": _finite_or_none(jitter),
        "stats": stats,
        "gaps": gaps,
        "missing_required": missing,
        "usable_for_identification": not reasons,
        "reasons": reasons,
    }


def _finite_or_none(value: float | None) -> float | None:
    return value if value is not None and math.isfinite(value) else None


def _fmt(value: float | None) -> str:
    return "–" if value is None else f"{value:.6g}"


def format_description(desc: Mapping[str, Any]) -> str:
    """Render :func:`describe_log` output as a plain-text report.

    Parameters
    ----------
    desc : mapping
        Output of :func:`describe_log`.

    Returns
    -------
    str
        Multi-line text: a summary, a table of per-column statistics, the gaps and the
        verdict on identification with its reasons.
    """
    lines = [
        f"samples: {desc['n_samples']}   rate: {_fmt(desc['rate_hz'])} Hz   "
        f"duration: {_fmt(desc['duration_s'])} s   "
        f"jitter: {_fmt(None if desc['jitter'] is None else 100 * desc['jitter'])} %",
        "",
    ]
    header = ("column", "unit", "min", "max", "mean", "non-finite")
    rows = [header] + [
        (name, stat["unit"] or "", _fmt(stat["min"]), _fmt(stat["max"]), _fmt(stat["mean"]),
         str(stat["nonfinite"]))
        for name, stat in desc["stats"].items()
    ]
    widths = [max(len(row[i]) for row in rows) for i in range(len(header))]
    for row in rows:
        cells = [row[0].ljust(widths[0]), row[1].ljust(widths[1])]
        cells += [cell.rjust(width) for cell, width in zip(row[2:], widths[2:], strict=True)]
        lines.append("  ".join(cells).rstrip())
    if desc["gaps"]:
        lines += ["", "gaps (NaN/inf runs):"]
        lines += [f"  {gap['column']}: rows {gap['first_row']}–"
                  f"{gap['first_row'] + gap['length'] - 1} ({gap['length']} samples)"
                  for gap in desc["gaps"]]
    lines.append("")
    if desc["usable_for_identification"]:
        lines.append("usable for identification: yes")
    else:
        lines.append("usable for identification: no")
        lines += [f"  - {reason}" for reason in desc["reasons"]]
    return "\n".join(lines)
