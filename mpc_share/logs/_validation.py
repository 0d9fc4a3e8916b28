"""Checks of a log's columns, values, time and sampling; gap filling and resampling."""

from __future__ import annotations

import math
import warnings
from collections.abc import Iterable, Mapping, Sequence

import numpy as np

from mpc_share._options import option
from mpc_share.logs._schema import (
    _ANGLE_LIMITS,
    _KNOWN_COLUMNS,
    MAX_JITTER,
    MAX_RATE_HZ,
    MIN_RANGE_S,
    MIN_RATE_HZ,
    RAW_COLUMNS,
    SPEED_DISTANCE_RATIO,
    SPEED_MEDIAN_LIMIT,
    Log,
    LogError,
    LogWarning,
)
from mpc_share.logs._spikes import spike_rows
from mpc_share.logs._stretches import mask_runs

__all__ = ["RESAMPLE_GAP_STEPS", "check_ranges", "resample", "sampling_gaps"]

RESAMPLE_GAP_STEPS = 5.0  # a step longer than this many median steps is a gap

# --------------------------------------------------------------------------- validation


def _missing_columns(log: Log, required: Sequence[str]) -> str | None:
    missing = [name for name in dict.fromkeys(("t", *required)) if name not in log]
    if not missing:
        return None
    message = f"missing required column(s): {', '.join(missing)}"
    if "gamma_s" in missing and {"beta", "r", "delta_sw", "v"} <= set(log):
        message += " (gamma_s can be computed from beta and r given vehicle parameters)"
    return message


def _nonfinite_runs(values: np.ndarray) -> list[tuple[int, int]]:
    """Return the runs of non-finite values as (start, stop) sample indices."""
    return mask_runs(~np.isfinite(values))


def _checked_columns(log: Log) -> list[str]:
    # The raw signals ``prepare`` reads (lane polynomials, GNSS) are often held or blank
    # between sensor updates: ``prepare`` checks them itself.
    return [name for name in _KNOWN_COLUMNS if name in log and name not in RAW_COLUMNS]


def _nonfinite_problems(log: Log) -> list[str]:
    problems = []
    for name in _checked_columns(log):
        runs = _nonfinite_runs(log[name])
        if runs:
            start, stop = runs[0]
            kind = "NaN" if np.isnan(log[name][start]) else "infinite"
            count = sum(b - a for a, b in runs)
            problems.append(f"column {name!r} row {start + 1}: {kind} value "
                            f"({count} non-finite sample(s) in {len(runs)} gap(s)); "
                            f"fill them ({option('fill', mode='interpolate')}, with "
                            f"{option('max_gap')}) or split the log at them "
                            f"({option('fill', mode='split')})")
    return problems


def _fill_gaps(log: Log, max_gap: int, where: str) -> Log:
    """Linearly interpolate short interior non-finite runs (t first, by sample index)."""
    filled = dict(log)
    n_samples = len(log["t"])
    index = np.arange(n_samples, dtype=np.float64)
    for name in _checked_columns(log):
        runs = _nonfinite_runs(log[name])
        if not runs:
            continue
        for start, stop in runs:
            if start == 0 or stop == n_samples:
                end = "start" if start == 0 else "end"
                raise LogError(f"{where}: column {name!r} row {start + 1}: non-finite values "
                               f"at the {end} of the log cannot be interpolated")
            if stop - start > max_gap:
                raise LogError(f"{where}: column {name!r} rows {start + 1}–{stop}: gap of "
                               f"{stop - start} samples is longer than max_gap={max_gap} "
                               f"samples; raise it ({option('max_gap')}) or split the log at "
                               f"gaps ({option('fill', mode='split')})")
        values = log[name]
        good = np.isfinite(values)
        base = index if name == "t" else filled["t"]
        filled[name] = np.where(good, values, np.interp(base, base[good], values[good]))
        warnings.warn(f"{where}: column {name!r}: interpolated {len(runs)} gap(s) of "
                      f"{int((~good).sum())} sample(s)", LogWarning, stacklevel=4)
    return filled


def _time_problem(time: np.ndarray) -> str | None:
    finite = np.isfinite(time)
    if not finite.all():
        row = int(np.flatnonzero(~finite)[0]) + 1
        return f"column 't' has a non-finite time ({time[row - 1]}) at row {row + 1}"
    steps = np.diff(time)
    bad = np.flatnonzero(~(steps > 0))
    if bad.size == 0:
        return None
    row = int(bad[0]) + 1
    return (f"column 't' is not strictly increasing at row {row + 1} "
            f"(t = {time[row]:g} s after {time[row - 1]:g} s)")


def _sampling(time: np.ndarray) -> tuple[float, float]:
    """Return (rate in Hz from the median step, relative jitter max|dt − median|/median)."""
    steps = np.diff(time)
    if steps.size == 0:
        return math.nan, math.nan
    median = float(np.median(steps))
    if not median > 0:
        return math.nan, math.inf
    return 1.0 / median, float(np.max(np.abs(steps - median)) / median)


def _sampling_problems(rate_hz: float, jitter: float, t: np.ndarray | None = None
                       ) -> list[str]:
    problems = []
    gaps = sampling_gaps(t) if t is not None and not jitter <= MAX_JITTER else []
    if gaps:
        start, end = max(gaps, key=lambda gap: gap[1] - gap[0])
        problems.append(f"non-uniform sampling: {len(gaps)} gap(s) in the logging, the "
                        f"longest {end - start:.3g} s from t = {start:g} s; pass "
                        f"{option('rate')} to resample (the gaps become dropouts)")
    elif not jitter <= MAX_JITTER:
        problems.append(f"non-uniform sampling: jitter {100 * jitter:.3g} % of the median "
                        f"period (> {100 * MAX_JITTER:g} %); pass {option('rate')} to resample")
    if not MIN_RATE_HZ <= rate_hz <= MAX_RATE_HZ:
        unit = _time_unit(rate_hz)
        problems.append(
            f"sampling rate {rate_hz:.4g} Hz is outside {MIN_RATE_HZ:g}–{MAX_RATE_HZ:g} Hz"
            + (f": column 't' looks like {unit[0]} (a {rate_hz * unit[1]:.4g} Hz log); "
               f"convert it or map it with {unit[2]}" if unit else
               f"; pass {option('rate')} to resample"))
    return problems


# Loggers' time stamps: milliseconds (CAN tools), microseconds, nanoseconds (ROS).
_TIME_UNITS = (("milliseconds", 1e3, 'unit = "ms"'), ("microseconds", 1e6, "scale = 1e-6"),
               ("nanoseconds", 1e9, "scale = 1e-9"))


def _time_unit(rate_hz: float) -> tuple[str, float, str] | None:
    """The time unit that would put ``rate_hz`` (from a ``t`` read as seconds) inside
    the supported rates: (name, factor, mapping entry), or None."""
    if not rate_hz < MIN_RATE_HZ:
        return None
    return next((u for u in _TIME_UNITS if MIN_RATE_HZ <= rate_hz * u[1] <= MAX_RATE_HZ),
                None)


def _unit_problems(log: Log) -> list[str]:
    problems = []
    finite = {name: log[name][np.isfinite(log[name])] for name in (*_ANGLE_LIMITS, "v")
              if name in log}
    for name, limit in _ANGLE_LIMITS.items():
        if name in finite and finite[name].size:
            values = finite[name]
            # Degrees make the whole signal large; a logger's glitch (a spike, an
            # invalid-signal value) makes a few isolated samples large, which the data
            # checks report and the robust fit discounts: those are not a unit.
            over = np.abs(values) > limit
            if over.any():
                over[spike_rows(values)] = False
            if over.any():
                peak = float(np.max(np.abs(values[over])))
                problems.append(f"column {name!r} looks like degrees (max |value| {peak:.4g} "
                                f"> {limit:.3g} rad); convert it or map it with unit = \"deg\"")
    if "v" in finite and finite["v"].size:
        speed = log["v"]
        median = float(np.median(finite["v"]))
        if median > SPEED_MEDIAN_LIMIT:
            problems.append(f"column 'v' looks like km/h (median {median:.4g} > "
                            f"{SPEED_MEDIAN_LIMIT:g} m/s); convert it or map it with "
                            "unit = \"km/h\"")
        if "s" in log and "t" in log:
            ok = np.isfinite(log["s"]) & np.isfinite(log["t"]) & np.isfinite(speed)
            s, t, v = log["s"][ok], log["t"][ok], speed[ok]
            if s.size > 1 and t[-1] > t[0]:
                travelled = (s[-1] - s[0]) / (t[-1] - t[0])
                # The time average, not the median: a drive that stops for half its
                # length has a median speed far below the distance over the time.
                mean = float(np.sum(np.diff(t) * 0.5 * (v[1:] + v[:-1]))) / (t[-1] - t[0])
                ratio = mean / travelled if travelled > 0.5 else 1.0
                if not 1 / SPEED_DISTANCE_RATIO <= ratio <= SPEED_DISTANCE_RATIO:
                    problems.append(f"column 'v' (mean {mean:.4g}) does not match the "
                                    f"distance travelled ({travelled:.4g} m/s from column "
                                    f"'s'): km/h or mph? convert it or map it with "
                                    "unit = \"km/h\"")
        negative = np.flatnonzero(np.isfinite(speed) & (speed < 0))
        if negative.size:
            row = int(negative[0])
            problems.append(f"column 'v' row {row + 1}: negative speed {speed[row]:.4g} m/s")
    return problems


def _validated(log: Log, required: Sequence[str], fill: str | None, max_gap: int,
               rate: float | None, where: str) -> Log:
    def fail(problem: str | None) -> None:
        if problem:
            raise LogError(f"{where}: {problem}")

    fail(_missing_columns(log, required))
    if log["t"].size < 2:
        fail(f"only {log['t'].size} sample; a log needs at least 2")
    if fill == "interpolate":
        log = _fill_gaps(log, max_gap, where)
    nonfinite = _nonfinite_problems(log)
    if fill == "split":
        nonfinite = [p for p in nonfinite if p.startswith("column 't'")]
    for problem in (*nonfinite, _time_problem(log["t"]), *_unit_problems(log)):
        fail(problem)
    rate_hz, jitter = _sampling(log["t"])
    if rate is not None:
        if jitter > MAX_JITTER or abs(rate_hz - rate) > 1e-6 * rate:
            gaps = sampling_gaps(log["t"])
            lost = (f"; {len(gaps)} gap(s) of more than {RESAMPLE_GAP_STEPS:g} samples "
                    f"(from t = {', '.join(f'{a:.2f}' for a, _ in gaps[:3])}"
                    f"{' …' if len(gaps) > 3 else ''} s) left as dropouts" if gaps else "")
            warnings.warn(f"{where}: resampled from {rate_hz:.4g} Hz (jitter "
                          f"{100 * jitter:.3g} %) to {rate:g} Hz{lost}", LogWarning,
                          stacklevel=3)
            log = resample(log, rate)
            if log["t"].size < 2:
                fail(f"too short to resample at {rate:g} Hz")
        return log
    for problem in _sampling_problems(rate_hz, jitter, log["t"]):
        fail(problem)
    return log


def _uniform_grid(start: float, stop: float, rate_hz: float) -> np.ndarray:
    count = int(math.floor((stop - start) * rate_hz * (1 + 1e-12))) + 1
    return start + np.arange(max(count, 0)) / rate_hz


def resample(log: Log, rate_hz: float) -> Log:
    """Resample every column onto a uniform grid by linear interpolation in time.

    Parameters
    ----------
    log : dict of str to numpy.ndarray
        Log with a strictly increasing ``t`` (s).
    rate_hz : float
        New sampling rate, Hz. The grid starts at ``t[0]`` and does not pass ``t[-1]``.

    Returns
    -------
    dict of str to numpy.ndarray
        New log with the same columns.
    """
    time = log["t"]
    grid = _uniform_grid(float(time[0]), float(time[-1]), rate_hz)
    out = {name: grid if name == "t" else np.interp(grid, time, values)
           for name, values in log.items()}
    # A gap in the logging is a dropout, not a straight line between its ends.
    inside = np.zeros(grid.size, dtype=bool)
    for start, end in sampling_gaps(time):
        inside |= (grid > start) & (grid < end)
    if inside.any():
        for name in out:
            if name != "t":
                out[name][inside] = np.nan
    return out


def sampling_gaps(t: np.ndarray) -> list[tuple[float, float]]:
    """The ``(start, end)`` times (s) between consecutive samples more than
    :data:`RESAMPLE_GAP_STEPS` median steps apart: rows the logger lost, which resampling
    leaves as dropouts (NaN) rather than interpolating across."""
    step = np.diff(np.asarray(t, dtype=float))
    if step.size == 0:
        return []
    wide = np.flatnonzero(step > RESAMPLE_GAP_STEPS * float(np.median(step)))
    return [(float(t[i]), float(t[i + 1])) for i in wide]


def _ordered(log: Log) -> Log:
    order = [name for name in _KNOWN_COLUMNS if name in log]
    order += [name for name in log if name not in _KNOWN_COLUMNS]
    return {name: log[name] for name in order}


def check_ranges(log: Mapping[str, np.ndarray], ranges: Iterable[tuple[float, float]]) -> None:
    """Check that time ranges lie inside a log and are long enough for identification.

    Parameters
    ----------
    log : mapping of str to numpy.ndarray
        Log with a ``t`` column, s.
    ranges : iterable of (float, float)
        (start, end) in the log's time, s; each must last at least 2 s.

    Raises
    ------
    LogError
        For the first range that is empty, shorter than 2 s or not inside the log.
    """
    time = np.asarray(log["t"], dtype=np.float64)
    start_log, end_log = float(time[0]), float(time[-1])
    step = float(np.median(np.diff(time))) if time.size > 1 else 0.0
    span = f"the log covers t = {start_log:g}–{end_log:g} s (duration {end_log - start_log:g} s)"
    for start, end in ranges:
        name = f"range [{start:g}, {end:g}] s"
        if not end > start:
            raise LogError(f"{name}: end must be after start")
        if end - start < MIN_RANGE_S:
            raise LogError(f"{name} lasts {end - start:g} s; at least {MIN_RANGE_S:g} s needed")
        tolerance = 0.5 * step
        if start < start_log - tolerance or end > end_log + tolerance:
            raise LogError(f"{name} is outside the log: {span}")
