"""Export of the shared-control MPC as a self-contained C project (CasADi-generated
functions, OSQP embedded code, a static ``mpc_share_step()``), with its C and Makefile
templates shipped as package files; FMI 2.0 FMUs of the controller and of a driver."""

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
from mpc_share.codegen._fmi import FMUInfo
from mpc_share.codegen._fmu import controller_fmu, driver_fmu, driver_reference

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
    "FMUInfo",
    "controller_fmu",
    "driver_fmu",
    "driver_reference",
]
