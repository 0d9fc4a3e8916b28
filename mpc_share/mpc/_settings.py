"""Settings of the shared-control MPC (docs/mpc.md) as a documented, validated dataclass.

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
from dataclasses import asdict, dataclass, fields, replace
from pathlib import Path
from typing import Any

from mpc_share.params import ParameterError, read_toml

__all__ = ["MPCSettings", "FAR_PREVIEWS", "STRUCTURES"]

# How the controller previews the far angle the driver will see over the horizon.
FAR_PREVIEWS = ("tangent", "held", "linear")
# QP transcriptions (see mpc_share.mpc._formulation).
STRUCTURES = ("condensed", "sparse")


@dataclass(frozen=True)
class MPCSettings:
    """Tunable parameters of :class:`mpc_share.mpc._controller.SharedControlMPC`.

    Attributes
    ----------
    dt : float
        Control period and prediction step, s.
    horizon : int
        Number of prediction steps ``N`` (the horizon covers ``N·dt`` s).
    alpha : float
        Sharing level in (0, 1): the share of the total torque the assist should supply;
        the sharing term is ``(gamma_a − alpha2·gamma_d)²`` with ``alpha2 = alpha/(1−alpha)``.
    q_y : float
        Weight on the lateral offset of the centre of gravity ``y_cg``, 1/m².
    q_psi : float
        Weight on the heading error ``psi_L``, 1/rad².
    w_share : float
        Weight on the sharing (conflict) error ``gamma_a − alpha2·gamma_d``, 1/(N·m)².
    r_gamma : float
        Weight on the assist torque, 1/(N·m)².
    r_rate : float
        Weight on the assist torque rate, 1/(N·m/s)².
    terminal_factor : float
        The terminal cost is the stage cost on ``y_cg`` and ``psi_L`` times this factor, -.
    gamma_a_max : float
        Hard bound on ``|gamma_a|``, N·m.
    rate_max : float
        Hard bound on ``|d gamma_a/dt|``, N·m/s (``|Δgamma_a| ≤ rate_max·dt`` per step).
    lane_penalty : float
        Exact (L1) penalty on a lane-boundary violation, 1/m per step. It must exceed the
        multiplier of the hard constraint for the soft constraint to be exact: checked
        against the hard-constrained QP (Clarabel) at every step of the distraction and
        meander runs, 1000 never let a feasible bound be violated, 200 did (49 of 750
        steps of the distraction scenario).
    lane_penalty_quad : float
        Additional quadratic penalty on the violation, 1/m² per step. It does not change
        the solution while the hard constraint is feasible (the L1 part keeps the penalty
        exact) but conditions the QP: OSQP needs fewer iterations.
    lane_backoff : float
        Tightening of the lane constraint ``|y_cg| ≤ lane_width/2 − width/2 − lane_backoff``, m,
        a margin for the plant/model mismatch (the tangent far angle, unmodelled wind).
    far_preview : str
        Far angle the driver is predicted to see over the horizon: ``tangent`` (the
        track's tangent-point table along the previewed arc length at the measured
        offset), ``held`` (the measured far angle held) or ``linear`` (``D_far·rho``).
    structure : str
        QP transcription: ``condensed`` (states eliminated, ``torque_moves + N``
        variables; default, chosen by measurement) or ``sparse`` (states kept as
        variables, N(nz + 2) variables).
    torque_moves : int
        Move blocking: number of free torque values over the horizon (the first blocks
        one step long, then geometrically longer, see
        :func:`mpc_share.mpc._formulation.block_starts`); 0 frees the torque at every step.
        The default 10 was chosen by closed-loop measurement: the lane keeping and the
        conflict metrics of 50 free torques, with OSQP's slow solves (p99) about seven
        times faster.
    speed_tolerance : float
        The QP matrices are re-discretised when the speed moved more than this from the
        speed of the current matrices, m/s.
    v_min, v_max : float
        Speed range the discretisation is built and verified for, m/s.
    max_iter : int
        OSQP iteration cap; hitting it triggers the fallback.
    eps_abs, eps_rel : float
        OSQP absolute / relative tolerances.
    rho_interval : int
        OSQP adaptive-rho interval in iterations (a fixed count keeps runs deterministic
        and identical to the generated C solver; 0 would make it depend on timing).
    check_interval : int
        OSQP checks termination every this many iterations. A check (residual norms,
        three matrix-vector products) costs about as much as an iteration; checking every
        5th cuts the time of the long solves that set the p99 by about a third (measured
        160 → 102 µs), at the price of 5 iterations for the solves that would stop after 1.
    """

    dt: float = 0.04
    horizon: int = 50
    alpha: float = 0.5
    q_y: float = 25.0
    q_psi: float = 25.0
    w_share: float = 0.5
    r_gamma: float = 0.02
    r_rate: float = 0.01
    terminal_factor: float = 5.0
    gamma_a_max: float = 5.0
    rate_max: float = 25.0
    lane_penalty: float = 1000.0
    lane_penalty_quad: float = 200.0
    lane_backoff: float = 0.1
    far_preview: str = "tangent"
    structure: str = "condensed"
    torque_moves: int = 10
    speed_tolerance: float = 0.05
    v_min: float = 8.0
    v_max: float = 35.0
    max_iter: int = 400
    eps_abs: float = 1e-3
    eps_rel: float = 1e-3
    rho_interval: int = 10
    check_interval: int = 5

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            choices = {"far_preview": FAR_PREVIEWS, "structure": STRUCTURES}.get(f.name)
            if choices is not None:
                if value not in choices:
                    raise ParameterError(f"MPCSettings.{f.name} must be one of "
                                         f"{', '.join(choices)}, got {value!r}")
                continue
            if isinstance(value, bool) or not isinstance(value, (int, float)) \
                    or not math.isfinite(value):
                raise ParameterError(f"MPCSettings.{f.name} must be a finite number, "
                                     f"got {value!r}")
            if f.type in ("int", int):
                if value != int(value):
                    raise ParameterError(f"MPCSettings.{f.name} must be an integer, got {value}")
                object.__setattr__(self, f.name, int(value))
            else:
                object.__setattr__(self, f.name, float(value))
        positive = ("dt", "horizon", "q_y", "gamma_a_max", "rate_max", "lane_penalty",
                    "speed_tolerance", "v_min", "max_iter", "eps_abs", "rho_interval",
                    "check_interval")
        for name in positive:
            if not getattr(self, name) > 0:
                raise ParameterError(f"MPCSettings.{name} must be > 0, got {getattr(self, name)}")
        for name in ("torque_moves", "q_psi", "w_share", "r_gamma", "r_rate", "terminal_factor",
                     "lane_backoff", "lane_penalty_quad", "eps_rel"):
            if getattr(self, name) < 0:
                raise ParameterError(f"MPCSettings.{name} must be >= 0, got {getattr(self, name)}")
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
        """Largest torque change between two control steps, N·m (``rate_max·dt``)."""
        return self.rate_max * self.dt

    def replace(self, **changes: Any) -> MPCSettings:
        """A validated copy with some fields changed; unknown names raise ``TypeError``."""
        return replace(self, **changes)

    def to_dict(self) -> dict[str, Any]:
        """The settings as a plain ``dict`` (TOML/JSON friendly)."""
        return asdict(self)

    @classmethod
    def from_mapping(cls, data: dict[str, Any], source: str = "settings") -> MPCSettings:
        """Build from a mapping; unknown keys are an error naming them."""
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise ParameterError(f"unknown MPC setting(s) in {source}: {', '.join(unknown)} "
                                 f"(expected some of {', '.join(sorted(known))})")
        return cls(**data)

    @classmethod
    def from_toml(cls, path: str | Path) -> MPCSettings:
        """Load from a TOML file of ``key = value`` lines (any subset of the fields).

        A ``[mpc]`` table is accepted too, so the settings can live in a larger file.
        """
        data = read_toml(path, "MPC settings")
        if isinstance(data.get("mpc"), dict) and len(data) == 1:
            data = data["mpc"]
        return cls.from_mapping(data, source=str(path))
