"""C export of the shared-control MPC step into an explicit output folder (docs/c-export.md).

:func:`export_controller` (:meth:`SharedControlMPC.export_c
<mpc_share.mpc.SharedControlMPC.export_c>`) writes a self-contained C project that computes,
from one sample of measurements and the previewed road, the same assist torque as the
controller it is given (:func:`export_solver` sets one up from names first):

``casadi/``
    CasADi-generated C for every model-dependent computation of a step, from the very
    Functions the Python controller evaluates: ``mpc_estimator`` (driver filters and
    state reconstruction, :mod:`~mpc_share.mpc._estimator`), ``mpc_model`` (the
    discretisation at a new speed), ``mpc_qp_matrices`` and ``mpc_qp_vectors``
    (:mod:`~mpc_share.mpc._formulation`).
``daqp/`` (``qp.solver = "daqp"``, the default)
    DAQP's C sources, vendored in the package (:mod:`~mpc_share.codegen._daqp`), with
    ``mpc_share_daqp.h`` (the problem layout and options the Python controller uses) and
    ``mpc_share_daqp_arena.c`` (DAQP's workspace in one static array).
``osqp/`` (``qp.solver = "osqp"``)
    OSQP's embedded code generation (``codegen(parameters="matrices")``, no Python
    extension, printing/profiling/interrupts off): the QP solver with a static workspace
    set up exactly as the controller sets its solver up.
``mpc_share_step.c/.h``
    The glue: estimator, matrix update when the speed moved, vector update, warm start,
    solve, limits and the fallback of the Python controller. Static storage only: no
    heap, no printing. The header states the iteration cap and the measured bound on the
    step time.
``reference.bin``, ``mpc_share_check.c``, ``mpc_share_bench.c``, ``Makefile``, ``README.md``
    A recorded closed-loop run of the Python controller (speed sweeping 10–30 m/s on the
    reference track, with injected sensor dropouts, absurd samples and clock jumps so that
    the validation layer and the fallback are exercised) that
    ``make check`` replays through the C step, torque by torque, and that ``make bench``
    times with a monotonic clock.
``mpc_share_mcu.c``, ``mpc_share_mcu.ld``
    Bare-metal start-up, main loop and memory map of ``make mcu`` (a Cortex-M build whose
    flash and RAM the export records when ``arm-none-eabi-gcc`` is installed,
    :mod:`~mpc_share.codegen._mcu`) and ``make mcu-replay`` (the reference run on qemu).

Third-party sources that do not compile warning-free under ``-Wall -Wextra -Werror``
(OSQP's, CasADi's unused parameters) are compiled through wrapper translation units in
``wrap/`` that switch off only the named diagnostics, for those files only.
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import tempfile
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import casadi as ca
import numpy as np

from mpc_share._compiled import terminate_raises
from mpc_share._modes import MPC_MODES as MODES
from mpc_share._modes import PARTNER
from mpc_share._options import option
from mpc_share.codegen._daqp import (
    ARENA_SOURCE,
    DAQP_VERSION,
    arena_header,
    bound_text,
    copy_daqp,
    daqp_header,
    daqp_wrapper,
    iteration_cap,
)
from mpc_share.codegen._mcu import MCU_CROSS, MCU_HOWTO, mcu_readme, measure_mcu
from mpc_share.codegen._reference import (
    DROPOUT_STEPS,
    REFERENCE_CLOCK_JUMP,
    REFERENCE_FAULTS,
    ReferenceRun,
    read_reference,
    record_reference_run,
    run_description,
    write_reference,
)
from mpc_share.codegen._sources import (
    CASADI_DIAGNOSTICS,
    OSQP_DIAGNOSTICS,
    STEP_FUNCTIONS,
    CodegenError,
    c_number,
    check_no_error_directive,
    config_header,
    data_header,
    generate_casadi,
    generate_osqp,
    makefile,
    measurement_struct,
    readme,
    template,
    template_text,
    wrapper,
)
from mpc_share.mpc import HORIZON_RANGE, MEASUREMENTS, MPCSettings
from mpc_share.params import DriverParams, VehicleParams, load_driver, load_vehicle
from mpc_share.road import Track, load_track

if TYPE_CHECKING:
    from mpc_share.mpc import SharedControlMPC

__all__ = [
    "CodegenError",
    "ExportInfo",
    "ReferenceRun",
    "FLOAT_TOLERANCE",
    "DOUBLE_TOLERANCE",
    "HORIZON_RANGE",
    "export_solver",
    "export_controller",
    "check_no_error_directive",
    "read_reference",
    "record_reference_run",
    "write_reference",
]

# Torque agreement ``make check`` requires between the C step and the Python controller,
# N·m. Double: the C step repeats the controller's arithmetic (OSQP: measured difference
# 0; DAQP: the Python wheel is compiled with -O3 -fassociative-math by another gcc, so
# its sums round differently, measured differences up to 1e-15 N·m in the solutions and
# a few 1e-16 N·m in the torques).
# Single precision: the whole step runs in float and OSQP's stopping test is met at other
# iterations than in double; on the default reference run (partner, N = 50) the
# differences were at most 0.20 N·m with 50 free torques and 0.10 N·m with the default
# 10 torque moves, so the bound is 5 % of the default 5 N·m torque limit.
DOUBLE_TOLERANCE = 1e-6
FLOAT_TOLERANCE = 0.25

EXPORT_MARKER = "export.json"


@dataclass(frozen=True)
class ExportInfo:
    """What :func:`export_solver` wrote.

    Attributes
    ----------
    out_dir : Path
        The C project folder.
    mode : str
        ``partner`` or ``disturbance``.
    horizon : int
        Prediction steps N.
    use_float : bool
        Single precision.
    tolerance : float
        The ``make check`` bound on the torque difference, N·m.
    n_variables, n_constraints : int
        QP size.
    files : tuple of str
        Generated files (paths relative to ``out_dir``).
    reference : ReferenceRun
        The recorded run (with the Python step times).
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



@dataclass(frozen=True)
class StepSources:
    """What :func:`write_step_sources` wrote: the C files to compile besides
    ``mpc_share_step.c`` (paths relative to the folder) and the template substitutions."""

    casadi: tuple[str, ...]
    solver: tuple[str, ...]
    subst: dict[str, Any]


def write_step_sources(controller: SharedControlMPC, folder: Path, *, use_float: bool,
                       osqp_speed: float, lane_width: float) -> StepSources:
    """Write the sources of ``mpc_share_step()`` for ``controller`` into ``folder``.

    The generated CasADi code, the QP solver's sources, the wrapper translation units in
    ``wrap/``, the data and configuration headers and ``mpc_share_step.c/.h``: everything
    :func:`export_controller` ships except the reference run, its replay and bench
    programs, the Makefile and the README (what the ``backend="c"`` controller compiles).

    Parameters
    ----------
    controller : a ``partner`` or ``disturbance`` controller.
    folder : an existing, empty folder.
    use_float : single precision.
    osqp_speed : speed at which OSQP's embedded workspace is set up, m/s (OSQP only; the
        first step updates the matrices to the measured speed anyway).
    lane_width : the default lane width compiled into the step, m.

    Returns
    -------
    StepSources
    """
    f, st = controller.formulation, controller.settings
    functions = [controller.estimator.init_function, controller.estimator.function,
                 f.model, f.qp_matrices, f.qp_vectors]
    if [fn.name() for fn in functions] != list(STEP_FUNCTIONS):
        raise CodegenError(f"unexpected Function names {[fn.name() for fn in functions]}")
    daqp = st.qp.solver == "daqp"
    real = "float" if use_float else "double"
    casadi_files = generate_casadi(functions, folder / "casadi", real)
    if daqp:
        solver_sources = copy_daqp(folder)
        (folder / "mpc_share_daqp.h").write_text(daqp_header(f, st, use_float))
        (folder / "mpc_share_daqp_arena.h").write_text(arena_header(f, use_float))
        (folder / "mpc_share_daqp_arena.c").write_text(ARENA_SOURCE)
    else:
        generate_osqp(f, st, osqp_speed, folder / "osqp", use_float)
        solver_sources = sorted(str(p.relative_to(folder))
                                for p in (folder / "osqp").rglob("*.c"))
    check_no_error_directive(folder)

    wrap = folder / "wrap"
    wrap.mkdir()
    casadi_c = [f"casadi/{c}" for c in casadi_files if c.endswith(".c")]
    for src in casadi_c:
        (wrap / f"casadi_{Path(src).stem}.c").write_text(
            wrapper(src, CASADI_DIAGNOSTICS, "CasADi-generated"))
    for src in solver_sources:
        (wrap / f"{st.qp.solver}_{Path(src).stem}.c").write_text(
            daqp_wrapper(src) if daqp else wrapper(src, OSQP_DIAGNOSTICS, "OSQP's"))

    fields_, pack, unpack = measurement_struct()
    subst = {"fields": fields_, "pack": pack, "unpack": unpack, "horizon": st.horizon,
             "mode": f.mode, "precision": "single" if use_float else "double",
             "solver_name": "DAQP, dual active set" if daqp else "OSQP, ADMM",
             "cap_meaning": (f"DAQPOptions.iter_limit = {iteration_cap(st)}" if daqp
                             else f"OSQPOptions.max_iter = {iteration_cap(st)}"),
             "bound_text": bound_text(st)}
    (folder / "mpc_share_data.h").write_text(data_header(f))
    (folder / "mpc_share_config.h").write_text(
        config_header(f, st, f.vehicle, lane_width, functions, use_float))
    for name in ("mpc_share_step.h", "mpc_share_step.c"):
        (folder / name).write_text(template(name).substitute(subst))
    return StepSources(tuple(casadi_c), tuple(solver_sources), subst)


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
        raise ValueError(f"{option('out_dir')} {out} exists and is not a folder")
    if out.is_dir() and any(out.iterdir()) and not (out / EXPORT_MARKER).exists():
        raise ValueError(f"{option('out_dir')} {out} is a non-empty folder that is not an "
                         "earlier export; choose an empty or new folder")
    for parent in out.parents:
        if parent.exists():
            if not parent.is_dir():
                raise ValueError(f"{option('out_dir')} {out}: {parent} is not a folder")
            break


def _make_parents(out: Path) -> list[Path]:
    """Create the missing parent folders of ``out``; returns them, innermost first."""
    missing = [p for p in out.parents if not p.exists()]
    out.parent.mkdir(parents=True, exist_ok=True)
    return missing


@terminate_raises()
def export_solver(
    out_dir: str | Path,
    *,
    mode: str = PARTNER,
    driver: str | DriverParams = "paper:default",
    vehicle: str | VehicleParams = "default",
    settings: MPCSettings | None = None,
    track_for_reference: str | Track = "meander",
    **options: Any,
) -> ExportInfo:
    """Set up a :class:`~mpc_share.mpc.SharedControlMPC` and write its C export.

    A thin wrapper: ``SharedControlMPC(mode, track=track_for_reference, vehicle=vehicle,
    driver=driver, settings=settings).export_c(out_dir, **options)``. The settings
    (defaults if ``None``) are the only owner of the horizon and of every other setting.

    Parameters
    ----------
    out_dir : folder to create (see :func:`export_controller`).
    mode : ``partner`` or ``disturbance`` (docs/mpc.md).
    driver, vehicle : the controller's model (names, files or parameter objects); the
        reference run's simulated driver is the same driver.
    settings : MPC settings (defaults if ``None``), horizon included.
    track_for_reference : the controller's previewed track, on which the reference run is
        recorded; its lane width is the default lane width of the C step.
    **options : the keyword arguments of :func:`export_controller` (``use_float``, the
        reference run's ``reference_*``, ``progress``, ``cancelled``).

    Returns
    -------
    ExportInfo
        What was written (see :func:`export_controller`).
    """
    from mpc_share.mpc import SharedControlMPC

    if mode not in MODES:
        raise ValueError(f"mode must be one of {', '.join(MODES)}, got {mode!r}")
    controller = SharedControlMPC(mode, track=load_track(track_for_reference),
                                  vehicle=load_vehicle(vehicle),
                                  driver=load_driver(driver, controller=True),
                                  settings=settings)
    return controller.export_c(out_dir, **options)


def export_controller(
    controller: SharedControlMPC,
    out_dir: str | Path,
    *,
    use_float: bool = False,
    reference_driver: DriverParams | None = None,
    reference_duration: float | None = None,
    reference_speed: float | tuple | None = None,
    reference_dropouts: Sequence[int] = DROPOUT_STEPS,
    reference_faults: Mapping[int, Mapping[str, float]] | None = None,
    reference_clock_jump: tuple[int, float] | None = REFERENCE_CLOCK_JUMP,
    progress: Callable[[str], None] | None = None,
    cancelled: Callable[[], bool] | None = None,
) -> ExportInfo:
    """Write the embeddable C solver of ``controller`` into ``out_dir``
    (:meth:`SharedControlMPC.export_c <mpc_share.mpc.SharedControlMPC.export_c>`).

    Everything the C step computes comes from the controller as it was set up: its mode,
    its QP's CasADi Functions (built from its vehicle, driver model and settings), its
    estimator, its settings (horizon, limits, QP solver and options) and the lane width of
    its track. The controller itself is not stepped: the reference run is recorded by a
    fresh controller of the same set-up.

    Parameters
    ----------
    controller : a ``partner`` or ``disturbance`` controller (the C export does not cover
        the adaptive mode).
    out_dir : folder to create, with its missing parents (an earlier export in it is
        replaced; any other non-empty folder is refused). Written to a temporary sibling
        first and renamed, so a failed export leaves nothing behind.
    use_float : single precision (CasADi ``casadi_real=float``; OSQP ``use_float``).
    reference_driver : the simulated driver of the reference run (default: the
        controller's driver model).
    reference_duration : length of the reference run on the controller's track, s
        (default: the whole track).
    reference_speed : speed of the reference run (m/s or ``(t, v)``); default the 10–30 m/s
        sweep that exercises the matrix updates.
    reference_dropouts : controller steps at which the reference run's near angle is NaN.
    reference_faults : absurd samples of the reference run, step → replaced values
        (``t_offset`` shifts the time stamp); default
        :data:`~mpc_share.codegen._reference.REFERENCE_FAULTS`; ``{}`` for none.
    reference_clock_jump : ``(step, seconds)``: the reference run's clock jumps ahead for
        good at that step; ``None`` for none.
    progress : called with a short message before each phase.
    cancelled : asked before each phase and before the output is moved into place; when
        it returns true the export stops with ``KeyboardInterrupt`` and leaves nothing
        (the CLI passes "was Ctrl-C pressed", which native code may have swallowed).

    Returns
    -------
    ExportInfo
        What was written, with the recorded reference run (and the Python controller's
        step times). The project's layout and API: docs/c-export.md.

    Raises
    ------
    ValueError
        Bad arguments or output folder, or a controller of a mode the export does not
        cover.
    CodegenError
        Unusable generated code.
    """
    f = controller.formulation
    if f.mode not in MODES:
        raise ValueError(f"the C export covers the {' and '.join(MODES)} modes, not "
                         f"{f.mode!r}")
    out = Path(out_dir).resolve()
    _check_out_dir(out)

    def say(message: str) -> None:
        if cancelled is not None and cancelled():
            raise KeyboardInterrupt
        if progress is not None:
            progress(message)

    st, veh, trk = controller.settings, f.vehicle, controller.track
    drv = reference_driver if reference_driver is not None else f.driver
    faults = REFERENCE_FAULTS if reference_faults is None else reference_faults

    created = _make_parents(out)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.tmp.", dir=out.parent))
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(tmp, 0o777 & ~umask)  # mkdtemp's 0700 would survive the rename
    try:
        say("recording the reference closed-loop run of the Python controller")
        # The run starts from the state after construction, and leaves the controller there.
        controller.reset()
        try:
            with controller.python_step():
                run = record_reference_run(controller, trk, veh, drv,
                                           duration=reference_duration, speed=reference_speed,
                                           dropouts=reference_dropouts, faults=faults,
                                           clock_jump=reference_clock_jump)
        finally:
            controller.reset()
        speed = run.measurements[:, MEASUREMENTS.slot("v")]
        daqp = st.qp.solver == "daqp"
        say(f"generating C (CasADi, {'DAQP' if daqp else 'OSQP'})")
        sources = write_step_sources(controller, tmp, use_float=use_float,
                                     osqp_speed=float(np.nanmedian(speed)),
                                     lane_width=trk.lane_width)
        casadi_c, solver_sources, subst = sources.casadi, sources.solver, sources.subst
        tolerance = FLOAT_TOLERANCE if use_float else DOUBLE_TOLERANCE
        subst = {**subst, "tolerance": c_number(tolerance)}
        for name in ("mpc_share_check.c", "mpc_share_bench.c", "mpc_share_mcu.c"):
            (tmp / name).write_text(template(name).substitute(subst))
        (tmp / "mpc_share_mcu.ld").write_text(template_text("mpc_share_mcu.ld"))
        (tmp / "Makefile").write_text(makefile(casadi_c, solver_sources, st.qp.solver,
                                               use_float))
        write_reference(tmp / "reference.bin", run, st.horizon)

        say("cross-compiling for a Cortex-M4 (flash and RAM)" if shutil.which(
            MCU_CROSS + "gcc") else "no arm-none-eabi-gcc: flash and RAM not measured")
        mcu = measure_mcu(tmp)

        accepted_v = speed[run.qp_status != 0]  # what the controller used
        fallbacks = {k: int(np.sum(run.fallback == code))
                     for k, code in (("none", 0), ("plan", 1), ("zero", 2))}
        meta = {
            "mode": f.mode, "horizon": st.horizon, "precision": subst["precision"],
            "tolerance_Nm": tolerance, "driver": f.driver.name,
            "reference_driver": drv.name, "vehicle": veh.name,
            "track": trk.name, "lane_width_m": trk.lane_width, "settings": st.to_dict(),
            "qp": {"variables": f.n, "constraints": f.m, "nnz_P": int(f.P_pattern[0].size),
                   "nnz_A": int(f.A_pattern[0].size), "structure": f.structure,
                   "solver": st.qp.solver, "iteration_cap": iteration_cap(st)},
            "reference": {"steps": run.steps,
                          "run": run_description(reference_speed, reference_dropouts, faults,
                                                 reference_clock_jump),
                          "speed_range_mps": [float(np.min(accepted_v)),
                                              float(np.max(accepted_v))],
                          "dropout_steps": list(reference_dropouts),
                          "fault_steps": sorted(int(k) for k in faults),
                          "clock_jump": (list(reference_clock_jump)
                                         if reference_clock_jump is not None else None),
                          "rejected_samples": int(np.sum(run.qp_status == 0)),
                          "fallbacks": fallbacks,
                          "qp_not_solved": int(np.sum(run.qp_status != 1)),
                          "iteration_cap_hits": int(np.sum(run.qp_status == 7))},
            "mcu": mcu if mcu is not None else {"measured": False, "how": MCU_HOWTO},
            "versions": {"casadi": ca.__version__,
                         **({"daqp": DAQP_VERSION} if daqp else {"osqp": _osqp_version()})},
        }
        (tmp / EXPORT_MARKER).write_text(json.dumps(meta, indent=2) + "\n")
        readme_info = {
            "mode": f.mode, "horizon": st.horizon, "precision": subst["precision"],
            "tolerance": f"{tolerance:g}", "n": f.n, "m": f.m, "steps": run.steps,
            "track": trk.name, "fallback_plan": fallbacks["plan"],
            "fallback_zero": fallbacks["zero"], "dt_ms": f"{1e3 * st.dt:g}",
            "lane_width": f"{trk.lane_width:g}", "float_tolerance": f"{FLOAT_TOLERANCE:g}",
            "run_description": run_description(reference_speed, reference_dropouts, faults,
                                                 reference_clock_jump),
            "solver_text": _solver_text(st, f), "mcu_text": mcu_readme(mcu),
        }
        (tmp / "README.md").write_text(readme(readme_info))
        check_no_error_directive(tmp)
        files = tuple(sorted(str(p.relative_to(tmp)) for p in tmp.rglob("*") if p.is_file()))
        if cancelled is not None and cancelled():
            raise KeyboardInterrupt
        _replace_folder(tmp, out)
    except BaseException as exc:
        shutil.rmtree(tmp, ignore_errors=True)
        for folder in created:  # innermost first; only if still empty
            with contextlib.suppress(OSError):
                folder.rmdir()
        if isinstance(exc, OSError):
            _name_output_file(exc, tmp, out)
        raise
    return ExportInfo(out_dir=out, mode=f.mode, horizon=st.horizon, use_float=use_float,
                      tolerance=tolerance, n_variables=f.n, n_constraints=f.m, files=files,
                      reference=run)


def _name_output_file(exc: OSError, tmp: Path, out: Path) -> None:
    """Raise ``exc`` again naming the file as the user will see it (under ``out``, not the
    temporary folder), or the export's folder when the writer did not say which file."""
    name = str(exc.filename) if exc.filename is not None else None
    if name is not None and not name.startswith(str(tmp)):
        return
    where = out / Path(name).relative_to(tmp) if name is not None else out
    cause = exc.strerror or str(exc) or type(exc).__name__
    raise OSError(exc.errno, cause if name is not None else f"{cause} while writing the export",
                  str(where)) from exc


def _solver_text(st: MPCSettings, f) -> str:
    """The generated README's paragraph on the QP solver of this export."""
    cap = iteration_cap(st)
    if st.qp.solver == "daqp":
        from mpc_share.mpc import daqp_layout

        lay = daqp_layout(f)
        return (f"QP solver: DAQP {DAQP_VERSION} (dual active set), on the QP without its "
                f"lane slack variables: {lay.n} variables, {lay.m} rows ({lay.ms} simple "
                f"bounds, {int(lay.soft.sum())} soft lane rows), warm-started from the "
                f"previous working set; iteration cap {cap} (`MPC_SHARE_QP_ITER_CAP`), "
                "step-time bound `MPC_SHARE_STEP_BOUND_US` (see `mpc_share_step.h`).")
    return (f"QP solver: OSQP (ADMM), warm-started from its last iterate; iteration cap "
            f"{cap} (`MPC_SHARE_QP_ITER_CAP`), step-time bound `MPC_SHARE_STEP_BOUND_US` "
            "(see `mpc_share_step.h`).")


def _osqp_version() -> str:
    import osqp

    return str(getattr(osqp, "__version__", "unknown"))
