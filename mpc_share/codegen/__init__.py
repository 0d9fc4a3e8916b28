"""Export of a shared-control MPC as a self-contained C project (CasADi-generated
functions, the DAQP or OSQP solver, a static ``mpc_share_step()``), with its C and Makefile
templates shipped as package files; FMI 2.0 FMUs of the controller and of a driver.

:func:`export_controller` exports a :class:`~mpc_share.mpc.SharedControlMPC` as it was
set up (what its :meth:`~mpc_share.mpc.SharedControlMPC.export_c` calls);
:func:`export_solver` sets one up from names first."""

from __future__ import annotations

from mpc_share.codegen._daqp import iteration_cap
from mpc_share.codegen._export import (
    DOUBLE_TOLERANCE,
    FLOAT_TOLERANCE,
    CodegenError,
    ExportInfo,
    ReferenceRun,
    check_no_error_directive,
    export_controller,
    export_solver,
    read_reference,
    record_reference_run,
    write_reference,
)
from mpc_share.codegen._fmi import FMUInfo
from mpc_share.codegen._fmu import controller_fmu, driver_fmu, driver_reference
from mpc_share.codegen._library import CStep, step_library

__all__ = ["iteration_cap",
    "CodegenError",
    "ExportInfo",
    "ReferenceRun",
    "FLOAT_TOLERANCE",
    "DOUBLE_TOLERANCE",
    "export_solver",
    "export_controller",
    "check_no_error_directive",
    "read_reference",
    "record_reference_run",
    "write_reference",
    "CStep",
    "step_library",
    "FMUInfo",
    "controller_fmu",
    "driver_fmu",
    "driver_reference",
]
