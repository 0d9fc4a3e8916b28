"""Writing logs as CSV or Parquet, atomically, at once or streamed as a run goes on.

Both formats are written by Arrow's native writers: a CSV number is the shortest text
that reads back to the same float64 (as Python's ``repr``), formatted in C++ with the GIL
released, so a :class:`LogStream` formats finished rows on a second core while the
simulation computes the next ones.
"""

from __future__ import annotations

import os
import queue
import threading
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from mpc_share._atomic import naming, temporary_sibling
from mpc_share.logs._schema import Log, LogError, _one_line
from mpc_share.logs._validation import _ordered

__all__ = ["write_log", "LogStream"]

# --------------------------------------------------------------------------- writing


def _table(log: Log):
    import pyarrow as pa

    # Arrays over the numpy buffers: pa.array() would import pandas (seconds) to ask
    # whether the values are a pandas object.
    columns = [np.ascontiguousarray(values, dtype=np.float64) for values in log.values()]
    return pa.Table.from_arrays(
        [pa.Array.from_buffers(pa.float64(), c.size, [None, pa.py_buffer(c)]) for c in columns],
        names=list(log))


class _CsvSink:
    def __init__(self, target: Path, names: Sequence[str]):
        import pyarrow as pa
        import pyarrow.csv as pcsv

        schema = pa.schema([(name, pa.float64()) for name in names])
        self._writer = pcsv.CSVWriter(str(target), schema, write_options=pcsv.WriteOptions(
            quoting_style="none", quoting_header="none", batch_size=8192))

    def write(self, log: Log) -> None:
        self._writer.write_table(_table(log))

    def close(self) -> None:
        self._writer.close()


class _ParquetSink:
    def __init__(self, target: Path, names: Sequence[str]):
        import pyarrow as pa
        import pyarrow.parquet as pq

        schema = pa.schema([(name, pa.float64()) for name in names])
        self._writer = pq.ParquetWriter(str(target), schema)

    def write(self, log: Log) -> None:
        self._writer.write_table(_table(log))

    def close(self) -> None:
        self._writer.close()


def _write_csv(target: Path, log: Log) -> None:
    sink = _CsvSink(target, list(log))
    sink.write(log)
    sink.close()


def _write_parquet(target: Path, log: Log) -> None:
    import pyarrow.parquet as pq

    pq.write_table(_table(log), target)


_SINKS = {".csv": _CsvSink, ".parquet": _ParquetSink}


_WRITERS: dict[str, Callable[[Path, Log], None]] = {
    ".csv": _write_csv,
    ".parquet": _write_parquet,
}


def _check_target(path: Path) -> None:
    if path.suffix.lower() not in _WRITERS:
        raise LogError(f"{path}: cannot write {path.suffix or '(no extension)'!r}; "
                       f"expected one of {', '.join(_WRITERS)}")
    if not path.parent.is_dir():
        raise LogError(f"{path}: directory {path.parent} does not exist")


class LogStream:
    """A log written while it is produced: rows appended in runs, the file atomic.

    The rows go to a temporary sibling of ``path`` from a background thread (Arrow's
    writers release the GIL, so the formatting runs beside the producer); :meth:`close`
    waits for it and moves the file into place, :meth:`abort` (or an exception inside a
    ``with`` block) removes it and leaves ``path`` as it was.

    Parameters
    ----------
    path : path-like
        ``.csv`` or ``.parquet``.
    columns : sequence of str
        The column names, in the order given (every run appended has these columns).
    """

    def __init__(self, path: str | os.PathLike[str], columns: Sequence[str]):
        self.path = Path(path)
        _check_target(self.path)
        self.columns = list(columns)
        self._context = temporary_sibling(self.path)
        temp = self._context.__enter__()
        self._temp = temp
        try:
            self._sink = _SINKS[self.path.suffix.lower()](temp, self.columns)
        except BaseException as exc:  # e.g. the header refused by a full disk
            self._drop(exc)
            raise naming(exc, self.path) from exc
        self._queue: queue.Queue = queue.Queue(maxsize=64)
        self._error: BaseException | None = None
        self._thread = threading.Thread(target=self._drain, name="log-writer", daemon=True)
        self._thread.start()

    def _drain(self) -> None:
        while (rows := self._queue.get()) is not None:
            if self._error is None:
                try:
                    self._sink.write(rows)
                except BaseException as exc:  # noqa: BLE001 - reported by close()
                    self._error = exc

    def append(self, rows: Mapping[str, np.ndarray]) -> None:
        """Queue equally long 1-D float columns (every column of the stream)."""
        if self._error is not None:
            raise self._error
        self._queue.put({name: np.asarray(rows[name], dtype=np.float64)
                         for name in self.columns})

    def _finish(self) -> None:
        self._queue.put(None)
        self._thread.join()
        self._sink.close()

    def close(self) -> None:
        """Write what is queued and move the file into place."""
        try:
            self._finish()  # the writer's last flush can fail too (a full disk)
        except Exception as exc:  # noqa: BLE001 - raised below, once the file is dropped
            self._error = self._error or exc
        if self._error is not None:
            self.abort()
            raise naming(self._error, self.path) from self._error
        self._context.__exit__(None, None, None)

    def abort(self) -> None:
        """Drop the file: ``path`` is left as it was."""
        if self._thread.is_alive():
            self._error = self._error or RuntimeError("aborted")
            try:
                self._finish()
            except Exception:  # noqa: BLE001, S110 - the file is dropped anyway
                pass
        self._drop(RuntimeError("aborted"))

    def _drop(self, reason: BaseException) -> None:
        # Exiting the context with an exception removes the temporary file (exiting it
        # without one would move the partial file into place).
        self._temp.unlink(missing_ok=True)
        try:
            self._context.__exit__(type(reason), reason, reason.__traceback__)
        except BaseException:  # noqa: BLE001, S110 - the reason given, re-raised
            pass

    def __enter__(self) -> LogStream:
        return self

    def __exit__(self, kind, value, traceback) -> None:
        if kind is None:
            self.close()
        else:
            self.abort()


def write_log(path: str | os.PathLike[str], log: Mapping[str, Any]) -> None:
    """Write a log as CSV or Parquet, atomically.

    The data go to a temporary file in the target's directory that replaces the target
    only once complete, so a failure leaves neither a partial file nor a changed target.

    Parameters
    ----------
    path : path-like
        ``.csv`` or ``.parquet``.
    log : mapping of str to array-like
        Equally long 1-D numeric columns (SI units); written schema columns first in schema
        order, then the others in the given order.

    Raises
    ------
    LogError
        On an unknown extension, a missing directory, or columns that are not 1-D numeric
        arrays of one length — all before anything is written.
    """
    path = Path(path)
    _check_target(path)
    writer = _WRITERS[path.suffix.lower()]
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
