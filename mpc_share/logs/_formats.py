"""Readers of message logs: ROS 2 bags, MCAP files and CAN logs (docs/from-your-car.md).

These logs hold messages, not a table: each mapped column names a topic and a field (ROS 2,
MCAP) or a message and a signal of a DBC file (CAN), sampled at its own times. The
readers collect what the mapping names and resample it onto one uniform clock: the
``rate`` asked for, else the rate of the fastest mapped signal. Time ``t`` starts at 0 at
the first mapped message.
"""

from __future__ import annotations

import math
import warnings
from pathlib import Path
from typing import Any

import numpy as np

from mpc_share.logs._mapping import ColumnMapping
from mpc_share.logs._schema import MAX_RATE_HZ, MIN_RATE_HZ, LogError, LogWarning, _one_line

__all__ = ["read_can", "read_mcap", "read_ros2_bag", "is_ros2_bag"]

Series = dict[str, tuple[np.ndarray, np.ndarray]]


def _require(mapping: ColumnMapping | None, where: str, keys: tuple[str, str], kind: str
             ) -> ColumnMapping:
    if mapping is None or not any(getattr(entry, keys[0]) for entry in mapping.columns):
        raise LogError(f"{where}: a {kind} is read through a column mapping naming "
                       f"{keys[0]} and {keys[1]} per column (docs/column-mappings.md)")
    if any(entry.target == "t" for entry in mapping.columns):
        raise LogError(f"{where}: the clock of a {kind} is its message times; remove "
                       "[columns.t] from the mapping")
    return mapping


def _on_one_clock(series: Series, rate: float | None, where: str) -> dict[str, np.ndarray]:
    """Resample each ``name -> (times, values)`` onto one uniform clock; adds ``t``."""
    empty = [name for name, (times, _) in series.items() if times.size < 2]
    if empty:
        raise LogError(f"{where}: fewer than 2 samples of {', '.join(empty)}")
    start = max(float(times[0]) for times, _ in series.values())
    stop = min(float(times[-1]) for times, _ in series.values())
    if not stop > start:
        raise LogError(f"{where}: the mapped signals do not overlap in time")
    if rate is None:
        fastest = max(1.0 / float(np.median(np.diff(times))) for times, _ in series.values())
        rate = min(max(fastest, MIN_RATE_HZ), MAX_RATE_HZ)
    n = int(math.floor((stop - start) * rate + 1e-6)) + 1
    grid = start + np.arange(n) / rate
    same = all(times.size == n and np.allclose(times, grid, rtol=0, atol=1e-9)
               for times, _ in series.values())
    if not same:
        warnings.warn(f"{where}: signals resampled onto one {rate:g} Hz clock", LogWarning,
                      stacklevel=4)
    origin = min(float(times[0]) for times, _ in series.values())
    columns = {"t": grid - origin}
    for name, (times, values) in series.items():
        columns[name] = np.interp(grid, times, values)
    return columns


def _field(message: Any, path: str, where: str) -> float:
    value = message
    for part in path.split("."):
        if part.isdigit() and not hasattr(value, part):
            try:
                value = value[int(part)]
            except (IndexError, TypeError):
                raise LogError(f"{where}: field {path!r} has no element {part}") from None
        else:
            if not hasattr(value, part):
                raise LogError(f"{where}: field {path!r}: the message has no {part!r}")
            value = getattr(value, part)
    try:
        return float(value)
    except (TypeError, ValueError):
        raise LogError(f"{where}: field {path!r} is not a number") from None


def is_ros2_bag(path: Path) -> bool:
    """Whether ``path`` is a ROS 2 bag folder (it holds ``metadata.yaml``)."""
    return path.is_dir() and (path / "metadata.yaml").is_file()


def _collect(messages, mapping: ColumnMapping, where: str) -> Series:
    """``messages`` yields ``(topic, time_s, message)``; returns the mapped fields."""
    wanted: dict[str, list] = {}
    for entry in mapping.columns:
        wanted.setdefault(entry.topic, []).append(entry)
    samples: dict[str, tuple[list, list]] = {entry.column: ([], []) for entry in mapping.columns}
    for topic, time_s, message in messages:
        for entry in wanted.get(topic, ()):
            times, values = samples[entry.column]
            times.append(time_s)
            values.append(_field(message, entry.field, f"{where}: topic {topic}"))
    missing = sorted({entry.topic for entry in mapping.columns
                      if not samples[entry.column][0]})
    if missing:
        raise LogError(f"{where}: no messages on topic(s) {', '.join(missing)}")
    out: Series = {}
    for name, (times, values) in samples.items():
        order = np.argsort(times, kind="stable")
        out[name] = np.asarray(times)[order], np.asarray(values, dtype=float)[order]
    return out


def read_ros2_bag(path: Path, rate: float | None, mapping: ColumnMapping | None
                  ) -> dict[str, np.ndarray]:
    """A ROS 2 bag (a folder with ``metadata.yaml``; SQLite or MCAP storage), via rosbags."""
    where = str(path)
    mapping = _require(mapping, where, ("topic", "field"), "ROS 2 bag")
    try:
        from rosbags.highlevel import AnyReader
    except ImportError as exc:
        raise LogError(f"{where}: reading ROS 2 bags needs rosbags: "
                       "pip install mpc-share[formats]") from exc
    topics = {entry.topic for entry in mapping.columns}
    try:
        with AnyReader([path]) as reader:
            connections = [c for c in reader.connections if c.topic in topics]

            def messages():
                for connection, stamp, data in reader.messages(connections=connections):
                    yield (connection.topic, stamp * 1e-9,
                           reader.deserialize(data, connection.msgtype))

            series = _collect(messages(), mapping, where)
    except LogError:
        raise
    except Exception as exc:  # rosbags reports unreadable bags with its own exception types
        raise LogError(f"{where}: cannot read the ROS 2 bag ({_one_line(exc)})") from exc
    return _on_one_clock(series, rate, where)


def read_mcap(path: Path, rate: float | None, mapping: ColumnMapping | None
              ) -> dict[str, np.ndarray]:
    """An MCAP file of ROS 2 (CDR) messages, via mcap; decoded with rosbags' type store."""
    where = str(path)
    mapping = _require(mapping, where, ("topic", "field"), "MCAP file")
    try:
        from mcap.reader import make_reader
        from rosbags.typesys import Stores, get_types_from_msg, get_typestore
    except ImportError as exc:
        raise LogError(f"{where}: reading MCAP files needs mcap and rosbags: "
                       "pip install mpc-share[formats]") from exc
    typestore = get_typestore(Stores.LATEST)
    topics = {entry.topic for entry in mapping.columns}

    def decode(schema, data: bytes):
        if schema.name not in typestore.fielddefs:
            if schema.encoding != "ros2msg":
                raise LogError(f"{where}: schema {schema.name!r} is {schema.encoding!r}; "
                               "only ROS 2 messages (ros2msg, CDR) are read")
            typestore.register(get_types_from_msg(schema.data.decode(), schema.name))
        return typestore.deserialize_cdr(data, schema.name)

    try:
        with path.open("rb") as handle:
            reader = make_reader(handle)

            def messages():
                for schema, channel, message in reader.iter_messages(topics=sorted(topics)):
                    yield channel.topic, message.log_time * 1e-9, decode(schema, message.data)

            series = _collect(messages(), mapping, where)
    except LogError:
        raise
    except OSError as exc:
        raise LogError(f"{where}: cannot read ({_one_line(exc)})") from exc
    except Exception as exc:  # mcap and rosbags report corrupt data with assorted types
        raise LogError(f"{where}: invalid MCAP file ({_one_line(exc)})") from exc
    return _on_one_clock(series, rate, where)


def read_can(path: Path, rate: float | None, mapping: ColumnMapping | None
             ) -> dict[str, np.ndarray]:
    """A CAN log (``.blf``, ``.asc``, candump ``.log``, ``.trc``; python-can) decoded with
    the mapping's DBC file (cantools)."""
    where = str(path)
    mapping = _require(mapping, where, ("message", "signal"), "CAN log")
    try:
        import can
        import cantools
    except ImportError as exc:
        raise LogError(f"{where}: reading CAN logs needs cantools and python-can: "
                       "pip install mpc-share[formats]") from exc
    try:
        database = cantools.database.load_file(str(mapping.dbc))
    except OSError as exc:
        raise LogError(f"{mapping.source}: cannot read the DBC file {mapping.dbc} "
                       f"({exc.strerror or exc})") from exc
    except Exception as exc:  # cantools raises its own parse errors
        raise LogError(f"{mapping.source}: invalid DBC file {mapping.dbc} "
                       f"({_one_line(exc)})") from exc
    by_frame: dict[int, list] = {}
    for entry in mapping.columns:
        try:
            message = database.get_message_by_name(entry.message)
        except KeyError:
            raise LogError(f"{mapping.source}: the DBC file has no message "
                           f"{entry.message!r}") from None
        if entry.signal not in {signal.name for signal in message.signals}:
            raise LogError(f"{mapping.source}: message {entry.message} has no signal "
                           f"{entry.signal!r}")
        by_frame.setdefault(message.frame_id, []).append((message, entry))
    samples: dict[str, tuple[list, list]] = {entry.column: ([], []) for entry in mapping.columns}
    try:
        for frame in can.LogReader(str(path)):
            for message, entry in by_frame.get(frame.arbitration_id, ()):
                decoded = message.decode(bytes(frame.data), decode_choices=False)
                times, values = samples[entry.column]
                times.append(frame.timestamp)
                values.append(float(decoded[entry.signal]))
    except OSError as exc:
        raise LogError(f"{where}: cannot read ({_one_line(exc)})") from exc
    except Exception as exc:  # python-can and cantools report bad frames with assorted types
        raise LogError(f"{where}: invalid CAN log ({_one_line(exc)})") from exc
    missing = sorted({entry.message for entry in mapping.columns
                      if not samples[entry.column][0]})
    if missing:
        raise LogError(f"{where}: no frames of message(s) {', '.join(missing)}")
    series: Series = {name: (np.asarray(times), np.asarray(values))
                      for name, (times, values) in samples.items()}
    return _on_one_clock(series, rate, where)
