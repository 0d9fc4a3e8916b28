"""Export of the shared-control MPC as a self-contained C project (CasADi-generated
functions, OSQP embedded code, a static ``mpc_share_step()``), with its C and Makefile
templates shipped as package files."""

from __future__ import annotations

from mpc_share.codegen._export import (
    DOUBLE_TOLERANCE,
    FLOAT_TOLERANCE,
    CodegenError,
    ExportInfo,
    ReferenceRun,
    check_no_error_directive,
    export_solver,
    read_reference,
    record_reference_run,
    write_reference,
)

__all__ = [
    "CodegenError",
    "ExportInfo",
    "ReferenceRun",
    "FLOAT_TOLERANCE",
    "DOUBLE_TOLERANCE",
    "export_solver",
    "check_no_error_directive",
    "read_reference",
    "record_reference_run",
    "write_reference",
]
