"""Writing logs as CSV or Parquet, atomically."""

from __future__ import annotations

import csv
import os
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import numpy as np

from mpc_share._atomic import temporary_sibling
from mpc_share.logs._schema import Log, LogError, _one_line
from mpc_share.logs._validation import _ordered

__all__ = ["write_log"]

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
        Equally long 1-D numeric columns (SI units); written schema columns first in schema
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
