"""Profile likelihood of single parameters: re-optimise with one parameter held on a grid.

The Wald interval ``value ± 1.96·std`` assumes the objective is quadratic in the
parameter; near a bound or along a flat direction it is not. The profile holds the
parameter at each grid value (its search bounds set to that value, every other variable
re-optimised, warm-started from the estimate) and measures how much worse the fit gets:
``Δ(θ) = ΔSSE(θ) / (s²·κ)`` with ``s²`` the residual variance and ``κ`` the ratio of the
autocorrelation-corrected variance to the plain one (the residuals are coloured, so the
plain likelihood ratio would be too confident). The 95 % profile interval is where
``Δ ≤ 3.84`` (χ² with one degree of freedom); a side where ``Δ`` never reaches it within
the search bounds is *flat* (docs/identification.md).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

__all__ = ["Profile", "CHI2_95", "profile_parameter"]

CHI2_95 = 3.841458820694124  # χ²(1) quantile at 95 %
_STEPS = (1.0, 2.0, 3.5)  # grid, in Wald standard errors on each side


@dataclass
class Profile:
    """The profile of one parameter.

    Attributes
    ----------
    name : str
        The parameter.
    values, delta : list of float
        Grid values (units of the parameter) and the scaled fit loss ``Δ`` at each.
    interval : (float, float)
        95 % profile interval (search bounds where a side is flat).
    flat_low, flat_high : bool
        Whether ``Δ`` stays below the 95 % level down to the lower / up to the upper
        search bound.
    """

    name: str
    values: list[float] = field(default_factory=list)
    delta: list[float] = field(default_factory=list)
    interval: tuple[float, float] = (float("nan"), float("nan"))
    flat_low: bool = False
    flat_high: bool = False

    def to_dict(self) -> dict[str, Any]:
        """Plain-number form for the result file."""
        return {"values": self.values, "delta": self.delta, "ci95": list(self.interval),
                "flat_low": self.flat_low, "flat_high": self.flat_high}


def _crossing(values: np.ndarray, delta: np.ndarray, edge: float) -> tuple[float, bool]:
    """Where ``delta`` (ordered away from the estimate) first reaches the 95 % level, by
    linear interpolation; ``(edge, True)`` when it never does."""
    for k in range(1, values.size):
        if delta[k] >= CHI2_95:
            d0, d1 = delta[k - 1], delta[k]
            frac = (CHI2_95 - d0) / (d1 - d0) if d1 > d0 else 1.0
            return float(values[k - 1] + frac * (values[k] - values[k - 1])), False
    return float(edge), True


def profile_parameter(name: str, value: float, std: float | None, lower: float,
                      upper: float, loss: Callable[[float], float]) -> Profile:
    """Profile one parameter.

    Parameters
    ----------
    name : str
        The parameter.
    value : float
        Its estimate.
    std : float or None
        Its Wald standard error (None when the data do not determine it: the grid then
        spans the search bounds).
    lower, upper : float
        Search bounds.
    loss : callable
        ``loss(theta)``: the scaled fit loss ``Δ`` with the parameter held at ``theta``.

    Returns
    -------
    Profile
    """
    sides = []
    for sign, edge in ((-1.0, lower), (1.0, upper)):
        if std is not None and std > 0:
            grid = [value + sign * k * std for k in _STEPS]
        else:
            grid = [value + (edge - value) * f for f in (0.25, 0.6, 1.0)]
        grid = [float(np.clip(g, lower, upper)) for g in grid]
        grid = [g for i, g in enumerate(grid) if g != value and g not in grid[:i]]
        if edge not in grid and grid and abs(grid[-1] - edge) > 0:
            reached = [loss(g) for g in grid]
            if reached[-1] < CHI2_95:
                grid.append(float(edge))
                reached.append(loss(edge))
        else:
            reached = [loss(g) for g in grid]
        sides.append((np.array([value] + grid), np.array([0.0] + reached), edge))
    (v_low, d_low, e_low), (v_high, d_high, e_high) = sides
    low, flat_low = _crossing(v_low, d_low, e_low)
    high, flat_high = _crossing(v_high, d_high, e_high)
    order = np.argsort(np.concatenate([v_low, v_high[1:]]))
    values = np.concatenate([v_low, v_high[1:]])[order]
    delta = np.concatenate([d_low, d_high[1:]])[order]
    return Profile(name, values.tolist(), delta.tolist(), (low, high), flat_low, flat_high)
