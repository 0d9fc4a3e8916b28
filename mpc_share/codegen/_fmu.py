"""FMUs (FMI 2.0 co-simulation) of the shared-control controller and of a driver.

:func:`controller_fmu` wraps an exported C solver (:func:`~mpc_share.codegen.export_solver`)
so that a simulator or HIL rig calls ``mpc_share_step()`` through the standard interface;
:func:`driver_fmu` turns a driver parameter set (an identified one, say) into an FMU of
the driver model, so that a simulator user can drop the identified driver into their own
vehicle model. :func:`driver_reference` is the Python computation the driver FMU
reproduces (the same CasADi step), for checks. The variables: docs/c-export.md.
"""

from __future__ import annotations

import json
import math
import shutil
import string
import tempfile
from pathlib import Path

import casadi as ca
import numpy as np

from mpc_share._atomic import naming_errors
from mpc_share._compiled import run_tool, terminate_raises
from mpc_share._provenance import tool_version
from mpc_share.codegen._export import EXPORT_MARKER
from mpc_share.codegen._fmi import (
    FMUInfo,
    Variable,
    build_fmu,
    fmi_unit,
    model_description,
    new_guid,
)
from mpc_share.codegen._sources import (
    CASADI_DIAGNOSTICS,
    MEASUREMENT_DOCS,
    CodegenError,
    c_number,
    generate_casadi,
    template_text,
    wrapper,
)
from mpc_share.dynamics import DRIVER_INPUTS, DRIVER_STATES, build_driver
from mpc_share.mpc import MEASUREMENTS
from mpc_share.params import DRIVER_PARAMETERS, DriverParams, load_driver
from mpc_share.road import LANE_WIDTH_RANGE

__all__ = ["CONTROLLER_ID", "DRIVER_ID", "DRIVER_FMU_INPUTS", "controller_fmu", "driver_fmu",
           "driver_reference", "driver_rk4"]

CONTROLLER_ID = "mpc_share_controller"
DRIVER_ID = "mpc_share_driver"
# Inputs of the driver FMU: the driver model's inputs and the speed (value references 0…).
DRIVER_FMU_INPUTS = (*DRIVER_INPUTS, "v")
# Unit and meaning of each: the controller's measurement table, plus the assist torque.
_DRIVER_INPUT_DOCS = {
    **{name: MEASUREMENT_DOCS[name] for name in DRIVER_FMU_INPUTS if name in MEASUREMENT_DOCS},
    "gamma_a": ("N.m", "assist torque on the wheel (0 without assist)"),
}
DEFAULT_INTEGRATION_STEP = 1e-3  # s, the simulator's step
# Range of the driver FMU's Runge-Kutta sub-step, s. The fastest mode over the declared
# parameter ranges is the delay's Padé pole at tau_p = 0, -2 / TAU_P_FLOOR = -2000 rad/s
# (the others: -1/T_N >= -100, -1/T_I >= -20 rad/s); RK4 is stable on the real axis for
# |lambda| h < 2.79, so up to 1.39 ms for every admitted set: 1 ms is the largest step
# allowed. Below 1 µs a communication step is all rounding and sub-step count.
INTEGRATION_STEP_RANGE = (1e-6, 1e-3)
# Most Runge-Kutta sub-steps of one fmi2DoStep of the driver FMU (bounded work per call): a
# longer communication step ends early with fmi2Discard, fmi2LastSuccessfulTime saying
# how far it got (100 s at the default 1 ms sub-step).
MAX_SUBSTEPS = 100_000


def _c_list(values, fmt=str) -> str:
    return ", ".join(fmt(v) for v in values)


def _c_bound(value: float | None, unbounded: str) -> str:
    return unbounded if value is None else repr(float(value))


def _arrays(variables: list[Variable]) -> dict[str, str]:
    reals = [v for v in variables if v.kind == "Real"]
    return {"n_real": str(len(reals)), "settable": _c_list(v.settable for v in reals),
            "starts": _c_list((v.start for v in reals), c_number),
            "minima": _c_list(_c_bound(v.minimum, "-INFINITY") for v in reals),
            "maxima": _c_list(_c_bound(v.maximum, "INFINITY") for v in reals)}


# ------------------------------------------------------------------ the controller

def _controller_variables(horizon: int, lane_width: float, gamma_a_max: float
                          ) -> list[Variable]:
    # Start values: a valid sample (straight road, car centred, 10 m/s: the speed must
    # lie in its plausible range), so an FMU stepped before its inputs are set holds zero.
    variables = [Variable(name, i, "Real", "input", "discrete", 10.0 if name == "v" else 0.0,
                          MEASUREMENT_DOCS[name][1], MEASUREMENT_DOCS[name][0])
                 for i, name in enumerate(MEASUREMENTS)]
    start = len(variables)
    for offset, (prefix, unit, doc) in enumerate((
            ("rho_preview", "1/m", "previewed road curvature, > 0 left"),
            ("theta_far_preview", "rad", "previewed far angle"))):
        variables += [Variable(f"{prefix}[{k}]", start + offset * horizon + k, "Real", "input",
                               "discrete", 0.0, f"{doc}, middle of prediction interval {k}",
                               unit) for k in range(horizon)]
    vr = len(variables)
    variables += [
        Variable("gamma_a", vr, "Real", "output", "discrete", 0.0,
                 "assist torque to apply until the next sample", "N.m"),
        Variable("lane_width", vr + 1, "Real", "parameter", "tunable", lane_width,
                 "lane width of the road ahead", "m", minimum=LANE_WIDTH_RANGE[0],
                 maximum=LANE_WIDTH_RANGE[1]),
        Variable("gamma_a_limit", vr + 2, "Real", "parameter", "fixed", gamma_a_max,
                 f"output torque limit, at most the compiled {gamma_a_max:g} N.m", "N.m",
                 minimum=0.0, maximum=gamma_a_max),
    ]
    variables += [Variable(name, i, "Integer", "output", "discrete", 0, doc) for i, (name, doc)
                  in enumerate((("qp_status", "solver status of this step (1 solved, 0 sample "
                                              "rejected, -1 QP data refused, ...)"),
                                ("qp_iter", "solver iterations of this step"),
                                ("fallback", "0 none, 1 last good plan, 2 return to zero"),
                                ("matrices_updated", "1 if the QP matrices were rebuilt")))]
    return variables


@terminate_raises()
def controller_fmu(solver_dir: str | Path, out: str | Path) -> FMUInfo:
    """Write the FMU of an exported C solver.

    Parameters
    ----------
    solver_dir : folder written by :func:`~mpc_share.codegen.export_solver`.
    out : the ``.fmu`` file to write (replaced atomically).

    Returns
    -------
    FMUInfo
        Path, GUID and variables (value reference order).
    """
    solver = Path(solver_dir)
    marker = solver / EXPORT_MARKER
    if not marker.is_file():
        raise CodegenError(f"{solver} is not an exported C solver (no {EXPORT_MARKER})")
    meta = json.loads(marker.read_text())
    horizon, settings = int(meta["horizon"]), meta["settings"]
    variables = _controller_variables(horizon, float(meta["lane_width_m"]),
                                      float(settings["limits"]["gamma_a_max"]))
    by_name = {v.name: v.vr for v in variables}
    guid = new_guid()
    subst = {"guid": guid, **_arrays(variables),
             "vr_rho": by_name["rho_preview[0]"], "vr_far": by_name["theta_far_preview[0]"],
             "vr_gamma_a": by_name["gamma_a"], "vr_lane_width": by_name["lane_width"],
             "vr_gamma_a_limit": by_name["gamma_a_limit"],
             "unpack": "\n".join(f"  m.{name} = reals[{i}];"
                                 for i, name in enumerate(MEASUREMENTS))}
    # Its build files are temporary: a failure to write one is the FMU's failure.
    with naming_errors(out), tempfile.TemporaryDirectory(prefix="mpc_share_fmu.") as tmp:
        sources = Path(tmp) / "sources"
        shutil.copytree(solver, sources, ignore=shutil.ignore_patterns("build", "*.bin"))
        (sources / "fmi2_abi.h").write_text(template_text("fmi2_abi.h"))
        (sources / "fmu_controller.c").write_text(
            string.Template(template_text("fmu_controller.c.in")).substitute(subst))
        flags = "-O2 -Wall -Wextra -Werror -ffp-contract=off -fPIC"
        done = run_tool(["make", "-C", str(sources), "-j2", f"CFLAGS={flags}",
                         "build/libmpc_share.a"])
        if done.returncode != 0:
            raise CodegenError("building the solver library for the FMU failed: "
                               f"{' '.join(done.stderr.split())[-400:]}")
        xml = model_description(
            model_name="mpc_share shared-control MPC", model_identifier=CONTROLLER_ID,
            guid=guid, generation_tool=f"mpc_share {tool_version()}",
            description=(f"shared-control MPC, mode {meta['mode']}, N = {horizon}, "
                         f"driver model {meta['driver']}, vehicle {meta['vehicle']}"),
            variables=variables, step_size=float(settings["dt"]))
        build_fmu(Path(out), model_identifier=CONTROLLER_ID, xml=xml, sources=sources,
                  c_files=["fmu_controller.c"], objects=[sources / "build/libmpc_share.a"],
                  include_dirs=(".",))
    return FMUInfo(Path(out), guid, CONTROLLER_ID, tuple(variables), float(settings["dt"]))


# ------------------------------------------------------------------ the driver

def driver_rk4() -> ca.Function:
    """``driver_rk4(x, u, p, h) -> x_next``: one fourth-order Runge–Kutta step of the driver.

    ``x`` in :data:`~mpc_share.dynamics.DRIVER_STATES`, ``u`` the driver FMU's inputs
    (:data:`DRIVER_FMU_INPUTS`, the speed last), ``p`` in ``DriverParams.names()`` order,
    ``h`` the step, s.
    """
    rhs = build_driver()
    x = ca.SX.sym("x", len(DRIVER_STATES))
    u = ca.SX.sym("u", len(DRIVER_FMU_INPUTS))
    p = ca.SX.sym("p", len(DriverParams.names()))
    h = ca.SX.sym("h")
    u_driver, v = u[:len(DRIVER_INPUTS)], u[len(DRIVER_INPUTS)]

    def f(state):
        return rhs(state, u_driver, p, v)[0]

    k1 = f(x)
    k2 = f(x + 0.5 * h * k1)
    k3 = f(x + 0.5 * h * k2)
    k4 = f(x + h * k3)
    x_next = x + h / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
    return ca.Function("driver_rk4", [x, u, p, h], [x_next], ["x", "u", "p", "h"], ["x_next"])


def _driver_variables(driver: DriverParams, integration_step: float) -> list[Variable]:
    variables = [Variable(name, i, "Real", "input", "continuous", 10.0 if name == "v" else 0.0,
                          _DRIVER_INPUT_DOCS[name][1], _DRIVER_INPUT_DOCS[name][0])
                 for i, name in enumerate(DRIVER_FMU_INPUTS)]
    vr = len(variables)
    variables.append(Variable("gamma_d", vr, "Real", "output", "continuous", 0.0,
                              "driver torque on the wheel", "N.m"))
    for i, name in enumerate(DriverParams.names()):
        # Descriptions and units from the one parameter table; the range is the
        # identification bounds, widened to the given value (a set identified within wider
        # bounds stays exportable): the FMU refuses a value outside it.
        spec, value = DRIVER_PARAMETERS[name], float(getattr(driver, name))
        low, high = spec.bounds
        variables.append(Variable(name, vr + 1 + i, "Real", "parameter", "fixed", value,
                                  spec.description, fmi_unit(spec.unit),
                                  minimum=min(low, value), maximum=max(high, value)))
    variables.append(Variable("integration_step", len(variables), "Real", "parameter", "fixed",
                              integration_step, "largest Runge-Kutta sub-step", "s",
                              minimum=INTEGRATION_STEP_RANGE[0],
                              maximum=INTEGRATION_STEP_RANGE[1]))
    return variables


@terminate_raises()
def driver_fmu(driver: str | DriverParams, out: str | Path, *,
               integration_step: float = DEFAULT_INTEGRATION_STEP,
               step_size: float = 0.01) -> FMUInfo:
    """Write the FMU of the driver model with ``driver``'s parameters as start values.

    Parameters
    ----------
    driver : a parameter set (``paper:S1``, a TOML file, an identification result JSON)
        or :class:`~mpc_share.params.DriverParams`.
    out : the ``.fmu`` file to write (replaced atomically).
    integration_step : largest Runge–Kutta sub-step, s.
    step_size : default communication step of the FMU, s.
    """
    drv = load_driver(driver)
    low, high = INTEGRATION_STEP_RANGE
    if not low <= integration_step <= high:
        raise ValueError(f"integration_step must be within {low:g}–{high:g} s, "
                         f"got {integration_step!r}")
    if not 0 < step_size < math.inf:
        raise ValueError(f"step_size must be a finite number > 0 s, got {step_size!r}")
    variables = _driver_variables(drv, integration_step)
    by_name = {v.name: v.vr for v in variables}
    function = driver_rk4()
    guid = new_guid()
    subst = {"guid": guid, **_arrays(variables), "n_input": len(DRIVER_FMU_INPUTS),
             "n_param": len(DriverParams.names()), "vr_gamma_d": by_name["gamma_d"],
             "vr_param": by_name[DriverParams.names()[0]], "vr_step": by_name["integration_step"],
             "max_substeps": MAX_SUBSTEPS,
             **{f"sz_{k}": max(getattr(function, f"sz_{k}")(), 1)
                for k in ("arg", "res", "iw", "w")}}
    # Its build files are temporary: a failure to write one is the FMU's failure.
    with naming_errors(out), tempfile.TemporaryDirectory(prefix="mpc_share_fmu.") as tmp:
        sources = Path(tmp) / "sources"
        sources.mkdir()
        generate_casadi([function], sources, "double")
        (sources / "wrap").mkdir()
        (sources / "wrap" / "casadi_driver_rk4.c").write_text(
            wrapper("driver_rk4.c", CASADI_DIAGNOSTICS, "CasADi-generated"))
        (sources / "fmi2_abi.h").write_text(template_text("fmi2_abi.h"))
        (sources / "fmu_driver.c").write_text(
            string.Template(template_text("fmu_driver.c.in")).substitute(subst))
        xml = model_description(
            model_name=f"mpc_share driver {drv.name}", model_identifier=DRIVER_ID, guid=guid,
            generation_tool=f"mpc_share {tool_version()}",
            description=f"cybernetic driver model (Mars et al. 2011), parameters {drv.name}",
            variables=variables, step_size=step_size)
        build_fmu(Path(out), model_identifier=DRIVER_ID, xml=xml, sources=sources,
                  c_files=["fmu_driver.c", "wrap/casadi_driver_rk4.c"])
    return FMUInfo(Path(out), guid, DRIVER_ID, tuple(variables), step_size)


def driver_reference(driver: str | DriverParams, inputs: np.ndarray, step: float, *,
                     integration_step: float = DEFAULT_INTEGRATION_STEP) -> np.ndarray:
    """Driver torque (N·m) the driver FMU outputs after each communication step.

    ``inputs`` has one row per communication step (columns :data:`DRIVER_FMU_INPUTS`,
    held over the step of length ``step``, s); row ``k`` of the result is ``gamma_d`` at
    the end of step ``k``. The same CasADi step as the FMU, evaluated in Python.
    """
    p = load_driver(driver).to_vector()
    function = driver_rk4()
    steps = max(1, int(np.ceil(step / integration_step - 1e-9)))
    hs = step / steps
    x = np.zeros(len(DRIVER_STATES))
    out = np.empty(len(inputs))
    for k, u in enumerate(np.asarray(inputs, dtype=float)):
        for _ in range(steps):
            x = np.array(function(x, u, p, hs)).ravel()
        out[k] = x[DRIVER_STATES.slot("gamma_d")]
    return out
