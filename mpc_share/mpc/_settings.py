"""Settings of the shared-control MPC (docs/mpc.md) as frozen, validated dataclasses, split
as the problem is: :class:`MPCSettings` holds the horizon and step, the sharing level and
the prediction choices, and one object per part of the problem — the cost
(:class:`Weights`), the limits (:class:`Limits`), the QP and the solver that runs it
(:class:`QPOptions`, with :class:`DAQPOptions` and :class:`OSQPOptions`) and what only the
``adaptive`` mode reads (:class:`AdaptiveSettings`). A TOML or JSON file has the same
layout: top-level keys and one table per part (``[weights]``, ``[limits]``, ``[qp]`` with
``[qp.daqp]`` and ``[qp.osqp]``, ``[adaptive]``; docs/schemas/mpc_settings.schema.json).

Weights are inverse squares of "acceptable" sizes, so that a cost of 1 means one
acceptable deviation during one step: the default ``q_y = 25 = 1/(0.2 m)²`` penalises a
20 cm offset as much as ``w_share = 0.5 ≈ 1/(1.4 N·m)²`` penalises a 1.4 N·m sharing
error. All costs are summed over the ``horizon`` prediction steps. The defaults were
chosen by closed-loop measurement (``benchmarks/assist_comparison.py``): a stronger
offset weight centres the car better but fights the driver's own line (more conflict),
a stronger sharing weight lets the distraction scenario drift further.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import asdict, dataclass, field, fields, replace
from pathlib import Path
from typing import Any

from mpc_share.params import ParameterError, read_toml

__all__ = ["MPCSettings", "Weights", "Limits", "QPOptions", "AdaptiveSettings", "OSQPOptions",
           "DAQPOptions", "FAR_PREVIEWS", "FORECASTS", "STRUCTURES", "QP_SOLVERS",
           "HORIZON_RANGE", "MOVED_KEYS"]

# How the controller previews the far angle the driver will see over the horizon.
FAR_PREVIEWS = ("tangent", "held", "linear")
# How the disturbance mode forecasts the driver torque over the horizon.
FORECASTS = ("model", "hold")
# QP transcriptions (see mpc_share.mpc._formulation).
STRUCTURES = ("condensed", "sparse")
# QP solvers the controller (and its C export) can run (mpc_share.mpc._solvers).
QP_SOLVERS = ("daqp", "osqp")
# Prediction steps N the controller (and its C export) accepts: the QP grows as N², and
# beyond 200 steps a set-up takes minutes.
HORIZON_RANGE = (2, 200)


def _check_numbers(settings: Any, positive: tuple[str, ...], nonnegative: tuple[str, ...],
                   skip: tuple[str, ...] = ()) -> None:
    """Validate and normalise the numeric fields of a settings dataclass (in place).

    Every field not in ``skip`` must be a finite number (``bool`` fields a bool); ``int``
    fields are stored as ``int``, the others as ``float``.
    """
    kind = type(settings).__name__
    for f in fields(settings):
        if f.name in skip:
            continue
        value = getattr(settings, f.name)
        if f.type in ("bool", bool):
            if not isinstance(value, bool):
                raise ParameterError(f"{kind}.{f.name} must be true or false, got {value!r}")
            continue
        if isinstance(value, bool) or not isinstance(value, (int, float)) \
                or not math.isfinite(value):
            raise ParameterError(f"{kind}.{f.name} must be a finite number, got {value!r}")
        if f.type in ("int", int):
            if value != int(value):
                raise ParameterError(f"{kind}.{f.name} must be an integer, got {value}")
            object.__setattr__(settings, f.name, int(value))
        else:
            object.__setattr__(settings, f.name, float(value))
    for name in positive:
        if not getattr(settings, name) > 0:
            raise ParameterError(f"{kind}.{name} must be > 0, got {getattr(settings, name)}")
    for name in nonnegative:
        if getattr(settings, name) < 0:
            raise ParameterError(f"{kind}.{name} must be >= 0, got {getattr(settings, name)}")


def _build(cls: type, values: dict[str, Any], source: str) -> Any:
    """``cls(**values)``; a value it refuses raises ``ParameterError`` naming ``source``."""
    try:
        return cls(**values)
    except ParameterError as exc:
        raise ParameterError(f"{source}: {exc}") from None


def _known(cls: type, data: Mapping[str, Any], what: str) -> dict[str, Any]:
    """``data`` as keyword arguments of ``cls``; unknown keys raise ``ParameterError``."""
    known = {f.name for f in fields(cls)}
    unknown = sorted(set(data) - known)
    if unknown:
        raise ParameterError(f"unknown {what}: {', '.join(unknown)} "
                             f"(expected some of {', '.join(sorted(known))})")
    return dict(data)


def _choice(settings: Any, name: str, choices: tuple[str, ...]) -> None:
    value = getattr(settings, name)
    if value not in choices:
        raise ParameterError(f"{type(settings).__name__}.{name} must be one of "
                             f"{', '.join(choices)}, got {value!r}")


class _Part:
    """What every part of the settings shares: a validated ``replace`` and ``from_mapping``."""

    _table = ""  # the part's table in a settings file

    def replace(self, **changes: Any) -> Any:
        """A validated copy with some fields changed; unknown names raise ``TypeError``."""
        return replace(self, **changes)  # type: ignore[type-var]

    @classmethod
    def from_mapping(cls, data: Mapping[str, Any], source: str = "the settings") -> Any:
        """Build from a mapping (the part's table); unknown keys are an error naming them."""
        if not isinstance(data, Mapping):
            raise ParameterError(f"[{cls._table}] in {source} must be a table")
        return _build(cls, _known(cls, data, f"key(s) of [{cls._table}] in {source}"), source)


@dataclass(frozen=True)
class OSQPOptions(_Part):
    """Options of the OSQP solver that runs the MPC's QP (not part of the problem).

    They are what :class:`~mpc_share.mpc.SharedControlMPC` sets OSQP up with and what the
    embedded OSQP of the C export is generated with (:meth:`to_osqp`). The defaults were
    chosen on closed-loop QP sequences (``benchmarks/mpc_step_timing.py``; figures in
    docs/benchmarks.md): over-relaxation and a fixed rho-update interval shorten the long
    solves, and checking termination every few iterations makes those cheaper at the
    price of a few iterations for the short ones.

    Attributes
    ----------
    max_iter : int
        OSQP iteration cap; hitting it triggers the fallback.
    eps_abs, eps_rel : float
        OSQP absolute / relative tolerances.
    rho_interval : int
        OSQP adaptive-rho interval in iterations (a fixed count keeps runs deterministic
        and identical to the generated C solver; 0 would make it depend on timing).
    check_interval : int
        OSQP checks termination every this many iterations. A check (residual norms,
        three matrix-vector products) costs about as much as an iteration, so checking
        every few iterations cuts the time of the long solves, at the price of a few
        iterations for the solves that would stop after one.
    relaxation : float
        ADMM over-relaxation in (0, 2), -: OSQP's ``alpha`` (named apart from the sharing
        level ``alpha`` of :class:`MPCSettings`).
    scaling : int
        Ruiz equilibration iterations of the problem data (0 = none).
    polishing : bool
        Refine the solution by an extra linear solve (off: it costs more than it brings).
    warm_starting : bool
        Start every solve from the previous iterate (the controller relies on it).
    adaptive_rho : bool
        Update the ADMM step ``rho`` every ``rho_interval`` iterations.

    Examples
    --------
    >>> OSQPOptions(max_iter=100).to_osqp()["max_iter"]
    100
    """

    max_iter: int = 400
    eps_abs: float = 1e-3
    eps_rel: float = 1e-3
    rho_interval: int = 10
    check_interval: int = 5
    relaxation: float = 1.8
    scaling: int = 10
    polishing: bool = False
    warm_starting: bool = True
    adaptive_rho: bool = True

    def __post_init__(self) -> None:
        _check_numbers(self, positive=("max_iter", "eps_abs", "rho_interval", "check_interval"),
                       nonnegative=("eps_rel", "scaling"))
        if not 0 < self.relaxation < 2:
            raise ParameterError(f"OSQPOptions.relaxation must be in (0, 2), got "
                                 f"{self.relaxation}")
        if not self.max_iter <= 100_000:
            raise ParameterError(f"OSQPOptions.max_iter must be at most 100000, got "
                                 f"{self.max_iter}")

    _table = "qp.osqp"

    def to_osqp(self) -> dict[str, float | int | bool]:
        """The keyword arguments of ``osqp.OSQP.setup`` (OSQP's own option names)."""
        return {"max_iter": self.max_iter, "eps_abs": self.eps_abs, "eps_rel": self.eps_rel,
                "polishing": self.polishing, "warm_starting": self.warm_starting,
                "adaptive_rho": self.adaptive_rho, "adaptive_rho_interval": self.rho_interval,
                "check_termination": self.check_interval, "alpha": self.relaxation,
                "scaling": self.scaling, "verbose": False}



@dataclass(frozen=True)
class DAQPOptions(_Part):
    """Options of the DAQP solver (dual active set) that runs the MPC's QP by default.

    DAQP solves the condensed QP with the lane rows as its native soft constraints (the
    slack variables and rows of the OSQP form disappear: 10 variables and 70 rows instead
    of 60 and 170 with the default 10 torque moves), warm-started from the previous
    step's working set, so that a step usually needs very few iterations
    (``benchmarks/qp_solvers.py`` compares it with OSQP on closed-loop QP sequences).

    Attributes
    ----------
    iter_limit : int
        Iteration cap (one iteration adds or removes one constraint of the working set);
        hitting it triggers the fallback. Measured counts (``benchmarks/qp_solvers.py``):
        at most 4 at a constant speed, at most 99 in the 10–30 m/s sweep, where the QP
        matrices change at most steps and, at the highest speeds in the bends, up to
        about 50 lane rows are active (a cold start needs 40–70 iterations there); the
        default 150 has a margin of half that, and the step-time bound it implies is
        written in the generated C header.
    primal_tol : float
        Largest accepted constraint violation, in the units of each row (m, N·m), -.
    dual_tol : float
        Largest accepted negative multiplier (DAQP's default), -.
    zero_tol : float
        Values below this are taken as zero (DAQP's default), -.
    pivot_tol : float
        Smallest pivot of the working-set factorisation before it is refactorised
        (DAQP's default), -.

    Examples
    --------
    >>> DAQPOptions(iter_limit=10).iter_limit
    10
    """

    iter_limit: int = 150
    primal_tol: float = 1e-6
    dual_tol: float = 1e-12
    zero_tol: float = 1e-11
    pivot_tol: float = 1e-8

    def __post_init__(self) -> None:
        _check_numbers(self, positive=("iter_limit", "primal_tol", "dual_tol", "zero_tol",
                                       "pivot_tol"), nonnegative=())
        if not self.iter_limit <= 10_000:
            raise ParameterError(f"DAQPOptions.iter_limit must be at most 10000, got "
                                 f"{self.iter_limit}")

    _table = "qp.daqp"

    def to_daqp(self) -> dict[str, float | int]:
        """The ``daqp.Model.settings`` entries (DAQP's own names; the rest keep DAQP's
        defaults)."""
        return dict(asdict(self))



@dataclass(frozen=True)
class Weights(_Part):
    """Weights of the MPC's cost, each summed over the prediction steps.

    Attributes
    ----------
    q_y : float, default 25.0
        Weight on the lateral offset of the centre of gravity ``y_cg``, 1/m² (> 0).
    q_psi : float, default 25.0
        Weight on the heading error ``psi_L``, 1/rad².
    w_share : float, default 0.5
        Weight on the sharing (conflict) error ``gamma_a − alpha2·gamma_d``, 1/(N·m)².
    r_gamma : float, default 0.02
        Weight on the assist torque, 1/(N·m)².
    r_rate : float, default 0.01
        Weight on the assist torque rate, 1/(N·m/s)².
    terminal_factor : float, default 5.0
        The terminal cost is the stage cost on ``y_cg`` and ``psi_L`` times this factor, -.

    Examples
    --------
    >>> Weights(w_share=1.0).q_y
    25.0
    """

    q_y: float = 25.0
    q_psi: float = 25.0
    w_share: float = 0.5
    r_gamma: float = 0.02
    r_rate: float = 0.01
    terminal_factor: float = 5.0

    _table = "weights"

    def __post_init__(self) -> None:
        _check_numbers(self, positive=("q_y",),
                       nonnegative=("q_psi", "w_share", "r_gamma", "r_rate", "terminal_factor"))


@dataclass(frozen=True)
class Limits(_Part):
    """Limits of the assist torque and the soft lane constraint.

    Attributes
    ----------
    gamma_a_max : float, default 5.0
        Hard bound on ``|gamma_a|``, N·m (> 0).
    rate_max : float, default 25.0
        Hard bound on ``|d gamma_a/dt|``, N·m/s (``|Δgamma_a| ≤ rate_max·dt`` per step; > 0).
    lane_penalty : float, default 1000.0
        Exact (L1) penalty on a lane-boundary violation, 1/m per step (> 0). It must exceed
        the multiplier of the hard constraint for the soft constraint to be exact: checked
        against the hard-constrained QP (Clarabel) at every step of the distraction and
        meander runs, 1000 never let a feasible bound be violated, 200 did (49 of 750
        steps of the distraction scenario).
    lane_penalty_quad : float, default 200.0
        Additional quadratic penalty on the violation, 1/m² per step. It does not change
        the solution while the hard constraint is feasible (the L1 part keeps the penalty
        exact) but conditions the QP: OSQP needs fewer iterations.
    lane_backoff : float, default 0.1
        Tightening of the lane constraint
        ``|y_cg| ≤ lane_width/2 − width/2 − lane_backoff``, m: a margin for the
        plant/model mismatch (the tangent far angle, unmodelled wind).

    Examples
    --------
    >>> Limits(gamma_a_max=3.0).rate_max
    25.0
    """

    gamma_a_max: float = 5.0
    rate_max: float = 25.0
    lane_penalty: float = 1000.0
    lane_penalty_quad: float = 200.0
    lane_backoff: float = 0.1

    _table = "limits"

    def __post_init__(self) -> None:
        _check_numbers(self, positive=("gamma_a_max", "rate_max", "lane_penalty"),
                       nonnegative=("lane_penalty_quad", "lane_backoff"))


@dataclass(frozen=True)
class QPOptions(_Part):
    """How the MPC's QP is transcribed and which solver, with which options, runs it.

    Attributes
    ----------
    solver : str, default ``"daqp"``
        ``daqp`` (dual active set on the condensed QP with soft lane rows; chosen by
        measurement: ``benchmarks/qp_solvers.py``) or ``osqp`` (ADMM on the QP with slack
        variables; needed by the ``sparse`` structure).
    structure : str, default ``"condensed"``
        QP transcription: ``condensed`` (states eliminated, ``torque_moves + N``
        variables; chosen by measurement) or ``sparse`` (states kept as variables,
        ``N·(nz + 2)`` variables).
    daqp : DAQPOptions
        Options of DAQP (iteration cap, tolerances).
    osqp : OSQPOptions
        Options of OSQP (iteration cap, tolerances, ...).

    Examples
    --------
    >>> QPOptions(solver="osqp", osqp=OSQPOptions(max_iter=100)).osqp.max_iter
    100
    """

    solver: str = "daqp"
    structure: str = "condensed"
    daqp: DAQPOptions = field(default_factory=DAQPOptions)
    osqp: OSQPOptions = field(default_factory=OSQPOptions)

    _table = "qp"

    def __post_init__(self) -> None:
        _choice(self, "solver", QP_SOLVERS)
        _choice(self, "structure", STRUCTURES)
        for name, kind in (("daqp", DAQPOptions), ("osqp", OSQPOptions)):
            if not isinstance(getattr(self, name), kind):
                raise ParameterError(f"QPOptions.{name} must be {kind.__name__}, got "
                                     f"{getattr(self, name)!r}")
        if self.solver == "daqp" and self.structure != "condensed":
            raise ParameterError("QPOptions.solver 'daqp' needs structure 'condensed' (the "
                                 "sparse QP is solved by solver = 'osqp')")

    @property
    def iteration_cap(self) -> int:
        """The iteration cap of the chosen solver (``daqp.iter_limit`` or
        ``osqp.max_iter``)."""
        return self.daqp.iter_limit if self.solver == "daqp" else self.osqp.max_iter

    @classmethod
    def from_mapping(cls, data: Mapping[str, Any], source: str = "the settings"
                     ) -> QPOptions:
        """Build from a ``[qp]`` table with optional ``[qp.daqp]`` and ``[qp.osqp]``
        tables; unknown keys are an error naming them."""
        if not isinstance(data, Mapping):
            raise ParameterError(f"[qp] in {source} must be a table")
        data = dict(data)
        misplaced = sorted(set(data) & set(SOLVER_KEYS))
        if misplaced:
            raise ParameterError(f"key '{misplaced[0]}' of [qp] in {source} belongs in "
                                 "[qp.osqp]")
        tables = {}
        for name, kind in (("daqp", DAQPOptions), ("osqp", OSQPOptions)):
            table = data.pop(name, {})
            if not isinstance(table, Mapping):
                raise ParameterError(f"[qp.{name}] in {source} must be a table of "
                                     f"{name.upper()} options")
            tables[name] = kind.from_mapping(table, source)
        return _build(cls, {**_known(cls, data, f"key(s) of [qp] in {source}"), **tables},
                      source)


@dataclass(frozen=True)
class AdaptiveSettings(_Part):
    """Settings only the ``mpc-adaptive`` mode reads (the other modes ignore them).

    Attributes
    ----------
    risk_onset : float, default 0.25
        The lane-risk authority (:mod:`mpc_share.mpc._risk`) starts to fade the sharing
        weight when the predicted offset of the centre of gravity comes within this
        distance of the lane margin, m; 0 disables it.
    risk_full : float, default 0.1
        Distance to the lane margin at which the lane risk has faded the sharing weight
        to zero (lane keeping and the torque cost alone), m; below ``risk_onset``.
    risk_preview : float, default 0.5
        The offset is predicted this far ahead at the current lateral speed (a
        time-to-lane-crossing test), s.
    handback_curvature : float, default 1e-3
        After a lapse of the driver (the engagement detector's flag) in a bend, the
        authority is handed back once the previewed road no longer turns that way with at
        least this curvature (:mod:`mpc_share.mpc._handback`), 1/m; 0 hands it back
        wherever the driver is back.
    handback_share : float, default 0.5
        The largest sharing factor handed back while the bend of a lapse lasts, within
        0–1 (0: the automation keeps all the authority to the end of the bend; 1: no
        hold), -.

    Examples
    --------
    >>> AdaptiveSettings(risk_onset=0.0).risk_full
    0.1
    """

    risk_onset: float = 0.25
    risk_full: float = 0.1
    risk_preview: float = 0.5
    handback_curvature: float = 1e-3
    handback_share: float = 0.5

    _table = "adaptive"

    def __post_init__(self) -> None:
        _check_numbers(self, positive=(), nonnegative=tuple(f.name for f in fields(self)))
        if self.handback_share > 1:
            raise ParameterError(f"AdaptiveSettings.handback_share must be within 0–1, got "
                                 f"{self.handback_share}")
        if self.risk_onset > 0 and not self.risk_full < self.risk_onset:
            raise ParameterError(f"AdaptiveSettings.risk_full ({self.risk_full}) must be "
                                 f"below risk_onset ({self.risk_onset}); risk_onset = 0 "
                                 "disables the lane risk")


SOLVER_KEYS = tuple(f.name for f in fields(OSQPOptions))

# The parts of the settings: field of MPCSettings → its class.
_PARTS: dict[str, type] = {"weights": Weights, "limits": Limits, "qp": QPOptions,
                           "adaptive": AdaptiveSettings}

MOVED_KEYS: dict[str, str] = {
    **{f.name: f"[{part}] {f.name}" for part, cls in _PARTS.items() if part != "qp"
       for f in fields(cls)},
    "qp_solver": "[qp] solver", "structure": "[qp] structure", "daqp": "[qp.daqp]",
    "solver": "[qp.osqp]", **{name: f"[qp.osqp] {name}" for name in SOLVER_KEYS},
}
"""Keys of the earlier flat settings layout and where each one lives now (a file that
still uses one is refused with this place named)."""


@dataclass(frozen=True)
class MPCSettings:
    """Tunable parameters of :class:`~mpc_share.mpc.SharedControlMPC`: the horizon and step,
    the sharing level and the prediction choices, and one object per part of the problem.

    Attributes
    ----------
    dt : float, default 0.04
        Control period and prediction step, s (0 < dt ≤ 1).
    horizon : int, default 50
        Number of prediction steps ``N`` (the horizon covers ``N·dt`` s), within 2–200.
    torque_moves : int, default 10
        Move blocking: number of free torque values over the horizon (the first blocks
        one step long, then geometrically longer, see
        :func:`mpc_share.mpc._blocking.block_starts`); 0 frees the torque at every step.
        The default 10 was chosen by closed-loop measurement: the lane keeping and the
        conflict metrics of 50 free torques, at a fraction of the solve time.
    alpha : float, default 0.5
        Sharing level in (0, 1): the share of the total torque the assist should supply;
        the sharing term is ``(gamma_a − alpha2·gamma_d)²`` with ``alpha2 = alpha/(1−alpha)``.
    far_preview : str, default ``"tangent"``
        Far angle the driver is predicted to see over the horizon: ``tangent`` (the
        track's tangent-point table along the previewed arc length at the measured
        offset), ``held`` (the measured far angle held) or ``linear`` (``D_far·rho``).
    forecast : str, default ``"model"``
        Driver torque the ``disturbance`` mode expects over the horizon: ``model`` (the
        driver model run forward on the previewed road, an attentive driver) or ``hold``
        (the measured torque held: right for a driver who stopped looking, wrong by the
        torque the next bend needs for one who did not). The other modes ignore it.
    speed_tolerance : float, default 0.05
        The QP matrices are re-discretised when the speed moved more than this from the
        speed of the current matrices, m/s.
    v_min, v_max : float, default 8.0, 35.0
        Speed range the discretisation is built and verified for, m/s (the speed is
        clipped to it).
    weights : Weights
        The cost's weights (``[weights]`` in a file).
    limits : Limits
        Torque, rate and lane limits (``[limits]``).
    qp : QPOptions
        QP structure, solver and solver options (``[qp]``, ``[qp.daqp]``, ``[qp.osqp]``).
    adaptive : AdaptiveSettings
        What only the ``mpc-adaptive`` mode reads (``[adaptive]``).

    Examples
    --------
    >>> st = MPCSettings(horizon=30, limits=Limits(gamma_a_max=3.0))
    >>> st.horizon, st.limits.gamma_a_max, st.qp.solver
    (30, 3.0, 'daqp')
    """

    dt: float = 0.04
    horizon: int = 50
    torque_moves: int = 10
    alpha: float = 0.5
    far_preview: str = "tangent"
    forecast: str = "model"
    speed_tolerance: float = 0.05
    v_min: float = 8.0
    v_max: float = 35.0
    weights: Weights = field(default_factory=Weights)
    limits: Limits = field(default_factory=Limits)
    qp: QPOptions = field(default_factory=QPOptions)
    adaptive: AdaptiveSettings = field(default_factory=AdaptiveSettings)

    def __post_init__(self) -> None:
        _choice(self, "far_preview", FAR_PREVIEWS)
        _choice(self, "forecast", FORECASTS)
        for name, kind in _PARTS.items():
            if not isinstance(getattr(self, name), kind):
                raise ParameterError(f"MPCSettings.{name} must be {kind.__name__}, got "
                                     f"{getattr(self, name)!r}")
        _check_numbers(self, skip=("far_preview", "forecast", *_PARTS),
                       positive=("dt", "horizon", "speed_tolerance", "v_min"),
                       nonnegative=("torque_moves",))
        if not HORIZON_RANGE[0] <= self.horizon <= HORIZON_RANGE[1]:
            raise ParameterError(f"MPCSettings.horizon must be within {HORIZON_RANGE[0]}–"
                                 f"{HORIZON_RANGE[1]}, got {self.horizon}")
        if not 0 < self.dt <= 1.0:
            raise ParameterError(f"MPCSettings.dt must be > 0 and at most 1 s, got {self.dt}")
        if not 0 < self.alpha < 1:
            raise ParameterError(f"MPCSettings.alpha must be in (0, 1), got {self.alpha}")
        if not self.v_max > self.v_min:
            raise ParameterError(f"MPCSettings.v_max ({self.v_max}) must exceed v_min "
                                 f"({self.v_min})")

    @property
    def alpha2(self) -> float:
        """Sharing ratio ``alpha/(1 − alpha)``: the assist torque wanted per N·m of driver, -."""
        return self.alpha / (1.0 - self.alpha)

    @property
    def rate_step(self) -> float:
        """Largest torque change between two control steps, N·m (``limits.rate_max·dt``)."""
        return self.limits.rate_max * self.dt

    def replace(self, **changes: Any) -> MPCSettings:
        """A validated copy with some fields changed; unknown names raise ``TypeError``
        (a field of a part is changed through the part:
        ``st.replace(limits=st.limits.replace(gamma_a_max=3.0))``)."""
        moved = sorted(set(changes) & set(MOVED_KEYS) - {f.name for f in fields(self)})
        if moved:
            raise TypeError(f"MPCSettings has no field {moved[0]!r}: it moved to "
                            f"{_moved_attribute(moved[0])}")
        return replace(self, **changes)

    def to_dict(self) -> dict[str, Any]:
        """The settings as a plain nested ``dict`` in the layout of a settings file
        (TOML/JSON friendly; :meth:`from_mapping` reads it back)."""
        return asdict(self)

    @classmethod
    def from_mapping(cls, data: Mapping[str, Any], source: str = "the settings"
                     ) -> MPCSettings:
        """Build from a mapping in the layout of a settings file: top-level keys and the
        tables ``weights``, ``limits``, ``qp`` (with ``daqp`` and ``osqp``) and
        ``adaptive``.

        Unknown keys are an error naming them; a key of the earlier flat layout is an
        error naming where it lives now.
        """
        data = dict(data)
        for name in data:
            if name in MOVED_KEYS and name not in _PARTS:
                raise ParameterError(f"settings key '{name}' in {source} moved to "
                                     f"{MOVED_KEYS[name]}")
        parts = {name: kind.from_mapping(data.pop(name, {}), source)
                 for name, kind in _PARTS.items()}
        return _build(cls, {**_known(cls, data, f"MPC setting(s) in {source}"), **parts},
                      source)

    @classmethod
    def from_toml(cls, path: str | Path) -> MPCSettings:
        """Load from a TOML file: any subset of the top-level keys and of the tables
        ``[weights]``, ``[limits]``, ``[qp]``, ``[qp.daqp]``, ``[qp.osqp]``,
        ``[adaptive]``.

        A ``[mpc]`` table holding the same layout (``[mpc.weights]`` ...) is accepted
        too, so the settings can live in a larger file.

        Examples
        --------
        >>> import pathlib, tempfile
        >>> path = pathlib.Path(tempfile.mkdtemp()) / "mpc.toml"
        >>> _ = path.write_text("horizon = 40\\n[limits]\\ngamma_a_max = 3.0\\n"
        ...                     "[qp.daqp]\\niter_limit = 200\\n")
        >>> st = MPCSettings.from_toml(path)
        >>> st.horizon, st.limits.gamma_a_max, st.qp.daqp.iter_limit
        (40, 3.0, 200)
        """
        data = read_toml(path, "MPC settings")
        if isinstance(data.get("mpc"), dict) and len(data) == 1:
            data = data["mpc"]
        return cls.from_mapping(data, source=str(path))


def _moved_attribute(name: str) -> str:
    """Where the earlier flat field ``name`` lives now, as Python spells it."""
    place = MOVED_KEYS[name]
    table, _, key = place.strip("[").partition("]")
    return f"settings.{table}{'.' + key.strip() if key.strip() else ''}"
