"""C export of the shared-control MPC step into an explicit output folder (issue 5).

:func:`export_solver` writes a self-contained C project that computes, from one sample of
measurements and the previewed road, the same assist torque as
:class:`~mpc_share.mpc._controller.SharedControlMPC`:

``casadi/``
    CasADi-generated C for every model-dependent computation of a step, from the very
    Functions the Python controller evaluates: ``mpc_estimator`` (driver filters and
    state reconstruction, :mod:`~mpc_share.mpc._estimator`), ``mpc_model`` (the
    discretisation at a new speed), ``mpc_qp_matrices`` and ``mpc_qp_vectors``
    (:mod:`~mpc_share.mpc._formulation`).
``osqp/``
    OSQP's embedded code generation (``codegen(parameters="matrices")``, no Python
    extension, printing/profiling/interrupts off): the QP solver with a static workspace
    set up exactly as the controller sets its solver up.
``mpc_share_step.c/.h``
    The glue: estimator, matrix update through ``osqp_update_data_mat`` when the speed
    moved, vector update, warm start, solve, limits and the fallback of the Python
    controller. Static storage only: no heap, no printing.
``reference.bin``, ``mpc_share_check.c``, ``mpc_share_bench.c``, ``Makefile``, ``README.md``
    A recorded closed-loop run of the Python controller (speed sweeping 10–30 m/s on the
    reference track, with injected sensor dropouts so the fallback is exercised) that
    ``make check`` replays through the C step, torque by torque, and that ``make bench``
    times with a monotonic clock.

Third-party sources that do not compile warning-free under ``-Wall -Wextra -Werror``
(OSQP's, CasADi's unused parameters) are compiled through wrapper translation units in
``wrap/`` that switch off only the named diagnostics, for those files only.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import re
import shutil
import string
import tempfile
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import casadi as ca
import numpy as np

from mpc_share._modes import MPC_MODES as MODES
from mpc_share._modes import PARTNER
from mpc_share.dynamics._dvr import DVR_STATES
from mpc_share.mpc._estimator import MEASUREMENTS
from mpc_share.mpc._formulation import OSQP_INFTY
from mpc_share.mpc._settings import MPCSettings
from mpc_share.params import DriverParams, VehicleParams, load_driver, load_vehicle
from mpc_share.road._track import Track, load_track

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

# Torque agreement ``make check`` requires between the C step and the Python controller,
# N·m. Double: the C step repeats the controller's arithmetic (measured difference: 0).
# Single precision: the whole step runs in float and OSQP's stopping test is met at other
# iterations than in double; on the default reference run (partner, N = 50) the
# differences were at most 0.20 N·m with 50 free torques and 0.10 N·m with the default
# 10 torque moves, so the bound is 5 % of the default 5 N·m torque limit.
DOUBLE_TOLERANCE = 1e-6
FLOAT_TOLERANCE = 0.25

HORIZON_RANGE = (2, 200)
# Reference run: speed sweeping between these (m/s) with this period (s).
REFERENCE_SPEEDS = (10.0, 30.0)
REFERENCE_PERIOD = 40.0
# Controller steps at which the reference run feeds a non-finite near angle (a camera
# dropout), so that the rejection and the fallback paths are recorded and replayed.
DROPOUT_STEPS = (0, 750, 751, 752)
REFERENCE_VERSION = 1.0
EXPORT_MARKER = "export.json"

# Units and meaning of each measurement, for the generated header (keys: MEASUREMENTS).
MEASUREMENT_DOCS = {
    "v": ("m/s", "speed, > 0"),
    "theta_near": ("rad", "near angle psi_L + y_L/l_s (SPEC 4)"),
    "theta_far": ("rad", "far angle the driver sees (SPEC 4)"),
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


class CodegenError(RuntimeError):
    """The generated code is unusable (e.g. a generator emitted ``#error``)."""


@dataclass
class ReferenceRun:
    """A recorded closed-loop run of the Python controller.

    Attributes
    ----------
    t : controller instants, s (steps).   s : arc length, m (steps).
    measurements : steps × 10, in :data:`~mpc_share.mpc._estimator.MEASUREMENTS` order (SI).
    rho, theta_far : steps × N previews, 1/m and rad.
    gamma_a : the Python controller's torque, N·m.   qp_status, qp_iter, fallback : its status.
    step_us : wall time of each Python controller step, µs.
    """

    t: np.ndarray
    s: np.ndarray
    measurements: np.ndarray
    rho: np.ndarray
    theta_far: np.ndarray
    gamma_a: np.ndarray
    qp_status: np.ndarray
    qp_iter: np.ndarray
    fallback: np.ndarray
    step_us: np.ndarray = field(default_factory=lambda: np.zeros(0))

    @property
    def steps(self) -> int:
        """Number of controller steps."""
        return int(self.t.size)

    def to_array(self) -> np.ndarray:
        """The records, one row per step: ``t, s, meas[10], rho[N], theta_far[N], gamma_a,
        qp_status, qp_iter, fallback`` (the layout of ``reference.bin``)."""
        return np.column_stack([self.t, self.s, self.measurements, self.rho, self.theta_far,
                                self.gamma_a, self.qp_status, self.qp_iter, self.fallback])


@dataclass(frozen=True)
class ExportInfo:
    """What :func:`export_solver` wrote.

    Attributes
    ----------
    out_dir : the C project folder.   mode : ``partner`` or ``disturbance``.
    horizon : N.   use_float : single precision.   tolerance : ``make check`` bound, N·m.
    n_variables, n_constraints : QP size.   files : generated files (relative paths).
    reference : the recorded run (with the Python step times).
    """

    out_dir: Path
    mode: str
    horizon: int
    use_float: bool
    tolerance: float
    n_variables: int
    n_constraints: int
    files: tuple[str, ...]
    reference: ReferenceRun = field(repr=False)


# -- reference run -----------------------------------------------------------------------
class _Recorder:
    """An ``Assist`` that runs the controller, records its inputs/outputs and times it."""

    def __init__(self, controller, dropouts: Sequence[int], pause: float = 0.0) -> None:
        self.controller = controller
        self.period = controller.period
        self.dropouts = set(dropouts)
        self.pause = pause
        self.rows: list[tuple] = []

    def step(self, t: float, measurement: dict[str, float]) -> tuple[float, dict]:
        ctrl = self.controller
        # The preview the controller computes inside its step, from the clean measurement.
        rho, far = ctrl.preview(float(measurement["s"]), float(measurement["v"]),
                                float(measurement["y_cg"]), float(measurement["theta_far"]))
        if len(self.rows) in self.dropouts:
            measurement = {**measurement, "theta_near": math.nan}
        t0 = time.perf_counter()
        result = ctrl.solve(t, measurement)
        elapsed = time.perf_counter() - t0
        meas = [measurement[name] for name in MEASUREMENTS]
        self.rows.append((t, measurement["s"], meas, rho.copy(), far.copy(), result.gamma_a,
                          result.qp_status, result.qp_iter, result.fallback, 1e6 * elapsed))
        if self.pause > 0:
            time.sleep(self.pause)
        return result.gamma_a, result.extras()

    def run(self) -> ReferenceRun:
        cols = list(zip(*self.rows, strict=True))
        return ReferenceRun(
            t=np.array(cols[0], dtype=float), s=np.array(cols[1], dtype=float),
            measurements=np.array(cols[2], dtype=float), rho=np.array(cols[3], dtype=float),
            theta_far=np.array(cols[4], dtype=float), gamma_a=np.array(cols[5], dtype=float),
            qp_status=np.array(cols[6], dtype=float), qp_iter=np.array(cols[7], dtype=float),
            fallback=np.array(cols[8], dtype=float), step_us=np.array(cols[9], dtype=float))


def record_reference_run(controller, track: Track, vehicle: VehicleParams,
                         driver: DriverParams, *, duration: float | None = None,
                         speed: float | tuple | None = None,
                         dropouts: Sequence[int] = DROPOUT_STEPS,
                         pause: float = 0.0) -> ReferenceRun:
    """Closed loop on ``track``, recording every MPC step of ``controller``.

    The simulated driver is ``driver``; ``controller`` (a fresh
    :class:`~mpc_share.mpc._controller.SharedControlMPC`) assists. ``speed`` is what
    :func:`~mpc_share.sim._simulate.simulate` takes (m/s or a ``(t, v)`` profile); default: the
    speed sweeping 10–30 m/s with a 40 s period. At the steps in ``dropouts`` the near
    angle handed to the controller is NaN (camera dropout). ``duration`` limits the run
    (s); default: the whole track. ``pause`` (s) is slept after each controller step
    (timing runs: keeps a real-time-scheduled process under the kernel's RT throttling).
    """
    from mpc_share.sim._simulate import simulate
    from mpc_share.sim._speed import sinusoidal_profile

    if speed is None:
        low, high = REFERENCE_SPEEDS
        horizon_s = min(duration if duration is not None else 3600.0, 3600.0)
        speed = sinusoidal_profile(low, high, REFERENCE_PERIOD, horizon_s + 1.0)
    recorder = _Recorder(controller, dropouts, pause)
    simulate(track, vehicle, driver, speed, assist=recorder, duration=duration)
    if not recorder.rows:
        raise ValueError("the reference run is too short: no controller step")
    return recorder.run()


def write_reference(path: Path, run: ReferenceRun, horizon: int) -> None:
    """``reference.bin``: 4 header doubles ``(version, N, steps, record length)``, then the
    records of :meth:`ReferenceRun.to_array`, all little-endian float64."""
    records = run.to_array()
    header = np.array([REFERENCE_VERSION, horizon, records.shape[0], records.shape[1]])
    np.concatenate([header, records.ravel()]).astype("<f8").tofile(path)


def read_reference(path: str | Path) -> ReferenceRun:
    """Read a ``reference.bin`` written by :func:`export_solver` (step times not included)."""
    data = np.fromfile(path, dtype="<f8")
    if data.size < 4 or data[0] != REFERENCE_VERSION:
        raise ValueError(f"{path} is not a reference file of format {REFERENCE_VERSION:g}")
    N, steps, width = (int(v) for v in data[1:4])
    rec = data[4:].reshape(steps, width)
    nm = len(MEASUREMENTS)
    return ReferenceRun(t=rec[:, 0], s=rec[:, 1], measurements=rec[:, 2:2 + nm],
                        rho=rec[:, 2 + nm:2 + nm + N], theta_far=rec[:, 2 + nm + N:2 + nm + 2 * N],
                        gamma_a=rec[:, -4], qp_status=rec[:, -3], qp_iter=rec[:, -2],
                        fallback=rec[:, -1])


# -- generated sources -------------------------------------------------------------------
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


def _generate_casadi(functions: Sequence[ca.Function], folder: Path, real: str) -> list[str]:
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


def _generate_osqp(f, settings: MPCSettings, v_setup: float, folder: Path,
                   use_float: bool) -> str:
    """OSQP embedded sources for the QP ``f``, set up at ``v_setup`` (m/s); returns the prefix.

    The solver is set up exactly as :class:`~mpc_share.mpc._controller.SharedControlMPC`
    sets up its own at its first step (zero vectors, :func:`osqp_settings`), so that the
    C step's first ``osqp_update_data_mat`` leaves the workspace in the state of the
    controller's first ``setup`` (OSQP recomputes the scaling from the new matrices).
    """
    import osqp

    from mpc_share.mpc._controller import osqp_settings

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


def _data_header(f) -> str:
    """The first solve's warm start (``QPFormulation.initial_iterate``) and the index of
    each step's torque in the QP variables (``QPFormulation.torque_index``) as C arrays."""
    x, y = f.initial_iterate()
    lines = ["/* Warm start of the first solve and torque indices (generated; do not edit). */",
             "#ifndef MPC_SHARE_DATA_H", "#define MPC_SHARE_DATA_H", ""]
    arrays = [("double", "initial_x", [_c_number(v) for v in x]),
              ("double", "initial_y", [_c_number(v) for v in y]),
              ("int", "torque_index", [str(int(i)) for i in f.torque_index])]
    for ctype, name, values in arrays:
        rows = [", ".join(values[i:i + 8]) for i in range(0, len(values), 8)]
        body = ",\n  ".join(rows)
        lines.append(f"static const {ctype} mpc_share_{name}[{len(values)}] = {{\n"
                     f"  {body}}};")
    lines += ["", "#endif", ""]
    return "\n".join(lines)


def _c_number(value: float) -> str:
    return repr(float(value)) if math.isfinite(value) else ("1e30" if value > 0 else "-1e30")


def _config_header(f, st: MPCSettings, vehicle: VehicleParams, lane_width: float,
                   functions: Sequence[ca.Function], use_float: bool) -> str:
    N = st.horizon
    sizes = {k: max(max(getattr(fn, f"sz_{k}")() for fn in functions), 1)
             for k in ("arg", "res", "iw", "w")}
    defines = {
        "MPC_SHARE_FLOAT": int(use_float),
        "MPC_SHARE_MODE_PARTNER": int(f.mode == PARTNER),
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
    }
    reals = {
        "MPC_SHARE_DT": (st.dt, "control period and prediction step, s"),
        "MPC_SHARE_GAMMA_A_MAX": (st.gamma_a_max, "assist torque bound, N.m"),
        "MPC_SHARE_RATE_STEP": (st.rate_step, "largest torque change per step, N.m"),
        "MPC_SHARE_SPEED_TOLERANCE": (st.speed_tolerance,
                                      "speed change that triggers a matrix update, m/s"),
        "MPC_SHARE_V_MIN": (st.v_min, "speed range of the discretisation, m/s"),
        "MPC_SHARE_V_MAX": (st.v_max, "(the speed is clipped to it)"),
        "MPC_SHARE_LANE_BACKOFF": (st.lane_backoff, "lane constraint tightening, m"),
        "MPC_SHARE_VEHICLE_WIDTH": (vehicle.width, "vehicle width, m"),
        "MPC_SHARE_DEFAULT_LANE_WIDTH": (lane_width, "lane width of the reference track, m"),
        "MPC_SHARE_OSQP_INFTY": (OSQP_INFTY, "bounds beyond this are absent"),
    }
    lines = ["/* Dimensions and constants of this export (generated; do not edit). */",
             "#ifndef MPC_SHARE_CONFIG_H", "#define MPC_SHARE_CONFIG_H", ""]
    lines += [f"#define {k} {v}" for k, v in defines.items()]
    lines.append("")
    lines += [f"#define {k} {_c_number(v)} /* {doc} */" for k, (v, doc) in reals.items()]
    lines += ["", "#endif", ""]
    return "\n".join(lines)


def _template(name: str) -> string.Template:
    return string.Template(_TEMPLATES[name])


def _measurement_struct() -> tuple[str, str, str]:
    """The C measurement struct fields, their packing into the estimator's vector and
    their unpacking from a ``reference.bin`` record ``r``."""
    missing = [name for name in MEASUREMENTS if name not in MEASUREMENT_DOCS]
    if missing:
        raise CodegenError(f"no unit documented for measurement(s) {', '.join(missing)}")
    fields_ = ["  double t;  /* s: time of the sample (monotonic clock of the controller) */"]
    fields_ += [f"  double {name};  /* {MEASUREMENT_DOCS[name][0]}: {MEASUREMENT_DOCS[name][1]} */"
                for name in MEASUREMENTS]
    pack = "\n".join(f"  meas[{i}] = m->{name};" for i, name in enumerate(MEASUREMENTS))
    unpack = "\n".join(f"  m->{name} = r[{2 + i}];" for i, name in enumerate(MEASUREMENTS))
    return "\n".join(fields_), pack, unpack


def _makefile(casadi_files: Sequence[str], osqp_sources: Sequence[str]) -> str:
    casadi_objs = " ".join(f"build/casadi_{Path(c).stem}.o" for c in casadi_files)
    osqp_objs = " ".join(f"build/osqp_{Path(c).stem}.o" for c in osqp_sources)
    return _template("Makefile").substitute(casadi_objs=casadi_objs, osqp_objs=osqp_objs)


def _wrapper(source: str, diagnostics: Sequence[tuple[str, str]], what: str) -> str:
    lines = [f"/* Compiles {what} {source} under the project's -Wall -Wextra -Werror with",
             " * only these diagnostics switched off, for this translation unit only:"]
    lines += [f" *   {flag}: {why}" for flag, why in diagnostics]
    lines += [" */"]
    lines += [f'#pragma GCC diagnostic ignored "{flag}"' for flag, _ in diagnostics]
    lines += [f'#include "../{source}"', ""]
    return "\n".join(lines)


def _readme(info: dict) -> str:
    osqp_list = "\n".join(f"- `{flag}`: {why}" for flag, why in OSQP_DIAGNOSTICS)
    casadi_list = "\n".join(f"- `{flag}`: {why}" for flag, why in CASADI_DIAGNOSTICS)
    return _template("README.md").substitute(info, osqp_diagnostics=osqp_list,
                                             casadi_diagnostics=casadi_list)


def _replace_folder(tmp: Path, out: Path) -> None:
    """Move the finished ``tmp`` to ``out``; an earlier export there is replaced."""
    if out.exists():
        old = Path(tempfile.mkdtemp(prefix=f".{out.name}.old.", dir=out.parent))
        os.replace(out, old / out.name)
        os.replace(tmp, out)
        shutil.rmtree(old, ignore_errors=True)
    else:
        os.replace(tmp, out)


def _check_out_dir(out: Path) -> None:
    if out.exists() and not out.is_dir():
        raise ValueError(f"--out {out} exists and is not a folder")
    if out.is_dir() and any(out.iterdir()) and not (out / EXPORT_MARKER).exists():
        raise ValueError(f"--out {out} is a non-empty folder that is not an earlier export; "
                         "choose an empty or new folder")
    for parent in out.parents:
        if parent.exists():
            if not parent.is_dir():
                raise ValueError(f"--out {out}: {parent} is not a folder")
            break


def _make_parents(out: Path) -> list[Path]:
    """Create the missing parent folders of ``out``; returns them, innermost first."""
    missing = [p for p in out.parents if not p.exists()]
    out.parent.mkdir(parents=True, exist_ok=True)
    return missing


def export_solver(
    out_dir: str | Path,
    *,
    mode: str = PARTNER,
    horizon: int = 50,
    use_float: bool = False,
    driver: str | DriverParams = "paper:default",
    vehicle: str | VehicleParams = "default",
    settings: MPCSettings | None = None,
    track_for_reference: str | Track = "meander",
    reference_duration: float | None = None,
    reference_speed: float | tuple | None = None,
    reference_dropouts: Sequence[int] = DROPOUT_STEPS,
    progress: Callable[[str], None] | None = None,
) -> ExportInfo:
    """Write the embeddable C solver of the shared-control MPC into ``out_dir``.

    Parameters
    ----------
    out_dir : folder to create, with its missing parents (an earlier export in it is
        replaced; any other non-empty folder is refused). Written to a temporary sibling
        first and renamed, so a failed export leaves nothing behind.
    mode : ``partner`` or ``disturbance`` (SPEC §9).
    horizon : prediction steps N (2–200); replaces ``settings.horizon``.
    use_float : single precision (OSQP ``use_float``, CasADi ``casadi_real=float``).
    driver, vehicle : the controller's model (names, files or parameter objects); the
        reference run's simulated driver is the same driver.
    settings : MPC settings (defaults if ``None``).
    track_for_reference : track of the recorded reference run; its lane width is the
        default lane width of the C step.
    reference_duration : length of the reference run, s (default: the whole track).
    reference_speed : speed of the reference run (m/s or ``(t, v)``); default the 10–30 m/s
        sweep that exercises the matrix updates.
    reference_dropouts : controller steps at which the reference run's near angle is NaN.
    progress : called with a short message before each phase.

    Returns
    -------
    ExportInfo, with the recorded reference run (and the Python controller's step times).

    Raises
    ------
    ValueError : bad arguments or output folder.   CodegenError : unusable generated code.
    """
    from mpc_share.mpc._controller import SharedControlMPC

    if mode not in MODES:
        raise ValueError(f"mode must be one of {', '.join(MODES)}, got {mode!r}")
    if isinstance(horizon, bool) or not isinstance(horizon, (int, np.integer)) \
            or not HORIZON_RANGE[0] <= horizon <= HORIZON_RANGE[1]:
        raise ValueError(f"horizon must be an integer in {HORIZON_RANGE[0]}–{HORIZON_RANGE[1]}, "
                         f"got {horizon!r}")
    out = Path(out_dir).resolve()
    _check_out_dir(out)
    say = progress or (lambda message: None)
    drv, veh, trk = load_driver(driver), load_vehicle(vehicle), load_track(track_for_reference)
    st = (settings or MPCSettings()).replace(horizon=int(horizon))

    created = _make_parents(out)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.tmp.", dir=out.parent))
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(tmp, 0o777 & ~umask)  # mkdtemp's 0700 would survive the rename
    try:
        say("recording the reference closed-loop run of the Python controller")
        controller = SharedControlMPC(mode, track=trk, vehicle=veh, driver=drv, settings=st)
        run = record_reference_run(controller, trk, veh, drv, duration=reference_duration,
                                   speed=reference_speed, dropouts=reference_dropouts)
        f = controller.formulation
        functions = [controller.estimator.init_function, controller.estimator.function,
                     f.model, f.qp_matrices, f.qp_vectors]
        if [fn.name() for fn in functions] != list(STEP_FUNCTIONS):
            raise CodegenError(f"unexpected Function names {[fn.name() for fn in functions]}")

        say("generating C (CasADi, OSQP)")
        real = "float" if use_float else "double"
        casadi_files = _generate_casadi(functions, tmp / "casadi", real)
        _generate_osqp(f, st, float(np.nanmedian(run.measurements[:, 0])), tmp / "osqp",
                       use_float)
        osqp_sources = sorted(str(p.relative_to(tmp)) for p in (tmp / "osqp").rglob("*.c"))
        check_no_error_directive(tmp)

        wrap = tmp / "wrap"
        wrap.mkdir()
        casadi_c = [f"casadi/{c}" for c in casadi_files if c.endswith(".c")]
        for src in casadi_c:
            (wrap / f"casadi_{Path(src).stem}.c").write_text(
                _wrapper(src, CASADI_DIAGNOSTICS, "CasADi-generated"))
        for src in osqp_sources:
            (wrap / f"osqp_{Path(src).stem}.c").write_text(
                _wrapper(src, OSQP_DIAGNOSTICS, "OSQP's"))

        tolerance = FLOAT_TOLERANCE if use_float else DOUBLE_TOLERANCE
        fields_, pack, unpack = _measurement_struct()
        subst = {"fields": fields_, "pack": pack, "unpack": unpack, "horizon": st.horizon,
                 "tolerance": _c_number(tolerance), "mode": mode,
                 "precision": "single" if use_float else "double"}
        (tmp / "mpc_share_data.h").write_text(_data_header(f))
        (tmp / "mpc_share_config.h").write_text(
            _config_header(f, st, veh, trk.lane_width, functions, use_float))
        for name in ("mpc_share_step.h", "mpc_share_step.c", "mpc_share_check.c",
                     "mpc_share_bench.c"):
            (tmp / name).write_text(_template(name).substitute(subst))
        (tmp / "Makefile").write_text(_makefile(casadi_c, osqp_sources))
        write_reference(tmp / "reference.bin", run, st.horizon)

        fallbacks = {k: int(np.sum(run.fallback == code))
                     for k, code in (("none", 0), ("plan", 1), ("zero", 2))}
        meta = {
            "mode": mode, "horizon": st.horizon, "precision": subst["precision"],
            "tolerance_Nm": tolerance, "driver": drv.name, "vehicle": veh.name,
            "track": trk.name, "lane_width_m": trk.lane_width, "settings": st.to_dict(),
            "qp": {"variables": f.n, "constraints": f.m, "nnz_P": int(f.P_pattern[0].size),
                   "nnz_A": int(f.A_pattern[0].size), "structure": f.structure},
            "reference": {"steps": run.steps,
                          "run": _run_description(reference_speed, reference_dropouts),
                          "speed_range_mps": [float(np.nanmin(run.measurements[:, 0])),
                                              float(np.nanmax(run.measurements[:, 0]))],
                          "dropout_steps": list(reference_dropouts), "fallbacks": fallbacks,
                          "qp_not_solved": int(np.sum(run.qp_status != 1))},
            "versions": {"casadi": ca.__version__, "osqp": _osqp_version()},
        }
        (tmp / EXPORT_MARKER).write_text(json.dumps(meta, indent=2) + "\n")
        readme_info = {
            "mode": mode, "horizon": st.horizon, "precision": subst["precision"],
            "tolerance": f"{tolerance:g}", "n": f.n, "m": f.m, "steps": run.steps,
            "track": trk.name, "fallback_plan": fallbacks["plan"],
            "fallback_zero": fallbacks["zero"], "dt_ms": f"{1e3 * st.dt:g}",
            "lane_width": f"{trk.lane_width:g}", "float_tolerance": f"{FLOAT_TOLERANCE:g}",
            "run_description": _run_description(reference_speed, reference_dropouts),
        }
        (tmp / "README.md").write_text(_readme(readme_info))
        check_no_error_directive(tmp)
        files = tuple(sorted(str(p.relative_to(tmp)) for p in tmp.rglob("*") if p.is_file()))
        _replace_folder(tmp, out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        for folder in created:  # innermost first; only if still empty
            with contextlib.suppress(OSError):
                folder.rmdir()
        raise
    return ExportInfo(out_dir=out, mode=mode, horizon=st.horizon, use_float=use_float,
                      tolerance=tolerance, n_variables=f.n, n_constraints=f.m, files=files,
                      reference=run)


def _run_description(speed, dropouts: Sequence[int]) -> str:
    if speed is None:
        text = (f"with the speed sweeping {REFERENCE_SPEEDS[0]:g}–{REFERENCE_SPEEDS[1]:g} m/s "
                f"(period {REFERENCE_PERIOD:g} s), so the QP matrices are rebuilt through "
                "`osqp_update_data_mat` many times")
    elif np.isscalar(speed):
        text = f"at {float(speed):g} m/s"
    else:
        text = "on a speed profile"
    if dropouts:
        text += (", with a camera dropout (non-finite near angle handed to the controller) "
                 f"at steps {', '.join(str(k) for k in sorted(dropouts))}")
    return text


def _osqp_version() -> str:
    import osqp

    return str(getattr(osqp, "__version__", "unknown"))


_TEMPLATES: dict[str, str] = {}

_TEMPLATES["mpc_share_step.h"] = r"""/*
 * mpc_share_step.h -- one step of the shared-control MPC (generated by `mpc-share export`).
 *
 * Mode: $mode, horizon N = $horizon, $precision precision.
 *
 * Call mpc_share_step() once per control period (MPC_SHARE_DT seconds) with the latest
 * measurements and the road previewed over the horizon. It returns the assist torque to
 * apply on the steering wheel until the next call. The step uses static storage only
 * (no heap, no I/O, no locks): it is not reentrant -- one controller per process image.
 *
 * What it does (identical to mpc_share.mpc._controller.SharedControlMPC.solve):
 *   1. rejects a sample with a non-finite value, v <= 0 or a time not after the previous
 *      accepted sample -> fallback;
 *   2. runs the driver's own filters on the measured angles (estimator) -> DVR state x0;
 *   3. if the speed moved more than MPC_SHARE_SPEED_TOLERANCE since the QP matrices were
 *      built, re-discretises the model and updates the matrices (osqp_update_data_mat);
 *   4. updates the QP vectors, solves it warm-started (OSQP, embedded);
 *   5. applies the first torque of the plan within the torque and rate limits.
 * Fallback (QP not solved to tolerance, iteration cap, non-finite iterate, rejected
 * sample): the next torque of the last good plan, else a rate-limited return to zero,
 * always within |gamma_a| <= MPC_SHARE_GAMMA_A_MAX and the rate limit.
 */
#ifndef MPC_SHARE_STEP_H
#define MPC_SHARE_STEP_H

#include "mpc_share_config.h"

#ifdef __cplusplus
extern "C" {
#endif

/* One sample of measurements, SI units, SPEC conventions (left positive). */
typedef struct {
$fields
} mpc_share_measurement;

/* What produced the torque. */
enum {
  MPC_SHARE_FALLBACK_NONE = 0,  /* the first torque of this step's QP solution */
  MPC_SHARE_FALLBACK_PLAN = 1,  /* the next torque of the last good plan */
  MPC_SHARE_FALLBACK_ZERO = 2   /* no plan left: rate-limited return to zero */
};

/* qp_status: OSQP's status_val (1 solved, 2 solved inaccurate, 7 iteration cap, ...),
 * or one of these. */
enum {
  MPC_SHARE_NO_QP = 0,          /* sample rejected: no QP was solved */
  MPC_SHARE_QP_ERROR = -1       /* an OSQP update call returned an error */
};

typedef struct {
  int qp_status;         /* see above */
  int qp_iter;           /* ADMM iterations of this step's solve (0 if none) */
  int fallback;          /* MPC_SHARE_FALLBACK_* */
  int matrices_updated;  /* 1 if the QP matrices were rebuilt for a new speed this step */
} mpc_share_status;

/* Forget all state (filters, plan, warm start); the next step starts like the first. */
void mpc_share_reset(void);

/* Lane width of the road ahead, m (default MPC_SHARE_DEFAULT_LANE_WIDTH). The lane
 * constraint is |y_cg| <= (lane_width - MPC_SHARE_VEHICLE_WIDTH)/2 - MPC_SHARE_LANE_BACKOFF.
 * Returns 0, or -1 (and changes nothing) if that bound would not be positive. */
int mpc_share_set_lane_width(double lane_width);

/*
 * One control step.
 *   m                  measurements of this sample (see mpc_share_measurement)
 *   rho_preview        road curvature, 1/m (> 0 left), N = MPC_SHARE_HORIZON values, at
 *                      the middle of each prediction interval: arc length
 *                      s + v*MPC_SHARE_DT*(k + 1/2), k = 0..N-1 (from the map/camera)
 *   theta_far_preview  the far angle the driver will see there, rad (N values); the
 *                      Python controller uses the tangent-point angle at the current
 *                      lateral offset (settings.far_preview)
 *   gamma_a            out: assist torque to apply, N.m
 *   status             out (may be NULL): what happened
 * Returns the fallback code (0: QP torque, 1: plan, 2: zero), or -1 if m, a preview or
 * gamma_a is NULL (nothing changed).
 */
int mpc_share_step(const mpc_share_measurement *m, const double *rho_preview,
                   const double *theta_far_preview, double *gamma_a,
                   mpc_share_status *status);

#ifdef __cplusplus
}
#endif

#endif /* MPC_SHARE_STEP_H */
"""

_TEMPLATES["mpc_share_step.c"] = r"""/*
 * mpc_share_step.c -- glue between the CasADi-generated model code and OSQP's embedded
 * solver; see mpc_share_step.h. Static storage only: no heap allocation, no printing.
 * Mirrors mpc_share.mpc._controller.SharedControlMPC.solve line by line; keep them equal.
 */
#include <math.h>
#include <string.h>

#include "mpc_share_step.h"
#include "mpc_share_data.h"
#include "mpc_estimator_init.h"
#include "mpc_estimator.h"
#include "mpc_model.h"
#include "mpc_qp_matrices.h"
#include "mpc_qp_vectors.h"
#include "osqp.h"
#include "mpc_share_osqp_workspace.h"

typedef OSQPFloat real_t;
_Static_assert(sizeof(casadi_real) == sizeof(OSQPFloat),
               "CasADi and OSQP must use the same floating-point type");

#define N MPC_SHARE_HORIZON
#define SOLVER (&mpc_share_osqp_solver)

/* Work arrays of the CasADi functions (sizes: the largest over the four). */
static const casadi_real *fn_arg[MPC_SHARE_SZ_ARG];
static casadi_real *fn_res[MPC_SHARE_SZ_RES];
static casadi_int fn_iw[MPC_SHARE_SZ_IW];
static casadi_real fn_w[MPC_SHARE_SZ_W];

/* Controller state (SharedControlMPC.reset). */
static int initialised;
static double gamma_prev;            /* torque applied over the last period, N.m */
static double plan[N];               /* torque plan of the last good QP, N.m */
static int have_plan, plan_index;
static real_t good_x[MPC_SHARE_N_VAR], good_y[MPC_SHARE_N_CON];
static int restart;                  /* warm start from good_x/good_y before solving */
static int have_t;
static double t_last;
static int have_est;
static real_t est[MPC_SHARE_N_EST];  /* estimator state (x1, x2, theta_near_prev, w_prev) */
static int have_model;
static double v_model;
static double y_max = 0.5 * (MPC_SHARE_DEFAULT_LANE_WIDTH - MPC_SHARE_VEHICLE_WIDTH)
                      - MPC_SHARE_LANE_BACKOFF;

/* Step data. */
static real_t model[MPC_SHARE_N_MODEL];
static real_t P_x[MPC_SHARE_NNZ_P], A_x[MPC_SHARE_NNZ_A];
static real_t q[MPC_SHARE_N_VAR], l[MPC_SHARE_N_CON], u[MPC_SHARE_N_CON];
static real_t x0[MPC_SHARE_N_STATE], est_next[MPC_SHARE_N_EST], meas_r[MPC_SHARE_N_MEAS];
static real_t rho_r[N], far_r[N], h_r, v_r, gamma_prev_r, y_max_r;

void mpc_share_reset(void) {
  int i;
  gamma_prev = 0.0;
  have_plan = 0;
  plan_index = 0;
  /* QPFormulation.initial_iterate(): zero torque, idle lane slacks. */
  for (i = 0; i < MPC_SHARE_N_VAR; i++) good_x[i] = (real_t)mpc_share_initial_x[i];
  for (i = 0; i < MPC_SHARE_N_CON; i++) good_y[i] = (real_t)mpc_share_initial_y[i];
  restart = 1;
  have_t = 0;
  have_est = 0;
  have_model = 0;
  initialised = 1;
}

int mpc_share_set_lane_width(double lane_width) {
  double bound = 0.5 * (lane_width - MPC_SHARE_VEHICLE_WIDTH) - MPC_SHARE_LANE_BACKOFF;
  if (!(bound > 0.0) || !isfinite(bound)) return -1;
  y_max = bound;
  return 0;
}

static double clamp(double x, double lo, double hi) {
  return x < lo ? lo : (x > hi ? hi : x);
}

/* target projected on the rate box around the last torque, then on the torque box. */
static double limit(double target) {
  double step = clamp(target - gamma_prev, -MPC_SHARE_RATE_STEP, MPC_SHARE_RATE_STEP);
  return clamp(gamma_prev + step, -MPC_SHARE_GAMMA_A_MAX, MPC_SHARE_GAMMA_A_MAX);
}

static int fallback(int qp_status, int qp_iter, double *gamma_a, mpc_share_status *status) {
  double target;
  int kind;
  plan_index++;
  if (have_plan && plan_index < N) {
    target = plan[plan_index];
    kind = MPC_SHARE_FALLBACK_PLAN;
  } else {
    have_plan = 0;
    target = 0.0;
    kind = MPC_SHARE_FALLBACK_ZERO;
  }
  gamma_prev = limit(target);
  *gamma_a = gamma_prev;
  if (status) {
    status->qp_status = qp_status;
    status->qp_iter = qp_iter;
    status->fallback = kind;
  }
  return kind;
}

static int all_finite_real(const real_t *x, int n) {
  int i;
  for (i = 0; i < n; i++)
    if (!isfinite(x[i])) return 0;
  return 1;
}

static int all_finite_double(const double *x, int n) {
  int i;
  for (i = 0; i < n; i++)
    if (!isfinite(x[i])) return 0;
  return 1;
}


/* Re-discretise at v (clipped to the verified range) and update the QP matrices. */
static int set_speed(double v) {
  v = clamp(v, MPC_SHARE_V_MIN, MPC_SHARE_V_MAX);
  v_r = (real_t)v;
  fn_arg[0] = &v_r;
  fn_res[0] = model;
  mpc_model(fn_arg, fn_res, fn_iw, fn_w, 0);
  fn_arg[0] = model;
  fn_res[0] = P_x;
  fn_res[1] = A_x;
  mpc_qp_matrices(fn_arg, fn_res, fn_iw, fn_w, 0);
  v_model = v;
  have_model = 1;
  return (int)osqp_update_data_mat(SOLVER, P_x, OSQP_NULL, MPC_SHARE_NNZ_P,
                                   A_x, OSQP_NULL, MPC_SHARE_NNZ_A);
}

int mpc_share_step(const mpc_share_measurement *m, const double *rho_preview,
                   const double *theta_far_preview, double *gamma_a,
                   mpc_share_status *status) {
  double meas[MPC_SHARE_N_MEAS], v, h;
  int i, qp_status, qp_iter, finite;
  if (!m || !rho_preview || !theta_far_preview || !gamma_a) return -1;
  if (!initialised) mpc_share_reset();
  if (status) {
    status->qp_status = MPC_SHARE_NO_QP;
    status->qp_iter = 0;
    status->fallback = MPC_SHARE_FALLBACK_NONE;
    status->matrices_updated = 0;
  }
$pack
  h = have_t ? m->t - t_last : MPC_SHARE_DT;
  /* Rejected samples leave the estimator and the clock untouched. */
  if (!all_finite_double(meas, MPC_SHARE_N_MEAS) || !isfinite(m->t) || !(meas[0] > 0.0)
      || !(h > 0.0) || !all_finite_double(rho_preview, N)
      || !all_finite_double(theta_far_preview, N))
    return fallback(MPC_SHARE_NO_QP, 0, gamma_a, status);
  for (i = 0; i < MPC_SHARE_N_MEAS; i++) meas_r[i] = (real_t)meas[i];
  v = meas[0];
  t_last = m->t;
  have_t = 1;

  if (!have_est) {
    /* First sample: filters at steady state for these angles. */
    fn_arg[0] = meas_r;
    fn_res[0] = est;
    mpc_estimator_init(fn_arg, fn_res, fn_iw, fn_w, 0);
    have_est = 1;
  }
  h_r = (real_t)h;
  fn_arg[0] = est;
  fn_arg[1] = meas_r;
  fn_arg[2] = &h_r;
  fn_res[0] = est_next;
  fn_res[1] = x0;
  mpc_estimator(fn_arg, fn_res, fn_iw, fn_w, 0);
  memcpy(est, est_next, sizeof est);

  /* compared in the discretised range: beyond V_MIN/V_MAX the model cannot change */
  if (!have_model
      || fabs(clamp(v, MPC_SHARE_V_MIN, MPC_SHARE_V_MAX) - v_model) > MPC_SHARE_SPEED_TOLERANCE) {
    if (status) status->matrices_updated = 1;
    if (set_speed(v) != 0) {
      have_model = 0;
      return fallback(MPC_SHARE_QP_ERROR, 0, gamma_a, status);
    }
  }

  for (i = 0; i < N; i++) {
    rho_r[i] = (real_t)rho_preview[i];
    far_r[i] = (real_t)theta_far_preview[i];
  }
  gamma_prev_r = (real_t)gamma_prev;
  y_max_r = (real_t)y_max;
  fn_arg[0] = x0;
  fn_arg[1] = &gamma_prev_r;
  fn_arg[2] = rho_r;
  fn_arg[3] = far_r;
  fn_arg[4] = &y_max_r;
  fn_arg[5] = model;
  fn_res[0] = q;
  fn_res[1] = l;
  fn_res[2] = u;
  mpc_qp_vectors(fn_arg, fn_res, fn_iw, fn_w, 0);
  for (i = 0; i < MPC_SHARE_N_CON; i++) {
    if (l[i] < -MPC_SHARE_OSQP_INFTY) l[i] = (real_t)(-MPC_SHARE_OSQP_INFTY);
    if (u[i] > MPC_SHARE_OSQP_INFTY) u[i] = (real_t)MPC_SHARE_OSQP_INFTY;
  }
  if (osqp_update_data_vec(SOLVER, q, l, u) != 0)
    return fallback(MPC_SHARE_QP_ERROR, 0, gamma_a, status);
  if (restart && osqp_warm_start(SOLVER, good_x, good_y) != 0)
    return fallback(MPC_SHARE_QP_ERROR, 0, gamma_a, status);
  osqp_solve(SOLVER);
  qp_status = (int)SOLVER->info->status_val;
  qp_iter = (int)SOLVER->info->iter;
  finite = all_finite_real(SOLVER->solution->x, MPC_SHARE_N_VAR)
           && all_finite_real(SOLVER->solution->y, MPC_SHARE_N_CON);
  restart = !finite;
  if (qp_status != OSQP_SOLVED || !finite)
    return fallback(qp_status, qp_iter, gamma_a, status);

  for (i = 0; i < N; i++)
    plan[i] = (double)SOLVER->solution->x[mpc_share_torque_index[i]];
  have_plan = 1;
  plan_index = 0;
  memcpy(good_x, SOLVER->solution->x, sizeof good_x);
  memcpy(good_y, SOLVER->solution->y, sizeof good_y);
  gamma_prev = limit(plan[0]);
  *gamma_a = gamma_prev;
  if (status) {
    status->qp_status = qp_status;
    status->qp_iter = qp_iter;
  }
  return MPC_SHARE_FALLBACK_NONE;
}
"""

_REPLAY_COMMON = r"""/* Reading reference.bin (layout: README.md); test harness: stdio and heap. */
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "mpc_share_step.h"

#define REF_VERSION 1.0

typedef struct {
  long steps, width;
  double *rec;
} reference;

static int read_reference(const char *path, reference *ref) {
  double header[4];
  FILE *fp = fopen(path, "rb");
  size_t count;
  if (!fp) {
    fprintf(stderr, "cannot open %s\n", path);
    return 1;
  }
  if (fread(header, sizeof(double), 4, fp) != 4 || header[0] != REF_VERSION
      || (int)header[1] != MPC_SHARE_HORIZON) {
    fprintf(stderr, "%s: not a reference file for N = %d (or not little-endian)\n", path,
            MPC_SHARE_HORIZON);
    fclose(fp);
    return 1;
  }
  ref->steps = (long)header[2];
  ref->width = (long)header[3];
  if (ref->width != 2 + MPC_SHARE_N_MEAS + 2 * MPC_SHARE_HORIZON + 4) {
    fprintf(stderr, "%s: record length %ld does not match this export\n", path, ref->width);
    fclose(fp);
    return 1;
  }
  count = (size_t)(ref->steps * ref->width);
  ref->rec = malloc(count * sizeof(double));
  if (!ref->rec || fread(ref->rec, sizeof(double), count, fp) != count) {
    fprintf(stderr, "%s: truncated\n", path);
    fclose(fp);
    return 1;
  }
  fclose(fp);
  return 0;
}

/* Fills m from record k; returns the record. */
static const double *load_step(const reference *ref, long k, mpc_share_measurement *m) {
  const double *r = ref->rec + k * ref->width;
  m->t = r[0];
$unpack
  return r;
}

#define REF_RHO(r) ((r) + 2 + MPC_SHARE_N_MEAS)
#define REF_FAR(r) ((r) + 2 + MPC_SHARE_N_MEAS + MPC_SHARE_HORIZON)
#define REF_OUT(r, j) ((r)[2 + MPC_SHARE_N_MEAS + 2 * MPC_SHARE_HORIZON + (j)])
"""

_TEMPLATES["mpc_share_check.c"] = r"""/*
 * mpc_share_check.c -- replays reference.bin (a closed-loop run of the Python controller)
 * through mpc_share_step() and compares every torque.
 * Usage: mpc_share_check [reference.bin [steps.txt]]; steps.txt gets one line per step:
 * gamma_a (N.m), fallback, qp_status, qp_iter, matrices_updated. Exit 0 only if all agree within
 * TOLERANCE N.m ($precision precision: $tolerance) and, in double precision, every
 * step took the same branch (QP torque / plan / zero) as the Python controller.
 */
""" + _REPLAY_COMMON + r"""
#ifndef TOLERANCE
#define TOLERANCE $tolerance
#endif

int main(int argc, char **argv) {
  reference ref;
  mpc_share_measurement m;
  mpc_share_status st;
  double gamma, err, max_err = 0.0, bound = 0.0;
  long k, worst = -1, branch_diff = 0, status_diff = 0, iter_diff = 0, updates = 0;
  long counts[3] = {0, 0, 0};
  const char *path = argc > 1 ? argv[1] : "reference.bin";
  FILE *out = NULL;
  if (read_reference(path, &ref)) return 2;
  if (argc > 2 && !(out = fopen(argv[2], "w"))) {
    fprintf(stderr, "cannot write %s\n", argv[2]);
    return 2;
  }
  for (k = 0; k < ref.steps; k++) {
    const double *r = load_step(&ref, k, &m);
    int kind = mpc_share_step(&m, REF_RHO(r), REF_FAR(r), &gamma, &st);
    if (out) fprintf(out, "%.17g %d %d %d %d\n", gamma, kind, st.qp_status, st.qp_iter,
                     st.matrices_updated);
    if (kind < 0 || kind > 2) {
      fprintf(stderr, "step %ld: mpc_share_step returned %d\n", k, kind);
      return 1;
    }
    counts[kind]++;
    updates += st.matrices_updated;
    err = fabs(gamma - REF_OUT(r, 0));
    if (!(err <= max_err)) {  /* also catches NaN */
      max_err = err;
      worst = k;
    }
    if (fabs(gamma) > bound) bound = fabs(gamma);
    if (kind != (int)REF_OUT(r, 3)) branch_diff++;
    if (st.qp_status != (int)REF_OUT(r, 1)) status_diff++;
    if (st.qp_iter != (int)REF_OUT(r, 2)) iter_diff++;
  }
  printf("replayed %ld steps of %s (%s precision, N = %d)\n", ref.steps, path,
         MPC_SHARE_FLOAT ? "single" : "double", MPC_SHARE_HORIZON);
  printf("  max |gamma_a(C) - gamma_a(Python)| = %.3g N.m (bound %.3g N.m)", max_err,
         (double)TOLERANCE);
  if (worst >= 0) printf(" at step %ld", worst);
  printf("\n");
  printf("  branches: %ld QP, %ld plan fallback, %ld zero fallback; %ld matrix updates\n",
         counts[0], counts[1], counts[2], updates);
  printf("  steps whose branch / QP status / iteration count differ from Python: "
         "%ld / %ld / %ld\n", branch_diff, status_diff, iter_diff);
  printf("  max |gamma_a| = %.3f N.m (limit %.3f)\n", bound, MPC_SHARE_GAMMA_A_MAX);
  free(ref.rec);
  if (out) fclose(out);
  if (!(max_err <= TOLERANCE) || bound > MPC_SHARE_GAMMA_A_MAX
      || (!MPC_SHARE_FLOAT && branch_diff)) {
    printf("CHECK FAILED\n");
    return 1;
  }
  printf("CHECK PASSED\n");
  return 0;
}
"""

_TEMPLATES["mpc_share_bench.c"] = r"""/*
 * mpc_share_bench.c -- times mpc_share_step() on the recorded run with
 * clock_gettime(CLOCK_MONOTONIC).
 * Usage: mpc_share_bench [reference.bin [times.txt [passes [pause_us]]]]
 * Writes one line per step: elapsed ns, 1 if the QP matrices were updated, QP iterations.
 * Each pass replays the whole run from a reset controller; pause_us (default 0) is slept
 * between steps, as a periodic task leaves the core to others (and so that a
 * SCHED_FIFO run stays under the kernel's real-time throttling).
 */
#define _POSIX_C_SOURCE 199309L
#include <time.h>
""" + _REPLAY_COMMON + r"""
static int cmp_long(const void *a, const void *b) {
  long x = *(const long *)a, y = *(const long *)b;
  return (x > y) - (x < y);
}

int main(int argc, char **argv) {
  reference ref;
  mpc_share_measurement m;
  mpc_share_status st;
  struct timespec t0, t1;
  double gamma;
  long k, n, *ns, *sorted, miss1 = 0, miss10 = 0;
  int pass, passes = argc > 3 ? atoi(argv[3]) : 1;
  long pause_us = argc > 4 ? atol(argv[4]) : 0;
  struct timespec pause = {pause_us / 1000000L, (pause_us % 1000000L) * 1000L};
  const char *path = argc > 1 ? argv[1] : "reference.bin";
  FILE *out = NULL;
  if (read_reference(path, &ref)) return 2;
  if (passes < 1) passes = 1;
  n = ref.steps * passes;
  ns = malloc((size_t)n * sizeof(long));
  sorted = malloc((size_t)n * sizeof(long));
  if (!ns || !sorted) return 2;
  if (argc > 2 && !(out = fopen(argv[2], "w"))) {
    fprintf(stderr, "cannot write %s\n", argv[2]);
    return 2;
  }
  for (pass = 0; pass < passes; pass++) {
    mpc_share_reset();
    for (k = 0; k < ref.steps; k++) {
      const double *r = load_step(&ref, k, &m);
      long i = pass * ref.steps + k;
      clock_gettime(CLOCK_MONOTONIC, &t0);
      mpc_share_step(&m, REF_RHO(r), REF_FAR(r), &gamma, &st);
      clock_gettime(CLOCK_MONOTONIC, &t1);
      ns[i] = (t1.tv_sec - t0.tv_sec) * 1000000000L + (t1.tv_nsec - t0.tv_nsec);
      if (ns[i] > 1000000L) miss1++;
      if (ns[i] > 10000000L) miss10++;
      if (out) fprintf(out, "%ld %d %d\n", ns[i], st.matrices_updated, st.qp_iter);
      if (pause_us > 0) nanosleep(&pause, NULL);
    }
  }
  if (out) fclose(out);
  memcpy(sorted, ns, (size_t)n * sizeof(long));
  qsort(sorted, (size_t)n, sizeof(long), cmp_long);
  printf("%ld steps (N = %d, %s): median %.1f us, p90 %.1f us, p99 %.1f us, max %.1f us; "
         "> 1 ms: %ld, > 10 ms: %ld\n", n, MPC_SHARE_HORIZON,
         MPC_SHARE_FLOAT ? "float" : "double", sorted[n / 2] / 1e3,
         sorted[(long)(0.90 * (n - 1))] / 1e3, sorted[(long)(0.99 * (n - 1))] / 1e3,
         sorted[n - 1] / 1e3, miss1, miss10);
  free(ns);
  free(sorted);
  free(ref.rec);
  return 0;
}
"""

_TEMPLATES["Makefile"] = r"""# Generated by `mpc-share export`. Plain make + gcc; no CMake.
#   make          build/libmpc_share.a (the step, the CasADi code, OSQP)
#   make check    replay reference.bin through the C step (exit 1 on any mismatch)
#   make bench    time the step on the recorded run (CLOCK_MONOTONIC)
#   make audit    fail if a step object references malloc/free/printf & co.
# Use `make -j2 ...` to compile the (large) generated files in parallel.
CC = gcc
CFLAGS = -O2 -Wall -Wextra -Werror
# No fused multiply-add contraction: the C arithmetic stays that of the Python controller
# on every target (x86-64 without -march does not contract anyway).
CFLAGS += -ffp-contract=off
CPPFLAGS = -I. -Icasadi -Iosqp -Iosqp/inc/public -Iosqp/inc/private
LDLIBS = -lm
NM = nm

CASADI_OBJS = $casadi_objs
OSQP_OBJS = $osqp_objs
STEP_OBJS = build/mpc_share_step.o $$(CASADI_OBJS) $$(OSQP_OBJS)
HEADERS = mpc_share_step.h mpc_share_config.h mpc_share_data.h

.PHONY: all check bench audit clean
all: build/libmpc_share.a

build:
	mkdir -p build

build/mpc_share_step.o: mpc_share_step.c $$(HEADERS) | build
	$$(CC) $$(CPPFLAGS) $$(CFLAGS) -c $$< -o $$@

build/casadi_%.o: wrap/casadi_%.c casadi/%.c | build
	$$(CC) $$(CPPFLAGS) $$(CFLAGS) -c $$< -o $$@

build/osqp_%.o: wrap/osqp_%.c | build
	$$(CC) $$(CPPFLAGS) $$(CFLAGS) -c $$< -o $$@

build/libmpc_share.a: $$(STEP_OBJS)
	ar rcs $$@ $$^

build/mpc_share_check: mpc_share_check.c build/libmpc_share.a $$(HEADERS)
	$$(CC) $$(CPPFLAGS) $$(CFLAGS) $$< build/libmpc_share.a -o $$@ $$(LDLIBS)

build/mpc_share_bench: mpc_share_bench.c build/libmpc_share.a $$(HEADERS)
	$$(CC) $$(CPPFLAGS) $$(CFLAGS) $$< build/libmpc_share.a -o $$@ $$(LDLIBS)

check: build/mpc_share_check
	./build/mpc_share_check reference.bin

bench: build/mpc_share_bench
	./build/mpc_share_bench reference.bin build/bench_times.txt

FORBIDDEN = malloc|calloc|realloc|free|printf|fprintf|puts|putchar|vprintf|fwrite

audit: $$(STEP_OBJS)
	@if $$(NM) -u $$(STEP_OBJS) | grep -E '\b($$(FORBIDDEN))\b'; \
	then echo "audit FAILED: heap or stdio symbols in the step objects"; exit 1; \
	else echo "audit passed: no heap or stdio symbols in the step objects"; fi

clean:
	rm -rf build
"""

_TEMPLATES["README.md"] = r"""# Embedded shared-control MPC step (generated by `mpc-share export`)

Mode `$mode`, horizon N = $horizon (control period $dt_ms ms), $precision precision.
QP: $n variables, $m constraint rows (condensed, fixed sparsity).

## Build and verify (only `make` and `gcc` needed)

    make -j2 check     # builds build/libmpc_share.a and replays the reference run
    make audit         # no malloc/free/printf & co. in the step objects
    make bench         # per-step timing on the recorded run (CLOCK_MONOTONIC)

Link `build/libmpc_share.a` (and `-lm`) and include `mpc_share_step.h`; the header
documents the call. Everything is compiled with `gcc -O2 -Wall -Wextra -Werror`.

## Files

- `mpc_share_step.h`, `mpc_share_step.c`: the step (estimator, matrix update on a speed
  change, vector update, warm-started OSQP solve, limits, fallback);
- `mpc_share_config.h`, `mpc_share_data.h`: dimensions, constants and the first warm
  start of this export;
- `casadi/`: CasADi-generated C of the Python controller's own Functions:
  `mpc_estimator_init`, `mpc_estimator` (driver filters, state reconstruction),
  `mpc_model` (discretisation at a speed), `mpc_qp_matrices`, `mpc_qp_vectors`;
- `osqp/`: OSQP's embedded code (`codegen(parameters="matrices")`; printing, profiling
  and interrupts off; static workspace; Apache-2.0);
- `wrap/`: wrapper translation units (see Warnings);
- `reference.bin`, `export.json`: the recorded reference run, this export's metadata;
- `mpc_share_check.c`, `mpc_share_bench.c`: replay test and timing program (these two
  use stdio and the heap; the step does not).

## Static storage, no heap, no printing

The step keeps its state in file-scope static arrays (sizes in `mpc_share_config.h`);
the CasADi functions run on static work arrays (no `casadi_alloc`, no `with_mem`); OSQP's
workspace is static generated data, and OSQP is generated with printing disabled.
`make audit` checks the undefined symbols of every step object with `nm`. The step is
not reentrant: one controller per program.

## Warnings

The glue, the check and the bench programs compile with `-Wall -Wextra -Werror` as they
are. Third-party generated code does not, so it is compiled through one wrapper
translation unit per file in `wrap/` that includes the original source after switching
off only these diagnostics, for that translation unit only:

OSQP:
$osqp_diagnostics

CasADi:
$casadi_diagnostics

## Verification

`reference.bin` holds $steps control steps of a closed-loop run of the Python controller
(`mpc_share.mpc.SharedControlMPC`) on `$track`, $run_description; the Python controller
used $fallback_plan plan fallbacks and $fallback_zero zero fallbacks in this run.
`make check` replays every recorded measurement and preview through `mpc_share_step()`
and fails unless every torque agrees within $tolerance N.m (and, in double precision,
every step takes the same branch: QP torque, plan fallback or zero fallback). The
double-precision bound is 1e-6 N.m (the export reproduces the Python controller's
arithmetic: the same generated expressions, the same OSQP sources and settings). In
single precision the whole step runs in float; OSQP's stopping test is then met at
other iterations than in double, and two iterates that both meet it differ in torque by
up to about 0.1 N.m on the default reference run (0.2 N.m with 50 free torques), so the
float bound is $float_tolerance N.m (see `mpc_share.codegen._export.FLOAT_TOLERANCE`).

Layout of `reference.bin` (little-endian float64): 4 header values `(1, N, steps,
record length)`, then one record per step: `t` (s), `s` (m), the 10 measurements in the
order of `mpc_share_measurement`, `rho[N]` (1/m), `theta_far[N]` (rad), and the Python
controller's `gamma_a` (N.m), `qp_status`, `qp_iter`, `fallback`.

## Lane width

The lane constraint uses the lane width of `$track` ($lane_width m) until
`mpc_share_set_lane_width()` changes it.
"""
