"""Checks that the driver acts on the visual angles the log holds, as the model does.

Both are score tests of one added direction, done like the linearity check
(:mod:`mpc_share.identification._nonlinearity`): the fitted model's response to a signal
added to one of its visual inputs (one simulation per segment), made orthogonal to every
estimated parameter and initial state, its score against the residuals with the
intervals' autocorrelation-corrected variance, χ²(1) when the driver acts on the logged
angles. What the fit cannot represent it bends the gains and time constants to
approximate, with intervals as narrow as ever; below :data:`VISUAL_INPUT_LEVEL` the
test's warning names every free driver parameter.

*Near point.* The compensation acts on the near angle ``psi_L + y_L/l_s``, the bearing of
the centre line at the distance ``l_s`` of the vehicle file. A driver whose near point
is nearer or farther weighs the lateral offset more or less against the heading error:
the angle compensated is ``theta_near + c·y_cg/l_s`` (``c = 1/k − 1`` for a point ``k``
times as far). With the lateral offset ``y_cg`` in the log (the simulator writes it,
``prepare`` derives it), the direction is ``y_cg/l_s`` added to the near angle; the sign
of the score says on which side the near point lies.

*Far-angle timing.* The model has one processing delay ``tau_p`` for both angles. A
driver who processes the anticipation later (or sooner) than the compensation, or a far
angle logged late against the near angle, acts on ``theta_far(t − d)``: the direction is
``−d·theta_far'``, a shift of the far angle alone (a shift of both is ``tau_p``'s), and
the score's sign says which way.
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

__all__ = ["VISUAL_INPUT_LEVEL", "VisualInputTest", "far_timing_check", "near_point_check",
           "visual_input_warnings"]

VISUAL_INPUT_LEVEL = 0.005
"""False-alarm level of each test: a driver acting on the logged angles, as the model
does, is flagged on one log in 200."""


@dataclass(frozen=True)
class VisualInputTest:
    """One score test of a signal added to a visual input.

    Attributes
    ----------
    code : str
        ``"near_point"`` or ``"far_timing"``: the test, its result key
        (``data.adequacy.<code>``) and its warning's code.
    statistic, p_value : float
        The test (χ²(1) for a driver who acts on the logged angles).
    side : str
        Which way the data pull: the near point ``"nearer"`` or ``"farther"`` than the
        logged angle's; the far angle acting ``"later"`` or ``"sooner"``.
    l_s : float or None
        The near-point distance of the logged angle, m (the near-point test only).
    """

    code: str
    statistic: float
    p_value: float
    side: str
    l_s: float | None = None

    @property
    def significant(self) -> bool:
        """Whether the test rejects the logged angle at :data:`VISUAL_INPUT_LEVEL`."""
        return self.p_value < VISUAL_INPUT_LEVEL

    def to_dict(self) -> dict:
        """``data.adequacy.<code>`` of the result file."""
        return {"statistic": round(self.statistic, 3), "p_value": float(f"{self.p_value:.4g}"),
                "side": self.side, **({} if self.l_s is None else {"l_s": self.l_s}),
                "level": VISUAL_INPUT_LEVEL}


def near_point_check(analysis: Analysis, problem: MultipleShooting, nodes: np.ndarray | None,
                     estimate: np.ndarray, logs: Sequence[Mapping[str, np.ndarray]],
                     l_s: float) -> VisualInputTest | None:
    """The near-point test of the fit (module docstring).

    ``logs`` are the identification's logs (the segments index them); ``l_s`` the
    vehicle file's near-point distance, m. None without sensitivities, node states, a
    near angle among the inputs, or a finite ``y_cg`` on every segment.
    """
    if not _testable(analysis, problem, nodes, "theta_near"):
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
    statistic, p_value, pull = _score_test(analysis, problem, nodes, estimate, "theta_near",
                                           [y - mean for y in offsets])
    # The data pull c above 0 (a nearer point) or below.
    return VisualInputTest("near_point", statistic, p_value,
                           "nearer" if pull > 0 else "farther", float(l_s))


def far_timing_check(analysis: Analysis, problem: MultipleShooting, nodes: np.ndarray | None,
                     estimate: np.ndarray) -> VisualInputTest | None:
    """The far-angle timing test of the fit (module docstring); None without
    sensitivities, node states or a far angle among the inputs."""
    if not _testable(analysis, problem, nodes, "theta_far"):
        return None
    j = list(problem.model.inputs).index("theta_far")
    shift = [-np.gradient(s.inputs[j], problem.dt) for s in problem.segments]
    statistic, p_value, pull = _score_test(analysis, problem, nodes, estimate, "theta_far",
                                           shift)
    return VisualInputTest("far_timing", statistic, p_value, "later" if pull > 0 else "sooner")


def _testable(analysis: Analysis, problem: MultipleShooting, nodes: np.ndarray | None,
              channel: str) -> bool:
    return bool(analysis.sensitivities) and nodes is not None \
        and channel in problem.model.inputs


def _score_test(analysis: Analysis, problem: MultipleShooting, nodes: np.ndarray,
                estimate: np.ndarray, channel: str, added: Sequence[np.ndarray]
                ) -> tuple[float, float, float]:
    """(statistic, p-value, score) of ``added`` (one signal per segment) added to the
    input ``channel``; the score's sign is the one-step estimate's (the direction is
    scaled by a positive factor)."""
    j = list(problem.model.inputs).index(channel)
    directions = input_responses(problem, nodes, estimate, [(j, list(added))])
    _, score, _, cov = _score_of(analysis, directions)
    test = wald_test([channel], score, cov, analysis.critical)
    return test.statistic, test.p_value, float(score[0])


def visual_input_warnings(tests: Sequence[VisualInputTest | None],
                          free_driver: Sequence[str]) -> list[IdentWarning]:
    """The warning of each test that rejects the logged angle (every free driver
    parameter named)."""
    found = []
    for test in tests:
        if test is None or not test.significant:
            continue
        if test.code == "near_point":
            message = (
                "the driver's steering follows the lateral offset beyond what the logged near "
                f"angle carries (p = {test.p_value:.2g} for y_cg/l_s added to it): the near "
                f"point the driver uses seems {test.side} than the log's {test.l_s:g} m, or the "
                "near angle was computed another way; each gain stands in for the difference "
                "and its interval does not cover that")
        else:
            message = (
                "the driver's steering follows the far angle with another delay than the near "
                f"angle (p = {test.p_value:.2g} for the far angle shifted alone; it acts "
                f"{test.side}): the anticipation is processed with a delay of its own, or the "
                "far angle is logged out of step with the near angle; the model has one delay, "
                "tau_p, and the other parameters stand in for the difference")
        found.append(IdentWarning(test.code, message, tuple(free_driver)))
    return found
