"""The near-point check: does the driver compensate the near angle the log holds?

The model's compensation acts on the near angle ``theta_near = psi_L + y_L/l_s``, the
bearing of the centre line at the distance ``l_s`` of the vehicle file. A driver whose
near point is nearer or farther weighs the lateral offset more or less against the
heading error than that angle does: the angle the driver compensates is
``theta_near + c·y_cg/l_s`` for some ``c`` (``c = 1/k − 1`` for a point ``k`` times as
far). The fit has no way to represent ``c``; it bends ``Kc``, ``T_I``, ``T_L`` and
``Kr`` to approximate it, with intervals as narrow as ever.

When the log has the lateral offset ``y_cg`` (the simulator writes it, ``prepare``
derives it), the check is a score test of ``c = 0``, done like the linearity check
(:mod:`mpc_share.identification._nonlinearity`): the direction is the fitted model's
response to ``y_cg/l_s`` added to its near angle (one simulation per segment), made
orthogonal to every estimated parameter and initial state, and its score against the
residuals has the intervals' autocorrelation-corrected variance. Below
:data:`NEAR_POINT_LEVEL` warning ``near_point`` names every free driver parameter and
says on which side the near point lies.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from mpc_share.identification._adequacy import _score_of
from mpc_share.identification._analysis import Analysis
from mpc_share.identification._nonlinearity import input_responses
from mpc_share.identification._result import IdentWarning
from mpc_share.identification._shooting import MultipleShooting
from mpc_share.identification._statistics import wald_test

__all__ = ["NEAR_POINT_LEVEL", "NearPointCheck", "near_point_check", "near_point_warning"]

NEAR_POINT_LEVEL = 0.005
"""False-alarm level: a driver compensating the logged near angle is flagged on one log
in 200."""


@dataclass(frozen=True)
class NearPointCheck:
    """The score test of the lateral offset added to the driver's near angle.

    Attributes
    ----------
    statistic, p_value : float
        The test (χ²(1) for a driver who compensates the logged near angle).
    side : str
        Where the data put the driver's near point: ``"nearer"`` (the score pulls ``c``
        above 0) or ``"farther"``.
    l_s : float
        The near-point distance of the logged angle, m.
    """

    statistic: float
    p_value: float
    side: str
    l_s: float

    @property
    def significant(self) -> bool:
        """Whether the test rejects the logged near angle at :data:`NEAR_POINT_LEVEL`."""
        return self.p_value < NEAR_POINT_LEVEL

    def to_dict(self) -> dict:
        """``data.adequacy.near_point`` of the result file."""
        return {"statistic": round(self.statistic, 3), "p_value": float(f"{self.p_value:.4g}"),
                "side": self.side, "l_s": self.l_s, "level": NEAR_POINT_LEVEL}


def near_point_check(analysis: Analysis, problem: MultipleShooting, nodes: np.ndarray | None,
                     estimate: np.ndarray, logs: Sequence[Mapping[str, np.ndarray]],
                     l_s: float) -> NearPointCheck | None:
    """The near-point check of the fit (module docstring).

    ``logs`` are the identification's logs (the segments index them); ``l_s`` the
    vehicle file's near-point distance, m. None without sensitivities, node states, a
    near angle among the inputs, or a finite ``y_cg`` on every segment.
    """
    inputs = list(problem.model.inputs)
    if not analysis.sensitivities or nodes is None or "theta_near" not in inputs:
        return None
    offsets = []
    for segment in problem.segments:
        log = logs[segment.log_index]
        if "y_cg" not in log:
            return None
        y = np.interp(segment.t, np.asarray(log["t"], float), np.asarray(log["y_cg"], float))
        if not np.all(np.isfinite(y)):
            return None
        offsets.append(y / l_s)
    mean = float(np.mean(np.concatenate(offsets)))  # a constant is the near angle's offset
    directions = input_responses(problem, nodes, estimate,
                                 [(inputs.index("theta_near"), [y - mean for y in offsets])])
    _, score, _, cov = _score_of(analysis, directions)
    test = wald_test(["y_cg/l_s"], score, cov, analysis.critical)
    # The score's sign is the one-step estimate's (the direction was scaled by a
    # positive factor): the data pull c above 0 (a nearer point) or below.
    return NearPointCheck(test.statistic, test.p_value,
                          "nearer" if score[0] > 0 else "farther", float(l_s))


def near_point_warning(check: NearPointCheck | None,
                       free_driver: Sequence[str]) -> list[IdentWarning]:
    """The ``near_point`` warning when the check rejects the logged near angle."""
    if check is None or not check.significant:
        return []
    return [IdentWarning(
        "near_point", "the driver's steering follows the lateral offset beyond what the "
        f"logged near angle carries (p = {check.p_value:.2g} for y_cg/l_s added to it): "
        f"the near point the driver uses seems {check.side} than the log's {check.l_s:g} m, or "
        "the near angle was computed another way; each gain stands in for the difference "
        "and its interval does not cover that", tuple(free_driver))]
