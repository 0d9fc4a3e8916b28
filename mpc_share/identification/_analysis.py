"""At the optimum: simulated outputs, sensitivities, standard errors and identifiability.

Sensitivity columns: the free parameters inside their bounds, the initial state of each
identification segment (nuisance), then the free parameters at a bound. The standard
errors of the interior parameters come from the sandwich over the interior columns; the
identifiability analysis *releases* the parameters at a bound (their sensitivities are
taken in absolute, scaled units, so a parameter at 0 still has one) so that a flat
direction through a bound is reported like any other (docs/identification.md).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from mpc_share.identification._model import MODEL_PARAMS, NUISANCE, PARAM_SCALE, IdentModel
from mpc_share.identification._result import ParamEstimate
from mpc_share.identification._shooting import MultipleShooting, Segment
from mpc_share.identification._statistics import (
    Identifiability,
    analyse_identifiability,
    fixed_b_critical,
    gauss_newton_variance,
    information,
    score_covariance,
)

__all__ = ["Analysis", "analyse", "at_bound", "reported_interval", "simulated_segment",
           "weighted_sensitivities"]

BOUND_TOL = 1e-5  # relative to the bound range: closer than this is "at the bound"
Z95 = 1.959963984540054


@dataclass
class Analysis:
    """What :func:`analyse` finds at an estimate.

    Attributes
    ----------
    simulated : list of arrays (n_outputs, n)
        Model outputs over each identification segment.
    residuals : list of arrays (n, n_outputs)
        Weighted residuals (measured − simulated) / spread of each segment.
    estimates : dict of str to ParamEstimate
        Every entry of ``MODEL_PARAMS`` (fixed ones included).
    identifiability : Identifiability
        Of the free driver parameters (those at a bound included), the nuisance terms
        eliminated: what the result reports.
    full : Identifiability
        Of every free parameter, nuisance terms included: which offsets to keep.
    interior : list of int
        Indices into ``MODEL_PARAMS`` of the free parameters inside their bounds.
    information, covariance : numpy.ndarray of shape (q, q)
        Gauss–Newton information and sandwich covariance of the interior parameters
        (scaled by ``PARAM_SCALE``) followed by each segment's initial state (scaled by the
        NLP's state scale).
    critical : float
        The 95 % intervals' critical value (fixed-b, instead of 1.96).
    sensitivities : list of arrays (n, n_outputs, q)
        Weighted sensitivities of each segment's outputs to the columns of
        ``information`` (zero where a column does not apply): what the adequacy checks
        project out.
    bounded : list of int
        Indices into ``MODEL_PARAMS`` of the free parameters at a bound.
    bound_sensitivities : list of arrays (n, n_outputs, len(bounded))
        Their weighted sensitivities, in the order of ``bounded`` (what
        :func:`~mpc_share.identification._adequacy.bound_check` tests).
    """

    simulated: list[np.ndarray]
    residuals: list[np.ndarray]
    estimates: dict[str, ParamEstimate]
    identifiability: Identifiability
    full: Identifiability
    interior: list[int]
    information: np.ndarray
    covariance: np.ndarray
    critical: float
    sensitivities: list[np.ndarray] = field(default_factory=list)
    bounded: list[int] = field(default_factory=list)
    bound_sensitivities: list[np.ndarray] = field(default_factory=list)


def at_bound(value: float, lo: float, hi: float) -> bool:
    """Whether ``value`` sits on ``lo`` or ``hi`` (within :data:`BOUND_TOL` of the range)."""
    tol = BOUND_TOL * (hi - lo)
    return value <= lo + tol or value >= hi - tol


def _sensitivities(model: IdentModel, segment: Segment, trajectory: np.ndarray,
                   params: np.ndarray, vehicle: np.ndarray, dt: float,
                   columns: list[int], z_scale: np.ndarray) -> np.ndarray:
    """``∂z_k/∂(p[columns]/scale, z0/z_scale)`` along a trajectory, shape (n, nx, q)."""
    a, b = model.linearise(trajectory, segment.inputs, params, vehicle, dt)
    nx, n, n_p = model.nx, segment.t.size, len(columns)
    b_cols = b[:, :, columns] * PARAM_SCALE[columns]
    sens = np.zeros((n, nx, n_p + nx))
    sens[0, :, n_p:] = np.diag(z_scale)
    for k in range(n - 1):
        sens[k + 1] = a[k] @ sens[k]
        sens[k + 1, :, :n_p] += b_cols[k]
    return sens


def reported_interval(value: float, std: float, critical: float, lower: float,
                      search_lower: float, upper: float, bounded: bool
                      ) -> tuple[float, tuple[float, float]]:
    """The reported value and 95 % interval of a parameter of standard error ``std``.

    Inside its bounds: ``value ± critical·std`` clipped to the user's bounds. At a search
    bound (``bounded``): the bound itself — the user's lower bound where the search
    stopped at a floor above it (tau_p) — and a one-sided interval from it.
    """
    reach = critical * std
    if not bounded:
        return value, (max(value - reach, lower), min(value + reach, upper))
    if value <= search_lower + BOUND_TOL * (upper - search_lower):
        value = min(lower, search_lower)
        return value, (value, min(value + reach, upper))
    return upper, (max(upper - reach, lower), upper)


def simulated_segment(problem: MultipleShooting, index: int, estimate: np.ndarray,
                      nodes: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The model's trajectory (nx, n) over identification segment ``index`` from its node
    initial state, and the weighted residuals (n, n_outputs) of its outputs."""
    segment, model = problem.segments[index], problem.model
    z0 = nodes[:, problem.offsets[index]]
    trajectory = model.simulate(z0, segment.inputs, estimate, problem.vehicle, problem.dt)
    residual = ((segment.measured - trajectory[list(model.output_states)])
                * problem.output_weight[:, None] * segment.output_weight()).T
    return trajectory, residual


def weighted_sensitivities(problem: MultipleShooting, segment: Segment,
                           trajectory: np.ndarray, estimate: np.ndarray,
                           columns: list[int]) -> np.ndarray:
    """The sensitivities of ``segment``'s outputs along ``trajectory`` to the parameters
    ``columns`` (scaled) and to its initial state, with ``problem``'s output weights and
    the segment's sample weights applied: shape (n, n_outputs, len(columns) + nx)."""
    model = problem.model
    sens = _sensitivities(model, segment, trajectory, estimate, problem.vehicle, problem.dt,
                          columns, problem.z_scale)
    return (sens[:, list(model.output_states), :] * problem.output_weight[None, :, None]
            * segment.output_weight().T[:, :, None])


def analyse(problem: MultipleShooting, estimate: np.ndarray, nodes: np.ndarray,
            lower: np.ndarray, search_lower: np.ndarray, upper: np.ndarray) -> Analysis:
    """Simulated outputs, sensitivities, uncertainty and identifiability at ``estimate``.

    Parameters
    ----------
    problem : the solved NLP.   estimate : full parameter vector (``MODEL_PARAMS``).
    nodes : node states (nx, N).   lower, search_lower, upper : bounds (the search's lower
        bound may sit above the user's, e.g. tau_p's floor).
    """
    model = problem.model
    interior = [i for i in problem.free
                if not at_bound(estimate[i], search_lower[i], upper[i])]
    bounded = [i for i in problem.free if i not in interior]
    out_idx = list(model.output_states)
    n_p, nx = len(interior), model.nx
    q = n_p + nx * len(problem.segments)
    simulated, sensitivities, residuals = [], [], []
    for index, segment in enumerate(problem.segments):
        trajectory, residual = simulated_segment(problem, index, estimate, nodes)
        simulated.append(trajectory[out_idx])
        residuals.append(residual)
        weighted = weighted_sensitivities(problem, segment, trajectory, estimate,
                                          interior + bounded)
        columns = np.zeros((segment.t.size, len(out_idx), q + len(bounded)))
        columns[:, :, :n_p] = weighted[:, :, :n_p]
        columns[:, :, n_p + nx * index:n_p + nx * (index + 1)] = weighted[:, :, -nx:]
        columns[:, :, q:] = weighted[:, :, n_p:n_p + len(bounded)]
        sensitivities.append(columns)
    critical = fixed_b_critical(residuals)  # instead of 1.96 (see _statistics)
    estimates, identifiability, full, info, cov = _uncertainty(
        sensitivities, residuals, estimate, interior, bounded, q, lower, search_lower, upper,
        problem.free, critical)
    return Analysis(simulated, residuals, estimates, identifiability, full, interior, info,
                    cov, critical, [g[:, :, :q] for g in sensitivities], bounded,
                    [g[:, :, q:] for g in sensitivities])


def _sandwich(sensitivities: Sequence[np.ndarray], residuals: Sequence[np.ndarray]
              ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Information, its pseudo-inverse and the autocorrelation-corrected covariance."""
    info = information(sensitivities)
    info_inv = np.linalg.pinv(info, rcond=1e-13, hermitian=True)
    return info, info_inv, info_inv @ score_covariance(sensitivities, residuals) @ info_inv


def _relative(indices: Sequence[int], estimate: np.ndarray) -> np.ndarray:
    """Relative units ``∂ŷ/∂ln p`` for the driver parameters, floored at half the typical
    magnitude so that a parameter at 0 keeps its (absolute, scaled) sensitivity; a
    nuisance term (an offset, 0 when the sensor is good) in units of its typical
    magnitude."""
    return np.array([1.0 if MODEL_PARAMS[i] in NUISANCE
                     else max(abs(estimate[i]), 0.5 * PARAM_SCALE[i]) / PARAM_SCALE[i]
                     for i in indices])


def _uncertainty(sens_all, resid_all, estimate, interior, bounded, q, lower, lower_int,
                 upper, free, critical) -> tuple[dict[str, ParamEstimate], Identifiability,
                                       Identifiability, np.ndarray, np.ndarray]:
    """Standard errors (sandwich), plain Gauss–Newton errors and identifiability (driver
    only, and with the nuisance terms); the information and covariance of the interior
    columns."""
    n_p, n_b = len(interior), len(bounded)
    inner = [g[:, :, :q] for g in sens_all]
    info, info_inv, cov = _sandwich(inner, resid_all)
    cov_gn = gauss_newton_variance(resid_all, q) * info_inv

    # Identifiability over every free parameter (those at a bound released), in relative
    # units, with the initial states eliminated (Schur complement): once with the nuisance
    # terms as parameters (which offsets the data determine), once with them eliminated
    # too (what the data determine of the driver, whatever the offsets).
    order = list(range(n_p)) + list(range(q, q + n_b)) + list(range(n_p, q))
    released = [g[:, :, order] for g in sens_all]
    info_all, _, cov_all = _sandwich(released, resid_all)
    analysed = interior + bounded
    full = _identifiability(info_all, cov_all, analysed, estimate,
                            list(range(len(analysed))))
    driver = [k for k, i in enumerate(analysed) if MODEL_PARAMS[i] not in NUISANCE]
    identifiability = _identifiability(info_all, cov_all, analysed, estimate, driver)
    undetermined = ({n for group in identifiability.groups for n in group}
                    | {n for group in full.groups for n in group if n in NUISANCE})

    estimates: dict[str, ParamEstimate] = {}
    for i, name in enumerate(MODEL_PARAMS):
        value = float(estimate[i])
        if i not in free:
            estimates[name] = ParamEstimate(value, 0.0, (value, value), True, False, 0.0)
            continue
        if name in undetermined:
            estimates[name] = ParamEstimate(value, None, None, False, i in bounded, None)
            continue
        if i in interior:
            j = interior.index(i)
            std = float(np.sqrt(max(cov[j, j], 0.0))) * PARAM_SCALE[i]
            std_gn = float(np.sqrt(max(cov_gn[j, j], 0.0))) * PARAM_SCALE[i]
            _, ci = reported_interval(value, std, critical, float(lower[i]),
                                      float(lower_int[i]), float(upper[i]), False)
            estimates[name] = ParamEstimate(value, std, ci, False, False, std_gn)
            continue
        # At a bound: the marginal std with this parameter alone released, one-sided CI.
        keep = list(range(q)) + [q + bounded.index(i)]
        sub = [g[:, :, keep] for g in sens_all]
        _, inv_b, cov_b = _sandwich(sub, resid_all)
        std = float(np.sqrt(max(cov_b[-1, -1], 0.0))) * PARAM_SCALE[i]
        value, ci = reported_interval(value, std, critical, float(lower[i]),
                                      float(lower_int[i]), float(upper[i]), True)
        s2 = gauss_newton_variance(resid_all, q)
        estimates[name] = ParamEstimate(value, std, ci, False, True,
                                        float(np.sqrt(max(s2 * inv_b[-1, -1], 0.0)))
                                        * PARAM_SCALE[i])
    return estimates, identifiability, full, info, cov


def _identifiability(info: np.ndarray, cov: np.ndarray, analysed: list[int],
                     estimate: np.ndarray, kept: list[int]) -> Identifiability:
    """:func:`analyse_identifiability` of the parameters ``analysed[kept]``, every other
    column of ``info`` (parameters and initial states) eliminated by a Schur complement."""
    rest = [k for k in range(info.shape[0]) if k not in kept]
    f_pp, f_pz, f_zz = info[np.ix_(kept, kept)], info[np.ix_(kept, rest)], info[np.ix_(rest, rest)]
    reduced = f_pp - f_pz @ np.linalg.pinv(f_zz, rcond=1e-13, hermitian=True) @ f_pz.T
    indices = [analysed[k] for k in kept]
    rel = _relative(indices, estimate)
    return analyse_identifiability([MODEL_PARAMS[i] for i in indices],
                                   reduced * np.outer(rel, rel),
                                   cov[np.ix_(kept, kept)] / np.outer(rel, rel))
