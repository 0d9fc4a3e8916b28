"""Driver identification from driving logs.

Grey-box estimation of the eight driver parameters ``(Kp, Kc, T_I, T_L, tau_p, Kr, Kt,
T_N)`` from logged ``v``, ``theta_near``, ``theta_far``, ``gamma_s`` (and ``gamma_a``):
the identification model is simulated from the logged inputs and its ``gamma_d`` and
``delta_sw`` are fitted to the log, each normalised by its spread (output error, by
multiple shooting: lifted Gauss–Newton, IPOPT where it does not converge). Around that
fit, what real logs need (docs/identification.md):

1. a *sensor check* of the torque channel against the column model (lag, offset,
   friction), compensated before the fit (the lag and the offset) or modelled in the
   column (the friction);
2. *nuisance terms* estimated with the driver: constant offsets of ``delta_sw``,
   ``theta_near`` and ``theta_far``, each kept only where the identifiability analysis
   finds the data determine it;
3. *segments*: a range is split at dropouts into separate shooting segments, and windows
   the model cannot explain (hands off, the assist holding the wheel) are found and left
   out, with a warning;
4. uncertainty (sandwich corrected for autocorrelated residuals), identifiability with
   the parameters at a bound released, and warnings as data.
"""

from __future__ import annotations

import math
import os
import pickle
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import replace
from functools import partial
from typing import Any

import numpy as np

from mpc_share._blas import single_blas_thread
from mpc_share._forked import start_forked
from mpc_share._options import option
from mpc_share.dynamics import TAU_P_FLOOR
from mpc_share.identification._adequacy import (
    adequacy_warnings,
    bound_checks,
    dynamics_check,
    dynamics_widened,
    input_correlation,
    nuisance_free,
    window_check,
)
from mpc_share.identification._camera import (
    CameraCheck,
    camera_warnings,
    check_camera_timing,
    compensate_camera,
)
from mpc_share.identification._column_check import column_check, column_widened
from mpc_share.identification._diagnostics import NOTE_CODES, result_warnings, slow_warnings
from mpc_share.identification._excitation import (
    FIXED_ENOUGH,
    excitation,
    excitation_problem,
)
from mpc_share.identification._fit import fit_metrics
from mpc_share.identification._input_noise import input_noise_check, input_noise_warning
from mpc_share.identification._intermittent import intermittent_check, intermittent_widened
from mpc_share.identification._model import (
    AUTO_OFFSETS,
    MODEL_PARAMS,
    NUISANCE,
    build_ident_model,
    solver_threads_set,
)
from mpc_share.identification._nm_order import nm_order_check, nm_order_widened
from mpc_share.identification._nonlinearity import (
    nonlinearity_check,
    nonlinearity_warning,
    output_nonlinearity_check,
    output_nonlinearity_warning,
)
from mpc_share.identification._offset_test import OFFSET_TEST_LEVEL
from mpc_share.identification._options import IdentifyOptions
from mpc_share.identification._pem import pem_refit
from mpc_share.identification._result import IdentResult, IdentWarning, ParamEstimate, SegmentFit
from mpc_share.identification._robust import Outliers, data_warnings, find_outliers
from mpc_share.identification._rounds import Fit, FitTimeout, fit_rounds, profiles
from mpc_share.identification._segments import prepare_logs, resolve_range
from mpc_share.identification._sensor import (
    MIN_CHECK_S,
    SensorCheck,
    check_torque_sensor,
    compensate_torque_sensor,
    friction_torque,
    sensor_rows,
)
from mpc_share.identification._shooting import (
    Progress,
    Segment,
    initial_states,
    solver_set,
    stall_rescue,
)
from mpc_share.identification._speed_unit import speed_unit_problem
from mpc_share.identification._visual_inputs import (
    far_timing_check,
    near_point_check,
    visual_input_warnings,
)
from mpc_share.logs import (
    EXCLUDED_PREFIX,
    DataFinding,
    LogError,
    check_data,
    data_problem,
    repair_data,
    still_channels,
)
from mpc_share.logs._data_checks import CHECKED_COLUMNS
from mpc_share.params import DRIVER_PARAMETERS, DriverParams, VehicleParams

__all__ = ["DEFAULT_BOUNDS", "NUISANCE_BOUNDS", "LogInput", "identify"]

DRIVER_NAMES = tuple(DriverParams.names())

DEFAULT_BOUNDS: dict[str, tuple[float, float]] = {
    name: spec.bounds for name, spec in DRIVER_PARAMETERS.items()}
"""Search bounds of each driver parameter (units of docs/model.md) unless ``bounds``
overrides them (from :data:`mpc_share.params.DRIVER_PARAMETERS`)."""

NUISANCE_BOUNDS: dict[str, tuple[float, float]] = {
    "gamma_d_offset": (-2.0, 2.0), "delta_sw_offset": (-0.1, 0.1),
    "theta_near_offset": (-0.05, 0.05), "theta_far_offset": (-0.05, 0.05),
    "friction": (0.0, 3.0), "friction_eps": (1e-4, 1.0),
}
"""Search bounds of the nuisance terms (N·m, rad, rad, rad, N·m, rad/s)."""

RESCUE_MAX_ITER = 60
"""Solver iterations of the refit without the outliers after a main fit that did not
converge (a converged one's refit gets ``max_iter``)."""

LogInput = Mapping[str, np.ndarray] | str | os.PathLike[str]
"""A log as columns (names to arrays) or a log file."""

# Below TAU_P_FLOOR every tau_p is the same model (the Padé block is evaluated at the
# floor); the search stops just above it so that the sensitivity to tau_p is one-sided.
_TAU_P_MIN = 1.001 * TAU_P_FLOOR
_NO_FRICTION_EPS = 0.01  # rad/s, used when the check finds no friction
# Standard errors of their difference beyond which the fit's column friction contradicts
# the one the column balance measured.
FRICTION_CONFLICT_Z = 4.0


def _fits(segments: list[Segment], simulated: list[np.ndarray], outputs: tuple[str, ...],
          kind: str) -> dict[str, dict[str, float]]:
    chosen = [(s, y) for s, y in zip(segments, simulated, strict=True) if s.kind == kind]
    if not chosen:
        return {}
    result = {}
    for o, name in enumerate(outputs):
        # Samples left out of the fit (clipped, outliers) are not scored either.
        kept = [s.output_weight()[o, s.scored_from:] > 0 for s, _ in chosen]
        y = np.concatenate([s.measured[o, s.scored_from:][k] for (s, _), k in
                            zip(chosen, kept, strict=True)])
        y_hat = np.concatenate([sim[o, s.scored_from:][k] for (s, sim), k in
                                zip(chosen, kept, strict=True)])
        result[name] = fit_metrics(y, y_hat)
    return result


def _bound_arrays(bounds: Mapping[str, tuple[float, float]]) -> tuple[np.ndarray, np.ndarray]:
    """Lower and upper search bounds in :data:`MODEL_PARAMS` order (bounds checked by
    :class:`IdentifyOptions`)."""
    merged = {**DEFAULT_BOUNDS, **NUISANCE_BOUNDS, **bounds}
    return (np.array([merged[n][0] for n in MODEL_PARAMS]),
            np.array([merged[n][1] for n in MODEL_PARAMS]))


def _resolved_ranges(spec: Any, logs: Sequence[Mapping[str, np.ndarray]], track: str | None,
                     key: str) -> Any:
    """An ``"A:B"`` spec as one (start, end) per log (s); other range forms unchanged."""
    if not isinstance(spec, str):
        return spec
    from mpc_share.road import load_track

    numeric = all(_is_number(part) for part in spec.split(":"))
    track_obj = load_track(track) if track is not None and not numeric else None
    return [resolve_range(spec, log, track_obj, option(key)) for log in logs]


def _is_number(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


def _excitation_ranges(spec: Any, count: int) -> list[tuple[float, float] | None] | None:
    """The identification range of each log (s) for the excitation check, ``None`` for
    the whole log."""
    if spec is None:
        return None
    items = list(spec)
    if len(items) == 2 and all(isinstance(v, int | float | np.number) for v in items):
        return [(float(items[0]), float(items[1]))] * count
    return [None if r is None else (float(r[0]), float(r[1])) for r in items]


def _checked_sensors(data: list[dict[str, np.ndarray]], vehicle: VehicleParams
                     ) -> tuple[list[dict[str, np.ndarray]], list[SensorCheck | None]]:
    checks: list[SensorCheck | None] = []
    compensated = []
    for log in data:
        # Samples the fit leaves out (clipped) are no evidence of the sensor either.
        rows = sensor_rows({**log, **{name: np.where(log[EXCLUDED_PREFIX + name], np.nan,
                                                     log[name])
                                      for name in ("gamma_d", "delta_sw")
                                      if EXCLUDED_PREFIX + name in log}})
        if rows.size * float(np.median(np.diff(log["t"]))) < MIN_CHECK_S:
            checks.append(None)  # too little data for a trustworthy check
            compensated.append(log)
            continue
        found = check_torque_sensor(log, vehicle, rows=rows)
        checks.append(found)
        compensated.append(compensate_torque_sensor(log, found))
    return compensated, checks


def _rechecked(log: Mapping[str, np.ndarray], vehicle: VehicleParams, rate: np.ndarray
               ) -> SensorCheck | None:
    """The sensor check on the longest stretch where ``rate`` (rad/s) is finite, with
    that rate in its friction law; ``None`` when the stretch is too short."""
    rows = sensor_rows({**log, "delta_sw": np.where(np.isfinite(rate), log["delta_sw"],
                                                    np.nan)})
    if rows.size * float(np.median(np.diff(log["t"]))) < MIN_CHECK_S:
        return None
    found = check_torque_sensor(log, vehicle, rows=rows, rate=rate)
    return found if found.significant("friction") and found.friction > 0 else None


def _frictional(checks: Sequence[SensorCheck | None]) -> list[SensorCheck]:
    """The checks that found a (positive) column friction."""
    return [c for c in checks if c is not None and c.significant("friction")
            and c.friction > 0]


def _measured_friction(checks: Sequence[SensorCheck | None]) -> tuple[float, float]:
    """The column friction the checks measured (N·m, sample-weighted) and its standard
    error; (0, inf) when none found one."""
    found = _frictional(checks)
    if not found:
        return 0.0, math.inf
    weights = np.array([c.samples for c in found], dtype=float)
    weights /= weights.sum()
    return (float(np.dot(weights, [c.friction for c in found])),
            float(np.sqrt(np.dot(weights ** 2, [c.friction_std ** 2 for c in found]))))


def _friction(checks: Sequence[SensorCheck | None]) -> tuple[float, float]:
    """Column friction (N·m) and its rate scale (rad/s) from the checks (sample-weighted;
    the scale of the longest)."""
    found = _frictional(checks)
    if not found:
        return 0.0, _NO_FRICTION_EPS
    return _measured_friction(found)[0], max(found, key=lambda c: c.samples).friction_eps


def _friction_conflict(level: ParamEstimate, measured: float, measured_std: float) -> bool:
    """Whether the fit's column friction and the one the column balance measured differ
    beyond :data:`FRICTION_CONFLICT_Z` standard errors of their difference."""
    if level.fixed or not math.isfinite(measured_std):
        return False
    spread = math.hypot(level.std or 0.0, measured_std)
    return abs(level.value - measured) > FRICTION_CONFLICT_Z * spread


def _friction_widened(held: tuple[float, float, np.ndarray],
                      estimates: dict[str, ParamEstimate],
                      bounds: tuple[np.ndarray, np.ndarray]
                      ) -> tuple[dict[str, ParamEstimate], list[IdentWarning]]:
    """Each driver interval extended to hold twice its move to the fit with the measured
    friction; a ``friction_conflict`` warning naming those moved beyond their standard
    error."""
    measured, fitted_level, values = held
    lower, upper = bounds
    out, moved = dict(estimates), []
    for name in DRIVER_NAMES:
        est, i = estimates[name], MODEL_PARAMS.index(name)
        shift = float(values[i]) - est.value
        out[name] = est.extended_to(est.value + 2.0 * shift, float(lower[i]), float(upper[i]))
        if est.std is not None and not est.fixed and abs(shift) > est.std:
            moved.append(name)
    if not moved:
        return out, []
    moves = ", ".join(f"{n} {float(values[MODEL_PARAMS.index(n)]) - estimates[n].value:+.3g}"
                      for n in moved)
    return out, [IdentWarning(
        "friction_conflict", f"the column balance measures {measured:.2f} N·m of steering "
        f"friction, the fit with the driver {fitted_level:.2f}: the driver's parameters "
        f"take the difference (with the measured friction: {moves}), so their intervals "
        "are extended to twice that move; check the column's friction and damping in the "
        "vehicle file", tuple(moved))]


def _nuisance_setup(mode: str, fix: Mapping[str, float], nuisance: str | Sequence[str],
                    sensor: bool, friction: float) -> list[str]:
    """Nuisance terms estimated from the start."""
    if nuisance == "auto":
        wanted = list(AUTO_OFFSETS)
        if not sensor:
            wanted.insert(0, "gamma_d_offset")
        if friction > 0:
            # Refined with the driver from the check's value: the check smooths the
            # steering rate, which blunts the friction law and biases its level low.
            wanted.append("friction")
    elif nuisance == "none":
        wanted = []
    else:
        wanted = list(nuisance)  # names checked by IdentifyOptions
    if mode == "torque" and "friction" in wanted:
        wanted.remove("friction")  # the column is not modelled: friction has no effect
    return [n for n in wanted if n not in fix and n != "friction_eps"]


def _children_cpu() -> float:
    """CPU s of the finished child processes of this process (user and system)."""
    times = os.times()
    return times.children_user + times.children_system


class _Budget:
    """The CPU budget of one identification past its main fit: which optional stages
    it left out."""

    def __init__(self, deadline: float) -> None:
        self.deadline = deadline  # a time.process_time() value, s
        self.skipped: list[str] = []
        self.unconverged = False  # the main fit found no optimum: nothing left to check
        self._children0 = _children_cpu()

    def spent(self) -> bool:
        """Whether the budget is spent, counting the CPU of the processes the run forked
        (and waited for) since it began: parallel refits spend the same budget. Spent
        at once after a main fit that did not converge (:meth:`halt`)."""
        return self.unconverged or (
            time.process_time() + _children_cpu() - self._children0) >= self.deadline

    def halt(self) -> None:
        """The main fit did not converge: the stages that check an optimum are not run
        (the command line refuses such a fit; they would only spend the budget)."""
        self.unconverged = True

    def checked(self, stage: str, check: Any, *args: Any) -> tuple[Any, Any]:
        """``check(*args)``, a ``(finding, estimates)`` pair, or ``(None, None)`` (the stage
        recorded as skipped) when the budget is spent before it or runs out during it:
        solves cut short say nothing."""
        if not self.spent():
            found = check(*args)
            if not self.spent():
                return found
        self.skipped.append(stage)
        return None, None

    def run(self, stage: str, fit: Any, *args: Any) -> Fit | None:
        """``fit(*args)``, or ``None`` (the stage recorded as skipped) when the budget is
        spent before it or runs out during it."""
        if not self.spent():
            try:
                return fit(*args)
            except FitTimeout:
                pass
        self.skipped.append(stage)
        return None

    def warning(self, limit: float, params: tuple[str, ...]) -> IdentWarning:
        if self.unconverged:
            return IdentWarning(
                "budget", f"the main fit did not converge: {', '.join(self.skipped)} not "
                "run (they check an optimum)", params)
        return IdentWarning(
            "budget", f"the main fit converged but the CPU budget of {limit:g} s ran out "
            f"before {', '.join(self.skipped)}: skipped, so the intervals are not "
            f"cross-checked; give it more time ({option('time_limit')}) for the full "
            "checks", params)


def _innovation(data: list[dict[str, np.ndarray]], driver: DriverParams
                ) -> dict[str, float] | None:
    """The engagement detector's innovation level with ``driver`` on the logs, at the
    controller's default period (the result's ``innovation`` block)."""
    from mpc_share.mpc import MPCSettings, innovation_calibration

    calibration = innovation_calibration(data, driver, period=MPCSettings().dt)
    return None if calibration is None else calibration.to_dict()


def identify(
    logs: LogInput | Sequence[LogInput],
    vehicle: VehicleParams | None = None,
    *,
    options: IdentifyOptions | None = None,
    files: Sequence[str] | None = None,
    progress: Progress | None = None,
    on_fit: Callable[[list[SegmentFit], Sequence[str], dict], None] | None = None,
    **changes: Any,
) -> IdentResult:
    """Identify the driver parameters from one or several logs of the same driver.

    Parameters
    ----------
    logs : log, path or sequence of them
        Logs in the documented format (docs/log-format.md: ``t`` s, ``v`` m/s,
        ``theta_near``, ``theta_far``, ``delta_sw`` rad, ``gamma_s``, ``gamma_d`` N·m,
        optional ``gamma_a`` N·m) as mappings of column names to arrays, uniformly
        sampled, or log files read with :meth:`IdentifyOptions.read_log`. Non-finite
        samples (dropouts) split a range into separate segments.
    vehicle : VehicleParams, optional
        Column parameters (``Is``, ``Bs``); default vehicle when omitted.
    options : IdentifyOptions, optional
        What to identify and how (default ``IdentifyOptions()``): outputs, fixed
        parameters, bounds, initial guess, ranges, sensor check, nuisance terms, excluded
        windows, profiles, method, iteration limit, reading options.
    files : sequence of str, optional
        Names of the logs for the report (``data.files``; default the file names of logs
        given as paths, else ``log1``, ``log2``, ...).
    progress : callable, optional
        ``progress(iteration, objective, infeasibility)`` at every solver iteration.
    on_fit : callable, optional
        ``on_fit(segments, outputs, fit)`` once the estimates are final, before the
        adequacy checks and profiles (which change only intervals and warnings): the
        result's ``segments``, ``outputs`` and ``fit`` as they will be. The command line
        starts drawing its figures there, while the checks run.
    **changes
        Fields of :class:`IdentifyOptions` replacing those of ``options``, e.g.
        ``identify(log, fix={"T_N": 0.12}, profile="auto")``; an unknown name is a
        ``TypeError``.

    Returns
    -------
    IdentResult
        Estimates with uncertainty, fits, identifiability, solver information, warnings.

    Raises
    ------
    LogError
        Missing columns, bad sampling, ranges outside a log or too short.
    ParameterError
        Unknown parameter names, invalid bounds or fixed values.
    ValueError
        Any other invalid option (the message names it).
    TypeError
        An unknown keyword.

    Examples
    --------
    >>> from mpc_share.identification import IdentifyOptions, identify
    >>> options = IdentifyOptions(fix={"T_N": 0.12}, profile="auto")
    >>> result = identify("drive.csv", options=options)  # doctest: +SKIP
    """
    if options is not None and not isinstance(options, IdentifyOptions):
        raise TypeError(f"identify: options must be an IdentifyOptions, "
                        f"got {type(options).__name__}")
    options = options if options is not None else IdentifyOptions()
    if changes:
        options = options.replace(**changes)
    with solver_set(options.solver):
        return _identified(logs, vehicle, options, files, progress, on_fit)


# Its linear algebra gains nothing from BLAS threads and loses much on a busy machine.
@single_blas_thread()
def _identified(logs: LogInput | Sequence[LogInput], vehicle: VehicleParams | None,
                options: IdentifyOptions, files: Sequence[str] | None,
                progress: Progress | None,
                on_fit: Callable[[list[SegmentFit], Sequence[str], dict], None] | None
                ) -> IdentResult:
    """:func:`identify` with its options resolved."""
    wall0 = time.perf_counter()
    cpu0 = time.process_time()
    if vehicle is not None and not isinstance(vehicle, VehicleParams):
        raise TypeError(f"identify: vehicle must be a VehicleParams "
                        f"(mpc_share.load_vehicle(...)), got {type(vehicle).__name__}")
    if isinstance(logs, Mapping | str | os.PathLike):
        logs = [logs]
    logs = list(logs)
    if not logs:
        raise LogError("no log given")
    vehicle = vehicle if vehicle is not None else VehicleParams()
    if files is None and all(isinstance(log, str | os.PathLike) for log in logs):
        files = [os.fspath(log) for log in logs]
    logs = [log if isinstance(log, Mapping) else options.read_log(log, vehicle) for log in logs]
    mode, fix, init = options.outputs, dict(options.fix), options.init
    nuisance, method, max_iter = options.nuisance, options.method, options.max_iter
    lower, upper = _bound_arrays(dict(options.bounds))
    exclude = [(None, *w) if len(w) == 2 else w for w in options.exclude]

    model = build_ident_model(mode)
    data, dt = prepare_logs(logs, options.rate)
    ident_range = _resolved_ranges(options.ident_range, data, options.track, "ident_range")
    valid_range = _resolved_ranges(options.valid_range, data, options.track, "valid_range")
    # One budget for the whole run: reading and checking the log count too.
    deadline = cpu0 + options.time_limit
    budget = _Budget(deadline)
    used = [c for c in CHECKED_COLUMNS if c in (*model.inputs, *model.outputs)]
    for index, log in enumerate(data):
        # A still channel first: the speed check would blame the speed's units for it.
        if options.data_checks and (problem := data_problem(still_channels(log, used))):
            raise LogError(f"log {index + 1}: {problem}")
        if all(name in log for name in ("v", "delta_sw", "gamma_s")):
            problem = speed_unit_problem(log, vehicle)
            if problem:
                raise LogError(f"log {index + 1}: {problem}")
    findings: list[list[DataFinding]] = [[] for _ in data]
    if options.data_checks:
        findings = [check_data(log, used) for log in data]
        for index, found in enumerate(findings):
            problem = data_problem(found)
            if problem:
                raise LogError(f"log {index + 1}: {problem}")
        data = [repair_data(log, found, model.outputs) for log, found in
                zip(data, findings, strict=True)]
    found_excitation = None
    if options.data_checks and sum(n in fix for n in DRIVER_NAMES) < FIXED_ENOUGH:
        # Before the fit: a log that cannot determine the driver would spend the whole
        # budget on a flat objective. With most of the driver fixed the few left may
        # still be determined: the fit and its identifiability analysis decide.
        found_excitation = excitation(data, dt, _excitation_ranges(ident_range, len(data)))
        problem_text = excitation_problem(found_excitation)
        if problem_text:
            raise LogError(problem_text)
    checks: list[SensorCheck | None] = [None] * len(data)
    cameras: list[CameraCheck | None] = [None] * len(data)
    if options.sensor_check:
        data, checks = _checked_sensors(data, vehicle)
        cameras = [check_camera_timing(log, vehicle) for log in data]
        data = [compensate_camera(log, found) for log, found in zip(data, cameras,
                                                                     strict=True)]
    friction, friction_eps = _friction(checks) if mode == "both" else (0.0, _NO_FRICTION_EPS)
    values = np.concatenate([init.to_vector(), np.zeros(len(NUISANCE))])
    values[MODEL_PARAMS.index("friction")] = friction
    values[MODEL_PARAMS.index("friction_eps")] = friction_eps
    for name, value in fix.items():
        values[MODEL_PARAMS.index(name)] = float(value)
    offsets = _nuisance_setup(mode, fix, nuisance, options.sensor_check, friction)
    # "auto": the sensor offsets are kept where their joint test calls for them (named
    # ones always).
    tested = [o for o in offsets if o != "friction"] if nuisance == "auto" else []
    search_lower = lower.copy()
    tau = MODEL_PARAMS.index("tau_p")
    search_lower[tau] = max(lower[tau], _TAU_P_MIN)
    vehicle_vec = vehicle.to_vector()

    def fitted_to(logs_: list[dict[str, np.ndarray]], values_: np.ndarray,
                  offsets_: list[str], model_=model, exclude_=exclude,
                  auto_exclude_: bool = options.auto_exclude, progress_=progress,
                  deadline_: float | None = deadline, nodes_: np.ndarray | None = None,
                  max_iter_: int = max_iter) -> Fit:
        """A fit of the rounds (of ``model_``, the identification model by default;
        ``nodes_`` its warm start); FitTimeout when the budget runs out."""
        return fit_rounds(
            logs_, values_, offsets_, model=model_, dt=dt, fix=fix,
            bounds=(lower, search_lower, upper), vehicle=vehicle_vec,
            ranges=(ident_range, valid_range), exclude=exclude_,
            auto_exclude=auto_exclude_, progress=progress_, max_iter=max_iter_,
            tested=[o for o in tested if o in offsets_], deadline=deadline_, nodes0=nodes_)

    try:
        with stall_rescue():
            fitted = fitted_to(data, values, offsets)
    except FitTimeout as exc:
        raise LogError(
            f"the fit did not converge within {options.time_limit:g} CPU s "
            f"({exc.iterations} solver iterations): the model cannot explain this log; "
            "check its signs, units and columns (mpc-share inspect)") from None
    # Past the main fit every stage is optional: when the budget runs out it is skipped
    # (or its cut-short result dropped) and the result says so, rather than no result.
    outliers = find_outliers(data, fitted.segments, fitted.analysis.residuals,
                             model.outputs) if options.robust else Outliers()
    if outliers.count:
        marked = outliers.marked(data)
        # A main fit that did not converge may have been kept from its optimum by the
        # outliers: the refit gets a short search for it, not a long one through a log
        # the model may not explain at all.
        refit_to = (fitted_to if fitted.solver["success"]
                    else partial(fitted_to, max_iter_=min(max_iter, RESCUE_MAX_ITER)))
        refit = budget.run("the refit without the outliers", refit_to, marked, values,
                           offsets)
        if refit is not None and not refit.solver["success"] and fitted.solver["success"]:
            # From the start it did not converge: again from the main fit's optimum, a
            # few samples away from this one's.
            refit = budget.run("the refit without the outliers",
                               partial(fitted_to, nodes_=fitted.nodes), marked,
                               fitted.estimate, offsets)
        if refit is not None and (refit.solver["success"] or not fitted.solver["success"]):
            data, fitted = marked, refit
        else:  # a converged fit is not replaced by one that is not
            outliers = Outliers()
    if not fitted.solver["success"]:
        budget.halt()
    friction_by = "column" if "friction" in offsets else None
    friction_held = None  # (measured, fitted friction, estimates with the measured one)
    if friction_by and budget.spent():
        budget.skipped.append("the driver-side friction fit")
    elif friction_by:
        # Friction the column has, or friction the driver overcomes on top of the model's
        # command (its torque logged with it)? The column's balance cannot tell them apart;
        # the driver's torque can: fit both, keep the one that explains the log better.
        # The driver's side: the check again, its friction law on the steering rate of
        # the column fit (smooth, where the differentiated angle is noisy), and that
        # friction taken out of the logged torque.
        spent, refined = [], []
        for index, (log, c) in enumerate(zip(data, checks, strict=True)):
            if c is None:
                spent.append(log)
                refined.append(None)
                continue
            rate = fitted.steering_rate(index, np.asarray(log["t"], dtype=float))
            again = _rechecked(log, vehicle, rate)
            # The lag and offset were compensated with the first check: only its friction
            # is replaced.
            refined.append(c if again is None else replace(
                c, friction=again.friction, friction_std=again.friction_std,
                friction_eps=again.friction_eps))
            spent.append({**log, "gamma_d": log["gamma_d"]
                          - friction_torque(log, refined[-1], rate)})
        no_friction = values.copy()
        no_friction[MODEL_PARAMS.index("friction")] = 0.0
        alternative = budget.run("the driver-side friction fit", fitted_to, spent,
                                 no_friction, [o for o in offsets if o != "friction"])
        weight = fitted.problem.output_weight
        if alternative is not None and (alternative.mean_square(weight)
                                        < fitted.mean_square(weight)):
            fitted, data, friction_by, checks = alternative, spent, "driver", refined
        else:
            level = fitted.analysis.estimates["friction"]
            measured, measured_std = _measured_friction(checks)
            if _friction_conflict(level, measured, measured_std):
                # The column balance measured one friction, the fit with the driver found
                # another: the driver's parameters took the difference. The fit with the
                # measured friction says how far that moves them.
                held_values = fitted.estimate.copy()
                held_values[MODEL_PARAMS.index("friction")] = measured
                pinned = budget.run(
                    "the fit with the measured column friction", fitted_to, data,
                    held_values, [o for o in offsets if o != "friction"])
                if pinned is not None:
                    friction_held = (measured, level.value, pinned.estimate)
            # The column's friction as the fit estimated it (with the driver, on the
            # model's steering rate) replaces the check's.
            checks = [c if c is None or not c.significant("friction") else replace(
                c, friction=level.value, friction_std=level.std if level.std is not None
                else c.friction_std) for c in checks]
    noise = None
    if method == "pem" and budget.spent():
        budget.skipped.append("the prediction-error refit")
    elif method == "pem":
        fitted, noise = pem_refit(fitted, model=model, vehicle=vehicle_vec, dt=dt,
                                  bounds=(lower, search_lower, upper), progress=progress,
                                  max_iter=max_iter)
    analysis, problem, estimate = fitted.analysis, fitted.problem, fitted.estimate
    segments, validation, ranges = fitted.segments, fitted.validation, fitted.ranges
    held, found_windows, dropped = fitted.held, fitted.windows, fitted.dropped
    solver_info = {**fitted.solver, "method": method}
    if noise is not None:
        solver_info["noise"] = noise.to_dict(model.outputs)
    warnings = data_warnings(findings, outliers, sum(s.t.size for s in segments),
                             len(data)) + result_warnings(
        analysis, segments, model, checks, held, found_windows, dropped, problem, solver_info,
        friction_by) + camera_warnings(cameras) + slow_warnings(data, ranges)
    out_idx = list(model.output_states)
    validation_sims = [
        model.simulate(initial_states(model, s, estimate, vehicle_vec, dt)[:, 0], s.inputs,
                       estimate, vehicle_vec, dt)[out_idx]
        for s in validation]
    sims = analysis.simulated
    fit = {"identification": _fits(segments, sims, model.outputs, "identification"),
           "validation": _fits(validation, validation_sims, model.outputs, "validation")}
    traces = [SegmentFit(s.kind, s.log_index, s.t[s.scored_from:],
                         {o: s.measured[i, s.scored_from:] for i, o in enumerate(model.outputs)},
                         {o: y[i, s.scored_from:] for i, o in enumerate(model.outputs)},
                         {c: s.inputs[j, s.scored_from:] for j, c in enumerate(model.inputs)})
              for s, y in zip(segments + validation, sims + validation_sims, strict=True)]
    if on_fit is not None:
        on_fit(traces, model.outputs, fit)
    names = list(files) if files is not None else [f"log{i + 1}" for i in range(len(data))]
    data_info: dict[str, Any] = {
        "files": names, "rate_hz": float(f"{1.0 / dt:.9g}"),
        "identification_range": ranges[0][0], "validation_range": ranges[0][1],
    }
    data_info["data_checks"] = [dict(f.to_dict(log["t"]), file=names[index])
                                for index, (log, found) in enumerate(zip(data, findings,
                                                                         strict=True))
                                for f in found]
    data_info["outliers"] = outliers.to_dict(names)
    data_info["camera_check"] = [None if c is None else c.to_dict() for c in cameras]
    data_info["excitation"] = (None if found_excitation is None
                               else found_excitation.to_dict())
    # Offsets the data cannot tell apart from one another (their split set by the prior).
    data_info["offsets_alike"] = [list(group) for group in fitted.alike]
    if fitted.offset_test is not None:
        test = fitted.offset_test
        data_info["offset_test"] = {
            "offsets": list(test.names), "statistic": round(test.statistic, 4),
            "dof": test.dof, "p_value": float(f"{test.p_value:.4g}"),
            "level": OFFSET_TEST_LEVEL, "kept": not fitted.dropped_offsets}
    if len(data) > 1:
        data_info["ranges_per_file"] = [{"identification_range": r[0],
                                         "validation_range": r[1]} for r in ranges]
    estimates = dict(analysis.estimates)
    if friction_held is not None:
        estimates, friction_warning = _friction_widened(friction_held, estimates,
                                                        (lower, upper))
        warnings += friction_warning
    # The user's bounds of each driver parameter: where a check may extend an interval to.
    driver_bounds = {n: (float(lower[MODEL_PARAMS.index(n)]), float(upper[MODEL_PARAMS.index(n)]))
                     for n in DRIVER_NAMES}
    column_fit = intermittent = None
    if options.adequacy and mode == "both" and method == "oe" and budget.spent():
        budget.skipped.append("the torque-only cross-fit")
    elif options.adequacy and mode == "both" and method == "oe":
        # The same driver without the column's model (the logged angle as an input), in a
        # child process while the window refits run here.
        remaining = None if deadline is None else deadline - time.process_time()
        torque_offsets = [MODEL_PARAMS[i] for i in fitted.free if MODEL_PARAMS[i] in NUISANCE
                          and MODEL_PARAMS[i] not in ("friction", *fitted.dropped_offsets)]

        def torque_only() -> bytes:
            """(torque-only estimates, second-lag profile), pickled; None for either
            that did not converge in time."""
            local = None if remaining is None else time.process_time() + remaining
            torque_model = build_ident_model("torque")

            def fit(logs: list[dict[str, np.ndarray]], start: np.ndarray,
                    nodes: np.ndarray | None) -> Fit:
                return fitted_to(logs, start, torque_offsets, torque_model,
                                 [*exclude, *found_windows], False, None, local, nodes)

            # The default fit's node states of the torque model's states: its warm start.
            shared = (None if fitted.nodes is None else fitted.nodes[
                [model.states.index(n) for n in torque_model.states]])
            try:
                # One model thread: the window refits share the cores meanwhile.
                with solver_threads_set(1):
                    found = fit(data, estimate.copy(), shared)
                    if not found.solver["success"]:
                        return pickle.dumps((None, None))
                    order = nm_order_check(found, data, fit)
            except FitTimeout:
                return pickle.dumps((None, None))
            return pickle.dumps((found.analysis.estimates, order))

        column_fit = start_forked(torque_only)
    try:
        if options.adequacy:
            xcorr = input_correlation(segments, analysis.residuals, model.outputs, model.inputs,
                                      dt)
            dynamics = dynamics_check(analysis, problem, estimates)
            intermittent = intermittent_check(
                segments, analysis.simulated, model.outputs, dt,
                driver={n: estimates[n].value for n in DRIVER_NAMES}, inputs=model.inputs)
            nonlinear = nonlinearity_check(analysis, problem, fitted.nodes, estimate)
            nonlinear_out = output_nonlinearity_check(analysis, problem)
            near = near_point_check(analysis, problem, fitted.nodes, estimate, data,
                                    vehicle.l_s)
            far_timing = far_timing_check(analysis, problem, fitted.nodes, estimate)
            pulled = bound_checks(analysis, estimate, (search_lower, upper), estimates)
            all_bounds = (lower, search_lower, upper)
            windows, checked = budget.checked(
                "the window refits", window_check, problem, estimate, fitted.free, estimates,
                all_bounds, deadline, fitted.nodes, validation)
            estimates = checked if windows is not None else estimates
            noisy, checked = budget.checked(
                "the input-noise refit", input_noise_check, problem, estimate, fitted.free,
                estimates, all_bounds, deadline, fitted.nodes)
            estimates = checked if noisy is not None else estimates
            estimates, _ = dynamics_widened(dynamics, estimates, (lower, upper))
            column = order = None
            if column_fit is not None:
                torque_estimates, order = pickle.loads(column_fit.result())
                if budget.spent():
                    budget.skipped.append("the torque-only cross-fit")
                    order = None
                elif torque_estimates is not None:
                    # Each fit's own standard errors (before any interval was extended).
                    column = column_check(analysis.estimates, torque_estimates)
                    estimates, column_warning = column_widened(column, estimates,
                                                               driver_bounds)
                    warnings += column_warning
                    estimates, order_note = nm_order_widened(order, estimates, driver_bounds)
                    warnings += order_note
            warnings += adequacy_warnings(xcorr, windows, fit, nuisance_free(fitted.free),
                                          dynamics, pulled) + input_noise_warning(noisy) \
                + nonlinearity_warning(nonlinear, nuisance_free(fitted.free)) \
                + output_nonlinearity_warning(nonlinear_out, nuisance_free(fitted.free)) \
                + visual_input_warnings((near, far_timing), nuisance_free(fitted.free))
            data_info["adequacy"] = {
                "input_correlation": [{"output": c.output, "input": c.input,
                                       "statistic": round(c.statistic, 3), "dof": c.dof,
                                       "p_value": float(f"{c.p_value:.4g}")} for c in xcorr],
                "windows": None if windows is None else windows.to_dict(),
                "input_noise": None if noisy is None else noisy.to_dict(),
                "column": None if column is None else column.to_dict(),
                "nm_order": None if order is None else order.to_dict(),
                "intermittent": None if intermittent is None else intermittent.to_dict(),
                "nonlinearity": None if nonlinear is None else nonlinear.to_dict(),
                "output_nonlinearity": (None if nonlinear_out is None
                                        else nonlinear_out.to_dict()),
                "near_point": None if near is None else near.to_dict(),
                "far_timing": None if far_timing is None else far_timing.to_dict(),
                "dynamics": None if dynamics is None else dynamics.to_dict(),
                "bounds": [c.to_dict() for c in pulled]}
    finally:
        if column_fit is not None:
            column_fit.cancel()  # an error above: leave no child behind
    found_profiles, unprofiled = profiles(options.profile, fitted, estimates, fix,
                                          (search_lower, upper), max_iter, deadline)
    if unprofiled:
        budget.skipped.append(f"the profiles of {', '.join(unprofiled)}")
    for name, prof in found_profiles.items():
        est = estimates[name]
        wald = est.ci95
        width = (wald[1] - wald[0]) if wald is not None else 0.0
        if wald is None or max(abs(prof.interval[0] - wald[0]),
                               abs(prof.interval[1] - wald[1])) > 0.25 * max(width, 1e-12):
            estimates[name] = replace(est, ci95=prof.interval)
            flat = " and ".join(side for side, is_flat in (("below", prof.flat_low),
                                                             ("above", prof.flat_high))
                                if is_flat)
            warnings.append(IdentWarning(
                "profile_ci", f"{name}: the profile likelihood gives the 95 % interval "
                f"[{prof.interval[0]:.4g}, {prof.interval[1]:.4g}]"
                + (f" (flat {flat}, up to the search bound)" if flat else "")
                + (f", unlike the Wald interval [{wald[0]:.4g}, {wald[1]:.4g}]"
                   if wald is not None else "") + "; the report uses the profile",
                (name,)))
    if options.adequacy:
        # After the profiles, which replace an interval rather than extend it.
        estimates, held = intermittent_widened(intermittent, estimates, driver_bounds)
        warnings += held
    if budget.skipped:
        free_driver = tuple(n for n in DRIVER_NAMES if MODEL_PARAMS.index(n) in fitted.free)
        warnings.append(budget.warning(options.time_limit, free_driver))
    data_info["budget"] = {"time_limit_cpu_s": options.time_limit,
                           "cpu_s": round(time.process_time() - cpu0, 2),
                           "skipped": list(budget.skipped),
                           "cross_checked": not budget.skipped}
    data_info["notes"] = [w.to_dict() for w in warnings if w.code in NOTE_CODES]
    warnings = [w for w in warnings if w.code not in NOTE_CODES]
    params = {n: estimates[n] for n in DRIVER_NAMES}
    driver = DriverParams.from_vector([e.value for e in params.values()], name="identified")
    return IdentResult(
        innovation=_innovation(data, driver),
        driver=driver, params=params, fit=fit, identifiability=analysis.identifiability,
        solver={**solver_info, "wall_s": time.perf_counter() - wall0}, data=data_info,
        vehicle=vehicle.name, outputs=model.outputs, segments=traces, warnings=warnings,
        nuisance={n: estimates[n] for n in NUISANCE if n != "friction_eps"},
        profiles=found_profiles,
        sensor_check=next((c for c in checks if c is not None), None),
        excluded=[(i, a, b) for i, a, b in found_windows],
    )


