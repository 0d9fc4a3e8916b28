"""Model adequacy and the warnings of an identification result.

- *Residual mean test*: a residual whose mean is significant (against its standard error
  with the autocorrelation folded in) and a sizeable share of its RMS points at a sensor
  offset or a missing term.
- *Windows the model cannot explain*: the residual RMS over sliding 2 s windows against
  its median over the log. Hands-off stretches (the logged driver torque near zero while
  the model, seeing the road, predicts the usual torque) and windows where the assist
  holds the wheel stand out; they are excluded from the fit and named in a warning.
- *Warnings*: one :class:`IdentWarning` per finding, with the parameters concerned.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence

import numpy as np

from mpc_share._options import option
from mpc_share.identification._analysis import Z95, Analysis
from mpc_share.identification._model import AUTO_OFFSETS, MODEL_PARAMS, NUISANCE
from mpc_share.identification._result import IdentWarning, ParamEstimate
from mpc_share.identification._sensor import SCALE_TOLERANCE, SensorCheck
from mpc_share.identification._shooting import MultipleShooting, Segment
from mpc_share.identification._statistics import Identifiability, effective_fraction
from mpc_share.logs import MIN_DRIVING_SPEED, mask_runs
from mpc_share.params import DriverParams

__all__ = ["NOTE_CODES", "residual_bias", "unexplained_windows", "identification_warnings",
           "sensor_warnings", "result_warnings"]

WINDOW_S = 2.0  # s, sliding window of the adequacy check
HOP_S = 0.5  # s
WINDOW_RATIO = 3.0  # a window whose residual RMS exceeds this many medians is unexplained
HANDS_OFF_RATIO = 0.3  # logged torque RMS below this share of the model's: hands off
BIAS_Z = 4.0  # significance of a residual mean (standard errors)
BIAS_SHARE = 0.2  # ... that is also this share of the residual RMS
_Z95 = 1.959963984540054
NOTE_CODES = frozenset({"tau_p_at_zero", "nm_order", "hold_unresolved"})
"""Codes of findings that are information, not doubt about an estimate: the result keeps
them under ``data["notes"]``, not in ``warnings`` (a driver without processing delay is a
valid answer, its one-sided interval is in ``params``; a second neuromuscular lag, or a
held command, the data cannot rule out is already held by the intervals)."""

_HINTS = {
    "delay": "a delay in the torque channel (check the sensor check's lag)",
    "friction": "friction in the steering column (the sensor check measures it)",
}

DRIVER_NAMES = tuple(DriverParams.names())


def residual_bias(residuals: Sequence[np.ndarray], outputs: Sequence[str],
                  spread: np.ndarray) -> list[tuple[str, float, float]]:
    """Outputs whose residual has a significant, sizeable mean.

    Parameters
    ----------
    residuals : arrays (n, n_outputs) of weighted residuals (measured − model) / spread.
    outputs : output names.   spread : each output's weighting spread (its unit).

    Returns
    -------
    list of (output, mean in the output's unit, share of the residual RMS)
    """
    stacked = np.vstack(residuals)
    found = []
    for o, name in enumerate(outputs):
        r = stacked[:, o]
        mean, rms = float(r.mean()), float(np.sqrt(np.mean(r ** 2)))
        std_err = float(r.std()) / math.sqrt(max(r.size * effective_fraction(r), 1.0))
        if rms > 0 and abs(mean) > BIAS_Z * std_err and abs(mean) > BIAS_SHARE * rms:
            found.append((name, mean * float(spread[o]), abs(mean) / rms))
    return found


def unexplained_windows(segments: Sequence[Segment], simulated: Sequence[np.ndarray],
                        residuals: Sequence[np.ndarray], outputs: Sequence[str]
                        ) -> list[tuple[int, float, float]]:
    """Windows the model cannot explain, merged: ``(log index, start s, end s)``.

    A window counts when its residual RMS exceeds :data:`WINDOW_RATIO` times the median
    window's, or when its driver-torque residual exceeds twice the median while the
    logged torque is below :data:`HANDS_OFF_RATIO` of what the model predicts there.
    """
    torque = list(outputs).index("gamma_d")
    stats = []
    for index, (segment, sim, res) in enumerate(zip(segments, simulated, residuals,
                                                    strict=True)):
        t = segment.t
        dt = float(np.median(np.diff(t)))
        width, hop = max(int(WINDOW_S / dt), 2), max(int(HOP_S / dt), 1)
        for start in range(0, max(t.size - width, 0) + 1, hop):
            rows = slice(start, start + width)
            logged = segment.measured[torque, rows]
            model = sim[torque, rows]
            stats.append((index, float(t[rows][0]), float(t[rows][-1]),
                          float(np.sqrt(np.mean(res[rows] ** 2))),
                          float(np.sqrt(np.mean(res[rows, torque] ** 2))),
                          float(np.sqrt(np.mean(logged ** 2))),
                          float(np.sqrt(np.mean(model ** 2)))))
    if len(stats) < 4:
        return []
    overall = np.median([s[3] for s in stats])
    torque_median = np.median([s[4] for s in stats])
    flagged = [(segments[i].log_index, a, b) for i, a, b, rms, rms_torque, logged, model
               in stats
               if rms > WINDOW_RATIO * overall
               or (rms_torque > 2.0 * torque_median and logged < HANDS_OFF_RATIO * model)]
    merged: list[list[float]] = []
    for log_index, a, b in sorted(flagged):
        if merged and merged[-1][0] == log_index and a <= merged[-1][2] + HOP_S:
            merged[-1][2] = max(merged[-1][2], b)
        else:
            merged.append([log_index, a, b])
    return [(int(i), float(a), float(b)) for i, a, b in merged]


def identification_warnings(identifiability: Identifiability,
                            estimates: dict[str, ParamEstimate], segments: Sequence[Segment],
                            speed_row: int) -> list[IdentWarning]:
    """Warnings on identifiability and bounds (the parameters named in each)."""
    found: list[IdentWarning] = []
    speed = np.concatenate([s.inputs[speed_row] for s in segments])
    low_variation = float(np.std(speed)) < 0.05 * float(np.mean(speed))
    for group, rel_std in zip(identifiability.groups, identifiability.weakest_rel_std,
                              strict=True):
        how = ("the data do not determine their combination at all"
               if not math.isfinite(rel_std)
               else f"their weakest combination is known only to ±{100 * _Z95 * rel_std:.0f} %"
               " (95 %)")
        value = estimates[group[-1]].value
        hint = f"fix one of them (e.g. {option('fix', name=group[-1], value=f'{value:.4g}')})"
        if low_variation and {"Kr", "Kt"} & set(group):
            hint += " or add speed variation to the log (Kr·v and Kt only separate when v varies)"
        elif low_variation:
            hint += " or identify from a log with more variation (speed, curvature)"
        else:
            hint += " or identify from a log with more excitation"
        found.append(IdentWarning(
            "unidentifiable", f"parameters {', '.join(group)} cannot be separated by this "
            f"data ({how}): {hint}", tuple(group)))
    grouped = {n for g in identifiability.groups for n in g}
    for name, est in estimates.items():
        if not est.at_bound or name in grouped:
            continue
        if name == "tau_p" and est.value == 0.0:  # not its upper bound
            found.append(IdentWarning(
                "tau_p_at_zero", "tau_p is at its lower bound (no processing delay): the "
                "data may hide " + _HINTS["delay"] + " or " + _HINTS["friction"] + "; its "
                "interval is one-sided", ("tau_p",)))
        else:
            found.append(IdentWarning(
                "at_bound", f"{name} stopped at a search bound ({est.value:g}): the data push "
                f"it beyond; widen it with {option('bounds', name=name)} if that is not "
                "expected, or "
                f"suspect {_HINTS['friction']}", (name,)))
    return found


def sensor_warnings(checks: Sequence[SensorCheck | None], friction_by: str | None
                     ) -> list[IdentWarning]:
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
                f"±{Z95 * check.friction_std:.2g}); "
                + ("modelled in the column during the fit" if friction_by == "column" else
                   "the log fits best as torque the driver spends on it on top of the "
                   "model's command, so it was taken off the driver torque")
                + " (left out, it would bias tau_p, T_N and Kt)", ("friction", "tau_p", "T_N")))
        scale = _scale_warning(check)
        if scale:
            found.append(IdentWarning(
                "column_scale", f"{where}{scale} (sensor check): the driver parameters come "
                "out in the log's scale, not the car's, and a torque lag or friction the check "
                "reports may be this mismatch", DRIVER_NAMES))
        if check.explained < 0.9:
            found.append(IdentWarning(
                "column_model", f"{where}the column model explains only "
                f"{100 * check.explained:.0f} % of the logged driver torque: check the "
                "vehicle's Is and Bs, and the torque and angle channels", ()))
    return found


def _scale_warning(check: SensorCheck) -> str:
    """What the column balance's scales say, or "" when both are 1 (within tolerance)."""
    damping, aligning = check.scale_off("damping"), check.scale_off("aligning")
    b, a = check.damping_scale, check.aligning_scale
    if damping and aligning and abs(b - a) < SCALE_TOLERANCE:
        return (f"the logged driver torque is {a:.2f} times what the column needs, its "
                "damping and the aligning torque alike: a torque sensor's gain, or the torque "
                "in other units")
    if damping and not aligning:
        return (f"the column's damping term needs {b:.2f} times the vehicle file's Bs·δ': "
                f"the steering angle logged at {1 / b:.2f} times its size (another steering "
                "ratio, a sensor's gain) or a damping unlike the vehicle file's")
    if aligning and not damping:
        return (f"the aligning torque gamma_s is balanced at {a:.2f} times its logged size: "
                "gamma_s from a vehicle model unlike the car, or its sensor's gain")
    if damping:
        return (f"the column's damping term needs {b:.2f} and the aligning torque {a:.2f} "
                "times their logged size: the torque, the angle or gamma_s is scaled")
    return ""


def result_warnings(analysis: Analysis, segments: list[Segment], model, checks, held, windows,
              dropped, problem: MultipleShooting, solver_info, friction_by: str | None
              ) -> list[IdentWarning]:
    found: list[IdentWarning] = []
    if not solver_info["success"]:
        # No optimum: none of the estimates, nor their intervals, can be relied on.
        free = tuple(MODEL_PARAMS[i] for i in problem.free if MODEL_PARAMS[i] not in NUISANCE)
        found.append(IdentWarning(
            "solver", f"the solver stopped with status {solver_info['status']}: the "
            "estimates are not an optimum and their intervals mean nothing", free))
    found += sensor_warnings(checks, friction_by)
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


def slow_warnings(data: Sequence[Mapping[str, np.ndarray]],
                  ranges: Sequence[tuple[list[float], list[float] | None]]
                  ) -> list[IdentWarning]:
    """Warning ``low_speed`` per log whose identification or validation range has rows
    slower than :data:`~mpc_share.logs.MIN_DRIVING_SPEED`, left out like dropouts."""
    found = []
    for index, (log, spans) in enumerate(zip(data, ranges, strict=True)):
        t, v = np.asarray(log["t"], dtype=float), np.asarray(log["v"], dtype=float)
        inside = np.zeros(t.size, dtype=bool)
        for span in (s for s in spans if s is not None):
            inside |= (t >= span[0]) & (t <= span[1])
        with np.errstate(invalid="ignore"):
            slow = inside & (v < MIN_DRIVING_SPEED)
        if not slow.any():
            continue
        stretches = [f"{t[a]:.1f}–{t[b - 1]:.1f} s" for a, b in mask_runs(slow)]
        more = f" and {len(stretches) - 3} more" if len(stretches) > 3 else ""
        found.append(IdentWarning(
            "low_speed", f"log {index + 1}: {', '.join(stretches[:3])}{more} left out: "
            f"slower than {MIN_DRIVING_SPEED:g} m/s, where no lane-keeping driver model "
            "holds (standing, parking, creeping)", ()))
    return found
