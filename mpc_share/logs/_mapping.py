"""Column mappings: reading logs whose columns have other names, units or signs
(docs/column-mappings.md)."""

from __future__ import annotations

import math
import os
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from mpc_share.logs._schema import _KNOWN_COLUMNS, UNITS, LogError, _one_line

__all__ = ["ColumnMap", "ColumnMapping", "load_mapping"]

# --------------------------------------------------------------------------- mappings

_SOURCE_KEYS = ("topic", "field", "message", "signal")


@dataclass(frozen=True)
class ColumnMap:
    """How one schema column is read from a file column.

    Attributes
    ----------
    target : str
        Log-schema column name produced.
    column : str
        Column name in the file.
    factor : float
        Multiplier from file values to SI values (unit factor or scale, times sign).
    topic, field : str or None
        ROS 2 bags and MCAP files: the topic and the message field (dotted path, e.g.
        ``twist.linear.x``); ``column`` is then ``"TOPIC#FIELD"``.
    message, signal : str or None
        CAN logs: the DBC message and signal; ``column`` is then ``"MESSAGE.SIGNAL"``.
    """

    target: str
    column: str
    factor: float = 1.0
    topic: str | None = None
    field: str | None = None
    message: str | None = None
    signal: str | None = None


@dataclass(frozen=True)
class ColumnMapping:
    """A set of :class:`ColumnMap` entries applied when a log is read.

    Attributes
    ----------
    columns : tuple of ColumnMap
        One entry per mapped schema column.
    source : str
        Where the mapping came from (for messages).
    dbc : pathlib.Path or None
        CAN logs: the DBC file that decodes the frames (relative paths are relative to
        the mapping file's folder).
    """

    columns: tuple[ColumnMap, ...]
    source: str = "<mapping>"
    dbc: Path | None = None

    @classmethod
    def from_dict(cls, data: Mapping[str, Any], source: str = "<mapping>") -> ColumnMapping:
        """Build a mapping from the parsed TOML structure shown in :func:`load_mapping`.

        Raises
        ------
        LogError
            On unknown keys, unknown target columns, unknown or mismatched units, a sign
            other than ±1, a non-finite or zero scale, or two names read from one file
            column.
        """
        extra = sorted(set(data) - {"columns", "dbc"})
        if extra:
            raise LogError(f"{source}: unknown top-level key(s) {', '.join(extra)}; "
                           "expected [columns.NAME] tables (and dbc for CAN logs)")
        columns = data.get("columns", {})
        if not isinstance(columns, Mapping) or not columns:
            raise LogError(f"{source}: no [columns.NAME] tables")
        dbc = data.get("dbc")
        if dbc is not None and (not isinstance(dbc, str) or not dbc):
            raise LogError(f"{source}: 'dbc' must be the path of a DBC file")
        if dbc is not None and not Path(dbc).is_absolute() and source != "<mapping>":
            dbc = str(Path(source).parent / dbc)
        entries = tuple(_parse_column_map(target, entry, source)
                        for target, entry in columns.items())
        if any(entry.message for entry in entries) and dbc is None:
            raise LogError(f"{source}: message/signal entries need a top-level "
                           "dbc = \"FILE.dbc\"")
        readers: dict[str, str] = {}
        for entry in entries:
            other = readers.setdefault(entry.column, entry.target)
            if other != entry.target:
                raise LogError(f"{source}: [columns.{other}] and [columns.{entry.target}] both "
                               f"read file column {entry.column!r}; each column maps to one name")
        return cls(entries, source, None if dbc is None else Path(dbc))

    def sources(self) -> set[str]:
        """Return the file column names the mapping reads."""
        return {entry.column for entry in self.columns}


def _parse_column_map(target: str, entry: Any, source: str) -> ColumnMap:
    where = f"{source}: [columns.{target}]"
    if target not in _KNOWN_COLUMNS:
        raise LogError(f"{where}: unknown column {target!r}; known: {', '.join(_KNOWN_COLUMNS)}")
    if not isinstance(entry, Mapping):
        raise LogError(f"{where}: must be a table with a 'column' key")
    extra = sorted(set(entry) - {"column", "scale", "unit", "sign", *_SOURCE_KEYS})
    if extra:
        raise LogError(f"{where}: unknown key(s) {', '.join(extra)}; "
                       "allowed: column (or topic and field, or message and signal), "
                       "scale, unit, sign")
    given = [pair for pair in (("column",), ("topic", "field"), ("message", "signal"))
             if any(key in entry for key in pair)]
    if not given:
        raise LogError(f"{where}: 'column' must be a non-empty string (ROS 2 and MCAP: "
                       "'topic' and 'field'; CAN: 'message' and 'signal')")
    if len(given) > 1:
        raise LogError(f"{where}: give only one of 'column', 'topic' and 'field', or "
                       "'message' and 'signal'")
    for key in given[0]:
        if not isinstance(entry.get(key), str) or not entry[key]:
            raise LogError(f"{where}: {key!r} must be a non-empty string")
    names = {key: entry[key] for key in given[0]}
    if "topic" in names:
        column = f"{names['topic']}#{names['field']}"
    elif "message" in names:
        column = f"{names['message']}.{names['signal']}"
    else:
        column = names["column"]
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
    return ColumnMap(target, column, factor, names.get("topic"), names.get("field"),
                     names.get("message"), names.get("signal"))


def _number(value: Any, what: str) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise LogError(f"{what} must be a finite number, got {value!r}")
    return float(value)


def load_mapping(path: str | os.PathLike[str]) -> ColumnMapping:
    """Load a column mapping from a TOML file.

    The file has one table per log-schema column (or vehicle state ``beta``, ``r``)::

        [columns.t]
        column = "Time"
        [columns.v]
        column = "Speed_kmh"
        unit = "km/h"          # or scale = 0.2777777778 (file value × scale = SI value)
        [columns.delta_sw]
        column = "SWA_deg"
        unit = "deg"
        sign = -1              # optional flip (the log's left must be positive)

    ROS 2 bags and MCAP files name a topic and a message field instead of a column, CAN
    logs a message and a signal of the DBC file given at the top::

        dbc = "vehicle.dbc"    # CAN logs only; relative to the mapping file
        [columns.v]
        message = "ESP_Speed"
        signal = "VehicleSpeed"
        unit = "km/h"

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
