"""The rule both ``identify`` and ``inspect`` apply to dropouts: a log is cut at its
non-finite samples and where the car is slower than :data:`MIN_DRIVING_SPEED`, and
identification needs a stretch long enough to fit."""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence

import numpy as np

from mpc_share.logs._schema import MIN_RANGE_S

__all__ = ["MIN_DRIVING_SPEED", "default_ident_span", "finite_stretches", "mask_runs",
           "no_stretch_problem"]

MIN_DRIVING_SPEED = 2.0
"""m/s: below walking pace the car is standing, parking or creeping, which no lane-keeping
driver model describes (its terms divide by the speed): such rows are left out like
dropouts, so that a log that starts or stops at a standstill needs no range."""

# A column the identification model treats as zero when a log does not have it.
_ZERO_WHEN_ABSENT = ("gamma_a",)


def mask_runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """The runs of true values of a boolean ``mask``: ``(start, stop)`` indices, stop
    exclusive."""
    edges = np.flatnonzero(np.diff(np.concatenate(([0], np.asarray(mask, dtype=np.int8),
                                                   [0]))))
    return list(zip(edges[::2].tolist(), edges[1::2].tolist(), strict=True))


def default_ident_span(t: np.ndarray) -> tuple[float, float]:
    """The identification range when none is given: the first half of the log, s."""
    t0, t1 = float(t[0]), float(t[-1])
    return t0, 0.5 * (t0 + t1)


def finite_stretches(log: Mapping[str, np.ndarray], columns: Iterable[str],
                     span: tuple[float, float] | None = None,
                     exclude: Sequence[tuple[float, float]] = (),
                     min_s: float = MIN_RANGE_S
                     ) -> tuple[list[tuple[int, int]], list[tuple[float, float]]]:
    """Sample ranges where every one of ``columns`` is finite, inside ``span`` and outside
    the ``exclude`` windows (and, when ``v`` is one of ``columns``, where the car drives:
    ``v ≥`` :data:`MIN_DRIVING_SPEED`).

    Parameters
    ----------
    log : mapping of str to numpy.ndarray
        The log, with a finite, increasing ``t`` (s). ``gamma_a`` counts as zero when the
        log has no such column; any other of ``columns`` must be present.
    columns : iterable of str
        The columns that must be finite.
    span : (float, float), optional
        Time range, s; default the whole log.
    exclude : sequence of (float, float)
        Time windows left out, s.
    min_s : float
        Shortest stretch kept, s.

    Returns
    -------
    (stretches, dropped) : list of (start, stop), list of (float, float)
        ``(start, stop)`` sample indices (stop exclusive) of the stretches at least
        ``min_s`` long, and the ``(start, end)`` times, s, of the shorter ones.
    """
    t = np.asarray(log["t"], dtype=float)
    dt = float(np.median(np.diff(t))) if t.size > 1 else 0.0
    usable = np.isfinite(t)
    if span is not None:
        usable &= (t >= span[0] - 0.5 * dt) & (t <= span[1] + 0.5 * dt)
    for name in dict.fromkeys(columns):
        if name in _ZERO_WHEN_ABSENT and name not in log:
            continue
        usable &= np.isfinite(np.asarray(log[name], dtype=float))
        if name == "v":
            with np.errstate(invalid="ignore"):
                usable &= np.asarray(log[name], dtype=float) >= MIN_DRIVING_SPEED
    for start, end in exclude:
        usable &= ~((t >= start) & (t <= end))
    stretches, dropped = [], []
    for a, b in mask_runs(usable):
        if t[b - 1] - t[a] >= min_s - 0.5 * dt:
            stretches.append((int(a), int(b)))
        else:
            dropped.append((float(t[a]), float(t[b - 1])))
    return stretches, dropped


def no_stretch_problem(log: Mapping[str, np.ndarray], columns: Iterable[str],
                       span: tuple[float, float] | None = None,
                       exclude: Sequence[tuple[float, float]] = ()) -> str | None:
    """Why identification cannot use ``span`` of ``log`` (default: its first half), or None.

    Identification splits its range at dropouts and fits the finite stretches of at least
    ``MIN_RANGE_S`` seconds; without one there is nothing to fit.
    """
    columns = tuple(columns)
    span = default_ident_span(np.asarray(log["t"], dtype=float)) if span is None else span
    stretches, _ = finite_stretches(log, columns, span, exclude)
    if stretches:
        return None
    driving = (f" and a speed of at least {MIN_DRIVING_SPEED:g} m/s"
               if "v" in columns and "v" in log else "")
    return (f"no stretch of at least {MIN_RANGE_S:g} s with finite values{driving} in the "
            f"identification range {span[0]:g}–{span[1]:g} s")
