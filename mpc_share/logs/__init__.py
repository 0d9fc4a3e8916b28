"""Driving logs: the column schema, column mappings, readers and writers, validation,
resampling and the description printed by ``mpc-share inspect``."""

from __future__ import annotations

from mpc_share.logs._io import (
    OPTIONAL_COLUMNS,
    REQUIRED_COLUMNS,
    SCHEMA,
    STATE_COLUMNS,
    UNITS,
    ColumnMap,
    ColumnMapping,
    ColumnSpec,
    LogError,
    LogWarning,
    check_ranges,
    compute_gamma_s,
    describe_log,
    format_description,
    load_mapping,
    read_log,
    resample,
    write_log,
)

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
