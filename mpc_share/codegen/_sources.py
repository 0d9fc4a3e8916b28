"""Generated sources of the C export: CasADi and OSQP code, headers, Makefile, README.

The hand-written C, the Makefile and the README are package files,
``mpc_share/codegen/templates/*.in``, read with :mod:`importlib.resources` and filled in
with :class:`string.Template` (``$name`` placeholders, ``$$`` for a literal ``$``). A line
``@include NAME`` in a template is replaced by the template file ``NAME`` before the
substitution (the replay and bench programs share their reference reader).
"""

from __future__ import annotations

import math
import os
import re
import string
from collections.abc import Sequence
from functools import cache
from importlib import resources
from pathlib import Path

import casadi as ca
import numpy as np

from mpc_share.dynamics import DVR_STATES
from mpc_share.mpc import (
    MAX_SAMPLE_GAP,
    MEASUREMENT_LIMITS,
    MEASUREMENTS,
    OSQP_INFTY,
    PREVIEW_LIMITS,
    MPCSettings,
)
from mpc_share.params import VehicleParams

__all__ = ["CodegenError", "MEASUREMENT_DOCS", "OSQP_DIAGNOSTICS", "CASADI_DIAGNOSTICS",
           "STEP_FUNCTIONS", "TEMPLATE_FILES", "check_no_error_directive", "template_text",
           "template", "c_number", "generate_casadi", "generate_osqp", "data_header",
           "config_header", "measurement_struct", "makefile", "wrapper", "readme"]

# Units and meaning of each measurement, for the generated header (keys: MEASUREMENTS).
MEASUREMENT_DOCS = {
    "v": ("m/s", "speed, > 0"),
    "theta_near": ("rad", "near angle psi_L + y_L/l_s"),
    "theta_far": ("rad", "far angle the driver sees"),
    "delta": ("rad", "steering-wheel angle, > 0 left"),
    "delta_dot": ("rad/s", "steering-wheel rate"),
    "gamma_s": ("N.m", "self-aligning torque at the wheel"),
    "r": ("rad/s", "yaw rate"),
    "gamma_d": ("N.m", "driver torque"),
    "y_cg": ("m", "lateral offset of the centre of gravity, > 0 left"),
    "psi_l": ("rad", "heading error vehicle - road"),
}

# Diagnostics switched off in the wrapper translation units of third-party code, and why.
OSQP_DIAGNOSTICS = (
    ("-Wparentheses", "auxil.c: `a && b || c` in the termination test"),
    ("-Wunused-function", "csc_utils.c, kkt.c: static helpers unused in embedded mode"),
    ("-Wempty-body", "error.c: c_eprint expands to nothing with printing disabled"),
    ("-Wunused-parameter", "error.c: message arguments unused with printing disabled"),
    ("-Wmissing-field-initializers", "the workspace: generated initialisers omit fields"),
)
CASADI_DIAGNOSTICS = (
    ("-Wunused-parameter", "generated functions take iw, w, mem whether they use them or not"),
)
STEP_FUNCTIONS = ("mpc_estimator_init", "mpc_estimator", "mpc_model", "mpc_qp_matrices",
                  "mpc_qp_vectors")

# Generated file -> its template in mpc_share/codegen/templates.
TEMPLATE_FILES = {
    "mpc_share_step.h": "mpc_share_step.h.in",
    "mpc_share_step.c": "mpc_share_step.c.in",
    "mpc_share_check.c": "mpc_share_check.c.in",
    "mpc_share_bench.c": "mpc_share_bench.c.in",
    "Makefile": "Makefile.in",
    "README.md": "README.md.in",
    "mpc_share_mcu.c": "mpc_share_mcu.c.in",
}
_INCLUDE = re.compile(r"^@include (\S+)$", re.MULTILINE)


class CodegenError(RuntimeError):
    """The generated code is unusable (e.g. a generator emitted ``#error``)."""



@cache
def template_text(file_name: str) -> str:
    """Text of the template ``file_name`` of ``codegen/templates``, includes expanded."""
    text = resources.files("mpc_share.codegen").joinpath("templates", file_name).read_text(
        encoding="utf-8")
    return _INCLUDE.sub(lambda match: template_text(match.group(1)), text)


def check_no_error_directive(folder: str | Path) -> None:
    """Raise :class:`CodegenError` if any C source or header under ``folder`` has ``#error``.

    Some CasADi plugins emit ``#error`` instead of code; compiling would fail late and far
    from the cause.
    """
    pattern = re.compile(r"^\s*#\s*error\b", re.MULTILINE)
    for path in sorted(Path(folder).rglob("*")):
        if path.suffix in (".c", ".h") and path.is_file():
            match = pattern.search(path.read_text(errors="replace"))
            if match:
                line = path.read_text(errors="replace")[match.start():].splitlines()[0]
                raise CodegenError(f"generated file {path.relative_to(folder)} contains "
                                   f"an #error directive: {line.strip()}")


def generate_casadi(functions: Sequence[ca.Function], folder: Path, real: str) -> list[str]:
    """One C file and header per Function in ``folder``; returns the file names."""
    folder.mkdir(parents=True, exist_ok=True)
    names = []
    for function in functions:
        name = function.name()
        gen = ca.CodeGenerator(f"{name}.c", {"with_header": True, "casadi_real": real,
                                            "verbose": False})
        gen.add(function)
        gen.generate(str(folder) + os.sep)
        names += [f"{name}.c", f"{name}.h"]
    return names


def generate_osqp(f, settings: MPCSettings, v_setup: float, folder: Path,
                   use_float: bool) -> str:
    """OSQP embedded sources for the QP ``f``, set up at ``v_setup`` (m/s); returns the prefix.

    The solver is set up exactly as :class:`~mpc_share.mpc._controller.SharedControlMPC`
    sets up its own at its first step (zero vectors, :func:`osqp_settings`), so that the
    C step's first ``osqp_update_data_mat`` leaves the workspace in the state of the
    controller's first ``setup`` (OSQP recomputes the scaling from the new matrices).
    """
    import osqp

    from mpc_share.mpc import osqp_settings

    prefix = "mpc_share_osqp_"
    v = min(max(v_setup, settings.v_min), settings.v_max)
    P_x, A_x = (np.array(M).ravel() for M in f.qp_matrices(f.model(v)))
    solver = osqp.OSQP()
    zeros = np.zeros(f.m)
    solver.setup(f.P_matrix(P_x), np.zeros(f.n), f.A_matrix(A_x), zeros, zeros,
                 **osqp_settings(settings))
    solver.codegen(str(folder), parameters="matrices", prefix=prefix, compile=False,
                   force_rewrite=True, use_float=use_float, printing_enable=False,
                   profiling_enable=False, interrupt_enable=False)
    for extra in ("emosqp.c", "setup.py", "bindings.cpp", "CMakeLists.txt", "Makefile"):
        (folder / extra).unlink(missing_ok=True)
    return prefix


def data_header(f) -> str:
    """The first solve's warm start (``QPFormulation.initial_iterate``) and the index of
    each step's torque in the QP variables (``QPFormulation.torque_index``) as C arrays."""
    x, y = f.initial_iterate()
    lines = ["/* Warm start of the first solve, torque indices and the plausibility range of",
             " * each measurement, in mpc_share_measurement order (generated; do not edit). */",
             "#ifndef MPC_SHARE_DATA_H", "#define MPC_SHARE_DATA_H", ""]
    arrays = [("double", "initial_x", [c_number(v) for v in x]),
              ("double", "initial_y", [c_number(v) for v in y]),
              ("int", "torque_index", [str(int(i)) for i in f.torque_index]),
              ("double", "meas_min", [c_number(MEASUREMENT_LIMITS[n][0]) for n in MEASUREMENTS]),
              ("double", "meas_max", [c_number(MEASUREMENT_LIMITS[n][1]) for n in MEASUREMENTS])]
    for ctype, name, values in arrays:
        rows = [", ".join(values[i:i + 8]) for i in range(0, len(values), 8)]
        body = ",\n  ".join(rows)
        lines.append(f"static const {ctype} mpc_share_{name}[{len(values)}] = {{\n"
                     f"  {body}}};")
    lines += ["", "#endif", ""]
    return "\n".join(lines)


def c_number(value: float) -> str:
    return repr(float(value)) if math.isfinite(value) else ("1e30" if value > 0 else "-1e30")


def config_header(f, st: MPCSettings, vehicle: VehicleParams, lane_width: float,
                   functions: Sequence[ca.Function], use_float: bool) -> str:
    from mpc_share.codegen._daqp import iteration_cap, step_bound_us

    N = st.horizon
    sizes = {k: max(max(getattr(fn, f"sz_{k}")() for fn in functions), 1)
             for k in ("arg", "res", "iw", "w")}
    defines = {
        "MPC_SHARE_FLOAT": int(use_float),
        "MPC_SHARE_MODE_PARTNER": int(f.mode == "partner"),
        "MPC_SHARE_HORIZON": N,
        "MPC_SHARE_N_MEAS": len(MEASUREMENTS),
        "MPC_SHARE_N_STATE": len(DVR_STATES),
        "MPC_SHARE_N_EST": functions[0].nnz_out(0),
        "MPC_SHARE_N_MODEL": f.model.nnz_out(0),
        "MPC_SHARE_N_VAR": f.n,
        "MPC_SHARE_N_CON": f.m,
        "MPC_SHARE_NNZ_P": int(f.P_pattern[0].size),
        "MPC_SHARE_NNZ_A": int(f.A_pattern[0].size),
        "MPC_SHARE_SZ_ARG": sizes["arg"],
        "MPC_SHARE_SZ_RES": sizes["res"],
        "MPC_SHARE_SZ_IW": sizes["iw"],
        "MPC_SHARE_SZ_W": sizes["w"],
        "MPC_SHARE_SOLVER_DAQP": int(st.qp.solver == "daqp"),
        "MPC_SHARE_QP_ITER_CAP": iteration_cap(st),
    }
    reals = {
        "MPC_SHARE_DT": (st.dt, "control period and prediction step, s"),
        "MPC_SHARE_GAMMA_A_MAX": (st.limits.gamma_a_max, "assist torque bound, N.m"),
        "MPC_SHARE_RATE_STEP": (st.rate_step, "largest torque change per step, N.m"),
        "MPC_SHARE_SPEED_TOLERANCE": (st.speed_tolerance,
                                      "speed change that triggers a matrix update, m/s"),
        "MPC_SHARE_V_MIN": (st.v_min, "speed range of the discretisation, m/s"),
        "MPC_SHARE_V_MAX": (st.v_max, "(the speed is clipped to it)"),
        "MPC_SHARE_LANE_BACKOFF": (st.limits.lane_backoff, "lane constraint tightening, m"),
        "MPC_SHARE_VEHICLE_WIDTH": (vehicle.width, "vehicle width, m"),
        "MPC_SHARE_DEFAULT_LANE_WIDTH": (lane_width, "lane width of the reference track, m"),
        "MPC_SHARE_OSQP_INFTY": (OSQP_INFTY, "bounds beyond this are absent"),
        "MPC_SHARE_STEP_BOUND_US": (step_bound_us(st), "measured bound on the step time, "
                                    "us (mpc_share_step.h)"),
        "MPC_SHARE_MAX_SAMPLE_GAP": (MAX_SAMPLE_GAP, "largest accepted time between samples, s"),
        "MPC_SHARE_PREVIEW_RHO_MAX": (PREVIEW_LIMITS["rho"], "largest previewed |rho|, 1/m"),
        "MPC_SHARE_PREVIEW_ANGLE_MAX": (PREVIEW_LIMITS["theta_far"],
                                        "largest previewed |theta_far|, rad"),
    }
    lines = ["/* Dimensions and constants of this export (generated; do not edit). */",
             "#ifndef MPC_SHARE_CONFIG_H", "#define MPC_SHARE_CONFIG_H", ""]
    lines += [f"#define {k} {v}" for k, v in defines.items()]
    lines.append("")
    lines += [f"#define {k} {c_number(v)} /* {doc} */" for k, (v, doc) in reals.items()]
    lines += ["", "#endif", ""]
    return "\n".join(lines)


def template(name: str) -> string.Template:
    return string.Template(template_text(TEMPLATE_FILES[name]))


def measurement_struct() -> tuple[str, str, str]:
    """The C measurement struct fields, their packing into the estimator's vector and
    their unpacking from a ``reference.bin`` record ``r``."""
    missing = [name for name in MEASUREMENTS if name not in MEASUREMENT_DOCS]
    if missing:
        raise CodegenError(f"no unit documented for measurement(s) {', '.join(missing)}")
    fields_ = ["  double t;  /* s: time of the sample (monotonic clock of the controller) */"]
    fields_ += [f"  double {name};  /* {MEASUREMENT_DOCS[name][0]}: {MEASUREMENT_DOCS[name][1]}; "
                f"plausible {MEASUREMENT_LIMITS[name][0]:g}..{MEASUREMENT_LIMITS[name][1]:g} */"
                for name in MEASUREMENTS]
    pack = "\n".join(f"  meas[{i}] = m->{name};" for i, name in enumerate(MEASUREMENTS))
    unpack = "\n".join(f"  m->{name} = r[{2 + i}];" for i, name in enumerate(MEASUREMENTS))
    return "\n".join(fields_), pack, unpack


def makefile(casadi_files: Sequence[str], solver_sources: Sequence[str],
             qp_solver: str = "osqp", use_float: bool = False) -> str:
    """The Makefile: CasADi objects and those of the QP solver (``osqp`` or ``daqp``)."""
    casadi_objs = " ".join(f"build/casadi_{Path(c).stem}.o" for c in casadi_files)
    objs = [f"build/{qp_solver}_{Path(c).stem}.o" for c in solver_sources]
    if qp_solver == "daqp":
        objs.append("build/mpc_share_daqp_arena.o")
        includes = "-Idaqp/include" + (" -DDAQP_SINGLE_PRECISION" if use_float else "")
        headers, name = "mpc_share_daqp.h mpc_share_daqp_arena.h", "DAQP"
    else:
        includes = "-Iosqp -Iosqp/inc/public -Iosqp/inc/private"
        headers, name = "", "OSQP"
    return template("Makefile").substitute(casadi_objs=casadi_objs, solver_objs=" ".join(objs),
                                           solver_includes=includes, solver_headers=headers,
                                           solver_name=name)


def wrapper(source: str, diagnostics: Sequence[tuple[str, str]], what: str) -> str:
    lines = [f"/* Compiles {what} {source} under the project's -Wall -Wextra -Werror with",
             " * only these diagnostics switched off, for this translation unit only:"]
    lines += [f" *   {flag}: {why}" for flag, why in diagnostics]
    lines += [" */"]
    lines += [f'#pragma GCC diagnostic ignored "{flag}"' for flag, _ in diagnostics]
    lines += [f'#include "../{source}"', ""]
    return "\n".join(lines)


def readme(info: dict) -> str:
    osqp_list = "\n".join(f"- `{flag}`: {why}" for flag, why in OSQP_DIAGNOSTICS)
    casadi_list = "\n".join(f"- `{flag}`: {why}" for flag, why in CASADI_DIAGNOSTICS)
    return template("README.md").substitute(info, osqp_diagnostics=osqp_list,
                                             casadi_diagnostics=casadi_list)
