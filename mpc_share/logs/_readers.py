"""Log readers (CSV, Parquet, MDF4, MAT) behind one extension registry, and :func:`read_log`."""

from __future__ import annotations

import contextlib
import csv
import math
import os
import warnings
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from mpc_share._options import option
from mpc_share.logs._formats import is_ros2_bag, read_can, read_mcap, read_ros2_bag
from mpc_share.logs._mapping import ColumnMapping, load_mapping
from mpc_share.logs._schema import (
    _KNOWN_COLUMNS,
    _READERS_HINT,
    FILL_MODES,
    MAX_RATE_HZ,
    MIN_RATE_HZ,
    REQUIRED_COLUMNS,
    Log,
    LogError,
    LogWarning,
    _one_line,
)
from mpc_share.logs._validation import _ordered, _uniform_grid, _validated

__all__ = ["compute_gamma_s", "read_log"]

# --------------------------------------------------------------------------- reading


@dataclass
class _RawTable:
    """Columns as read from a file, before numeric conversion and mapping.

    ``columns`` values are numpy arrays of any dtype or lists of cells; ``unusable``
    names columns that cannot be samples at all (with the reason).
    """

    columns: dict[str, Any]
    unusable: dict[str, str]




def _unique_names(names: Sequence[str], where: str) -> None:
    seen: set[str] = set()
    for position, name in enumerate(names, 1):
        if not name:
            raise LogError(f"{where}: column {position} has an empty name")
        if name in seen:
            raise LogError(f"{where}: duplicated column name {name!r}")
        seen.add(name)


# Bytes read first to tell a binary file from CSV text before parsing it: a file of NUL
# bytes without a line break would otherwise be read whole as one header line.
_SNIFF_BYTES = 65536


def _read_csv(path: Path, rate: float | None) -> _RawTable:
    try:
        with path.open("rb") as raw:
            head = raw.read(_SNIFF_BYTES)
        if b"\x00" in head:
            raise LogError(f"{path}: NUL bytes: binary data or UTF-16 text, not a UTF-8 CSV "
                           "file")
        with path.open(newline="", encoding="utf-8-sig") as handle:
            first = handle.readline()
            # Comma separated, or (as European loggers and spreadsheets write it)
            # semicolon or tab separated, told by the header line.
            delimiter = next((d for d in (",", ";", "\t") if d in first), ",")
            numbers = _numeric_body(handle, delimiter)
            if numbers is not None:
                header = [name.strip() for name in next(csv.reader([first],
                                                                   delimiter=delimiter))]
                if numbers.shape[1] == len(header):
                    _unique_names(header, str(path))
                    return _RawTable({name: numbers[:, i] for i, name in enumerate(header)},
                                     {})
            handle.seek(0)
            reader = csv.reader(handle, delimiter=delimiter)
            header = [name.strip() for name in next(reader, [])]
            if not header:
                raise LogError(f"{path}: empty file")
            _unique_names(header, str(path))
            rows = []
            for row in reader:
                if not row:  # blank line
                    continue
                if len(row) != len(header):
                    raise LogError(f"{path}: line {reader.line_num} has {len(row)} fields, "
                                   f"the header has {len(header)}")
                rows.append(row if delimiter == "," else [_decimal_point(c) for c in row])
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


def _numeric_body(handle: Any, delimiter: str) -> np.ndarray | None:
    """The rows after the header line, read by numpy's parser in one pass, as (rows,
    columns) floats: where every field is a number (a logger's usual file, several times
    faster than cell by cell). None for anything else (an empty field, text, a decimal
    comma, quotes, rows of other lengths, no rows): the cell-by-cell reader then reads
    it, or names what is wrong with it."""
    if delimiter == ",":
        with contextlib.suppress(ValueError):
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")  # numpy warns of an empty body
                numbers = np.loadtxt(handle, delimiter=",", comments=None, dtype=np.float64,
                                     ndmin=2)
            if numbers.size:
                return numbers
    return None


def _decimal_point(cell: str) -> str:
    """A number written with a decimal comma (``0,25``, in a file that does not separate
    its fields by commas) in the form ``float`` reads."""
    return cell.replace(",", ".") if "," in cell and "." not in cell else cell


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
                           f"pass {option('rate')} to resample them onto one")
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


def _message_reader(read: Callable[[Path, float | None, ColumnMapping | None], dict]
                    ) -> Callable[[Path, float | None, ColumnMapping | None], _RawTable]:
    """A reader of message logs (one signal per mapped column, on one clock)."""
    def reader(path: Path, rate: float | None, mapping: ColumnMapping | None) -> _RawTable:
        columns = read(path, rate, mapping)
        # The columns are named as the mapping expects them (TOPIC#FIELD, MESSAGE.SIGNAL).
        return _RawTable(columns, {})
    return reader


# Extension -> reader(path, rate, mapping). Table formats ignore the mapping (it renames
# their columns afterwards); message logs need it to know what to read.
_READERS: dict[str, Callable[[Path, float | None, ColumnMapping | None], _RawTable]] = {
    ".csv": lambda path, rate, mapping: _read_csv(path, rate),
    ".parquet": lambda path, rate, mapping: _read_parquet(path, rate),
    ".mf4": lambda path, rate, mapping: _read_mdf(path, rate),
    ".mdf": lambda path, rate, mapping: _read_mdf(path, rate),
    ".mat": lambda path, rate, mapping: _read_mat(path, rate),
    ".mcap": _message_reader(read_mcap),
    ".db3": _message_reader(lambda path, rate, mapping: read_ros2_bag(path.parent, rate,
                                                                      mapping)),
    ".blf": _message_reader(read_can),
    ".asc": _message_reader(read_can),
    ".log": _message_reader(read_can),
    ".trc": _message_reader(read_can),
}
_ROS2_BAG = _message_reader(read_ros2_bag)


def _to_float(values: Any, where: str, strict: bool) -> np.ndarray | None:
    """Convert cells to float64; empty cells become NaN.

    Returns None (with a warning) for a non-numeric column that is not ``strict``.
    """
    if isinstance(values, np.ndarray) and values.dtype.kind in "biuf":
        return values.astype(np.float64)
    if isinstance(values, list) and values and type(values[0]) is str:
        try:  # a column of numbers as text (CSV): numpy parses it in one pass
            return np.array(values, dtype=np.float64)
        except ValueError:
            pass  # empty cells or text: cell by cell below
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
    """Read and validate a driving log (docs/log-format.md).

    Parameters
    ----------
    path : path-like
        ``.csv`` (comma separated, header row), ``.parquet``, ``.mf4``/``.mdf`` (needs
        the optional ``asammdf``; the master channel becomes ``t``), ``.mat``
        (variables as columns, vectors only); through a mapping naming topics and fields,
        a ROS 2 bag folder (or its ``.db3``) or an ``.mcap`` file, and through a mapping
        naming DBC messages and signals a CAN log (``.blf``, ``.asc``, candump ``.log``,
        ``.trc``), resampled onto one clock (``rate``, else the fastest signal's rate).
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
        Columns as 1-D float64 arrays in SI units, schema columns first in schema order.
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
    if isinstance(mapping, str | os.PathLike):
        mapping = load_mapping(mapping)
    reader = _ROS2_BAG if is_ros2_bag(path) else _READERS.get(path.suffix.lower())
    if path.suffix.lower() == ".mcap" and is_ros2_bag(path.parent):
        reader, path = _ROS2_BAG, path.parent  # the storage file of a bag: read the bag
    if reader is None:
        raise LogError(f"{path}: unknown log format {path.suffix or '(no extension)'!r}; "
                       f"expected one of {_READERS_HINT}")
    if fill not in FILL_MODES:
        raise LogError(f"fill must be one of {', '.join(map(str, FILL_MODES))}, got {fill!r}")
    if max_gap_s is not None and not (math.isfinite(max_gap_s) and max_gap_s > 0):
        raise LogError(f"max_gap must be a positive number of seconds, got {max_gap_s:g}")
    if rate is not None and not MIN_RATE_HZ <= rate <= MAX_RATE_HZ:
        raise LogError(f"rate {rate:g} Hz is outside {MIN_RATE_HZ:g}–{MAX_RATE_HZ:g} Hz")
    if not (path.is_file() or is_ros2_bag(path)):
        raise LogError(f"{path}: no such file")
    log = _convert(reader(path, rate, mapping), mapping, str(path))
    if vehicle is not None and "gamma_s" not in log and {"beta", "r"} <= set(log):
        log["gamma_s"] = compute_gamma_s(log, vehicle)
    if validate:
        if max_gap_s is not None and "t" in log and log["t"].size > 1:
            step = float(np.median(np.diff(log["t"])))
            max_gap = max(1, int(math.floor(max_gap_s / step + 1e-9))) if step > 0 else max_gap
        log = _validated(log, tuple(required), fill, max_gap, rate, str(path))
    return _ordered(log)
class SteeringVehicle(Protocol):
    """The vehicle parameters :func:`compute_gamma_s` reads (docs/model.md names and units)."""

    mu: float  # road adhesion, –
    cf0: float  # front cornering stiffness per tyre, N/rad
    eta_t: float  # tyre contact length, m
    Km: float  # manual steering gain, –
    Rs: float  # steering ratio, –
    lf: float  # CoG to front axle, m


def compute_gamma_s(log: Mapping[str, np.ndarray], vehicle: SteeringVehicle) -> np.ndarray:
    """Self-aligning torque from the vehicle states (docs/model.md).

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
    from mpc_share.dynamics import self_aligning_torque

    steering = {name: getattr(vehicle, name) for name in ("mu", "cf0", "eta_t", "Km", "Rs", "lf")}
    return self_aligning_torque(np.asarray(log["beta"]), np.asarray(log["r"]),
                                np.asarray(log["delta_sw"]), steering, speed)
