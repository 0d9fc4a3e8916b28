"""Settings of the shared-control MPC (SPEC §9) as a documented, validated dataclass.

Weights are written as inverse squares of "acceptable" sizes so that a cost of 1 means
"one acceptable deviation during one step": ``q_y = 1/(0.1 m)²`` penalises a 10 cm offset
as much as ``w_share = 1/(1 N·m)²`` penalises a 1 N·m sharing error. All costs are summed
over the ``horizon`` prediction steps.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import asdict, dataclass, fields, replace
from pathlib import Path
from typing import Any

from mpc_share.params import ParameterError

__all__ = ["MPCSettings", "FAR_PREVIEWS"]

# How the controller previews the far angle the driver will see over the horizon.
FAR_PREVIEWS = ("tangent", "held", "linear")


@dataclass(frozen=True)
class MPCSettings:
    """Tunable parameters of :class:`mpc_share.mpc.controller.SharedControlMPC`.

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
        multiplier of the hard constraint for the soft constraint to be exact.
    lane_backoff : float
        Tightening of the lane constraint ``|y_cg| ≤ lane_width/2 − width/2 − lane_backoff``, m,
        a margin for the plant/model mismatch (the tangent far angle, unmodelled wind).
    far_preview : str
        Far angle the driver is predicted to see over the horizon: ``tangent`` (the
        track's tangent-point table along the previewed arc length at the measured
        offset), ``held`` (the measured far angle held) or ``linear`` (``D_far·rho``).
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
    """

    dt: float = 0.04
    horizon: int = 50
    alpha: float = 0.5
    q_y: float = 100.0
    q_psi: float = 100.0
    w_share: float = 0.1
    r_gamma: float = 0.02
    r_rate: float = 0.002
    terminal_factor: float = 5.0
    gamma_a_max: float = 5.0
    rate_max: float = 25.0
    lane_penalty: float = 2000.0
    lane_backoff: float = 0.1
    far_preview: str = "tangent"
    speed_tolerance: float = 0.05
    v_min: float = 8.0
    v_max: float = 35.0
    max_iter: int = 200
    eps_abs: float = 1e-4
    eps_rel: float = 1e-4
    rho_interval: int = 25

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if f.name == "far_preview":
                if value not in FAR_PREVIEWS:
                    raise ParameterError(f"MPCSettings.far_preview must be one of "
                                         f"{', '.join(FAR_PREVIEWS)}, got {value!r}")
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
                    "speed_tolerance", "v_min", "max_iter", "eps_abs", "rho_interval")
        for name in positive:
            if not getattr(self, name) > 0:
                raise ParameterError(f"MPCSettings.{name} must be > 0, got {getattr(self, name)}")
        for name in ("q_psi", "w_share", "r_gamma", "r_rate", "terminal_factor", "lane_backoff",
                     "eps_rel"):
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
        path = Path(path)
        try:
            data = tomllib.loads(path.read_text())
        except FileNotFoundError:
            raise ParameterError(f"MPC settings file not found: {path}") from None
        except tomllib.TOMLDecodeError as exc:
            raise ParameterError(f"MPC settings file {path} is not valid TOML: {exc}") from None
        if isinstance(data.get("mpc"), dict) and len(data) == 1:
            data = data["mpc"]
        return cls.from_mapping(data, source=str(path))
