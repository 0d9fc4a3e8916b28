"""The linearity check: does the driver respond to the visual angles as a linear model?

The driver model is linear in the near and far angles. A driver who ignores small angles
(a dead band), saturates on large ones, or steers harder one way than the other is not,
and a linear fit then reports gains that are averages over the angles of this log, with
intervals that look as good as ever. The check is a score test of the kind of RESET
(Ramsey's regression-specification test), done on the fitted dynamic model, at no cost in
solves: the model is extended by an odd and an even function of each visual angle added
to that angle, ``θ³/rms(θ)²`` and ``|θ| − mean|θ|``; their directions are the responses
of the fitted model's outputs to them (one simulation each), made orthogonal to every
estimated parameter and initial state, and their inner product with the residuals is
the extension's score at zero, with the autocorrelation-corrected variance of the
intervals (:func:`~mpc_share.identification._adequacy._score_of`). The joint statistic
is χ²(4) when the driver is linear. When it rejects at :data:`NONLINEARITY_LEVEL`, the
``input_nonlinearity`` warning names every free driver parameter: each is then an
average gain, not a property of the driver.

The same test on the *outputs* (:func:`output_nonlinearity_check`) catches what lies
after the visual angles: a driver torque that saturates (muscles at their strength, a
driver who will not push harder), a column or a sensor that is not linear. It adds
``ŷ³/rms(ŷ)²`` and ``|ŷ| − mean|ŷ|`` of each fitted output ``ŷ`` to that output — a
static direction, not the dynamic response to a specific alternative, which keeps the
test a test of any smooth nonlinearity at the output — with the same orthogonalisation
and variance: χ²(4) with both outputs. Below :data:`NONLINEARITY_LEVEL` warning
``output_nonlinearity`` names every free driver parameter. It costs no simulation.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from mpc_share.identification._adequacy import _score_of
from mpc_share.identification._analysis import Analysis
from mpc_share.identification._result import IdentWarning
from mpc_share.identification._shooting import MultipleShooting
from mpc_share.identification._statistics import wald_test

__all__ = ["NONLINEARITY_LEVEL", "NonlinearityCheck", "input_responses", "nonlinearity_check",
           "nonlinearity_warning", "output_nonlinearity_check", "output_nonlinearity_warning"]

# False-alarm level: a linear driver is flagged on one log in 200.
NONLINEARITY_LEVEL = 0.005
VISUAL_INPUTS = ("theta_near", "theta_far")
# Size of the added function in the finite difference (the model is linear in its
# inputs but for the column's smooth friction): a thousandth of it, about a thousandth of
# the angle's RMS.
_STEP = 1e-3


@dataclass(frozen=True)
class NonlinearityCheck:
    """The score test of the linear driver against one with nonlinear visual inputs.

    Attributes
    ----------
    directions : tuple of str
        The added functions, e.g. ``"theta_near^3"``, ``"|theta_near|"``.
    statistic, dof, p_value : the joint test (χ²(dof) for a linear driver, scaled for
        the fixed-b critical value of the intervals).
    """

    directions: tuple[str, ...]
    statistic: float
    dof: int
    p_value: float

    @property
    def significant(self) -> bool:
        """Whether the test rejects the linear driver at :data:`NONLINEARITY_LEVEL`."""
        return self.p_value < NONLINEARITY_LEVEL

    def to_dict(self) -> dict:
        """``data.adequacy.nonlinearity`` of the result file."""
        return {"directions": list(self.directions), "statistic": round(self.statistic, 3),
                "dof": self.dof, "p_value": float(f"{self.p_value:.4g}"),
                "level": NONLINEARITY_LEVEL}


def _added(x: np.ndarray, kind: str, scale: float, mean_abs: float) -> np.ndarray:
    """The function of an angle ``x`` added to it (unit RMS scale ``scale``, rad)."""
    return x ** 3 / scale ** 2 if kind == "cube" else np.abs(x) - mean_abs


def _directions(problem: MultipleShooting, nodes: np.ndarray, estimate: np.ndarray
                ) -> tuple[list[str], list[np.ndarray]]:
    """The weighted output responses (per segment, (n, n_outputs, m)) to each added
    function, each column scaled to unit RMS over the data."""
    inputs = list(problem.model.inputs)
    spec = [(f"{name}^3" if kind == "cube" else f"|{name}|", inputs.index(name), kind)
            for name in VISUAL_INPUTS if name in inputs for kind in ("cube", "abs")]
    # The scale of each angle over all segments (one function for the whole log).
    stats = {}
    for _, j, _ in spec:
        x = np.concatenate([s.inputs[j] for s in problem.segments])
        stats[j] = (float(np.sqrt(np.mean(x ** 2))) or 1.0, float(np.mean(np.abs(x))))
    additions = [(j, [_added(s.inputs[j], kind, *stats[j]) for s in problem.segments])
                 for _, j, kind in spec]
    return [name for name, _, _ in spec], input_responses(problem, nodes, estimate, additions)


def input_responses(problem: MultipleShooting, nodes: np.ndarray, estimate: np.ndarray,
                    additions: Sequence[tuple[int, Sequence[np.ndarray]]]) -> list[np.ndarray]:
    """The fitted model's weighted output responses to signals added to its inputs.

    Parameters
    ----------
    additions : sequence of (input index, one signal per segment)
        Each direction: what is added to that input (its units), on every segment.

    Returns
    -------
    list of numpy.ndarray
        Per segment, (n, n_outputs, m): the finite-difference response of the weighted
        outputs to each addition (the model is linear in its inputs but for the column's
        smooth friction), each column scaled to unit RMS over the data.
    """
    model = problem.model
    out_idx = list(model.output_states)
    columns = []
    for index, segment in enumerate(problem.segments):
        z0 = nodes[:, problem.offsets[index]]
        base = model.simulate(z0, segment.inputs, estimate, problem.vehicle,
                              problem.dt)[out_idx]
        weight = problem.output_weight[:, None] * segment.output_weight()
        block = np.zeros((segment.t.size, len(out_idx), len(additions)))
        for m, (j, signals) in enumerate(additions):
            moved = segment.inputs.copy()
            moved[j] = segment.inputs[j] + _STEP * signals[index]
            response = model.simulate(z0, moved, estimate, problem.vehicle,
                                      problem.dt)[out_idx]
            block[:, :, m] = ((response - base) / _STEP * weight).T
        columns.append(block)
    return _unit_rms(columns)


def _unit_rms(columns: list[np.ndarray]) -> list[np.ndarray]:
    """Per-segment direction blocks (n, n_outputs, m), each direction scaled to unit RMS
    over all segments (a direction that is zero everywhere left as it is)."""
    rms = np.sqrt(sum(np.sum(c ** 2, axis=(0, 1)) for c in columns)
                  / max(sum(c.shape[0] for c in columns), 1))
    rms = np.where(rms > 0, rms, 1.0)
    return [c / rms for c in columns]


def _output_directions(analysis: Analysis, problem: MultipleShooting
                       ) -> tuple[list[str], list[np.ndarray]]:
    """The weighted static directions (per segment, (n, n_outputs, 2·n_outputs)): the cube
    and the centred absolute value of each fitted output, on that output alone."""
    outputs = list(problem.model.outputs)
    m = 2 * len(outputs)
    directions = [np.zeros((s.t.size, len(outputs), m)) for s in problem.segments]
    names = []
    for o, name in enumerate(outputs):
        every = np.concatenate([y[o] for y in analysis.simulated])
        scale = float(np.sqrt(np.mean(every ** 2))) or 1.0
        mean_abs = float(np.mean(np.abs(every)))
        for block, y, segment in zip(directions, analysis.simulated, problem.segments,
                                     strict=True):
            weight = problem.output_weight[o] * segment.output_weight()[o]
            block[:, o, 2 * o] = _added(y[o], "cube", scale, mean_abs) * weight
            block[:, o, 2 * o + 1] = _added(y[o], "abs", scale, mean_abs) * weight
        names += [f"{name}^3", f"|{name}|"]
    return names, _unit_rms(directions)


def _tested(analysis: Analysis, names: list[str], directions: list[np.ndarray]
            ) -> NonlinearityCheck:
    _, score, _, cov = _score_of(analysis, directions)
    test = wald_test(names, score, cov, analysis.critical)
    return NonlinearityCheck(tuple(names), test.statistic, test.dof, test.p_value)


def output_nonlinearity_check(analysis: Analysis, problem: MultipleShooting
                              ) -> NonlinearityCheck | None:
    """The linearity check at the outputs (module docstring); ``None`` without
    sensitivities."""
    if not analysis.sensitivities:
        return None
    return _tested(analysis, *_output_directions(analysis, problem))


def output_nonlinearity_warning(check: NonlinearityCheck | None,
                                free_driver: Sequence[str]) -> list[IdentWarning]:
    """The ``output_nonlinearity`` warning when the output check rejects linearity."""
    return _warning("output_nonlinearity", check, free_driver,
                    "the driver torque or the steering angle does not follow the model "
                    "linearly", "a driver torque that saturates, a column or a sensor that "
                    "is not linear", "the range of this log")


def _warning(code: str, check: NonlinearityCheck | None, free_driver: Sequence[str],
             finding: str, causes: str, over: str) -> list[IdentWarning]:
    """Warning ``code`` naming every free driver parameter when ``check`` rejects."""
    if check is None or not check.significant:
        return []
    return [IdentWarning(
        code, f"{finding} (p = {check.p_value:.2g} for {', '.join(check.directions)} added "
        f"to them): {causes}; each estimate is an average over {over}, and its interval "
        "does not cover that", tuple(free_driver))]


def nonlinearity_check(analysis: Analysis, problem: MultipleShooting, nodes: np.ndarray,
                       estimate: np.ndarray) -> NonlinearityCheck | None:
    """The linearity check of the fit (module docstring); ``None`` without sensitivities,
    node states or a visual angle among the inputs."""
    if not analysis.sensitivities or nodes is None \
            or not set(VISUAL_INPUTS) & set(problem.model.inputs):
        return None
    return _tested(analysis, *_directions(problem, nodes, estimate))


def nonlinearity_warning(check: NonlinearityCheck | None,
                         free_driver: Sequence[str]) -> list[IdentWarning]:
    """The ``input_nonlinearity`` warning when the check rejects the linear driver."""
    return _warning("input_nonlinearity", check, free_driver,
                    "the driver does not respond linearly to the visual angles",
                    "a dead band, a saturation, or gains that change with the angle's size "
                    "or side", "the angles of this log")
