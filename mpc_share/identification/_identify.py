"""Driver identification from driving logs.

Grey-box estimation of the eight driver parameters ``(Kp, Kc, T_I, T_L, tau_p, Kr, Kt,
T_N)`` from logged ``v``, ``theta_near``, ``theta_far``, ``gamma_s`` (and ``gamma_a``):
the identification model is simulated from the logged inputs and its ``gamma_d`` and
``delta_sw`` are fitted to the log, each normalised by its spread (output error, by
multiple shooting with IPOPT). Around that fit, what real logs need
(docs/identification.md):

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
import time
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from mpc_share.dynamics._driver import TAU_P_FLOOR
from mpc_share.identification._analysis import Z95, Analysis, analyse
from mpc_share.identification._diagnostics import (
    identification_warnings,
    residual_bias,
    unexplained_windows,
)
from mpc_share.identification._fit import fit_metrics
from mpc_share.identification._model import MODEL_PARAMS, NUISANCE, build_ident_model
from mpc_share.identification._result import IdentResult, IdentWarning, SegmentFit
from mpc_share.identification._segments import prepare_logs, split_segments
from mpc_share.identification._sensor import (
    MIN_CHECK_S,
    SensorCheck,
    check_torque_sensor,
    compensate_torque_sensor,
    sensor_rows,
)
from mpc_share.identification._shooting import (
    MultipleShooting,
    Progress,
    Segment,
    initial_states,
)
from mpc_share.logs._io import LogError
from mpc_share.params import DRIVER_PARAMETERS, DriverParams, ParameterError, VehicleParams

__all__ = ["DEFAULT_BOUNDS", "OUTPUT_MODES", "NUISANCE_BOUNDS", "identify"]

DRIVER_NAMES = tuple(DriverParams.names())

DEFAULT_BOUNDS: dict[str, tuple[float, float]] = {
    name: spec.bounds for name, spec in DRIVER_PARAMETERS.items()}
"""Search bounds of each driver parameter (units of docs/model.md) unless ``bounds``
overrides them (from :data:`mpc_share.params.DRIVER_PARAMETERS`)."""

NUISANCE_BOUNDS: dict[str, tuple[float, float]] = {
    "gamma_d_offset": (-3.0, 3.0), "delta_sw_offset": (-0.3, 0.3),
    "theta_near_offset": (-0.2, 0.2), "theta_far_offset": (-0.2, 0.2),
    "friction": (0.0, 3.0), "friction_eps": (1e-4, 1.0),
}
"""Search bounds of the nuisance terms (N·m, rad, rad, rad, N·m, rad/s)."""

OUTPUT_MODES = {"both": ("gamma_d", "delta_sw"), "torque": ("gamma_d",)}
"""``outputs`` choices and the log columns each fits."""

# Offsets estimated by default, in the order they are kept when the data cannot tell
# them apart (the first of a confounded set absorbs their common effect).
AUTO_OFFSETS = ("theta_far_offset", "delta_sw_offset", "theta_near_offset")
# Below TAU_P_FLOOR every tau_p is the same model (the Padé block is evaluated at the
# floor); the search stops just above it so that the sensitivity to tau_p is one-sided.
_TAU_P_MIN = 1.001 * TAU_P_FLOOR
_ROUNDS = 4  # solves at most: first fit, confounded offsets held, windows excluded, …
_NO_FRICTION_EPS = 0.01  # rad/s, used when the check finds no friction


def _fits(segments: list[Segment], simulated: list[np.ndarray], outputs: tuple[str, ...],
          kind: str) -> dict[str, dict[str, float]]:
    chosen = [(s, y) for s, y in zip(segments, simulated, strict=True) if s.kind == kind]
    if not chosen:
        return {}
    result = {}
    for o, name in enumerate(outputs):
        y = np.concatenate([s.measured[o, s.scored_from:] for s, _ in chosen])
        y_hat = np.concatenate([sim[o, s.scored_from:] for s, sim in chosen])
        result[name] = fit_metrics(y, y_hat)
    return result


def _normalise_outputs(outputs: str | Sequence[str]) -> str:
    if isinstance(outputs, str):
        if outputs in OUTPUT_MODES:
            return outputs
        raise ValueError(f"outputs must be one of {', '.join(OUTPUT_MODES)}, got {outputs!r}")
    for mode, columns in OUTPUT_MODES.items():
        if tuple(outputs) == columns:
            return mode
    raise ValueError(f"outputs must be {OUTPUT_MODES['both']} or {OUTPUT_MODES['torque']}, "
                     f"got {tuple(outputs)}")


def _checked_bounds(bounds: Mapping[str, tuple[float, float]] | None
                    ) -> tuple[np.ndarray, np.ndarray]:
    merged = {**DEFAULT_BOUNDS, **NUISANCE_BOUNDS}
    for name, pair in (bounds or {}).items():
        if name not in merged:
            raise ParameterError(f"unknown driver parameter in bounds: {name} "
                                 f"(expected {', '.join(DRIVER_NAMES)} or a nuisance term: "
                                 f"{', '.join(NUISANCE_BOUNDS)})")
        lo, hi = (float(v) for v in pair)
        if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi):
            raise ParameterError(f"bounds of {name} must be finite with LO < HI, got {pair}")
        merged[name] = (lo, hi)
    lower = np.array([merged[n][0] for n in MODEL_PARAMS])
    upper = np.array([merged[n][1] for n in MODEL_PARAMS])
    positive = ("T_I", "T_N")
    for i, name in enumerate(DRIVER_NAMES):
        floor = 1e-3 if name in positive else 0.0
        if lower[i] < floor:
            raise ParameterError(f"lower bound of {name} must be >= {floor:g}, got {lower[i]:g}")
    return lower, upper


def _checked_sensors(data: list[dict[str, np.ndarray]], vehicle: VehicleParams
                     ) -> tuple[list[dict[str, np.ndarray]], list[SensorCheck | None]]:
    checks: list[SensorCheck | None] = []
    compensated = []
    for log in data:
        rows = sensor_rows(log)
        if rows.size * float(np.median(np.diff(log["t"]))) < MIN_CHECK_S:
            checks.append(None)  # too little data for a trustworthy check
            compensated.append(log)
            continue
        found = check_torque_sensor(log, vehicle, rows=rows)
        checks.append(found)
        compensated.append(compensate_torque_sensor(log, found))
    return compensated, checks


def _friction(checks: Sequence[SensorCheck | None]) -> tuple[float, float]:
    """Column friction (N·m) and its rate scale (rad/s) from the checks (sample-weighted)."""
    found = [c for c in checks if c is not None and c.significant("friction")
             and c.friction > 0]
    if not found:
        return 0.0, _NO_FRICTION_EPS
    weights = np.array([c.samples for c in found], dtype=float)
    friction = float(np.average([c.friction for c in found], weights=weights))
    return friction, found[int(np.argmax(weights))].friction_eps


def _sensor_warnings(checks: Sequence[SensorCheck | None]) -> list[IdentWarning]:
    found = []
    for index, check in enumerate(checks):
        if check is None:
            continue
        where = f"log {index + 1}: " if len(checks) > 1 else ""
        if check.significant("lag"):
            found.append(IdentWarning(
                "torque_lag", f"{where}the driver torque is logged {1e3 * check.lag:.0f} ms "
                f"late (sensor check, 95 % CI ±{1e3 * Z95 * check.lag_std:.1f} ms); shifted "
                "back before the fit (a lag left in would be taken for the driver's delay "
                "tau_p)", ("tau_p",)))
        if check.significant("offset"):
            found.append(IdentWarning(
                "torque_offset", f"{where}the driver torque has an offset of "
                f"{check.offset:+.3g} N·m (sensor check, ±{Z95 * check.offset_std:.2g}); "
                "removed before the fit", ("gamma_d_offset",)))
        if check.significant("friction") and check.friction > 0:
            found.append(IdentWarning(
                "column_friction", f"{where}the steering column has about "
                f"{check.friction:.2g} N·m of friction (sensor check, "
                f"±{Z95 * check.friction_std:.2g}); modelled in the column during the fit "
                "(left out, it would bias tau_p, T_N and Kt)", ("friction", "tau_p", "T_N")))
        if check.explained < 0.9:
            found.append(IdentWarning(
                "column_model", f"{where}the column model explains only "
                f"{100 * check.explained:.0f} % of the logged driver torque: check the "
                "vehicle's Is and Bs, and the torque and angle channels", ()))
    return found


def _held_offsets(analysis: Analysis, free_offsets: list[str]) -> list[str]:
    """Offsets to hold at 0: those in a group the data cannot separate from driver
    parameters. Offsets confounded only among themselves stay free: whichever of them
    takes the common effect, the driver parameters are the same."""
    held = []
    for group in analysis.full.groups:
        offsets = [n for n in group if n in free_offsets]
        if offsets and len(offsets) < len(group):
            held += offsets
    return sorted(set(held), key=AUTO_OFFSETS.index)


def _nuisance_setup(mode: str, fix: Mapping[str, float], nuisance: str | Sequence[str],
                    sensor: bool) -> list[str]:
    """Nuisance terms estimated from the start."""
    if nuisance == "auto":
        wanted = list(AUTO_OFFSETS)
        if not sensor:
            wanted.insert(0, "gamma_d_offset")
    elif nuisance == "none":
        wanted = []
    else:
        wanted = list(nuisance)
        unknown = sorted(set(wanted) - set(NUISANCE))
        if unknown:
            raise ParameterError(f"unknown nuisance term(s): {', '.join(unknown)} "
                                 f"(expected {', '.join(NUISANCE)})")
    if mode == "torque" and "friction" in wanted:
        wanted.remove("friction")  # the column is not modelled: friction has no effect
    return [n for n in wanted if n not in fix and n != "friction_eps"]


def _normalised_exclude(exclude: Sequence[Any]) -> list[tuple[int | None, float, float]]:
    windows = []
    for item in exclude:
        if len(item) == 2:
            log_index, start, end = None, float(item[0]), float(item[1])
        else:
            log_index, start, end = int(item[0]), float(item[1]), float(item[2])
        if not (math.isfinite(start) and math.isfinite(end) and end > start):
            raise LogError(f"excluded window {start:g}:{end:g} must have END > START")
        windows.append((log_index, start, end))
    return windows


def identify(
    logs: Mapping[str, np.ndarray] | Sequence[Mapping[str, np.ndarray]],
    vehicle: VehicleParams | None = None,
    *,
    outputs: str | Sequence[str] = "both",
    fix: Mapping[str, float] | None = None,
    bounds: Mapping[str, tuple[float, float]] | None = None,
    init: DriverParams | None = None,
    ident_range: Any = None,
    valid_range: Any = None,
    rate: float | None = None,
    files: Sequence[str] | None = None,
    progress: Progress | None = None,
    max_iter: int = 200,
    sensor_check: bool = True,
    nuisance: str | Sequence[str] = "auto",
    exclude: Sequence[Any] = (),
    auto_exclude: bool = True,
) -> IdentResult:
    """Identify the driver parameters from one or several logs of the same driver.

    Parameters
    ----------
    logs : mapping or sequence of mappings of str to numpy.ndarray
        Logs in the documented format (docs/log-format.md: ``t`` s, ``v`` m/s,
        ``theta_near``, ``theta_far``, ``delta_sw`` rad, ``gamma_s``, ``gamma_d`` N·m,
        optional ``gamma_a`` N·m), uniformly sampled. Non-finite samples (dropouts) split
        a range into separate segments.
    vehicle : VehicleParams, optional
        Column parameters (``Is``, ``Bs``); default vehicle when omitted.
    outputs : {"both", "torque"} or tuple of column names
        Fit ``gamma_d`` and ``delta_sw`` (default) or ``gamma_d`` alone with ``delta_sw``
        as an input.
    fix : mapping of str to float, optional
        Parameters held at a value (units of docs/model.md), e.g. ``{"T_N": 0.12}``;
        nuisance terms too (e.g. ``{"theta_far_offset": 0.0}``).
    bounds : mapping of str to (float, float), optional
        Search bounds overriding :data:`DEFAULT_BOUNDS` (and :data:`NUISANCE_BOUNDS`).
    init : DriverParams, optional
        Initial guess (default ``paper:default``); clipped into the bounds.
    ident_range, valid_range : (float, float) or sequence of them, optional
        Time ranges, s of log time: one for all logs or one per log. Default: the first
        half of each log for identification and the second half for validation; with only
        ``ident_range`` given, validation uses what follows it (if at least 2 s).
    rate : float, optional
        Resample the logs to this rate, Hz.
    files : sequence of str, optional
        Names of the logs for the report (``data.files``).
    progress : callable, optional
        ``progress(iteration, objective, infeasibility)`` at every solver iteration.
    max_iter : int
        Solver iteration limit (per solve).
    sensor_check : bool
        Check the torque channel first and compensate its lag and offset (default).
    nuisance : "auto", "none" or sequence of str
        Nuisance terms estimated with the driver (names of
        :data:`~mpc_share.identification.NUISANCE`): ``"auto"`` estimates the offsets of
        ``delta_sw``, ``theta_near`` and ``theta_far`` and keeps those the data determine.
    exclude : sequence of (start, end) or (log index, start, end)
        Windows (s) left out of the fit.
    auto_exclude : bool
        Find and leave out windows the model cannot explain (default), with a warning.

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
        Unknown ``outputs``.
    """
    wall0 = time.perf_counter()
    mode = _normalise_outputs(outputs)
    logs = [logs] if isinstance(logs, Mapping) else list(logs)
    if not logs:
        raise LogError("no log given")
    vehicle = vehicle if vehicle is not None else VehicleParams()
    init = init if init is not None else DriverParams()
    lower, upper = _checked_bounds(bounds)
    fix = dict(fix or {})
    unknown = sorted(set(fix) - set(MODEL_PARAMS))
    if unknown:
        raise ParameterError(f"unknown driver parameter(s) to fix: {', '.join(unknown)} "
                             f"(expected {', '.join(DRIVER_NAMES)})")
    DriverParams().replace(**{k: v for k, v in fix.items() if k in DRIVER_NAMES})
    if not [n for n in DRIVER_NAMES if n not in fix]:
        raise ParameterError("every parameter is fixed: nothing to identify")

    model = build_ident_model(mode)
    data, dt = prepare_logs(logs, rate)
    checks: list[SensorCheck | None] = [None] * len(data)
    if sensor_check:
        data, checks = _checked_sensors(data, vehicle)
    friction, friction_eps = _friction(checks) if mode == "both" else (0.0, _NO_FRICTION_EPS)
    values = np.concatenate([init.to_vector(), np.zeros(len(NUISANCE))])
    values[MODEL_PARAMS.index("friction")] = friction
    values[MODEL_PARAMS.index("friction_eps")] = friction_eps
    for name, value in fix.items():
        values[MODEL_PARAMS.index(name)] = float(value)
    offsets = _nuisance_setup(mode, fix, nuisance, sensor_check)
    held: list[str] = []
    search_lower = lower.copy()
    tau = MODEL_PARAMS.index("tau_p")
    search_lower[tau] = max(lower[tau], _TAU_P_MIN)
    start = values.copy()
    excluded = _normalised_exclude(exclude)
    found_windows: list[tuple[int, float, float]] = []
    vehicle_vec = vehicle.to_vector()
    for _ in range(_ROUNDS):
        estimated = [n for n in DRIVER_NAMES if n not in fix] + [o for o in offsets
                                                                 if o not in held]
        free = [MODEL_PARAMS.index(n) for n in estimated]
        start[free] = np.clip(start[free], search_lower[free], upper[free])
        segments, validation, ranges, dropped = split_segments(
            data, ident_range, valid_range, model, dt, exclude=excluded + found_windows)
        problem = MultipleShooting(model, segments, vehicle_vec, dt, free, start)
        estimate, nodes, solver_info = problem.solve(start, search_lower, upper, progress,
                                                     max_iter)
        analysis = analyse(problem, estimate, nodes, lower, search_lower, upper)
        newly_held = _held_offsets(analysis, [o for o in offsets if o not in held])
        if newly_held:
            held += newly_held
            start = estimate.copy()
            start[[MODEL_PARAMS.index(n) for n in newly_held]] = 0.0
            continue
        windows = (unexplained_windows(segments, analysis.simulated, analysis.residuals,
                                       model.outputs)
                   if auto_exclude and not found_windows else [])
        if windows:
            found_windows = windows
            start = values.copy()  # refit from the start: the windows distorted the fit
            continue
        break
    warnings = _warnings(analysis, segments, model, checks, held, found_windows, dropped,
                         problem, solver_info)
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
    names = list(files) if files is not None else [f"log{i + 1}" for i in range(len(data))]
    data_info: dict[str, Any] = {
        "files": names, "rate_hz": float(f"{1.0 / dt:.9g}"),
        "identification_range": ranges[0][0], "validation_range": ranges[0][1],
    }
    if len(data) > 1:
        data_info["ranges_per_file"] = [{"identification_range": r[0],
                                         "validation_range": r[1]} for r in ranges]
    params = {n: analysis.estimates[n] for n in DRIVER_NAMES}
    driver = DriverParams.from_vector([e.value for e in params.values()], name="identified")
    return IdentResult(
        driver=driver, params=params, fit=fit, identifiability=analysis.identifiability,
        solver={**solver_info, "wall_s": time.perf_counter() - wall0}, data=data_info,
        vehicle=vehicle.name, outputs=model.outputs, segments=traces, warnings=warnings,
        nuisance={n: analysis.estimates[n] for n in NUISANCE if n != "friction_eps"},
        sensor_check=next((c for c in checks if c is not None), None),
        excluded=[(i, a, b) for i, a, b in found_windows],
    )


def _warnings(analysis: Analysis, segments: list[Segment], model, checks, held, windows,
              dropped, problem: MultipleShooting, solver_info) -> list[IdentWarning]:
    found: list[IdentWarning] = []
    if not solver_info["success"]:
        found.append(IdentWarning(
            "solver", f"the solver stopped with status {solver_info['status']}: the "
            "estimates may not be an optimum", ()))
    found += _sensor_warnings(checks)
    found += identification_warnings(analysis.identifiability, analysis.estimates, segments,
                                     model.inputs.index("v"))
    if held:
        found.append(IdentWarning(
            "offset_held", f"sensor offset(s) {', '.join(held)} cannot be told apart from "
            "the other parameters by this data: held at 0", tuple(held)))
    for name in AUTO_OFFSETS + ("gamma_d_offset",):
        est = analysis.estimates[name]
        if not est.fixed and est.std is not None and abs(est.value) > Z95 * est.std:
            found.append(IdentWarning(
                "sensor_offset", f"{name.removesuffix('_offset')} has a constant offset of "
                f"{est.value:+.3g} (95 % CI {est.ci95[0]:+.3g} … {est.ci95[1]:+.3g}): "
                "estimated with the driver parameters and removed", (name,)))
    for output, mean, share in residual_bias(analysis.residuals, model.outputs,
                                             1.0 / problem.output_weight):
        found.append(IdentWarning(
            "residual_bias", f"the {output} residual has a mean of {mean:+.3g} "
            f"({100 * share:.0f} % of its RMS): an offset or a term the model lacks", ()))
    for index, a, b in windows:
        found.append(IdentWarning(
            "excluded_window", f"log {index + 1}: {a:.1f}–{b:.1f} s left out of the fit: "
            "the model cannot explain the driver there (hands off the wheel, or the assist "
            "holding it?)", ()))
    splits = {}
    for s in segments:
        splits[s.log_index] = splits.get(s.log_index, 0) + 1
    for index, count in splits.items():
        if count > 1:
            found.append(IdentWarning(
                "segments", f"log {index + 1}: the identification range is split into "
                f"{count} segments at dropouts or excluded windows", ()))
    for index, a, b in dropped:
        found.append(IdentWarning(
            "short_piece", f"log {index + 1}: {a:.1f}–{b:.1f} s left out: shorter than "
            "2 s between dropouts", ()))
    return found
