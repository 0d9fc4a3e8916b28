"""Model adequacy checks that do not depend on knowing what is wrong.

Checks run after every fit (docs/identification.md):

- **Residual–input independence.** If the model describes the driver, what it leaves
  unexplained is noise, independent of the *past* inputs (the visual angles). In closed
  loop the residual is coloured (the motor noise goes through the neuromuscular lag) and
  the inputs depend on past noise, so raw correlations mean nothing; both are first
  prewhitened by their own autoregressive model (order :data:`AR_ORDER`, least squares),
  after which the residual's innovations are independent of the inputs' past whatever the
  noise's colour. The statistic ``n·Σ_{l=1..L} ρ(l)²`` of each output and input (lags up
  to :data:`MAX_LAG_S`) is χ²(L) under adequacy; the check fires at the level
  :data:`XCORR_LEVEL`, Bonferroni-corrected over the pairs.
- **Cross-validation inside the log.** The driver is re-estimated on
  :data:`N_WINDOWS` disjoint time windows of the identification data and on windows as
  long of the validation data (warm-started from the whole-log optimum). Where the model
  holds, the window estimates scatter about as their intervals allow: a window holding a
  share ``q`` of the identification data's information on a parameter scatters about
  ``1/√q`` times the whole-log standard error (:func:`_information_shares`). Two sets
  are tested: the identification windows, which see what the fit saw, and all of them,
  which see what changes over the whole log (a drifting offset or gain). A parameter
  whose windows spread more (:data:`WIDEN_RATIO`) in either set gets the interval the
  windows support — the jackknife over the windows,
  ``θ ± t_{K−1}·ratio·σ`` — where that is wider than the Wald one; far more
  (:data:`WARN_RATIO`) and a warning names it too. Drifting drivers, structural mismatch
  and motor noise the noise model does not describe show up here. A short window
  separates some parameters less well than its share of the data says (Kp, Kc and Kr
  need the speed to vary), which is why the warning's threshold is far above the
  widening's. A log too short for :data:`N_WINDOWS` identification windows of
  :data:`MIN_WINDOW_S` splits its identification and validation data together (two or
  three windows, one set).
- **Missing dynamics** (:func:`dynamics_check`): a score test of a time shift and a
  further lag of the outputs, which widens the intervals of what they would move.
- **Pull beyond a bound** (:func:`bound_checks`): a score test of releasing each driver
  parameter the fit left on a bound (tau_p at 0 with the visual angles logged late).
"""

from __future__ import annotations

import math
import pickle
from collections.abc import Sequence
from dataclasses import dataclass, field, replace

import numpy as np

from mpc_share.identification._analysis import Analysis, weighted_sensitivities
from mpc_share.identification._model import MODEL_PARAMS, NUISANCE, PARAM_SCALE
from mpc_share.identification._result import IdentWarning, ParamEstimate
from mpc_share.identification._shooting import (
    MultipleShooting,
    Segment,
    initial_states,
    refit_tasks,
    refits_shared,
    run_refits,
)
from mpc_share.identification._statistics import (
    chi2_sf,
    information,
    score_covariance,
    wald_test,
)
from mpc_share.params import DriverParams

__all__ = ["AR_ORDER", "MAX_LAG_S", "N_WINDOWS", "BoundCheck", "DynamicsCheck", "WindowCheck",
           "XcorrCheck", "nuisance_free", "input_correlation", "window_check", "dynamics_check",
           "dynamics_widened", "bound_checks", "adequacy_warnings"]

DRIVER_NAMES = tuple(DriverParams.names())
Z95 = 1.959963984540054
AR_ORDER = 20  # prewhitening order (0.2 s at 100 Hz: the neuromuscular colour)
MAX_LAG_S = 0.5  # s: input lags tested (the driver's reaction and lead times)
XCORR_LEVEL = 0.01  # family-wise false-alarm level of the correlation test
XCORR_INPUTS = ("theta_near", "theta_far")
N_WINDOWS = 3
MIN_WINDOW_S = 15.0  # s: parts shorter than this are not fitted (they separate too little)
MAX_OVERLAP_S = 1.0  # s: validation data overlapping the identification range this long stay out
# The windows' spread over (whole-log standard error)/√q. A short window separates Kp,
# Kc and Kr less well than its share of the data says, so clean logs reach several times
# the Gaussian ratio there (docs/identification.md): beyond WIDEN_RATIO the interval
# becomes the windows' one, and only beyond WARN_RATIO a warning names the parameter.
WIDEN_RATIO = 2.0
WARN_RATIO = 8.0
# A widened interval this wide (half-width over the estimate) already says the parameter
# is poorly determined, as an unidentifiable one is reported: no warning is added.
WARN_MAX_REL = 0.5
WINDOW_MAX_ITER = 60
DYNAMICS_LEVEL = 0.01  # false-alarm level of the missing-dynamics test
SHIFT_RATIO = 1.0  # standard errors: a parameter the missing dynamics move this far
# When the test fires, each side of an interval grows by this many times the parameter's
# one-step shift: the extension is one of many the truth may take, and its first-order
# shift under-states how far a fuller model moves the estimate (docs/identification.md).
MODEL_ERROR_FACTOR = 2.0
# Standard errors of shift beyond which a warning names the parameter: the model's
# error dominates its interval (calibrated on clean logs, docs/identification.md).
DYNAMICS_WARN_RATIO = 8.0
# False-alarm level of the test that the data pull a parameter beyond the bound it sits
# on (one-sided): on clean logs that parameter's true value is the bound or inside, and
# the pull is noise (docs/identification.md).
BOUND_LEVEL = 1e-3
POOR_FIT = 50.0  # %: an identification fit below this is poor
FIT_GAP = 15.0  # points: validation fit this far below identification fit


_T975 = (12.706204736, 4.302652730, 3.182446305, 2.776445105, 2.570581836, 2.446911851,
         2.364624252, 2.306004135, 2.262157163, 2.228138852)
"""97.5 % quantiles of Student's t with 1 … 10 degrees of freedom."""


def _t_quantile_975(dof: int) -> float:
    """The 97.5 % quantile of Student's t with ``dof`` degrees of freedom: from a table up
    to 10 (the windows' counts), else scipy's, imported only then (scipy.stats takes
    about a second to import, more than the window refits themselves)."""
    if 1 <= dof <= len(_T975):
        return _T975[dof - 1]
    from scipy import stats

    return float(stats.t.ppf(0.975, dof))


def _ar_filter(x: np.ndarray, order: int) -> np.ndarray:
    """Innovations of ``x`` under its least-squares AR(``order``) model (length n − order)."""
    x = x - x.mean()
    n = x.size
    lagged = np.column_stack([x[order - k - 1:n - k - 1] for k in range(order)])
    target = x[order:]
    coef, *_ = np.linalg.lstsq(lagged, target, rcond=None)
    return target - lagged @ coef


@dataclass(frozen=True)
class XcorrCheck:
    """Residual–input independence of one output and input: statistic, dof, p-value."""

    output: str
    input: str
    statistic: float
    dof: int
    p_value: float


def input_correlation(segments: Sequence[Segment], residuals: Sequence[np.ndarray],
                      outputs: Sequence[str], inputs: Sequence[str], dt: float
                      ) -> list[XcorrCheck]:
    """The prewhitened residual–past-input correlation test of every output and input.

    Each segment is prewhitened on its own; the cross-correlations are pooled over the
    segments (their products summed, each series normalised over all of them).
    """
    lags = max(1, int(round(MAX_LAG_S / dt)))
    found = []
    for o, out_name in enumerate(outputs):
        for in_name in XCORR_INPUTS:
            if in_name not in inputs:
                continue
            j = list(inputs).index(in_name)
            sums = np.zeros(lags)
            n_total, e_sq, u_sq = 0, 0.0, 0.0
            for segment, r in zip(segments, residuals, strict=True):
                if segment.t.size < 4 * (AR_ORDER + lags):
                    continue
                e = _ar_filter(r[:, o], AR_ORDER)
                u = _ar_filter(segment.inputs[j], AR_ORDER)
                n = e.size
                sums += np.array([e[lag:] @ u[:n - lag] for lag in range(1, lags + 1)])
                n_total += n
                e_sq += float(e @ e)
                u_sq += float(u @ u)
            if n_total == 0 or not (e_sq > 0 and u_sq > 0):
                continue
            rho = sums / math.sqrt(e_sq * u_sq)
            statistic = float(n_total * np.sum(rho ** 2))
            found.append(XcorrCheck(out_name, in_name, statistic, lags,
                                    chi2_sf(statistic, lags)))
    return found


@dataclass(frozen=True)
class WindowCheck:
    """The driver re-estimated on disjoint windows of the identification data and of the
    validation data.

    Attributes
    ----------
    windows : list of (start, end) times, s (of the first log's segments, or all).
    estimates : dict of parameter name to list of window estimates.
    statistic, p_value : dict of parameter name to the ratio of the windows' spread to
        what the whole-log standard error allows (``σ/√q`` for a window with a share
        ``q`` of the identification data's information), and the p-value of that ratio under a
        Gaussian estimate; of the set of windows (:class:`WindowPlan`) with the larger
        ratio.
    widened : parameters whose reported interval became the windows' one.
    relative_width : dict of parameter name to the half-width of its widened interval
        over its estimate.
    warned : those of them whose windows disagree beyond :data:`WARN_RATIO`.
    """

    windows: list[tuple[float, float]]
    estimates: dict[str, list[float]]
    statistic: dict[str, float]
    p_value: dict[str, float]
    widened: list[str]
    relative_width: dict[str, float] = field(default_factory=dict)

    @property
    def warned(self) -> list[str]:
        """The widened parameters whose spread ratio exceeds :data:`WARN_RATIO` and
        whose widened interval is still narrower than :data:`WARN_MAX_REL` either side."""
        return [n for n in self.widened if self.statistic[n] > WARN_RATIO
                and self.relative_width.get(n, 0.0) <= WARN_MAX_REL]

    def to_dict(self) -> dict:
        """Plain form for the result file."""
        return {"windows_s": [[round(a, 3), round(b, 3)] for a, b in self.windows],
                "estimates": {k: [float(f"{v:.6g}") for v in vs]
                              for k, vs in self.estimates.items()},
                "p_value": {k: float(f"{v:.4g}") for k, v in self.p_value.items()},
                "ratio": {k: float(f"{v:.4g}") for k, v in self.statistic.items()},
                "widened": list(self.widened),
                "relative_width": {k: float(f"{v:.4g}") for k, v in self.relative_width.items()}}


def _rows(segment: Segment, rows: slice) -> Segment:
    """The samples ``rows`` of ``segment`` as a segment of its own (all of them scored)."""
    return replace(segment, t=segment.t[rows], inputs=segment.inputs[:, rows],
                   measured=segment.measured[:, rows], delta_dot=segment.delta_dot[rows],
                   scored_from=0,
                   weight=None if segment.weight is None else segment.weight[:, rows])


def _window_segments(segments: Sequence[Segment], k: int, count: int) -> list[Segment]:
    """The ``k``-th of ``count`` equal parts of the samples of ``segments`` (over all
    segments in order), each piece a segment of its own."""
    sizes = np.array([s.t.size for s in segments])
    edges = np.round(np.linspace(0, sizes.sum(), count + 1)).astype(int)
    start, stop = edges[k], edges[k + 1]
    out, offset = [], 0
    for s in segments:
        a, b = max(start - offset, 0), min(stop - offset, s.t.size)
        offset += s.t.size
        if b - a < 20:
            continue
        out.append(_rows(s, slice(a, b)))
    return out


@dataclass(frozen=True)
class WindowPlan:
    """The windows the driver is re-estimated on.

    Attributes
    ----------
    parts : list of lists of segments, one list per window, in time order.
    shares : each window's samples over the identification samples (``q``).
    groups : the sets of windows (indices into ``parts``) each tested on its own: the
        identification windows, and all of them when the validation data add windows.
    """

    parts: list[list[Segment]]
    shares: list[float]
    groups: list[list[int]]


def _window_plan(identification: Sequence[Segment], validation: Sequence[Segment],
                 dt: float) -> WindowPlan | None:
    """The windows of :func:`window_check`: :data:`N_WINDOWS` parts of the identification
    data and, after them, parts as long of the validation data (the validation pieces
    without their warm-up, as many as they hold); each group is tested on its own.

    The identification windows see what the fit saw; the validation windows make the
    whole log's changes visible: the default identification range is the log's first
    half, and an offset or a gain drifting over the log changes too little within it
    (measured on the misspecification suite's ``offset_drift`` family). Where the
    identification data are too short for :data:`N_WINDOWS` parts of
    :data:`MIN_WINDOW_S`, the identification and validation data are split together into
    as many such parts as they hold (two or three), one group. None when even two would be
    too short."""
    n_ident = sum(s.t.size for s in identification)
    layout = (identification[0].inputs.shape[0], identification[0].measured.shape[0])

    # Validation segments laid out for another model (a prediction-error fit's problem
    # has more inputs) cannot join, nor a validation range overlapping the identification
    # range by more than a few boundary samples (its samples would count twice).
    def overlap(v: Segment) -> float:
        return max((min(s.t[-1], v.t[-1]) - max(s.t[0], v.t[v.scored_from])
                    for s in identification if s.log_index == v.log_index), default=0.0)

    checked = [_rows(v, slice(v.scored_from, None)) for v in validation
               if v.t.size - v.scored_from > 0
               and (v.inputs.shape[0], v.measured.shape[0]) == layout
               and overlap(v) < MAX_OVERLAP_S]
    n_valid = sum(s.t.size for s in checked)
    if n_ident * dt / N_WINDOWS >= MIN_WINDOW_S:
        parts = [_window_segments(identification, k, N_WINDOWS) for k in range(N_WINDOWS)]
        extra = min(int(round(n_valid * N_WINDOWS / n_ident)),
                    int(n_valid * dt // MIN_WINDOW_S))
        parts += [w for w in (_window_segments(checked, k, extra) for k in range(extra)) if w]
        groups = [list(range(N_WINDOWS))]
        if len(parts) > N_WINDOWS:
            groups.append(list(range(len(parts))))
    else:
        pooled = list(identification) + checked
        count = min(N_WINDOWS, int((n_ident + n_valid) * dt // MIN_WINDOW_S))
        if count < 2:
            return None
        parts = [_window_segments(pooled, k, count) for k in range(count)]
        groups = [list(range(count))]
    shares = [sum(p.t.size for p in part) / n_ident for part in parts]
    return WindowPlan(parts, shares, groups)


def _fittable(pieces: Sequence[Segment]) -> bool:
    """Whether every output varies over the samples of ``pieces`` the fit counts (a part
    whose samples were all left out, as outliers or clipped, determines nothing)."""
    if not pieces:
        return False
    measured = np.hstack([p.measured for p in pieces])
    counted = np.hstack([p.output_weight() for p in pieces]) > 0
    return all(np.any(counted[o]) and float(np.std(measured[o, counted[o]])) > 0
               for o in range(measured.shape[0]))


def window_check(problem: MultipleShooting, estimate: np.ndarray, free: Sequence[int],
                 estimates: dict[str, ParamEstimate],
                 bounds: tuple[np.ndarray, np.ndarray, np.ndarray], deadline: float | None,
                 nodes: np.ndarray | None = None, validation: Sequence[Segment] = ()
                 ) -> tuple[WindowCheck | None, dict[str, ParamEstimate]]:
    """Re-estimate on :data:`N_WINDOWS` windows; widen the intervals they contradict
    (module docstring). ``nodes``, the node states of the whole-log fit, warm-start the
    windows' (:func:`~mpc_share.identification._shooting.refit_parts`). A log too short
    for that splits its identification and ``validation`` segments together
    (:func:`_window_plan`).

    Returns
    -------
    (check, estimates) : the check (None when the windows would be too short) and the
        estimates with the widened intervals.
    """
    plan = _window_plan(problem.segments, validation, problem.dt)
    if plan is None:
        return None, estimates
    lower, search_lower, upper = bounds
    names = [MODEL_PARAMS[i] for i in free if MODEL_PARAMS[i] in DRIVER_NAMES]
    found: dict[str, list[float]] = {n: [] for n in names}
    parts = plan.parts
    if not all(_fittable(pieces) for pieces in parts):
        return None, estimates
    spans = [(float(pieces[0].t[0]), float(pieces[-1].t[-1])) for pieces in parts]
    # The shares need no refit: one more task beside the refits, first in the queue (it
    # takes as long as about three of them).
    shared = refits_shared(len(parts))
    tasks = {"shares": lambda: pickle.dumps(_information_shares(problem, estimate, plan,
                                                                names)),
             **refit_tasks(problem, parts, free, estimate, nodes, (search_lower, upper),
                           WINDOW_MAX_ITER, deadline, shared=shared)}
    done = run_refits(tasks, shared)
    for k in range(len(parts)):
        value = pickle.loads(done[f"part{k}"])
        for n in names:
            found[n].append(float(value[MODEL_PARAMS.index(n)]))
    shares = pickle.loads(done["shares"])
    statistic, p_value, widened, relative = {}, {}, [], {}
    out = dict(estimates)
    for j, n in enumerate(names):
        est = estimates[n]
        if est.std is None or est.fixed or not est.std > 0:
            continue
        values = np.array(found[n])
        # Each set of windows on its own: the one that disagrees most is reported, the
        # widest interval they support is kept.
        tests = [_spread(values[group], shares[group, j], est.std) for group in plan.groups
                 if np.sum(shares[group, j]) > 0]
        if not tests:
            continue
        statistic[n], p_value[n], _, _ = max(tests, key=lambda test: test[0])
        _, _, std, reach = max(tests, key=lambda test: test[3])
        if not reach > 0:
            continue
        i = MODEL_PARAMS.index(n)
        lo, hi = est.ci95 if est.ci95 is not None else (est.value, est.value)
        wide = (max(min(lo, est.value - reach), float(lower[i])),
                min(max(hi, est.value + reach), float(upper[i])))
        out[n] = replace(est, ci95=wide, std=std)
        widened.append(n)
        relative[n] = 0.5 * (wide[1] - wide[0]) / max(abs(est.value), 1e-300)
    return WindowCheck(spans, found, statistic, p_value, widened, relative), out


def _information_shares(problem: MultipleShooting, estimate: np.ndarray, plan: WindowPlan,
                        names: Sequence[str]) -> np.ndarray:
    """Each window's share ``q`` of the identification data's information on each
    parameter, shape (windows, parameters).

    A window's estimate scatters as ``σ/√q`` about the value when ``q`` is its share of
    the *information*, which is its share of the samples only where the drive excites the
    parameter evenly. A window on a straight, or at a steadier speed, holds less: its
    estimate scatters more, and weighed by its samples it would read as a disagreement
    (a clean drive starting on 5 s of straight, with 0.1 N·m of torque noise, gave
    ``Kp`` and ``Kc`` ratios of 9.7, and 6.6 weighed by the information).

    A window's information on a parameter is the inverse of its variance from the
    window's Gauss–Newton information matrix (the output sensitivities at the whole-log
    estimate, from each piece's state simulated from the data at its start) on every
    driver parameter and each piece's initial state: what is left once the others are
    estimated too. Per sample it is taken relative to the reference windows' (the
    identification windows, or all of them in a short log), so that ``q`` is the sample
    share where the excitation is even and the reference shares add up as theirs do.
    """
    model, columns = problem.model, [MODEL_PARAMS.index(n) for n in names]
    n_p, nx = len(columns), model.nx
    info = np.zeros((len(plan.parts), n_p))
    for k, part in enumerate(plan.parts):
        # The part's information matrix on the parameters and each piece's initial state
        # (laid out as the whole fit's, :func:`analyse`); a parameter's information is
        # what is left of it once the others are estimated.
        width = n_p + nx * len(part)
        laid_out = []
        for b, piece in enumerate(part):
            start = initial_states(model, piece, estimate, problem.vehicle, problem.dt)[:, 0]
            trajectory = model.simulate(start, piece.inputs, estimate, problem.vehicle,
                                        problem.dt)
            block = weighted_sensitivities(problem, piece, trajectory, estimate,
                                           columns)[piece.scored_from:]
            g = np.zeros(block.shape[:2] + (width,))
            g[:, :, :n_p] = block[:, :, :n_p]
            g[:, :, n_p + nx * b:n_p + nx * (b + 1)] = block[:, :, n_p:]
            laid_out.append(g)
        inverse = np.linalg.pinv(information(laid_out), rcond=1e-12, hermitian=True)
        with np.errstate(divide="ignore"):
            info[k] = np.where(np.diag(inverse)[:n_p] > 0, 1.0 / np.diag(inverse)[:n_p], 0.0)
    samples = np.array(plan.shares)
    reference = plan.groups[0]
    density = info[reference].sum(axis=0) / samples[reference].sum()
    with np.errstate(divide="ignore", invalid="ignore"):
        shares = np.where(density > 0, info / density, 0.0)
    return shares


def _spread(values: np.ndarray, shares: np.ndarray, std: float
            ) -> tuple[float, float, float, float]:
    """The windows' spread against what the whole fit's standard error ``std`` allows:
    (ratio, p-value, the standard error and the half-width of the interval they support,
    both 0 unless the ratio passes :data:`WIDEN_RATIO`).

    A window holding a share ``q`` of the identification data's information scatters
    ``σ/√q`` about the value when the model holds, so ``Σ q_k (θ_k − θ̄)² / σ²`` (``θ̄``
    weighted by ``q``) is χ² with ``K − 1`` degrees of freedom; the ratio is its root over
    ``K − 1``. The interval is then the jackknife over the windows: their spread scaled to
    the identification data's size, ``ratio·σ``, times ``t_{K−1}``."""
    dof = values.size - 1
    mean = float(np.sum(shares * values) / np.sum(shares))
    ratio = math.sqrt(float(np.sum(shares * (values - mean) ** 2)) / dof) / std
    p = chi2_sf(dof * ratio ** 2, dof)
    if not ratio > WIDEN_RATIO:
        return ratio, p, 0.0, 0.0
    jackknife = max(ratio, 1.0) * std
    return ratio, p, jackknife, _t_quantile_975(dof) * jackknife


@dataclass(frozen=True)
class BoundCheck:
    """Score test of a parameter the fit left on a bound: do the data pull it beyond?

    Attributes
    ----------
    name : str
        The parameter (``MODEL_PARAMS``).
    side : {"lower", "upper"}
        The bound it sits on.
    bound : float
        That bound, in the parameter's units.
    statistic, p_value : float
        The score statistic (χ²(1), scaled for the fixed-b critical value of the
        intervals) and its one-sided p-value: small when the data would move the
        parameter past the bound.
    beyond : float
        Where one Gauss–Newton step without the bound would put it, in its units.
    shift, ratio : dict of parameter name to float
        How far that step moves each interior driver parameter (its units), and the
        shift over its standard error.
    """

    name: str
    side: str
    bound: float
    statistic: float
    p_value: float
    beyond: float
    shift: dict[str, float]
    ratio: dict[str, float]

    @property
    def significant(self) -> bool:
        """Whether the pull beyond the bound is significant at :data:`BOUND_LEVEL`."""
        return self.p_value < BOUND_LEVEL

    @property
    def warned(self) -> list[str]:
        """The parameter and those the pull moves by more than :data:`SHIFT_RATIO`
        standard errors, when the test fires."""
        if not self.significant:
            return []
        return [self.name] + [n for n, r in self.ratio.items() if r > SHIFT_RATIO]

    def to_dict(self) -> dict:
        """Plain form for the result file."""
        return {"param": self.name, "side": self.side, "bound": self.bound,
                "statistic": round(self.statistic, 3),
                "p_value": float(f"{self.p_value:.4g}"),
                "beyond": float(f"{self.beyond:.4g}"),
                "shift": {k: float(f"{v:.4g}") for k, v in self.shift.items()},
                "ratio": {k: float(f"{v:.4g}") for k, v in self.ratio.items()}}


def bound_checks(analysis: Analysis, estimate: np.ndarray, bounds: tuple[np.ndarray, np.ndarray],
                 estimates: dict[str, ParamEstimate]) -> list[BoundCheck]:
    """Do the data pull a driver parameter that sits on a bound past it?

    At a bound the fit's optimality only says the pull points outwards; how strong it is
    says whether the bound, not the data, decided the estimate. The score of releasing
    the parameter (its sensitivity, made orthogonal to every interior parameter and
    initial state, against the residuals) is compared with its autocorrelation-corrected
    variance, as :func:`dynamics_check` does. Where a true value lies on the bound (a
    driver without processing delay, tau_p = 0) the pull is noise; a significant one means
    the model cannot represent the data as they are: for tau_p at 0, a driver who seems
    to react before the angles change — visual angles logged late against the steering
    and the torque (a camera's latency) or a driver who anticipates. The parameters the
    release would move by more than :data:`SHIFT_RATIO` standard errors are biased with
    it.

    Parameters
    ----------
    analysis : the fit's :class:`~mpc_share.identification._analysis.Analysis`.
    estimate : full parameter vector (``MODEL_PARAMS``).
    bounds : (lower, upper) arrays of the search, in ``MODEL_PARAMS`` order.
    estimates : the reported estimates (their standard errors scale the shifts).
    """
    if not analysis.bound_sensitivities or not analysis.sensitivities:
        return []
    lower, upper = bounds
    checks = []
    for b, i in enumerate(analysis.bounded):
        name = MODEL_PARAMS[i]
        if name not in DRIVER_NAMES:
            continue
        columns, scores, grams, cov = _score_of(
            analysis, [s[:, :, b:b + 1] for s in analysis.bound_sensitivities])
        coef, score, gram = columns[:, 0], float(scores[0]), float(grams[0, 0])
        if not gram > 0:
            continue
        test = wald_test([name], scores, cov, analysis.critical)
        on_lower = estimate[i] - lower[i] <= upper[i] - estimate[i]
        outwards = score < 0 if on_lower else score > 0  # residuals fall beyond the bound
        step = score / gram  # scaled units: the unconstrained Gauss–Newton step
        shift, ratio = _moved(analysis, -coef * step, estimates)
        side = "lower" if on_lower else "upper"
        bound = float(lower[i] if on_lower else upper[i])
        reported = estimates.get(name)
        if reported is not None and reported.ci95 is not None:  # tau_p: 0, not the floor
            bound = float(reported.ci95[0] if on_lower else reported.ci95[1])
        checks.append(BoundCheck(name, side, bound, test.statistic,
                                 0.5 * test.p_value if outwards else 1.0,
                                 float(estimate[i] + step * PARAM_SCALE[i]), shift, ratio))
    return checks


def _bound_warning(check: BoundCheck) -> IdentWarning:
    moved = [n for n in check.warned if n != check.name]
    detail = (", ".join(f"{n} by {check.shift[n]:+.3g} ({check.ratio[n]:.0f} standard "
                        "errors)" for n in moved))
    cause = ("a driver who reacts before the visual angles change: the angles are likely "
             "logged late against the steering and the torque (a camera's latency; shift "
             "them earlier and identify again), or the driver anticipates"
             if check.name == "tau_p" and check.side == "lower" else
             "the model, with this parameter inside its range, cannot represent the data as "
             "they are (a defect in a channel, or a driver unlike the model)")
    return IdentWarning(
        "bound_pull", f"{check.name} sits on its {check.side} bound {check.bound:g} and the "
        f"data pull it further (p = {check.p_value:.2g}; without the bound one step would "
        f"put it at {check.beyond:.3g}): {cause}; "
        + (f"released, it would move {detail}; " if detail else "")
        + "these estimates are biased by the bound", tuple(check.warned))


def _natural(check: BoundCheck) -> bool:
    """A bound a true value may sit on: tau_p at 0 (no processing delay)."""
    return check.name == "tau_p" and check.side == "lower" and check.bound == 0.0


def _bound_dependence(bounds: Sequence[BoundCheck]) -> IdentWarning | None:
    """A ``bound_dependent`` warning naming the estimates that a parameter held on a
    search bound (not a natural one) would move by more than :data:`SHIFT_RATIO`
    standard errors if it were released: their values and intervals hold only with that
    bound in place."""
    moved: dict[str, list[str]] = {}
    for check in bounds:
        if _natural(check):
            continue
        for name, ratio in check.ratio.items():
            if ratio > SHIFT_RATIO:
                moved.setdefault(name, []).append(f"{check.name} {ratio:.0f}")
    if not moved:
        return None
    detail = "; ".join(f"{name} (by {', '.join(by)} standard errors)"
                       for name, by in moved.items())
    held = ", ".join(c.name for c in bounds if not _natural(c))
    return IdentWarning(
        "bound_dependent", f"estimates that depend on parameters held on a search bound "
        f"({held}): released, those would move {detail}; these values and intervals hold "
        "only with the bounds in place (the model may not describe this driver, or the "
        "bounds are too narrow)", tuple(moved))


def adequacy_warnings(xcorr: Sequence[XcorrCheck], windows: WindowCheck | None,
                      fit: dict, free_driver: Sequence[str],
                      dynamics: DynamicsCheck | None = None,
                      bounds: Sequence[BoundCheck] = ()) -> list[IdentWarning]:
    """Warnings of the adequacy checks (the parameters each concerns)."""
    found = [_bound_warning(c) for c in bounds if c.significant]
    dependent = _bound_dependence(bounds)
    if dependent is not None:
        found.append(dependent)
    if dynamics is not None and dynamics.warned:
        moved = ", ".join(f"{n} by {dynamics.shift[n]:+.3g} ({dynamics.ratio[n]:.0f} "
                          "standard errors)" for n in dynamics.warned)
        found.append(IdentWarning(
            "missing_dynamics", "the residuals hold dynamics the model lacks (a time shift "
            f"or a further lag of the outputs, p = {dynamics.p_value:.2g}): fitted with "
            f"the driver they would move {moved}; those estimates stand in for what the "
            "model misses (e.g. a second neuromuscular lag, a camera held between frames, "
            "a delayed sensor), their intervals are widened for it but may still miss",
            tuple(dynamics.warned)))
    level = XCORR_LEVEL / max(len(xcorr), 1)
    failing = [c for c in xcorr if c.p_value < level]
    if failing:
        pairs = ", ".join(f"{c.output}/{c.input} (p = {c.p_value:.2g})" for c in failing)
        found.append(IdentWarning(
            "residual_input_correlation", "what the model leaves unexplained still depends "
            f"on past inputs ({pairs}, prewhitened): the driver's dynamics differ from the "
            "model's (e.g. higher-order neuromuscular dynamics, another far point); the "
            "intervals assume they do not", tuple(free_driver)))
    if windows is not None and windows.warned:
        detail = ", ".join(
            f"{n} {min(windows.estimates[n]):.3g}…{max(windows.estimates[n]):.3g}"
            for n in windows.warned)
        found.append(IdentWarning(
            "window_spread", f"re-estimated on {len(windows.windows)} parts of the log, "
            f"{', '.join(windows.warned)} disagree far more than their intervals allow "
            f"({detail}): the driver changes over the log or the model misses something; "
            "their intervals are widened to the spread over the parts", tuple(windows.warned)))
    ident, valid = fit.get("identification", {}), fit.get("validation", {})
    for output, metrics in ident.items():
        value = metrics["fit_percent"]
        if math.isfinite(value) and value < POOR_FIT:
            found.append(IdentWarning(
                "poor_fit", f"the model reproduces {output} only to {value:.0f} % (NRMSE "
                "fit) on the identification data: the estimates describe a model that "
                "explains little of this driver", tuple(free_driver)))
        if output in valid:
            other = valid[output]["fit_percent"]
            if math.isfinite(other) and math.isfinite(value) and other < value - FIT_GAP:
                found.append(IdentWarning(
                    "validation_gap", f"{output} fits {value:.0f} % on the identification "
                    f"data but {other:.0f} % on the validation data: the driver or the "
                    "conditions change between them, or the model over-fits",
                    tuple(free_driver)))
    return found


def nuisance_free(free: Sequence[int]) -> list[str]:
    """Names of the free driver parameters among ``free`` (indices into MODEL_PARAMS)."""
    return [MODEL_PARAMS[i] for i in free if MODEL_PARAMS[i] not in NUISANCE]


@dataclass(frozen=True)
class DynamicsCheck:
    """Score (Lagrange-multiplier) test of the fitted model against a richer one.

    Attributes
    ----------
    directions : tuple of str
        The extensions tested, ``"<output>'"`` (a time shift of that output) and
        ``"<output>''"`` (a further lag or lead: its second derivative).
    statistic, dof, p_value : the joint test (χ²(dof) under the fitted model, scaled for
        the fixed-b critical value of the intervals).
    shift : dict of parameter name to float
        How far each free driver parameter would move, in its units, if the extensions
        were fitted with the driver (one Gauss–Newton step from the estimate).
    ratio : dict of parameter name to float
        ``|shift|`` over the parameter's standard error.
    """

    directions: tuple[str, ...]
    statistic: float
    dof: int
    p_value: float
    shift: dict[str, float]
    ratio: dict[str, float]

    @property
    def significant(self) -> bool:
        """Whether the test rejects the fitted model at :data:`DYNAMICS_LEVEL`."""
        return self.p_value < DYNAMICS_LEVEL

    @property
    def affected(self) -> list[str]:
        """The parameters the extensions would move by more than :data:`SHIFT_RATIO`
        standard errors."""
        return [n for n, r in self.ratio.items() if r > SHIFT_RATIO]

    @property
    def warned(self) -> list[str]:
        """The parameters whose shift exceeds :data:`DYNAMICS_WARN_RATIO` standard errors
        when the test fires."""
        if not self.significant:
            return []
        return [n for n, r in self.ratio.items() if r > DYNAMICS_WARN_RATIO]

    def to_dict(self) -> dict:
        """Plain form for the result file."""
        return {"directions": list(self.directions), "statistic": round(self.statistic, 3),
                "dof": self.dof, "p_value": float(f"{self.p_value:.4g}"),
                "shift": {k: float(f"{v:.4g}") for k, v in self.shift.items()},
                "ratio": {k: float(f"{v:.4g}") for k, v in self.ratio.items()}}


def _derivative_directions(analysis: Analysis, problem: MultipleShooting
                           ) -> tuple[list[str], list[np.ndarray]]:
    """Weighted first and second time derivatives of each simulated output (per segment,
    shape (n, n_outputs, 2·n_outputs)), each column scaled to unit RMS over the data."""
    outputs = problem.model.outputs
    names = [f"{o}{mark}" for o in outputs for mark in ("'", "''")]
    columns = []
    for segment, y in zip(problem.segments, analysis.simulated, strict=True):
        weight = problem.output_weight[:, None] * segment.output_weight()
        block = np.zeros((segment.t.size, len(outputs), len(names)))
        for o in range(len(outputs)):
            first = np.gradient(y[o], problem.dt)
            second = np.gradient(first, problem.dt)
            block[:, o, 2 * o] = first * weight[o]
            block[:, o, 2 * o + 1] = second * weight[o]
        columns.append(block)
    rms = np.sqrt(sum(np.sum(c ** 2, axis=(0, 1)) for c in columns)
                  / max(sum(c.shape[0] for c in columns), 1))
    rms = np.where(rms > 0, rms, 1.0)
    return names, [c / rms for c in columns]


def _score_of(analysis: Analysis, directions: Sequence[np.ndarray]
              ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Score of extending the fitted model along ``directions`` (per segment, arrays of
    shape (n, n_outputs, m)), made orthogonal to every interior parameter and initial
    state (what the fit already absorbs is no evidence).

    Returns
    -------
    (coef, score, gram, cov) : the part of each direction the fit absorbs (q, m), the
        score (m,), the orthogonal directions' Gram matrix (m, m) and the score's
        autocorrelation-corrected covariance (m, m).
    """
    info_inv = np.linalg.pinv(analysis.information, rcond=1e-13, hermitian=True)
    cross = sum(np.einsum("kaq,kam->qm", g, e)
                for g, e in zip(analysis.sensitivities, directions, strict=True))
    coef = info_inv @ cross
    orthogonal = [e - np.einsum("kaq,qm->kam", g, coef)
                  for g, e in zip(analysis.sensitivities, directions, strict=True)]
    score = sum(np.einsum("kam,ka->m", e, r)
                for e, r in zip(orthogonal, analysis.residuals, strict=True))
    gram = sum(np.einsum("kam,kan->mn", e, e) for e in orthogonal)
    return coef, score, gram, score_covariance(orthogonal, analysis.residuals)


def _moved(analysis: Analysis, step: np.ndarray, estimates: dict[str, ParamEstimate]
           ) -> tuple[dict[str, float], dict[str, float]]:
    """How far a step of the information's columns (scaled units; the interior
    parameters first) moves each interior driver parameter, in its units, and that move
    over its standard error."""
    shift, ratio = {}, {}
    for j, i in enumerate(analysis.interior):
        name = MODEL_PARAMS[i]
        est = estimates.get(name)
        if name not in DRIVER_NAMES or est is None or est.std is None or not est.std > 0:
            continue
        shift[name] = float(step[j] * PARAM_SCALE[i])
        ratio[name] = abs(shift[name]) / est.std
    return shift, ratio


def dynamics_check(analysis: Analysis, problem: MultipleShooting,
                   estimates: dict[str, ParamEstimate]) -> DynamicsCheck | None:
    """Does the fit leave out dynamics a slightly richer model would capture?

    The model is extended, at no cost in solves, by a time shift and a second-order term
    of each output (their directions: the first and second time derivatives of the
    simulated output): a further lag in the driver's torque (a second neuromuscular
    pole), a camera held between frames, a sensor's delay all move the outputs that way.
    The directions are first made orthogonal to the sensitivities of every estimated
    parameter and initial state (what the fit can already absorb is no evidence); their
    inner product with the residuals is the score of the extension at zero, whose variance
    comes from the same autocorrelation-corrected estimate as the intervals
    (:func:`~mpc_share.identification._statistics.score_covariance`), so a coloured but
    adequate residual does not fire it. The joint Wald statistic is χ²(dof) when the
    model holds. The parameters it concerns are those the extensions would move by more
    than :data:`SHIFT_RATIO` standard errors if they were fitted with the driver: the
    ones standing in for the missing dynamics.

    Returns ``None`` without sensitivities (an analysis built without them).
    """
    if not analysis.sensitivities:
        return None
    names, directions = _derivative_directions(analysis, problem)
    coef, score, gram, cov = _score_of(analysis, directions)
    test = wald_test(names, score, cov, analysis.critical)
    # The extensions' least-squares coefficients, and what fitting them would do to the
    # parameters: θ moves by −F⁻¹·Gᵀ·E·δ.
    delta = np.linalg.pinv(gram, rcond=1e-10, hermitian=True) @ score
    shift, ratio = _moved(analysis, -coef @ delta, estimates)
    return DynamicsCheck(tuple(names), test.statistic, test.dof, test.p_value, shift, ratio)


def dynamics_widened(check: DynamicsCheck | None, estimates: dict[str, ParamEstimate],
                     bounds: tuple[np.ndarray, np.ndarray]
                     ) -> tuple[dict[str, ParamEstimate], list[str]]:
    """The intervals with room for the model's error, where :func:`dynamics_check` fires.

    Each side of the interval of a parameter with a shift grows by
    :data:`MODEL_ERROR_FACTOR` times ``|shift|`` (clipped to the user's ``bounds``, lower
    and upper arrays in ``MODEL_PARAMS`` order), its standard error in proportion.

    Returns
    -------
    (estimates, widened) : the estimates, and the names of those widened.
    """
    if check is None or not check.significant:
        return estimates, []
    lower, upper = bounds
    out, widened = dict(estimates), []
    for name, shift in check.shift.items():
        est = estimates[name]
        if est.ci95 is None or est.std is None or est.fixed or est.at_bound or shift == 0.0:
            continue
        i = MODEL_PARAMS.index(name)
        room = MODEL_ERROR_FACTOR * abs(shift)
        lo, hi = est.ci95
        half = max(0.5 * (hi - lo), 1e-300)
        wide = (max(lo - room, float(lower[i])), min(hi + room, float(upper[i])))
        out[name] = replace(est, ci95=wide, std=est.std * (half + room) / half)
        widened.append(name)
    return out, widened
