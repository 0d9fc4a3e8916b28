"""Driver identification from driving logs (docs/identification.md).

Grey-box output-error estimation of the eight driver parameters
``(Kp, Kc, T_I, T_L, tau_p, Kr, Kt, T_N)`` from logged ``v``, ``theta_near``,
``theta_far``, ``gamma_s`` (and ``gamma_a``): the identification model
(:mod:`mpc_share.identification._model`) is simulated from the logged inputs and its ``gamma_d`` and
``delta_sw`` are fitted to the log, each normalised by its spread.

The estimate is computed by multiple shooting with IPOPT (``_shooting``).
Several logs of one driver are identified jointly: shared parameters, own node states.
After the solve, ``_statistics`` gives the covariance (Gauss–Newton
information with a sandwich correction for autocorrelated residuals) and the
identifiability analysis, and ``_fit`` the fits on the identification and
validation segments.
"""

from __future__ import annotations

import math
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from mpc_share.dynamics._driver import TAU_P_FLOOR
from mpc_share.identification._fit import fit_metrics
from mpc_share.identification._model import IdentModel, build_ident_model
from mpc_share.identification._shooting import (
    PARAM_SCALE,
    MultipleShooting,
    Progress,
    Segment,
    initial_states,
)
from mpc_share.identification._statistics import (
    Identifiability,
    analyse_identifiability,
    gauss_newton_variance,
    information,
    score_covariance,
)
from mpc_share.logs._io import LogError, check_ranges, resample
from mpc_share.params import DriverParams, ParameterError, VehicleParams

__all__ = [
    "DEFAULT_BOUNDS",
    "OUTPUT_MODES",
    "ParamEstimate",
    "SegmentFit",
    "IdentResult",
    "identify",
    "resolve_range",
]

PARAM_NAMES = tuple(DriverParams.names())

DEFAULT_BOUNDS: dict[str, tuple[float, float]] = {
    "Kp": (0.0, 10.0), "Kc": (0.0, 60.0), "T_I": (0.05, 5.0), "T_L": (0.0, 10.0),
    "tau_p": (0.0, 0.3), "Kr": (0.0, 5.0), "Kt": (0.0, 50.0), "T_N": (0.01, 1.0),
}
"""Search bounds of each parameter (docs/model.md units) unless ``bounds`` overrides them."""

OUTPUT_MODES = {"both": ("gamma_d", "delta_sw"), "torque": ("gamma_d",)}
"""``outputs`` choices and the log columns each fits."""

# Below TAU_P_FLOOR every tau_p is the same model (the Padé block is evaluated at the
# floor); the search stops just above it so that the sensitivity to tau_p is one-sided.
_TAU_P_MIN = 1.001 * TAU_P_FLOOR
_BOUND_TOL = 1e-5  # relative to the bound range: closer than this is "at the bound"
_Z95 = 1.959963984540054
_WARMUP_S = 5.0  # validation simulations start up to this long before the segment
_MIN_SPEED = 0.5  # m/s



@dataclass(frozen=True)
class ParamEstimate:
    """One identified parameter (``params`` entry of docs/result-format.md).

    Attributes
    ----------
    value : float
        Estimate in the parameter's unit (docs/model.md).
    std : float or None
        Standard error (same unit); None when the data do not determine it.
    ci95 : (float, float) or None
        95 % confidence interval; one-sided ``[bound, bound ± 1.96·std]`` at a bound.
    fixed : bool
        Held at its given value.
    at_bound : bool
        The estimate sits on a search bound.
    std_gauss_newton : float or None
        Plain Gauss–Newton standard error (white-residual assumption), for comparison.
    """

    value: float
    std: float | None
    ci95: tuple[float, float] | None
    fixed: bool
    at_bound: bool
    std_gauss_newton: float | None = None

    def to_dict(self) -> dict[str, Any]:
        """The result-JSON entry ``{"value", "std", "ci95", "fixed", "at_bound"}``."""
        return {"value": self.value, "std": self.std,
                "ci95": None if self.ci95 is None else [self.ci95[0], self.ci95[1]],
                "fixed": self.fixed, "at_bound": self.at_bound}


@dataclass
class SegmentFit:
    """Measured and simulated outputs over one segment of one log.

    Attributes
    ----------
    kind : str
        ``"identification"`` or ``"validation"``.
    log_index : int
        Which input log.
    t : numpy.ndarray
        Time, s.
    measured, simulated : dict of str to numpy.ndarray
        Output columns (docs/log-format.md units).
    inputs : dict of str to numpy.ndarray
        The model inputs over the segment (for residual–input correlations).
    """

    kind: str
    log_index: int
    t: np.ndarray
    measured: dict[str, np.ndarray]
    simulated: dict[str, np.ndarray]
    inputs: dict[str, np.ndarray]


@dataclass
class IdentResult:
    """Outcome of :func:`identify`.

    Attributes
    ----------
    driver : DriverParams
        The identified parameter set (name ``"identified"``).
    params : dict of str to ParamEstimate
        Per parameter, in ``DriverParams.names()`` order.
    fit : dict
        ``{"identification": {output: metrics}, "validation": {output: metrics}}`` with the
        metrics of :func:`mpc_share.identification._fit.fit_metrics`, over all logs together.
    identifiability : Identifiability
        Numerical rank, groups the data cannot separate, correlation matrix.
    solver : dict
        ``status``, ``iterations``, ``wall_s`` (whole :func:`identify` call), ``success``.
    data : dict
        ``files``, ``rate_hz``, ``identification_range``, ``validation_range`` (s).
    vehicle : str
        Name of the vehicle parameter set.
    outputs : tuple of str
        Fitted log columns.
    segments : list of SegmentFit
        Traces for plots.
    warnings : list of str
        What the user should know (identifiability, bounds), one sentence each.
    """

    driver: DriverParams
    params: dict[str, ParamEstimate]
    fit: dict[str, dict[str, dict[str, float]]]
    identifiability: Identifiability
    solver: dict[str, Any]
    data: dict[str, Any]
    vehicle: str
    outputs: tuple[str, ...]
    segments: list[SegmentFit] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)

    def __repr__(self) -> str:
        # Two lines instead of the dataclass repr, which prints every trace of every segment
        # (hundreds of thousands of characters for one log).
        values = ", ".join(f"{name}={est.value:.4g}" for name, est in self.params.items())
        fits = []
        for kind in ("identification", "validation"):
            per_output = self.fit.get(kind) or {}
            parts = [f"{out} {m['fit_percent']:.1f} %" for out, m in per_output.items()
                     if isinstance(m, dict) and "fit_percent" in m]
            if parts:
                fits.append(f"{kind}: " + ", ".join(parts))
        status = self.solver.get("status", "?")
        return (f"IdentResult({status}, {values})\n"
                f"  fit {'; '.join(fits) or 'n/a'}; {len(self.warnings)} warning(s)")

    def to_dict(self) -> dict[str, Any]:
        """The result JSON object of docs/result-format.md (also a valid ``--driver`` input)."""
        ident = self.identifiability
        correlation = {a: {b: float(ident.correlation[i, j]) for j, b in enumerate(ident.names)}
                       for i, a in enumerate(ident.names)}
        return {
            "params": {name: est.to_dict() for name, est in self.params.items()},
            "fit": self.fit,
            "identifiability": {"rank_deficient": ident.rank_deficient,
                                "unidentifiable": [list(g) for g in ident.groups],
                                "correlation": correlation,
                                "rank": ident.rank},
            "solver": {"status": self.solver["status"],
                       "iterations": self.solver["iterations"],
                       "wall_s": self.solver["wall_s"]},
            "data": self.data,
            "vehicle": self.vehicle,
        }

    def to_json(self, indent: int | None = 2) -> str:
        """:meth:`to_dict` as JSON text (non-finite numbers become ``null``)."""
        import json

        return json.dumps(_finite(self.to_dict()), indent=indent)


def _finite(value: Any) -> Any:
    if isinstance(value, dict):
        return {k: _finite(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_finite(v) for v in value]
    if isinstance(value, float | np.floating):
        return float(value) if math.isfinite(value) else None
    if isinstance(value, np.integer):
        return int(value)
    return value


# --------------------------------------------------------------------------- ranges


def resolve_range(spec: str, log: Mapping[str, np.ndarray], track: Any = None,
                  option: str = "range") -> tuple[float, float]:
    """Turn ``"A:B"`` into a time range of ``log``.

    Parameters
    ----------
    spec : str
        Two bounds separated by ``:``, each a time in seconds (log time, column ``t``) or
        the name of a marker of ``track`` (mapped to a time through the log's ``s``
        column, m).
    log : mapping of str to numpy.ndarray
        The log.
    track : mpc_share.road._track.Track, optional
        Needed for marker names.
    option : str
        Option name for error messages.

    Returns
    -------
    (start, end) : floats, s

    Raises
    ------
    LogError
        On a malformed spec, an unknown marker or one the log does not reach.
    """
    parts = [p.strip() for p in str(spec).split(":")]
    if len(parts) != 2 or not all(parts):
        raise LogError(f"{option} {spec!r} must be A:B (seconds or marker names)")
    return _range_bound(parts[0], log, track, option), _range_bound(parts[1], log, track, option)


def _range_bound(text: str, log: Mapping[str, np.ndarray], track: Any, option: str) -> float:
    try:
        value = float(text)
    except ValueError:
        pass
    else:
        if not math.isfinite(value):
            raise LogError(f"{option}: {text!r} is not a finite time")
        return value
    if track is None:
        raise LogError(f"{option}: {text!r} is neither a time in seconds nor usable as a "
                       "marker without a track")
    position = track.marker(text)
    if "s" not in log:
        raise LogError(f"{option}: marker {text} needs an 's' column (distance along the "
                       "track) in the log")
    s = np.asarray(log["s"], dtype=float)
    reached = np.flatnonzero(s >= position)
    if reached.size == 0:
        raise LogError(f"{option}: the log never reaches marker {text} (s = {position:g} m); "
                       f"its s column ends at {s[-1]:g} m")
    k = int(reached[0])
    t = np.asarray(log["t"], dtype=float)
    if k == 0:
        return float(t[0])
    frac = (position - s[k - 1]) / max(s[k] - s[k - 1], 1e-12)
    return float(t[k - 1] + frac * (t[k] - t[k - 1]))


# --------------------------------------------------------------------------- data


def _prepare_logs(logs: Sequence[Mapping[str, np.ndarray]], rate: float | None
                  ) -> tuple[list[dict[str, np.ndarray]], float]:
    prepared = []
    steps = []
    for index, log in enumerate(logs):
        where = f"log {index + 1}"
        if "t" not in log:
            raise LogError(f"{where}: missing required column(s): t")
        data = {name: np.asarray(values, dtype=float) for name, values in log.items()}
        t = data["t"]
        if t.ndim != 1 or t.size < 3:
            raise LogError(f"{where}: needs at least 3 samples")
        if not np.all(np.isfinite(t)) or np.any(np.diff(t) <= 0):
            raise LogError(f"{where}: column 't' is not finite and strictly increasing")
        if rate is not None and abs(1.0 / np.median(np.diff(t)) - rate) > 1e-6 * rate:
            data = resample(data, rate)
            t = data["t"]
        dt = np.diff(t)
        step = float(np.median(dt))
        if np.max(np.abs(dt - step)) > 0.01 * step:
            raise LogError(f"{where}: non-uniform sampling; pass a resampling rate (--rate)")
        steps.append(step)
        prepared.append(data)
    if max(steps) - min(steps) > 1e-6 * min(steps):
        rates = ", ".join(f"{1 / s:g}" for s in steps)
        raise LogError(f"logs are sampled at different rates ({rates} Hz); pass --rate HZ")
    return prepared, float(np.mean(steps))


def _per_log(ranges: Any, count: int, what: str) -> list[tuple[float, float] | None]:
    if ranges is None:
        return [None] * count
    if len(ranges) == 2 and all(isinstance(v, int | float | np.floating) for v in ranges):
        return [(float(ranges[0]), float(ranges[1]))] * count
    ranges = list(ranges)
    if len(ranges) != count:
        raise ValueError(f"{what}: give one range for all logs or one per log ({count})")
    return [None if r is None else (float(r[0]), float(r[1])) for r in ranges]


def _segment(log: dict[str, np.ndarray], index: int, kind: str, span: tuple[float, float],
             model: IdentModel, dt: float, warmup: float = 0.0) -> Segment:
    where = f"log {index + 1}"
    needed = ("t", *model.inputs, *model.outputs)
    missing = [c for c in dict.fromkeys(needed) if c not in log and c != "gamma_a"]
    if missing:
        raise LogError(f"{where}: missing required column(s): {', '.join(missing)}")
    try:
        check_ranges(log, [span])
    except LogError as exc:
        raise LogError(f"{where}: {kind} {exc}") from None
    t = log["t"]
    tolerance = 0.5 * dt
    start = int(np.searchsorted(t, span[0] - tolerance))
    stop = int(np.searchsorted(t, span[1] + tolerance))
    first = int(np.searchsorted(t, span[0] - warmup - tolerance)) if warmup > 0 else start
    rows = slice(first, stop)
    n = stop - first
    gamma_a = log.get("gamma_a", np.zeros(t.size))
    columns = {**log, "gamma_a": gamma_a}
    for name in dict.fromkeys((*model.inputs, *model.outputs)):
        values = columns[name][rows]
        bad = np.flatnonzero(~np.isfinite(values))
        if bad.size:
            raise LogError(f"{where}: column {name!r} has a non-finite value at "
                           f"t = {t[first + bad[0]]:g} s")
    speed = columns["v"][rows]
    if np.min(speed) < _MIN_SPEED:
        raise LogError(f"{where}: speed below {_MIN_SPEED} m/s in the {kind} range "
                       f"(min {np.min(speed):.3g} m/s); the driver model needs v > 0")
    inputs = np.vstack([columns[name][rows] for name in model.inputs])
    measured = np.vstack([columns[name][rows] for name in model.outputs])
    delta_dot = np.gradient(columns["delta_sw"][rows], dt) if n > 1 else np.zeros(n)
    return Segment(kind, index, t[rows].copy(), inputs, measured, delta_dot,
                    scored_from=start - first)


# --------------------------------------------------------------------------- analysis


def _sensitivities(model: IdentModel, segment: Segment, trajectory: np.ndarray,
                   driver: np.ndarray, vehicle: np.ndarray, dt: float,
                   columns: list[int], z_scale: np.ndarray) -> np.ndarray:
    """``∂z_k/∂(p[columns]/scale, z0/z_scale)`` along a trajectory, shape (n, nx, q)."""
    a, b = model.linearise(trajectory, segment.inputs, driver, vehicle, dt)
    nx, n, n_p = model.nx, segment.t.size, len(columns)
    b_cols = b[:, :, columns] * PARAM_SCALE[columns]
    sens = np.zeros((n, nx, n_p + nx))
    sens[0, :, n_p:] = np.diag(z_scale)
    for k in range(n - 1):
        sens[k + 1] = a[k] @ sens[k]
        sens[k + 1, :, :n_p] += b_cols[k]
    return sens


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
    merged = dict(DEFAULT_BOUNDS)
    for name, pair in (bounds or {}).items():
        if name not in merged:
            raise ParameterError(f"unknown driver parameter in bounds: {name} "
                                 f"(expected {', '.join(PARAM_NAMES)})")
        lo, hi = (float(v) for v in pair)
        if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi):
            raise ParameterError(f"bounds of {name} must be finite with LO < HI, got {pair}")
        merged[name] = (lo, hi)
    lower = np.array([merged[n][0] for n in PARAM_NAMES])
    upper = np.array([merged[n][1] for n in PARAM_NAMES])
    positive = ("T_I", "T_N")
    for i, name in enumerate(PARAM_NAMES):
        floor = 1e-3 if name in positive else 0.0
        if lower[i] < floor:
            raise ParameterError(f"lower bound of {name} must be >= {floor:g}, got {lower[i]:g}")
    return lower, upper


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
) -> IdentResult:
    """Identify the driver parameters from one or several logs of the same driver.

    Parameters
    ----------
    logs : mapping or sequence of mappings of str to numpy.ndarray
        Logs (docs/log-format.md: ``t`` s, ``v`` m/s, ``theta_near``, ``theta_far``,
        ``delta_sw`` rad,
        ``gamma_s``, ``gamma_d`` N·m, optional ``gamma_a`` N·m), uniformly sampled.
    vehicle : VehicleParams, optional
        Column parameters (``Is``, ``Bs``); default vehicle when omitted.
    outputs : {"both", "torque"} or tuple of column names
        Fit ``gamma_d`` and ``delta_sw`` (default) or ``gamma_d`` alone with ``delta_sw``
        as an input.
    fix : mapping of str to float, optional
        Parameters held at a value (docs/model.md units), e.g. ``{"T_N": 0.12}``.
    bounds : mapping of str to (float, float), optional
        Search bounds overriding :data:`DEFAULT_BOUNDS`.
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
        Solver iteration limit.

    Returns
    -------
    IdentResult
        Estimates with uncertainty, fits, identifiability, solver information.

    Raises
    ------
    LogError
        Missing columns, non-finite values, bad sampling, ranges outside a log or too short.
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
    unknown = sorted(set(fix) - set(PARAM_NAMES))
    if unknown:
        raise ParameterError(f"unknown driver parameter(s) to fix: {', '.join(unknown)} "
                             f"(expected {', '.join(PARAM_NAMES)})")
    DriverParams().replace(**fix)  # validates the fixed values (sign, finiteness)
    free = [i for i, n in enumerate(PARAM_NAMES) if n not in fix]
    if not free:
        raise ParameterError("every parameter is fixed: nothing to identify")

    model = build_ident_model(mode)
    data, dt = _prepare_logs(logs, rate)
    segments, validation, ranges = _split(data, ident_range, valid_range, model, dt)
    fixed_values = init.to_vector()
    for name, value in fix.items():
        fixed_values[PARAM_NAMES.index(name)] = float(value)
    search_lower = lower.copy()
    tau = PARAM_NAMES.index("tau_p")
    search_lower[tau] = max(lower[tau], _TAU_P_MIN)
    start = fixed_values.copy()
    start[free] = np.clip(fixed_values[free], search_lower[free], upper[free])

    vehicle_vec = vehicle.to_vector()
    problem = MultipleShooting(model, segments, vehicle_vec, dt, free, start)
    estimate, nodes, solver_info = problem.solve(start, search_lower, upper, progress,
                                                 max_iter)
    sims, estimates, identifiability = _analyse(problem, estimate, nodes, lower,
                                                search_lower, upper, fix)
    warnings = _warnings(identifiability, estimates, segments)
    if not solver_info["success"]:
        warnings.insert(0, f"the solver stopped with status {solver_info['status']}: "
                           "the estimates may not be an optimum")
    out_idx = list(model.output_states)
    validation_sims = [
        model.simulate(initial_states(model, s, estimate, vehicle_vec, dt)[:, 0], s.inputs,
                       estimate, vehicle_vec, dt)[out_idx]
        for s in validation]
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
    driver = DriverParams.from_vector([e.value for e in estimates.values()], name="identified")
    return IdentResult(
        driver=driver, params=estimates, fit=fit, identifiability=identifiability,
        solver={**solver_info, "wall_s": time.perf_counter() - wall0}, data=data_info,
        vehicle=vehicle.name, outputs=model.outputs, segments=traces, warnings=warnings,
    )


def _split(data: list[dict[str, np.ndarray]], ident_range: Any, valid_range: Any,
           model: IdentModel, dt: float):
    """Identification and validation segments of every log, and their ranges (s)."""
    ident_spans = _per_log(ident_range, len(data), "identification range")
    valid_spans = _per_log(valid_range, len(data), "validation range")
    segments: list[Segment] = []
    validation: list[Segment] = []
    ranges: list[tuple[list[float], list[float] | None]] = []
    for index, log in enumerate(data):
        t0, t1 = float(log["t"][0]), float(log["t"][-1])
        middle = 0.5 * (t0 + t1)
        ident = ident_spans[index] or (t0, middle)
        valid = valid_spans[index]
        if valid is None and ident_spans[index] is None:
            valid = (middle, t1)
        elif valid is None and t1 - ident[1] >= 2.0:
            valid = (ident[1], t1)
        segments.append(_segment(log, index, "identification", ident, model, dt))
        if valid is not None:
            validation.append(_segment(log, index, "validation", valid, model, dt,
                                       warmup=_WARMUP_S))
        ranges.append((list(ident), None if valid is None else list(valid)))
    return segments, validation, ranges


def _analyse(problem: MultipleShooting, estimate: np.ndarray, nodes: np.ndarray,
             lower: np.ndarray, search_lower: np.ndarray, upper: np.ndarray,
             fix: Mapping[str, float]):
    """Simulated outputs, sensitivities, uncertainty and identifiability at the optimum.

    Sensitivity columns: the free parameters inside their bounds, the initial state of
    each identification segment (nuisance), then the parameters at a bound.
    """
    model, dt = problem.model, problem.dt
    interior = [i for i in problem.free
                if not _at_bound(estimate[i], search_lower[i], upper[i])]
    at_bound = [i for i in problem.free if i not in interior]
    out_idx = list(model.output_states)
    n_p, nx = len(interior), model.nx
    q = n_p + nx * len(problem.segments)
    sims, sensitivities, residuals = [], [], []
    for index, segment in enumerate(problem.segments):
        z0 = nodes[:, problem.offsets[index]]
        trajectory = model.simulate(z0, segment.inputs, estimate, problem.vehicle, dt)
        sims.append(trajectory[out_idx])
        sens = _sensitivities(model, segment, trajectory, estimate, problem.vehicle, dt,
                              interior + at_bound, problem.z_scale)
        weighted = sens[:, out_idx, :] * problem.output_weight[None, :, None]
        columns = np.zeros((segment.t.size, len(out_idx), q + len(at_bound)))
        columns[:, :, :n_p] = weighted[:, :, :n_p]
        columns[:, :, n_p + nx * index:n_p + nx * (index + 1)] = weighted[:, :, -nx:]
        columns[:, :, q:] = weighted[:, :, n_p:n_p + len(at_bound)]
        sensitivities.append(columns)
        residuals.append(((segment.measured - trajectory[out_idx])
                          * problem.output_weight[:, None]).T)
    estimates, identifiability = _uncertainty(sensitivities, residuals, estimate, interior,
                                              at_bound, q, lower, search_lower, upper, fix)
    return sims, estimates, identifiability


def _at_bound(value: float, lo: float, hi: float) -> bool:
    tol = _BOUND_TOL * (hi - lo)
    return value <= lo + tol or value >= hi - tol


def _uncertainty(sens_all, resid_all, estimate, span_free, at_bound, q, lower, lower_int,
                 upper, fix) -> tuple[dict[str, ParamEstimate], Identifiability]:
    """Standard errors (sandwich), plain Gauss–Newton errors and identifiability."""
    n_p = len(span_free)
    interior = [g[:, :, :q] for g in sens_all]
    info = information(interior)
    score = score_covariance(interior, resid_all)
    s2 = gauss_newton_variance(resid_all, q)
    info_inv = np.linalg.pinv(info, rcond=1e-13, hermitian=True)
    cov = info_inv @ score @ info_inv
    cov_gn = s2 * info_inv
    # Information of the parameters with the initial states eliminated (Schur complement),
    # in relative units ∂ŷ/∂ln p.
    f_pp, f_pz, f_zz = info[:n_p, :n_p], info[:n_p, n_p:], info[n_p:, n_p:]
    reduced = f_pp - f_pz @ np.linalg.pinv(f_zz, rcond=1e-13, hermitian=True) @ f_pz.T
    rel = np.array([max(abs(estimate[i]), 0.5 * PARAM_SCALE[i]) / PARAM_SCALE[i]
                    for i in span_free])
    info_rel = reduced * np.outer(rel, rel)
    cov_rel = cov[:n_p, :n_p] / np.outer(rel, rel)
    names = [PARAM_NAMES[i] for i in span_free]
    identifiability = analyse_identifiability(names, info_rel, cov_rel)
    undetermined = {n for group in identifiability.groups for n in group}

    estimates: dict[str, ParamEstimate] = {}
    for i, name in enumerate(PARAM_NAMES):
        value = float(estimate[i])
        if name in fix:
            estimates[name] = ParamEstimate(value, 0.0, (value, value), True, False, 0.0)
            continue
        if i in span_free:
            j = span_free.index(i)
            if name in undetermined:
                estimates[name] = ParamEstimate(value, None, None, False, False, None)
                continue
            std = float(np.sqrt(max(cov[j, j], 0.0))) * PARAM_SCALE[i]
            std_gn = float(np.sqrt(max(cov_gn[j, j], 0.0))) * PARAM_SCALE[i]
            ci = (max(value - _Z95 * std, float(lower[i])), min(value + _Z95 * std,
                                                                float(upper[i])))
            estimates[name] = ParamEstimate(value, std, ci, False, False, std_gn)
            continue
        # At a bound: the marginal (interior) std with this parameter released, one-sided CI.
        column = q + at_bound.index(i)
        keep = list(range(q)) + [column]
        sub = [g[:, :, keep] for g in sens_all]
        info_b = information(sub)
        inv_b = np.linalg.pinv(info_b, rcond=1e-13, hermitian=True)
        cov_b = inv_b @ score_covariance(sub, resid_all) @ inv_b
        std = float(np.sqrt(max(cov_b[-1, -1], 0.0))) * PARAM_SCALE[i]
        at_lower = estimate[i] <= lower_int[i] + _BOUND_TOL * (upper[i] - lower_int[i])
        if at_lower:
            value = float(lower[i]) if lower[i] < lower_int[i] else float(lower_int[i])
            ci = (value, min(value + _Z95 * std, float(upper[i])))
        else:
            value = float(upper[i])
            ci = (max(value - _Z95 * std, float(lower[i])), value)
        estimates[name] = ParamEstimate(value, std, ci, False, True,
                                        float(np.sqrt(max(s2 * inv_b[-1, -1], 0.0)))
                                        * PARAM_SCALE[i])
    return estimates, identifiability


def _warnings(identifiability: Identifiability, estimates: dict[str, ParamEstimate],
              segments: list[Segment]) -> list[str]:
    messages = []
    speed = np.concatenate([s.inputs[0] for s in segments])
    low_variation = float(np.std(speed)) < 0.05 * float(np.mean(speed))
    for group, rel_std in zip(identifiability.groups, identifiability.weakest_rel_std,
                              strict=True):
        how = ("the data do not determine their combination at all"
               if not math.isfinite(rel_std)
               else f"their weakest combination is known only to ±{100 * _Z95 * rel_std:.0f} %"
               " (95 %)")
        value = estimates[group[-1]].value
        hint = f"fix one of them (e.g. --fix {group[-1]}={value:.4g})"
        if low_variation and {"Kr", "Kt"} & set(group):
            hint += " or add speed variation to the log (Kr·v and Kt only separate when v varies)"
        elif low_variation:
            hint += " or identify from a log with more variation (speed, curvature)"
        else:
            hint += " or identify from a log with more excitation"
        messages.append(f"parameters {', '.join(group)} cannot be separated by this data "
                        f"({how}): {hint}")
    for name, est in estimates.items():
        if est.at_bound and name != "tau_p":
            messages.append(f"{name} stopped at a search bound ({est.value:g}); widen it with "
                            f"--bounds {name}=LO:HI if that is not expected")
    return messages
