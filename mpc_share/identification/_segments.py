"""Identification and validation ranges: parsing ``"A:B"`` and splitting logs into
shooting segments (around gaps and excluded windows)."""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from mpc_share._options import option
from mpc_share.identification._model import IdentModel
from mpc_share.identification._shooting import Segment
from mpc_share.logs import (
    EXCLUDED_PREFIX,
    MIN_RANGE_S,
    LogError,
    check_ranges,
    default_ident_span,
    finite_stretches,
    no_stretch_problem,
    resample,
)

__all__ = ["resolve_range", "prepare_logs", "split_segments", "finite_pieces"]

_WARMUP_S = 5.0  # validation simulations start up to this long before the segment
_MIN_SPEED = 0.5  # m/s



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
    track : mpc_share.road.Track, optional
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




def prepare_logs(logs: Sequence[Mapping[str, np.ndarray]], rate: float | None
                 ) -> tuple[list[dict[str, np.ndarray]], float]:
    """Logs as float arrays on one uniform sampling; returns ``(logs, dt)`` (dt in s)."""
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
            raise LogError(f"{where}: non-uniform sampling; pass a resampling rate "
                           f"({option('rate')})")
        steps.append(step)
        prepared.append(data)
    if max(steps) - min(steps) > 1e-6 * min(steps):
        rates = ", ".join(f"{1 / s:g}" for s in steps)
        raise LogError(f"logs are sampled at different rates ({rates} Hz); pass {option('rate')}")
    return prepared, float(np.mean(steps))


def per_log(ranges: Any, count: int, what: str) -> list[tuple[float, float] | None]:
    """One ``(start, end)`` (or None) per log from one range for all or one per log."""
    if ranges is None:
        return [None] * count
    if len(ranges) == 2 and all(isinstance(v, int | float | np.floating) for v in ranges):
        return [(float(ranges[0]), float(ranges[1]))] * count
    ranges = list(ranges)
    if len(ranges) != count:
        raise ValueError(f"{what}: give one range for all logs or one per log ({count})")
    return [None if r is None else (float(r[0]), float(r[1])) for r in ranges]


def _model_columns(log: Mapping[str, np.ndarray], model: IdentModel) -> dict[str, np.ndarray]:
    gamma_a = log.get("gamma_a", np.zeros(log["t"].size))
    return {**log, "gamma_a": gamma_a}


def finite_pieces(log: Mapping[str, np.ndarray], model: IdentModel, span: tuple[float, float],
                  exclude: Sequence[tuple[float, float]] = (), min_s: float = MIN_RANGE_S
                  ) -> tuple[list[tuple[int, int]], list[tuple[float, float]]]:
    """Sample ranges inside ``span`` where every model column is finite and no excluded
    window lies (:func:`mpc_share.logs.finite_stretches`, the rule ``inspect`` applies).

    Returns
    -------
    (pieces, dropped) : list of (start, stop) sample indices of the pieces at least
        ``min_s`` long, and the (start, end) times, s, of the shorter ones left out.
    """
    return finite_stretches(log, (*model.inputs, *model.outputs), span, exclude, min_s)


def _segment(log: dict[str, np.ndarray], index: int, kind: str, rows: slice,
             model: IdentModel, dt: float, scored_from: int = 0) -> Segment:
    where = f"log {index + 1}"
    columns = _model_columns(log, model)
    t = log["t"]
    for name in dict.fromkeys((*model.inputs, *model.outputs)):
        values = columns[name][rows]
        bad = np.flatnonzero(~np.isfinite(values))
        if bad.size:
            raise LogError(f"{where}: column {name!r} has a non-finite value at "
                           f"t = {t[rows][bad[0]]:g} s (fill them: "
                           f"{option('fill', mode='interpolate')} or "
                           f"{option('fill', mode='split')})")
    speed = columns["v"][rows]
    if np.min(speed) < _MIN_SPEED:
        raise LogError(f"{where}: speed below {_MIN_SPEED} m/s in the {kind} range "
                       f"(min {np.min(speed):.3g} m/s); the driver model needs v > 0")
    inputs = np.vstack([columns[name][rows] for name in model.inputs])
    measured = np.vstack([columns[name][rows] for name in model.outputs])
    n = inputs.shape[1]
    delta_dot = np.gradient(columns["delta_sw"][rows], dt) if n > 1 else np.zeros(n)
    # Samples marked for exclusion (clipped, outliers) weigh 0 in the fit.
    left_out = [log.get(EXCLUDED_PREFIX + name) for name in model.outputs]
    weight = (None if all(m is None for m in left_out) else
              np.vstack([np.ones(n) if m is None else 1.0 - np.asarray(m[rows], dtype=float)
                         for m in left_out]))
    return Segment(kind, index, t[rows].copy(), inputs, measured, delta_dot,
                   scored_from=scored_from, weight=weight)


def _missing(log: Mapping[str, np.ndarray], index: int, model: IdentModel) -> None:
    needed = ("t", *model.inputs, *model.outputs)
    missing = [c for c in dict.fromkeys(needed) if c not in log and c != "gamma_a"]
    if missing:
        raise LogError(f"log {index + 1}: missing required column(s): {', '.join(missing)}")


def split_segments(data: list[dict[str, np.ndarray]], ident_range: Any, valid_range: Any,
                   model: IdentModel, dt: float,
                   exclude: Sequence[tuple[int | None, float, float]] = ()):
    """Identification and validation segments of every log, and their ranges (s).

    A range is cut into separate shooting segments wherever a model column is not finite
    (a dropout) or an excluded window lies; pieces shorter than 2 s are left out.

    Parameters
    ----------
    data : list of logs (after :func:`prepare_logs`).
    ident_range, valid_range : one ``(start, end)`` for all logs, one per log, or None
        (first half / second half of each log).
    model : IdentModel.   dt : sample time, s.
    exclude : (log index or None for every log, start s, end s) windows to leave out.

    Returns
    -------
    (segments, validation, ranges, dropped)
        Identification segments, validation segments, the ``(ident, valid)`` ranges per
        log, and the ``(log index, start, end)`` pieces left out for being too short.
    """
    ident_spans = per_log(ident_range, len(data), "identification range")
    valid_spans = per_log(valid_range, len(data), "validation range")
    segments: list[Segment] = []
    validation: list[Segment] = []
    ranges: list[tuple[list[float], list[float] | None]] = []
    dropped: list[tuple[int, float, float]] = []
    for index, log in enumerate(data):
        _missing(log, index, model)
        t0, t1 = float(log["t"][0]), float(log["t"][-1])
        middle = 0.5 * (t0 + t1)
        ident = ident_spans[index] or default_ident_span(log["t"])
        valid = valid_spans[index]
        if valid is None and ident_spans[index] is None:
            valid = (middle, t1)
        elif valid is None and t1 - ident[1] >= 2.0:
            valid = (ident[1], t1)
        windows = [(a, b) for i, a, b in exclude if i is None or i == index]
        for kind, span in (("identification", ident), ("validation", valid)):
            if span is None:
                continue
            try:
                check_ranges(log, [span])
            except LogError as exc:
                raise LogError(f"log {index + 1}: {kind} {exc}") from None
            pieces, short = finite_pieces(log, model, span, windows)
            dropped += [(index, a, b) for a, b in short]
            for start, stop in pieces:
                if kind == "validation":
                    # Warm up on the data before the piece (not scored), within the piece's
                    # finite run, so that the validation simulation forgets its start.
                    first = int(np.searchsorted(log["t"], log["t"][start] - _WARMUP_S
                                                - 0.5 * dt))
                    back, _ = finite_pieces(log, model, (log["t"][first], log["t"][start]),
                                            windows, min_s=0.0)
                    first = back[-1][0] if back and back[-1][1] >= start else start
                    validation.append(_segment(log, index, kind, slice(first, stop), model,
                                               dt, scored_from=start - first))
                else:
                    segments.append(_segment(log, index, kind, slice(start, stop), model, dt))
        if not any(s.log_index == index for s in segments):
            problem = no_stretch_problem(log, (*model.inputs, *model.outputs), ident, windows)
            raise LogError(f"log {index + 1}: {problem}")
        ranges.append((list(ident), None if valid is None else list(valid)))
    return segments, validation, ranges, dropped
