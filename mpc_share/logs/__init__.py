"""Driving logs: reading, writing, validation and column mappings (docs/log-format.md).

A log is a plain ``dict`` of equally long 1-D ``float64`` numpy arrays, one per column,
in SI units (s, m, m/s, rad, N, N·m) and with the column names of the log format
(docs/log-format.md). Files with other names or units are read through a :class:`ColumnMapping`.

Rows in error messages are counted from 1 over the data samples (the CSV header is not
a row). Every problem with the input raises :class:`LogError` with a one-line message;
automatic repairs (gap interpolation, resampling) are reported with :class:`LogWarning`.
"""

from __future__ import annotations

from mpc_share.logs._data_checks import (
    EXCLUDED_PREFIX,
    DataFinding,
    check_data,
    data_problem,
    repair_data,
    still_channels,
)
from mpc_share.logs._inspect import describe_log, format_description
from mpc_share.logs._mapping import ColumnMap, ColumnMapping, load_mapping
from mpc_share.logs._readers import compute_gamma_s, read_log
from mpc_share.logs._schema import (
    FILL_MODES,
    MAX_RATE_HZ,
    MIN_RANGE_S,
    MIN_RATE_HZ,
    OPTIONAL_COLUMNS,
    RAW_COLUMNS,
    REQUIRED_COLUMNS,
    SCHEMA,
    STATE_COLUMNS,
    UNITS,
    ColumnSpec,
    LogError,
    LogWarning,
)
from mpc_share.logs._stretches import (
    MIN_DRIVING_SPEED,
    default_ident_span,
    finite_stretches,
    mask_runs,
    no_stretch_problem,
)
from mpc_share.logs._validation import _ordered as ordered_columns
from mpc_share.logs._validation import check_ranges, resample, sampling_gaps
from mpc_share.logs._writers import LogStream, write_log

__all__ = [
    "OPTIONAL_COLUMNS", "RAW_COLUMNS", "REQUIRED_COLUMNS", "SCHEMA", "STATE_COLUMNS", "UNITS",
    "FILL_MODES",
    "ordered_columns",
    "MIN_RANGE_S", "MIN_RATE_HZ", "MAX_RATE_HZ", "ColumnMap", "ColumnMapping", "ColumnSpec",
    "DataFinding", "EXCLUDED_PREFIX", "LogError", "LogStream", "check_data", "data_problem",
    "repair_data", "still_channels", "LogWarning", "default_ident_span", "finite_stretches",
    "no_stretch_problem", "mask_runs", "MIN_DRIVING_SPEED", "check_ranges",
    "compute_gamma_s", "describe_log",
    "format_description", "load_mapping", "read_log", "resample", "sampling_gaps", "write_log",
]
