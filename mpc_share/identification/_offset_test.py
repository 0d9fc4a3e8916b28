"""Whether the data call for the sensor offsets, and the fit without them.

The offsets are estimated with the driver (where the data determine them), and at the
optimum a joint Wald test asks whether they differ from zero. Estimating offsets a log
does not need costs accuracy: three more parameters, partly confounded with the
compensation gains (measured on clean simulated logs, the median error of Kc grows from
1.2 to 2.1 % and that of Kp from 0.9 to 1.3 %). So when the test does not reject at
:data:`OFFSET_TEST_LEVEL`, the driver is reported as fitted without them: the optimum of
the fit with the offsets held at 0, reached from the joint optimum by one Gauss–Newton
step on the quadratic model of the objective (exact to second order in the offsets, which
the test found small) — no second solve. Its intervals stay those of the joint fit.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import replace

import numpy as np

from mpc_share.identification._analysis import (
    Analysis,
    at_bound,
    reported_interval,
    simulated_segment,
)
from mpc_share.identification._model import MODEL_PARAMS, PARAM_SCALE
from mpc_share.identification._result import ParamEstimate
from mpc_share.identification._shooting import MultipleShooting
from mpc_share.identification._statistics import WaldTest, fixed_b_critical, wald_test

__all__ = ["OFFSET_TEST_LEVEL", "offset_test", "without_offsets"]

OFFSET_TEST_LEVEL = 0.01
"""Level of the offsets' joint Wald test: below this p-value the data call for them and
they are kept; otherwise the fit is reported without them."""


def offset_test(analysis: Analysis, estimate: np.ndarray, offsets: Sequence[str]
                ) -> WaldTest | None:
    """The joint Wald test of the ``offsets`` among the interior free parameters at
    ``estimate``; ``None`` when none of them is interior (all at a bound or held)."""
    names = [n for n in offsets if MODEL_PARAMS.index(n) in analysis.interior]
    if not names:
        return None
    index = [MODEL_PARAMS.index(n) for n in names]
    columns = [analysis.interior.index(i) for i in index]
    values = estimate[index] / PARAM_SCALE[index]
    return wald_test(names, values, analysis.covariance[np.ix_(columns, columns)],
                     analysis.critical)


def without_offsets(problem: MultipleShooting, analysis: Analysis, estimate: np.ndarray,
                    nodes: np.ndarray, offsets: Sequence[str], bounds
                    ) -> tuple[np.ndarray, np.ndarray, Analysis]:
    """The fit with ``offsets`` held at 0, from the joint optimum: (estimate, nodes,
    analysis).

    With ``F`` the Gauss–Newton information over the interior parameters and initial
    states, the restricted optimum of the quadratic model is
    ``θ_r = θ̂_r + F_rr⁺·F_ro·θ̂_o``: the other parameters and the initial states move by
    what the offsets' estimates were standing for. The outputs and residuals are simulated
    again at ``θ_r``; the standard errors stay those of the joint fit, the intervals
    around the new values with the critical value of the new residuals: they also hold if
    the offsets, which the test could not show to differ from zero, are not exactly
    zero.
    """
    lower, search_lower, upper = bounds
    held = [MODEL_PARAMS.index(n) for n in offsets]
    interior, info = analysis.interior, analysis.information
    o = [interior.index(i) for i in held]
    rest = [k for k in range(info.shape[0]) if k not in o]
    theta_o = estimate[held] / PARAM_SCALE[held]
    moved = np.zeros(info.shape[0])
    moved[rest] = np.linalg.pinv(info[np.ix_(rest, rest)], rcond=1e-13, hermitian=True) @ (
        info[np.ix_(rest, o)] @ theta_o)
    restricted = estimate.copy()
    restricted[interior] += moved[:len(interior)] * PARAM_SCALE[interior]
    restricted[held] = 0.0
    free = [i for i in problem.free if i not in held]
    restricted[free] = np.clip(restricted[free], search_lower[free], upper[free])
    shifted = nodes.copy()
    nx = problem.model.nx
    for k in range(len(problem.segments)):
        at = len(interior) + nx * k
        shifted[:, problem.offsets[k]] += moved[at:at + nx] * problem.z_scale
    runs = [simulated_segment(problem, k, restricted, shifted)
            for k in range(len(problem.segments))]
    out_idx = list(problem.model.output_states)
    residuals = [residual for _, residual in runs]
    critical = fixed_b_critical(residuals)  # from this fit's residuals, as every interval
    estimates = dict(analysis.estimates)
    for i in interior:
        name, est = MODEL_PARAMS[i], estimates[MODEL_PARAMS[i]]
        if i in held:
            continue
        value = float(restricted[i])
        if est.std is None:
            estimates[name] = replace(est, value=value)
            continue
        # The joint fit's std around the new value; one moved onto a search bound is
        # reported as the analysis reports one there.
        bounded = bool(at_bound(value, search_lower[i], upper[i]))
        value, ci = reported_interval(value, est.std, critical, float(lower[i]),
                                      float(search_lower[i]), float(upper[i]), bounded)
        estimates[name] = replace(est, value=value, ci95=ci, at_bound=bounded)
    for i in held:
        estimates[MODEL_PARAMS[i]] = ParamEstimate(0.0, 0.0, (0.0, 0.0), True, False, 0.0)
    return restricted, shifted, replace(
        analysis, simulated=[trajectory[out_idx] for trajectory, _ in runs],
        residuals=residuals, estimates=estimates)
