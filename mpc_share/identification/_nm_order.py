"""The neuromuscular order check: the driver's torque fitted through a second lag.

The model's neuromuscular system is a single lag ``T_N``. A driver whose torque builds up
through a second, shorter lag as well (activation and contraction dynamics, a limb's
inertia) is fitted just as well by one longer lag: ``T_N`` takes the sum, ``Kt`` and the
gains part of the difference, and the residual hardly changes (the two responses differ
only above the driver's bandwidth). Nothing in the default fit tells the two apart.

The torque-only fit (:mod:`mpc_share.identification._column_check`: the logged steering
angle an input, the torque the only output) has a property that makes the richer model
cheap to fit: its torque is linear in the signals the driver takes in (the visual angles,
the steering angle, the torques felt; the speed only scales them, slowly). A second lag
``1/(1 + s·T2)`` on the torque is then the same as that lag on each of those inputs, so
the torque-only fit on inputs low-passed by ``T2`` *is* the fit of the driver with a
second lag ``T2``, and no new model is built. Its objective over a grid of ``T2`` is a
profile likelihood of the second lag, scaled as the parameter profiles are
(:mod:`mpc_share.identification._profile`: ``Δ = ΔSSE / (s²·κ)``, ``κ`` the
autocorrelation ratio of ``T_N``'s variance). Every ``T2`` with ``Δ`` below the χ²₁ 95 %
level describes the log as well as the model's one lag does, so each driver parameter's
interval is extended to hold the default estimate moved as the torque-only estimate moves
from ``T2 = 0`` to the edges of that set (linear between the grid points): the interval
then covers the driver of either structure. On logs of the model itself the first grid
point is already rejected and nothing changes; no warning is issued, because drives that
are not the model's in other small ways also prefer a short second lag.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from mpc_share.identification._profile import CHI2_95
from mpc_share.identification._result import IdentWarning, ParamEstimate
from mpc_share.identification._rounds import Fit, FitTimeout
from mpc_share.params import DriverParams

__all__ = ["NM_LAGS", "NOTE_LAG", "NMOrderCheck", "lagged_inputs", "nm_order_check",
           "nm_order_profile", "nm_order_widened"]

DRIVER_NAMES = tuple(DriverParams.names())
NM_LAGS = (0.03, 0.06, 0.09, 0.12)
"""Second-lag time constants tried, s (the grid of the profile, after ``T2 = 0``): from a
third of the paper's ``T_N`` to its full value."""
NOTE_LAG = 0.01
"""Longest accepted second lag, s, below which the (small) extensions go without a note."""


@dataclass(frozen=True)
class NMOrderCheck:
    """The profile of a second neuromuscular lag.

    Attributes
    ----------
    lags : tuple of float
        The second-lag time constants fitted, s (``0`` first).
    delta : tuple of float
        The scaled fit loss ``Δ`` of each (0 at the best).
    accepted : (float, float)
        The range of second lags with ``Δ`` below the χ²₁ 95 % level, s.
    moved : dict of str to (float, float)
        How far each driver parameter of the torque-only fit moves from ``T2 = 0`` to
        the two ends of ``accepted``.
    """

    lags: tuple[float, ...]
    delta: tuple[float, ...]
    accepted: tuple[float, float]
    moved: dict[str, tuple[float, float]]

    def to_dict(self) -> dict:
        """``data.adequacy.nm_order`` of the result file."""
        return {"lags": list(self.lags), "delta": [round(d, 3) for d in self.delta],
                "accepted": list(self.accepted),
                "moved": {n: [float(f"{a:.4g}"), float(f"{b:.4g}")]
                          for n, (a, b) in self.moved.items()}}


def lagged_inputs(log: Mapping[str, np.ndarray], channels: Sequence[str], lag: float
                  ) -> dict[str, np.ndarray]:
    """``log`` with ``channels`` passed through ``1/(1 + s·lag)``, from rest at their
    first sample.

    The exact step of the lag with the input linear between samples (the identification
    model's own input hold), so that the filter adds no half-sample delay; the samples
    are uniform (the data checks refuse a log that is not). Missing samples (NaN) are
    bridged linearly for the filter and stay missing.
    """
    t = np.asarray(log["t"], dtype=float)
    h = float(np.median(np.diff(t)))
    e = math.exp(-h / lag)
    ramp = 1.0 - lag * (1.0 - e) / h  # the share of the input's change a step passes on
    out = dict(log)
    for name in channels:
        if name not in log:
            continue
        x = np.asarray(log[name], dtype=float)
        missing = ~np.isfinite(x)
        if missing.all():
            continue
        if missing.any():
            x = np.interp(t, t[~missing], x[~missing])
        # y[k] = e·y[k−1] + ramp·x[k] + (1 − e − ramp)·x[k−1], at rest: y[0] = x[0]
        y = _recursion(ramp * x[1:] + (1.0 - e - ramp) * x[:-1], e, x[0])
        y[missing] = np.nan
        out[name] = y
    return out


def _recursion(drive: np.ndarray, e: float, y0: float, block: int = 64) -> np.ndarray:
    """``y[0] = y0``, ``y[k] = e·y[k−1] + drive[k−1]``: block by block, each block one
    product with the matrix of ``e``'s powers (scipy.signal's filter would cost more to
    import than every fit it serves)."""
    powers = e ** np.arange(block + 1)
    k = np.arange(block)
    lower = np.tril(powers[np.abs(k[:, None] - k[None, :])])  # e^(i−j) for j ≤ i
    y = np.empty(drive.size + 1)
    y[0] = y0
    for start in range(0, drive.size, block):
        part = drive[start:start + block]
        m = part.size
        y[start + 1:start + 1 + m] = lower[:m, :m] @ part + powers[1:m + 1] * y[start]
    return y


def nm_order_profile(base: tuple[float, Mapping[str, ParamEstimate]], n_residuals: int,
                     dof: int, fit_at: Callable[[float], tuple[float, Mapping[str, ParamEstimate]]
                                                | None]) -> NMOrderCheck | None:
    """The second-lag profile of a torque-only fit.

    Parameters
    ----------
    base : (objective, estimates)
        The torque-only fit without a second lag.
    n_residuals, dof : int
        Its number of residuals and of residual degrees of freedom.
    fit_at : callable
        ``fit_at(lag)``: (objective, estimates) of the torque-only fit on the inputs
        through a second lag of ``lag`` seconds; None when it failed.

    Returns
    -------
    NMOrderCheck, or None when the base has no usable ``T_N`` (fixed, or no interval).
    """
    objective0, estimates0 = base
    t_n = estimates0.get("T_N")
    if t_n is None or t_n.fixed or not t_n.std or not t_n.std_gauss_newton:
        return None
    kappa = (t_n.std / t_n.std_gauss_newton) ** 2
    s2 = 2.0 * n_residuals * objective0 / max(dof, 1)
    lags, objectives, fits = [0.0], [objective0], [estimates0]
    for lag in NM_LAGS:
        found = fit_at(lag)
        if found is None:
            break
        lags.append(lag)
        objectives.append(found[0])
        fits.append(found[1])
        best = min(objectives)
        rising = objectives[-1] > objectives[-2]
        if rising and 2.0 * n_residuals * (objectives[-1] - best) / (s2 * kappa) >= CHI2_95:
            break  # beyond the minimum and rejected: longer lags fit worse still
        if lag >= found[1]["T_N"].value:
            break  # past the lags' swap (below)
    best = min(objectives)
    delta = np.array([2.0 * n_residuals * (j - best) / (s2 * kappa) for j in objectives])
    lo, hi = _accepted(np.array(lags), delta)
    # The two lags enter as a product, so (T_N, T2) and (T2, T_N) fit alike: T_N is the
    # longer of the two, the second lag at most as long.
    swap = _swap(lags, fits)
    accepted = (min(lo, swap), min(hi, swap))
    moved = {}
    for name in DRIVER_NAMES:
        values = [f.get(name) for f in fits]
        if any(v is None or v.fixed for v in values):
            continue
        track = np.array([v.value for v in values])
        ends = np.interp(accepted, lags, track) - track[0]
        moved[name] = (float(ends[0]), float(ends[1]))
    return NMOrderCheck(tuple(lags), tuple(float(d) for d in delta), accepted, moved)


def nm_order_check(found: Fit, logs: Sequence[Mapping[str, np.ndarray]],
                   refit: Callable[[list[dict[str, np.ndarray]], np.ndarray, np.ndarray | None],
                                   Fit]) -> NMOrderCheck | None:
    """The second-lag profile of the torque-only fit ``found`` of ``logs``.

    ``refit(logs, start, nodes)`` is the same torque-only fit on other logs, started from
    the parameters ``start`` and the node states ``nodes``; it raises FitTimeout when the
    budget runs out. Each lag's fit is the torque-only fit of the logs whose driver inputs
    (every model input but the speed) pass through that lag, warm-started from ``found``.
    """
    model = found.problem.model
    channels = [c for c in model.inputs if c != "v"]

    def fit_at(lag: float) -> tuple[float, Mapping[str, ParamEstimate]] | None:
        try:
            again = refit([lagged_inputs(log, channels, lag) for log in logs],
                          found.estimate.copy(), found.nodes)
        except FitTimeout:
            return None
        return ((again.solver["objective"], again.analysis.estimates)
                if again.solver["success"] else None)

    n_res = sum(s.measured.size for s in found.segments)
    dof = n_res - len(found.free) - model.nx * len(found.segments)
    return nm_order_profile((found.solver["objective"], found.analysis.estimates), n_res,
                            dof, fit_at)


def _swap(lags: Sequence[float], fits: Sequence[Mapping[str, ParamEstimate]]) -> float:
    """The second lag at which it equals the fitted ``T_N`` (linear between the grid
    points; the grid's last lag when it never does)."""
    gap = [f["T_N"].value - lag for lag, f in zip(lags, fits, strict=True)]
    for k in range(1, len(gap)):
        if gap[k] <= 0 < gap[k - 1]:
            return float(lags[k - 1] + gap[k - 1] / (gap[k - 1] - gap[k])
                         * (lags[k] - lags[k - 1]))
    return float(lags[-1])


def _accepted(lags: np.ndarray, delta: np.ndarray) -> tuple[float, float]:
    """The range of lags where ``delta`` (linear between the grid points) is below the
    χ²₁ 95 % level, around the best one; a side never rejected ends at the grid's end."""
    best = int(np.argmin(delta))
    ends = []
    for step in (-1, 1):
        k, edge = best, float(lags[best])
        while 0 <= k + step < lags.size:
            d0, d1 = delta[k], delta[k + step]
            if d1 >= CHI2_95:
                frac = (CHI2_95 - d0) / (d1 - d0) if d1 > d0 else 1.0
                edge = float(lags[k] + frac * (lags[k + step] - lags[k]))
                break
            k += step
            edge = float(lags[k])
        ends.append(edge)
    return ends[0], ends[1]


def nm_order_widened(check: NMOrderCheck | None, estimates: dict[str, ParamEstimate],
                     bounds: Mapping[str, tuple[float, float]]
                     ) -> tuple[dict[str, ParamEstimate], list[IdentWarning]]:
    """Each driver interval extended to hold the default estimate moved by the moves of
    ``check`` (the estimate carried to either end of the accepted second lags), and the
    ``nm_order`` note naming the parameters extended (none when none was)."""
    if check is None:
        return estimates, []
    out, extended = dict(estimates), []
    for name, shifts in check.moved.items():
        est = out.get(name)
        if est is None or est.ci95 is None or est.fixed:
            continue
        for shift in shifts:
            est = est.extended_to(est.value + shift, *bounds[name])
        if est.ci95 != out[name].ci95:
            extended.append(name)
        out[name] = est
    if not extended or check.accepted[1] < NOTE_LAG:
        return out, []
    low = out["T_N"].ci95[0] if "T_N" in extended else None
    return out, [IdentWarning(
        "nm_order", "the log is described as well by a driver whose torque builds up "
        f"through a second, shorter lag of up to {1000 * check.accepted[1]:.0f} ms; the "
        "intervals are extended to hold such a driver's values"
        + (f" (T_N down to {low:.3g} s)" if low is not None else "")
        + ": read T_N as the driver's whole neuromuscular lag", tuple(extended))]
