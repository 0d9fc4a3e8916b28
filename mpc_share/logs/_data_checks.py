"""Checks of a log's channels before identification (``inspect`` and ``identify``).

Each check looks at the samples alone, with no driver model, so that it holds whatever
the driver does:

- *spikes*: samples that stand out of a running median by many times the channel's
  robust noise scale (and by a share of its spread); repaired by linear interpolation;
- *clipping*: flat tops at a channel's extremes (several runs of samples sitting exactly
  on its maximum or minimum); the clipped samples are left out of the fit;
- *still channels*: a channel that does not move at all over the log (a field the logger
  did not record, written as a constant; a mapping that points at the wrong one) —
  refused, naming the column, before the other checks read a scale or a sign into it;
- *frozen stretches*: a channel that stops changing for a stretch and jumps when it
  starts again (a logger that writes zeros, or the last value, while a message is missing):
  a dropout, set to NaN, so the fit splits the range there instead of fitting a
  driver to values nobody measured;
- *held samples*: a channel updated at a slower rate and held in between (a camera at its
  own frame rate); the held values are replaced by interpolation between the frames, which
  removes the hold's average delay of ``(hold − 1)/2`` samples (a delay identification
  would otherwise take for the driver's ``tau_p``);
- *sign conventions*: the far-point angle, the steering angle, the driver torque and the
  aligning torque rise and fall together in lane keeping (the driver steers towards the
  road, the column's torque balance); a channel whose rank correlation with all the others
  is negative is flipped — refused, naming the column and the mapping fix;
- *units*: besides the magnitude limits of :func:`~mpc_share.logs.read_log` (angles above
  a quarter turn), the ratios of spreads between channels that the column balance and the
  driver's steering tie together (degrees read as radians make a factor of 57).

:func:`check_data` returns the findings; :func:`repair_data` applies the repairs.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

from mpc_share.logs._schema import LogError
from mpc_share.logs._spikes import spike_rows
from mpc_share.logs._stretches import mask_runs
from mpc_share.logs._validation import _unit_problems

__all__ = ["DataFinding", "EXCLUDED_PREFIX", "check_data", "data_problem", "repair_data",
           "still_channels"]

# Not the assist torque: its saturation, steps and holds are what the column received.
CHECKED_COLUMNS = ("theta_near", "theta_far", "delta_sw", "gamma_d", "gamma_s")
SIGN_COLUMNS = ("theta_far", "delta_sw", "gamma_d", "gamma_s")
EXCLUDED_PREFIX = "excluded:"
"""A log key ``excluded:NAME`` (boolean per sample) marks samples of column ``NAME`` that
the fit leaves out (a clipped output)."""

CLIP_MIN_RUNS = 3  # separate flat runs exactly at an extreme that make a clipped channel
CLIP_MIN_SAMPLES = 10
CLIP_DEPARTURE = 0.1  # share of the spread a channel leaves an extreme by between excursions
HOLD_MIN_REPEATED = 0.4  # share of samples equal to their predecessor
HOLD_REGULAR = 0.25  # largest coefficient of variation of the run lengths of a hold
# A held channel with sensor noise added after the hold repeats no value exactly: its
# steps all fall on one phase of the hold period, where the other phases carry only the
# noise's differences.
HOLD_MAX = 25  # samples: the longest hold looked for (a 4 Hz sensor in a 100 Hz log)
HOLD_PHASE_RATIO = 2.0  # the steps' phase against the next strongest, median |difference|
HOLD_MIN_PERIODS = 50  # hold periods a channel needs for the phase test
FROZEN_MIN_SAMPLES = 10  # identical samples a frozen stretch lasts at least ...
FROZEN_JUMP = 6.0  # ... bounded by a jump this many times the channel's typical step
SIGN_MIN_RHO = 0.3  # rank correlations weaker than this decide nothing about a sign
UNIT_RATIO = 15.0  # spreads further apart than this from their expected ratio: units
# Expected spread ratios: std(delta_sw)/std(theta_far) ~ the driver's far-point gain
# (Kp about 2-5); std(gamma_d)/std(gamma_s) ~ 1 (the column balance); std(theta_near)/
# std(theta_far) ~ 0.5.
_RATIOS = (("delta_sw", "theta_far", 3.0), ("gamma_d", "gamma_s", 1.0),
           ("theta_near", "theta_far", 0.5))
_UNIT_HINT = {"theta_near": 'unit = "deg"', "theta_far": 'unit = "deg"',
              "delta_sw": 'unit = "deg"', "gamma_d": "scale = …", "gamma_s": "scale = …"}


@dataclass(frozen=True)
class DataFinding:
    """One finding of :func:`check_data`.

    Attributes
    ----------
    code : {"still", "spikes", "clipped", "frozen", "held", "sign", "units"}
    column : str
        The log column concerned.
    message : str
        One sentence for a person.
    fatal : bool
        The log cannot be identified as it is (a still channel, a flipped sign, wrong
        units).
    rows : numpy.ndarray of int
        Samples concerned (spikes, clipped, frozen), indices into the log.
    hold : int
        Typical number of samples a held value lasts (``held``), else 1.
    phase : int
        For a held channel with noise on top (no exact repeats): the sample indices
        ``phase + k·hold`` are those where a new value starts; -1 when the repeats are
        exact (the updates are where the value changes).
    """

    code: str
    column: str
    message: str
    fatal: bool = False
    rows: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=int))
    hold: int = 1
    phase: int = -1

    def to_dict(self, t: np.ndarray | None = None) -> dict:
        """Plain form for the result file: code, column, message, samples and their
        times (s, at most 50)."""
        out = {"code": self.code, "column": self.column, "message": self.message,
               "samples": int(self.rows.size)}
        if t is not None and self.rows.size:
            out["times_s"] = [round(float(t[k]), 3) for k in self.rows[:50]]
        if self.code == "held":
            out["hold_samples"] = self.hold
        if self.code == "frozen" and t is not None and self.rows.size:
            # Stretches, not samples, are what a reader looks for: [start s, end s].
            first, last = _stretch_ends(self.rows)
            out["stretches_s"] = [[round(float(t[a]), 3), round(float(t[b]), 3)]
                                  for a, b in zip(first[:50], last[:50], strict=True)]
        return out


def _stretch_ends(rows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """First and last index of each stretch of consecutive ``rows`` (sorted, non-empty)."""
    breaks = np.flatnonzero(np.diff(rows) > 1)
    return (rows[np.concatenate(([0], breaks + 1))],
            rows[np.concatenate((breaks, [rows.size - 1]))])


def _clipped(x: np.ndarray) -> np.ndarray:
    """Indices of samples on a flat top at the channel's maximum or minimum."""
    found = []
    spread = float(np.ptp(x))
    if not spread > 0:
        return np.zeros(0, dtype=int)
    for extreme in (np.max(x), np.min(x)):
        if abs(extreme) <= 1e-12 * spread:
            continue  # a channel resting at 0 is off, not clipped
        at = np.abs(x - extreme) <= 1e-9 * (abs(extreme) + spread)
        runs = [(a, b) for a, b in mask_runs(at) if b - a >= 2]
        # Separate excursions: the channel leaves the extreme by a share of its spread in
        # between (a quantised peak bobbing on its top level is one excursion).
        away = np.abs(x - extreme) > CLIP_DEPARTURE * spread
        excursions = 1 + sum(bool(away[b0:a1].any()) for (_, b0), (a1, _) in
                             zip(runs, runs[1:], strict=False))
        if (runs and excursions >= CLIP_MIN_RUNS
                and sum(b - a for a, b in runs) >= CLIP_MIN_SAMPLES):
            found += [np.arange(a, b) for a, b in runs]
    return np.concatenate(found) if found else np.zeros(0, dtype=int)


def _frozen(x: np.ndarray) -> np.ndarray:
    """Indices of samples in frozen stretches of a finite channel.

    A stretch of at least :data:`FROZEN_MIN_SAMPLES` identical values, entered or left by
    a jump of more than :data:`FROZEN_JUMP` times the channel's typical step (the median
    of its non-zero sample-to-sample changes). A quantised channel rests on one level for
    a while too, but leaves it by one quantum; a noise-free channel resting at zero (a
    simulator before the first bend) leaves it smoothly. A stretch at the channel's
    extreme is left to the clipping check.
    """
    step = np.abs(np.diff(x))
    moving = step[step > 0]
    if moving.size < 10:
        return np.zeros(0, dtype=int)
    typical = float(np.median(moving))
    same = np.concatenate(([False], step == 0))  # equal to the sample before
    lo, hi = float(np.min(x)), float(np.max(x))
    found = []
    for a, b in mask_runs(same):
        start = a - 1  # the run's first value is the sample before the first repeat
        if b - start < FROZEN_MIN_SAMPLES or x[start] in (lo, hi):
            continue
        jump = max(step[start - 1] if start > 0 else 0.0, step[b - 1] if b < x.size else 0.0)
        if jump > FROZEN_JUMP * typical:
            found.append(np.arange(start, b))
    return np.concatenate(found) if found else np.zeros(0, dtype=int)


def _hold(x: np.ndarray) -> int:
    """Typical length (samples) of a held value, 1 when the channel is not held."""
    if x.size < 20:
        return 1
    repeated = float(np.mean(np.diff(x) == 0))
    if repeated < HOLD_MIN_REPEATED:
        return 1
    starts = np.flatnonzero(np.concatenate(([True], np.diff(x) != 0)))
    lengths = np.diff(starts)
    if lengths.size < 10:
        return 1  # a constant channel is not a held one
    # A sensor at its own rate gives runs of one length (or two neighbouring ones when
    # the rates are not multiples); quantisation gives runs of any length.
    typical = float(np.mean(lengths))
    regular = float(np.std(lengths)) / typical
    return int(round(typical)) if typical >= 1.8 and regular <= HOLD_REGULAR else 1


def _phase_hold(x: np.ndarray) -> tuple[int, int]:
    """Hold length and phase of a channel held between updates and noisy on top.

    ``x`` is the whole channel (NaN at dropouts, so that sample indices keep their
    phase). For each candidate hold ``h`` the median size of the sample differences is
    taken per phase ``k mod h``: a held channel's steps sit on one phase, far above the
    next strongest (:data:`HOLD_PHASE_RATIO`), in the medians and in the means of the
    differences clipped at their 99th percentile (a quantised channel's medians, whole
    steps or 0, can single out a phase by chance; its means cannot). A multiple of the
    true hold has two such phases, a divisor passes too: the longest passing hold is the
    one.

    Returns
    -------
    (hold, phase) : samples a value lasts and the index of the first update modulo the
        hold; ``(1, -1)`` when the channel is not held.
    """
    d = np.diff(x)
    found = (1, -1)
    # The differences clipped at their 99th percentile: a spike's two steps count as
    # large, not as huge, in the phase means below.
    magnitude = np.abs(d)
    if not np.isfinite(magnitude).any():
        return found
    clipped = np.minimum(magnitude, np.nanpercentile(magnitude, 99.0))
    for h in range(2, HOLD_MAX + 1):
        n = (d.size // h) * h
        if n < HOLD_MIN_PERIODS * h:
            break
        block = d[:n].reshape(-1, h)
        valid = np.isfinite(block)
        counts = valid.sum(axis=0)
        if counts.min() < HOLD_MIN_PERIODS:
            continue
        # Medians, not mean squares: a spike's two steps would make a phase of their own.
        size = np.nanmedian(np.abs(block), axis=0)
        order = np.sort(size)
        # A quantised channel's medians are whole steps or 0, so that one phase may have
        # a median of one step and every other of 0 by chance: its steps must also
        # stand out in the phase means of the clipped differences, on the same phase.
        mean = np.nanmean(clipped[:n].reshape(-1, h), axis=0)
        by_mean = np.sort(mean)
        if (order[-1] > HOLD_PHASE_RATIO * order[-2]
                and by_mean[-1] > HOLD_PHASE_RATIO * by_mean[-2]
                and np.argmax(mean) == np.argmax(size)):
            # a step between samples j and j + 1 starts a new value at j + 1
            found = (h, (int(np.argmax(size)) + 1) % h)
    return found


def _rank(x: np.ndarray) -> np.ndarray:
    order = np.argsort(x, kind="stable")
    ranks = np.empty(x.size)
    ranks[order] = np.arange(x.size)
    return ranks


def _sign_message(name: str, others: Sequence[str]) -> str:
    return (f"column {name!r} has the opposite sign convention to {', '.join(others)} (its "
            f"rank correlation with each is negative): flip it with sign = -1 in its "
            f"[columns.{name}] table of a --map file (docs/column-mappings.md)")


def _sign_findings(log: Mapping[str, np.ndarray]) -> list[DataFinding]:
    names = [c for c in SIGN_COLUMNS if c in log]
    if len(names) < 3:
        return []
    columns = {c: np.asarray(log[c], dtype=float) for c in names}
    if "gamma_s" in columns and "gamma_a" in log:
        # With an assist, the driver torque balances the aligning torque less the assist.
        columns["gamma_s"] = columns["gamma_s"] - np.asarray(log["gamma_a"], dtype=float)
    finite = np.all([np.isfinite(columns[c]) for c in names], axis=0)
    if finite.sum() < 100:
        return []
    ranks = np.array([_rank(columns[c][finite]) for c in names])
    rho = np.corrcoef(ranks)
    strong = np.abs(rho) >= SIGN_MIN_RHO
    np.fill_diagonal(strong, False)
    negative = strong & (rho < 0)
    if not negative.any():
        return []
    for k, name in enumerate(names):
        flip = np.ones(len(names))
        flip[k] = -1.0
        if not (strong & (rho * np.outer(flip, flip) < 0)).any():
            return [DataFinding("sign", name, _sign_message(
                name, [n for n in names if n != name]), fatal=True)]
    pairs = [f"{names[i]}/{names[j]}" for i in range(len(names))
             for j in range(i + 1, len(names)) if negative[i, j]]
    return [DataFinding(
        "sign", names[0], f"the sign conventions of the columns disagree ({', '.join(pairs)} "
        "are anti-correlated): left must be positive in every angle and torque; fix the "
        "flipped columns with sign = -1 in a --map file (docs/column-mappings.md)",
        fatal=True)]


def _unit_findings(log: Mapping[str, np.ndarray]) -> list[DataFinding]:
    found = [DataFinding("units", "", problem, fatal=True) for problem in _unit_problems(log)]
    if found:
        return found
    spread = {}
    for name in {n for pair in _RATIOS for n in pair[:2]}:
        if name in log:
            x = np.asarray(log[name], dtype=float)
            x = x[np.isfinite(x)]
            # a channel constant but for rounding has no scale to compare
            spread[name] = float(np.std(x)) if x.size > 10 and not _still(x) else 0.0
    for a, b, expected in _RATIOS:
        if not (spread.get(a, 0.0) > 0 and spread.get(b, 0.0) > 0):
            continue
        ratio = spread[a] / spread[b] / expected
        if 1.0 / UNIT_RATIO <= ratio <= UNIT_RATIO:
            continue
        # The larger spread is the one in smaller units (degrees for radians).
        name = a if ratio > 1 else b
        found.append(DataFinding(
            "units", name, f"column {name!r} is {max(ratio, 1 / ratio):.3g} times "
            f"{'larger' if ratio > 1 else 'smaller'} than {(b if name == a else a)!r} "
            "allows in lane keeping: wrong units? map it with "
            f"{_UNIT_HINT[name]} in a --map file (docs/column-mappings.md)", fatal=True))
        break
    return found


def _still(x: np.ndarray) -> bool:
    """No sample departs from the others beyond floating-point rounding."""
    return bool(np.std(x) <= 1e-9 * float(np.max(np.abs(x), initial=0.0)))


def still_channels(log: Mapping[str, np.ndarray],
                   columns: Sequence[str] = CHECKED_COLUMNS) -> list[DataFinding]:
    """The ``columns`` of ``log`` that do not move over the whole log (fatal findings).

    A constant visual angle, steering angle or torque is no measurement: the logger wrote
    a default for a field it did not record, or a mapping points at another field. Read
    as data it makes every later check blame something else (a speed in km/h, units, a
    fit that does not converge), so it is named first.
    """
    found = []
    for name in columns:
        if name not in log:
            continue
        x = np.asarray(log[name], dtype=float)
        x = x[np.isfinite(x)]
        if x.size < 2 or not _still(x):
            continue
        unit = "N·m" if name.startswith("gamma") else "rad"
        hint = ("; a log without the aligning torque leaves the column out and gives "
                "beta and r, from which it is derived" if name == "gamma_s" else "")
        if name == "theta_far" and x[0] == 0.0:
            # What prepare derives on a road without bends: no tangent point in view.
            hint = ("; or the road is straight throughout (no tangent point in view, the "
                    "far angle is 0 by definition): a drive without bends cannot show how "
                    "the driver anticipates them")
        found.append(DataFinding(
            "still", name, f"column {name!r} does not move (constant at {x[0] + 0.0:.4g} {unit} "
            "over the whole log): the logger did not record it, or the mapping points at "
            f"another field (docs/column-mappings.md){hint}", fatal=True))
    return found


def check_data(log: Mapping[str, np.ndarray],
               columns: Sequence[str] = CHECKED_COLUMNS) -> list[DataFinding]:
    """Check a log's channels for still channels, spikes, clipping, held samples, signs
    and units.

    Parameters
    ----------
    log : mapping of str to numpy.ndarray
        A log in the documented format (docs/log-format.md), SI units.
    columns : sequence of str
        The channels the caller uses, which must not be still (a channel left out may
        be: a driver torque nobody logged when only the steering angle is fitted).

    Returns
    -------
    list of DataFinding
        Fatal ones (still channels alone; else units, signs) first.

    Examples
    --------
    >>> import numpy as np
    >>> t = np.arange(0.0, 60.0, 0.01)
    >>> x = 0.1 * np.sin(0.5 * t)
    >>> held = x[(np.arange(t.size) // 4) * 4]   # a camera at 25 Hz in a 100 Hz log
    >>> [(f.code, f.column, f.hold) for f in check_data({"t": t, "theta_far": held})]
    [('held', 'theta_far', 4)]
    """
    still = still_channels(log, columns)
    if still:
        return still  # a scale, a sign or a spike read into a constant would mislead
    found: list[DataFinding] = []
    t = np.asarray(log["t"], dtype=float) if "t" in log else None
    for name in CHECKED_COLUMNS:
        if name not in log:
            continue
        x = np.asarray(log[name], dtype=float)
        finite = np.flatnonzero(np.isfinite(x))
        if finite.size < 20 or not np.ptp(x[finite]) > 0:
            continue
        values = x[finite]
        hold, phase = _hold(values), -1
        if hold == 1:
            hold, phase = _phase_hold(x)
        if hold > 1:
            rate = "" if t is None else (f" (about {1.0 / (hold * np.median(np.diff(t))):.3g}"
                                         " Hz)")
            how = "changes" if phase < 0 else "steps (beyond its noise)"
            found.append(DataFinding(
                "held", name, f"column {name!r} {how} only every {hold} samples{rate}: "
                f"a slower sensor held between updates, which delays it by about "
                f"{(hold - 1) / 2:g} samples; interpolated between its updates", hold=hold,
                phase=phase))
            continue  # a held channel's steps are not spikes, its plateaus not clipping
        stuck = _frozen(values)
        if stuck.size:
            frozen = finite[stuck]
            starts, _ = _stretch_ends(frozen)
            found.append(DataFinding(
                "frozen", name, f"column {name!r} is frozen in {starts.size} stretch(es) "
                f"of {frozen.size} samples{_times(t, starts)} (identical values ended by a "
                "jump: a dropout written as a value); treated as a dropout", rows=frozen))
            # The other checks see the channel as if the stretches had been measured.
            others = np.setdiff1d(np.arange(values.size), stuck)
            values = values.copy()
            values[stuck] = np.interp(stuck, others, values[others])
        clipped = finite[_clipped(values)]
        if clipped.size:
            found.append(DataFinding(
                "clipped", name, f"column {name!r} sits at its extremes in "
                f"{clipped.size} samples (flat tops: a sensor at the end of its range); "
                "those samples are left out", rows=clipped))
        spikes = finite[spike_rows(values)]
        if spikes.size:
            found.append(DataFinding(
                "spikes", name, f"column {name!r} has {spikes.size} spike sample(s)"
                f"{_times(t, spikes)}; replaced by interpolation from their neighbours",
                rows=spikes))
    # Signs and units on the repaired channels: a spike is no unit.
    repaired = _repaired(log, found) if "t" in log else log
    return _unit_findings(repaired) + _sign_findings(repaired) + found


def _times(t: np.ndarray | None, rows: np.ndarray) -> str:
    """`` at t = …`` for the first few of ``rows`` (empty without a time column)."""
    if t is None:
        return ""
    return " at t = " + ", ".join(f"{t[k]:.2f}" for k in rows[:5]) + (
        " …" if rows.size > 5 else "") + " s"


def data_problem(findings: list[DataFinding]) -> str | None:
    """The first fatal finding's message (what makes the log unusable), or None."""
    return next((f.message for f in findings if f.fatal), None)


def repair_data(log: Mapping[str, np.ndarray], findings: list[DataFinding],
                outputs: tuple[str, ...] = ("gamma_d", "delta_sw")) -> dict[str, np.ndarray]:
    """The log with the non-fatal findings repaired.

    Spikes are interpolated from their neighbours, held channels interpolated between
    their updates, frozen stretches become NaN (dropouts). Clipped samples of an
    ``outputs`` column are marked in ``excluded:NAME`` (left out of the fit, the column's
    other samples kept); in another column they become NaN (a dropout: the fit splits the
    range there).

    Raises
    ------
    LogError
        On a fatal finding.
    """
    problem = data_problem(findings)
    if problem:
        raise LogError(problem)
    return _repaired(log, findings, outputs)


def _repaired(log: Mapping[str, np.ndarray], findings: list[DataFinding],
              outputs: tuple[str, ...] = ("gamma_d", "delta_sw")) -> dict[str, np.ndarray]:
    out = {name: np.asarray(values, dtype=float) for name, values in log.items()}
    t = out["t"]
    for finding in findings:
        if finding.fatal:
            continue
        x = out[finding.column].copy()
        finite = np.isfinite(x)
        if finding.code == "held" and finding.phase >= 0:
            # Each update's value is the mean of its held samples (the noise averaged).
            rows = np.flatnonzero(finite)
            first = np.arange(finding.phase, x.size, finding.hold)
            frame = (np.arange(x.size) - finding.phase) // finding.hold
            sums = np.bincount(frame[rows] + 1, weights=x[rows], minlength=first.size + 1)
            counts = np.bincount(frame[rows] + 1, minlength=first.size + 1)
            starts = first[counts[1:] > 0]
            means = sums[1:][counts[1:] > 0] / counts[1:][counts[1:] > 0]
            x[rows] = np.interp(t[rows], t[starts], means)
        elif finding.code == "held":
            rows = np.flatnonzero(finite)
            values = x[rows]
            starts = rows[np.concatenate(([True], np.diff(values) != 0))]
            x[rows] = np.interp(t[rows], t[starts], x[starts])
        elif finding.code == "frozen":
            x[finding.rows] = math.nan  # a dropout: the fit splits the range here
        elif finding.code == "spikes":
            bad = np.zeros(x.size, dtype=bool)
            bad[finding.rows] = True
            good = finite & ~bad
            x[bad] = np.interp(t[bad], t[good], x[good])
        elif finding.code == "clipped":
            bad = np.zeros(x.size, dtype=bool)
            for shift in (-1, 0, 1):  # the samples next to a flat top are near the limit
                bad[np.clip(finding.rows + shift, 0, x.size - 1)] = True
            if finding.column in outputs:
                key = EXCLUDED_PREFIX + finding.column
                out[key] = out.get(key, np.zeros(x.size, dtype=bool)) | bad
                continue
            x[bad] = math.nan
        out[finding.column] = x
    return out
