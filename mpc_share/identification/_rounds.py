"""The rounds around one fit: solve, hold the offsets the data cannot separate from the
driver, leave out the windows the model cannot explain, solve again; test whether the log
calls for the offsets at all; and the profile likelihood of single parameters at the
final fit (docs/identification.md)."""

from __future__ import annotations

import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from mpc_share.identification._analysis import Analysis, analyse
from mpc_share.identification._diagnostics import unexplained_windows
from mpc_share.identification._model import AUTO_OFFSETS, MODEL_PARAMS
from mpc_share.identification._offset_test import (
    OFFSET_TEST_LEVEL,
    offset_test,
    without_offsets,
)
from mpc_share.identification._profile import Profile, profile_parameter
from mpc_share.identification._segments import split_segments
from mpc_share.identification._shooting import TIMED_OUT, MultipleShooting, Segment
from mpc_share.identification._statistics import WaldTest
from mpc_share.logs import LogError
from mpc_share.params import DriverParams, ParameterError

__all__ = ["Fit", "FitTimeout", "fit_rounds", "profiles"]

DRIVER_NAMES = tuple(DriverParams.names())
OFFSET_MAX_ITER = 60  # IPOPT iterations of a fit with free offsets before falling back
_ROUNDS = 5  # solves at most: first fit, confounded offsets held, windows excluded, …
WINDOW_PAD_S = 0.5  # s: excluded windows reach this far past what stood out


class FitTimeout(LogError):
    """The fit did not converge within its time budget (a log the model cannot use)."""

    def __init__(self, iterations: int) -> None:
        super().__init__(iterations)
        self.iterations = iterations


def _held_offsets(analysis: Analysis, free_offsets: list[str]
                  ) -> tuple[list[str], list[list[str]]]:
    """Offsets to hold at 0, and the groups of offsets that stand for one another.

    Offsets in a group the data cannot separate from driver parameters are held (their
    values would move the driver's). Offsets confounded only among themselves stay free:
    the data determine their common effect, and the offsets' weak prior
    (:data:`~mpc_share.identification._shooting.OFFSET_PRIOR_RESIDUAL`) its split, which
    the driver parameters hardly depend on (no second solve). They are reported, in
    :data:`AUTO_OFFSETS` order.

    Returns
    -------
    (held, alike) : the offsets confounded with the driver; the groups confounded only
        among themselves.
    """
    held: list[str] = []
    alike: list[list[str]] = []
    for group in analysis.full.groups:
        offsets = [n for n in group if n in free_offsets]
        if offsets and len(offsets) < len(group):
            held += offsets
        elif len(offsets) > 1:
            alike.append(sorted(offsets, key=AUTO_OFFSETS.index))
    return sorted(set(held), key=AUTO_OFFSETS.index), alike


@dataclass
class Fit:
    """One fit and what the rounds around it decided."""

    analysis: Analysis
    problem: MultipleShooting
    estimate: np.ndarray
    solver: dict[str, Any]
    segments: list[Segment]
    validation: list[Segment]
    ranges: list
    dropped: list[tuple[int, float, float]]
    held: list[str]
    windows: list[tuple[int, float, float]]
    nodes: np.ndarray | None = None  # node states (nx, N) of the last solve
    alike: list[list[str]] = field(default_factory=list)  # offsets that stand for each other
    offset_test: WaldTest | None = None  # the joint test of the tested offsets
    dropped_offsets: list[str] = field(default_factory=list)  # not called for: reported at 0

    @property
    def free(self) -> list[int]:
        """Indices into ``MODEL_PARAMS`` of the parameters the fit reports as estimated."""
        dropped = [MODEL_PARAMS.index(n) for n in self.dropped_offsets]
        return [i for i in self.problem.free if i not in dropped]

    def steering_rate(self, log_index: int, t: np.ndarray) -> np.ndarray:
        """The fitted steering rate (rad/s) at the samples ``t`` of one log: the node
        ``delta_dot`` of the identification segments, NaN elsewhere."""
        rate = np.full(t.size, np.nan)
        if self.nodes is None or "delta_dot" not in self.problem.model.states:
            return rate
        row = self.nodes[self.problem.model.states.index("delta_dot")]
        for k, segment in enumerate(self.segments):
            if segment.log_index == log_index:
                at = np.searchsorted(t, segment.t)
                inside = (at < t.size) & (np.abs(t[np.minimum(at, t.size - 1)] - segment.t)
                                          < 1e-9 * max(1.0, float(np.abs(t).max())))
                values = row[self.problem.offsets[k]:self.problem.offsets[k + 1]]
                rate[at[inside]] = values[inside]
        return rate

    def mean_square(self, weight: np.ndarray) -> float:
        """Mean square residual, each output weighted by ``weight`` (1/its unit)."""
        scale = weight / self.problem.output_weight
        return float(np.mean(np.vstack(self.analysis.residuals) ** 2 * scale ** 2))


def _merged(windows: list[tuple[int, float, float]]) -> list[tuple[int, float, float]]:
    """Windows padded by :data:`WINDOW_PAD_S` and merged where they overlap."""
    out: list[list[float]] = []
    for index, a, b in sorted((i, a - WINDOW_PAD_S, b + WINDOW_PAD_S) for i, a, b in windows):
        if out and out[-1][0] == index and a <= out[-1][2]:
            out[-1][2] = max(out[-1][2], b)
        else:
            out.append([index, a, b])
    return [(int(i), float(a), float(b)) for i, a, b in out]


def fit_rounds(data: list[dict[str, np.ndarray]], values: np.ndarray, offsets: list[str], *,
                model, dt: float, fix: Mapping[str, float], bounds, vehicle: np.ndarray,
                ranges, exclude, auto_exclude: bool, progress, max_iter: int,
                tested: Sequence[str] = (), deadline: float | None = None,
                nodes0: np.ndarray | None = None) -> Fit:
    """Solve, then again while the analysis holds confounded offsets or finds windows the
    model cannot explain (at most :data:`_ROUNDS` solves); at the end, the ``tested``
    offsets are kept only where their joint Wald test calls for them (else the fit is
    reported without them, :func:`~mpc_share.identification._offset_test.without_offsets`).

    ``nodes0`` (nx, N), node states of a fit of a related problem over the same samples
    (in ``model``'s state order), starts the first solve there with IPOPT's warm start;
    a warm solve that does not converge is done again from the data.

    Raises
    ------
    FitTimeout
        When a solve reaches ``deadline`` (a :func:`time.process_time` value, s).
    """
    lower, search_lower, upper = bounds
    held: list[str] = []
    alike: list[list[str]] = []
    windows: list[tuple[int, float, float]] = []
    found_raw: list[tuple[int, float, float]] = []
    start = values.copy()
    for _ in range(_ROUNDS):
        estimated = [n for n in DRIVER_NAMES if n not in fix] + [o for o in offsets
                                                                 if o not in held]
        free = [MODEL_PARAMS.index(n) for n in estimated]
        start[free] = np.clip(start[free], search_lower[free], upper[free])
        segments, validation, spans, dropped = split_segments(
            data, ranges[0], ranges[1], model, dt, exclude=list(exclude) + windows)
        free_offsets = [o for o in offsets if o not in held and o in AUTO_OFFSETS]
        problem = MultipleShooting(model, segments, vehicle, dt, free, start)
        # With offsets free a well-excited log converges in a few tens of iterations; one
        # that does not is better served by the fit without them than by a long search.
        limit = min(max_iter, OFFSET_MAX_ITER) if free_offsets else max_iter
        warm = nodes0 if nodes0 is not None and nodes0.shape == (model.nx,
                                                                 problem.n_nodes) else None
        nodes0 = None  # the first solve only
        # A search that stalls with the offsets free is not searched again (the
        # quasi-Newton rescue of the main fit): the fit without them is the way out.
        rescue = not free_offsets
        estimate, nodes, solver_info = problem.solve(start, search_lower, upper, progress,
                                                     limit, deadline, warm, rescue=rescue)
        if warm is not None and not solver_info["success"] and solver_info["status"] != TIMED_OUT:
            estimate, nodes, solver_info = problem.solve(start, search_lower, upper, progress,
                                                         limit, deadline, rescue=rescue)
        if solver_info["status"] == TIMED_OUT:
            raise FitTimeout(solver_info["iterations"])
        if not solver_info["success"] and free_offsets:
            # The offsets may be what keeps a poorly excited log from converging: fall
            # back to the fit without them rather than report a failed one.
            held += free_offsets
            start = values.copy()
            start[[MODEL_PARAMS.index(n) for n in free_offsets]] = 0.0
            continue
        analysis = analyse(problem, estimate, nodes, lower, search_lower, upper)
        newly_held, alike = _held_offsets(analysis, free_offsets)
        if newly_held:
            held += newly_held
            start = estimate.copy()
            start[[MODEL_PARAMS.index(n) for n in newly_held]] = 0.0
            continue
        # Only a converged fit tells a window the model cannot explain from a bad fit.
        found = (unexplained_windows(segments, analysis.simulated, analysis.residuals,
                                     model.outputs)
                 if auto_exclude and solver_info["success"] else [])
        if found:
            # The fit leaned towards the bad stretch, so it may show only in part: look
            # again after each refit, until nothing more stands out.
            found_raw += found
            windows = _merged(found_raw)
            start = values.copy()  # refit from the start: the windows distorted the fit
            continue
        break
    else:  # out of rounds: report the last solve as it is
        analysis = analyse(problem, estimate, nodes, lower, search_lower, upper)
    test, dropped_offsets = None, []
    candidates = [o for o in tested if MODEL_PARAMS.index(o) in problem.free]
    if candidates and solver_info["success"]:
        test = offset_test(analysis, estimate, candidates)
        # An offset at its bound is not small: only a test of all of them can drop them.
        if (test is not None and len(test.names) == len(candidates)
                and test.p_value >= OFFSET_TEST_LEVEL):
            estimate, nodes, analysis = without_offsets(problem, analysis, estimate, nodes,
                                                        candidates, bounds)
            dropped_offsets, alike = candidates, []
    return Fit(analysis, problem, estimate, solver_info, segments, validation, spans,
               dropped, held, windows, nodes, alike, test, dropped_offsets)


class _Spent(Exception):
    """A profile's solve reached the deadline."""


def profiles(profile: str | Sequence[str], fitted: Fit, estimates: dict, fix, bounds,
             max_iter: int, deadline: float | None = None
             ) -> tuple[dict[str, Profile], list[str]]:
    """Profile likelihoods of the requested free parameters at the final fit.

    Returns
    -------
    (profiles, skipped) : the profiles by name; the requested names left without one
        because the solves reached ``deadline`` (a :func:`time.process_time` value, s).
    """
    problem, estimate = fitted.problem, fitted.estimate
    free_names = [MODEL_PARAMS[i] for i in fitted.free]
    if profile == "auto":
        names = [n for n in free_names if n in DRIVER_NAMES
                 and (estimates[n].at_bound or estimates[n].std is None)]
    elif profile == "all":
        names = [n for n in free_names if n in DRIVER_NAMES]
    else:
        names = list(profile)
        unknown = sorted(set(names) - set(free_names))
        if unknown:
            raise ParameterError(f"cannot profile {', '.join(unknown)}: not a free "
                                 f"parameter (free: {', '.join(free_names)})")
    if not names:
        return {}, []
    search_lower, upper = bounds
    # Offsets the fit is reported without stay at 0 in every re-optimisation.
    search_lower, upper = search_lower.copy(), upper.copy()
    dropped = [MODEL_PARAMS.index(n) for n in fitted.dropped_offsets]
    search_lower[dropped] = upper[dropped] = 0.0
    n_res = sum(s.measured.size for s in fitted.segments)
    objective0 = (problem.solve(estimate, search_lower, upper, None, max_iter)[2]["objective"]
                  if dropped else fitted.solver["objective"])
    dof = n_res - len(fitted.free) - problem.model.nx * len(fitted.segments)
    s2 = 2.0 * n_res * objective0 / max(dof, 1)
    profiles = {}
    for name in names:
        i = MODEL_PARAMS.index(name)
        est = estimates[name]
        kappa = ((est.std / est.std_gauss_newton) ** 2
                 if est.std and est.std_gauss_newton else 1.0)

        def loss(theta: float, i: int = i, kappa: float = kappa) -> float:
            if deadline is not None and time.process_time() >= deadline:
                raise _Spent  # no solve is started past the budget
            lo, hi = search_lower.copy(), upper.copy()
            lo[i] = hi[i] = theta
            start = estimate.copy()
            start[i] = theta
            _, _, info = problem.solve(start, lo, hi, None, max_iter, deadline)
            if info["status"] == TIMED_OUT:
                raise _Spent
            return max(2.0 * n_res * (info["objective"] - objective0), 0.0) / (s2 * kappa)

        try:
            profiles[name] = profile_parameter(name, float(estimate[i]), est.std,
                                               float(search_lower[i]), float(upper[i]), loss)
        except _Spent:
            return profiles, [n for n in names if n not in profiles]
    return profiles, []


