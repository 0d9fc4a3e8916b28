"""Online identification of the driver parameters: a moving-horizon estimator.

The identification model here is the driver alone, the part of the driver–vehicle model
whose parameters the controller needs, driven by what the controller measures: the visual
angles, the speed, the wheel angle, the aligning torque and the assist torque. Over a
sliding window (default the last 20 s) it runs the driver's filters exactly as the state
estimator does (:func:`~mpc_share.mpc.foh_lowpass`: lead-lag ``x1``, Padé ``x2``) and the
neuromuscular lag to the driver torque, and fits the measured driver torque
(output error, N·m):

    min_p  Σ_k w_k (gamma_d,k − gamma_hat,k(p))²

by a few Gauss–Newton iterations per update, warm-started from the last estimate, in the
scaled parameters ``p/scale`` (``DRIVER_PARAMETERS``). The identifiability guard of the
offline tool (:mod:`mpc_share.identification._statistics`) is applied to every step: the
Gauss–Newton step is taken along the eigen-directions of the window's information whose
relative standard deviation is at most ``UNIDENTIFIABLE_REL_STD`` (and above the rank
tolerance); along the others the estimate is pulled back to the prior (the offline
estimate or ``paper:default``), so that what the window cannot determine stays there.

Samples in which the driver was flagged disengaged get weight 0 (the model describes an
attentive driver), as do the first :data:`BURN_IN` seconds of the window (its filters
start at steady state).

Scheduling (the controller runs it on its own thread of control, one slice per control
step, so that it never blocks a step): every ``update_period`` seconds the window is
snapshot and one Gauss–Newton iteration is done at each of the next ``iterations``
control steps; the estimate is published after the last one. The wall time of each slice
and of each update is recorded (:attr:`OnlineIdentifier.slice_ms`,
:attr:`OnlineIdentifier.update_ms`), and the CPU time of the thread too
(:attr:`OnlineIdentifier.update_cpu_ms`): on a shared machine the wall time also counts
the time the process waited for a core.
"""

from __future__ import annotations

import time
from functools import lru_cache

import casadi as ca
import numpy as np

from mpc_share.dynamics import pade_time_constant, visual_command
from mpc_share.identification import RANK_TOLERANCE, UNIDENTIFIABLE_REL_STD
from mpc_share.mpc._estimator import MEASUREMENTS, foh_lowpass
from mpc_share.params import DRIVER_PARAMETERS, DriverParams, VehicleParams

__all__ = ["BURN_IN", "WINDOW_SIGNALS", "OnlineIdentifier", "window_model"]

BURN_IN = 5.0  # s at the start of a window whose residuals are not fitted (> 4 T_I)
# Per-sample signals of a window: speed, visual angles, wheel angle, aligning torque, assist
# and driver torque, the time since the previous sample (SI).
WINDOW_SIGNALS = ("v", "theta_near", "theta_far", "delta", "gamma_s", "gamma_a", "gamma_d",
                  "h")
_NAMES = tuple(DriverParams.names())
_SCALE = np.array([DRIVER_PARAMETERS[n].scale for n in _NAMES])
_LOWER = np.array([DRIVER_PARAMETERS[n].bounds[0] for n in _NAMES])
_UPPER = np.array([DRIVER_PARAMETERS[n].bounds[1] for n in _NAMES])
_MEAS = {name: MEASUREMENTS.slot(name) for name in ("v", "theta_near", "theta_far", "delta",
                                                     "gamma_s", "gamma_d")}
HUBER = 2.0  # Huber threshold, in robust standard deviations of the window's residuals
# Largest Gauss–Newton step, in scaled units (a tenth of each parameter's typical size):
# keeps an iteration on a poor window from throwing the model far away.
MAX_STEP = 0.1


@lru_cache(maxsize=4)
def window_model(n: int) -> ca.Function:
    """``online_window(p, U) -> (gamma_hat, J)``: driver torque (N·m) predicted over a
    window of ``n`` samples and its Jacobian in the (unscaled) parameters.

    ``p`` in ``DriverParams.names()`` order; ``U`` is ``len(WINDOW_SIGNALS) × n``. The
    filters start at steady state on the first sample, the torque at the measured one.
    """
    p = ca.SX.sym("p", len(_NAMES))
    U = ca.SX.sym("U", len(WINDOW_SIGNALS), n)
    pd = {name: p[i] for i, name in enumerate(_NAMES)}
    row = {name: U[i, :] for i, name in enumerate(WINDOW_SIGNALS)}
    tau = pade_time_constant(pd["tau_p"])

    def signals(k):
        return {name: row[name][k] for name in WINDOW_SIGNALS}

    def target(x1, x2, s):
        # The neuromuscular input but the assist torque: these signals vary smoothly
        # between samples (first-order hold), the assist is held over each period.
        w = visual_command(x1, s["theta_near"], s["theta_far"], pd, s["v"])
        delta_ref = 2 * x2 - w
        return w, ((pd["Kr"] * s["v"] + pd["Kt"]) * delta_ref - pd["Kt"] * s["delta"]
                   - s["gamma_s"])

    s = signals(0)
    x1 = s["theta_near"]
    w = visual_command(x1, s["theta_near"], s["theta_far"], pd, s["v"])
    x2 = w
    _, u = target(x1, x2, s)
    g = s["gamma_d"]
    out = [g]
    for k in range(1, n):
        prev, s = s, signals(k)
        x1 = foh_lowpass(x1, prev["theta_near"], s["theta_near"], pd["T_I"], s["h"])
        w_new = visual_command(x1, s["theta_near"], s["theta_far"], pd, s["v"])
        x2 = foh_lowpass(x2, w, w_new, tau, s["h"])
        w = w_new
        _, u_new = target(x1, x2, s)
        # gamma_a of a sample is the torque applied over the period that ends there.
        g = (foh_lowpass(g, u, u_new, pd["T_N"], s["h"])
             + (1 - ca.exp(-s["h"] / pd["T_N"])) * s["gamma_a"])
        u = u_new
        out.append(g)
    gamma_hat = ca.vertcat(*out)
    return ca.Function("online_window", [p, U], [gamma_hat, ca.jacobian(gamma_hat, p)],
                       ["p", "U"], ["gamma_hat", "J"])


class OnlineIdentifier:
    """Moving-horizon estimator of the driver parameters (module doc).

    Parameters
    ----------
    vehicle : VehicleParams
        Not used by the driver-only model; kept for a model that would need it.
    prior : DriverParams
        Prior and starting point (offline estimate or ``paper:default``).
    period : float
        Control period the identifier is stepped at, s.
    window : float
        Length of the sliding window, s.
    update_period : float
        Time between two updates, s (≤ 1 s: at least 1 Hz).
    iterations : int
        Gauss–Newton iterations per update (one per control step).
    min_fill : float
        Seconds of samples before the first update.
    """

    def __init__(self, vehicle: VehicleParams, prior: DriverParams, *, period: float = 0.04,
                 window: float = 20.0, update_period: float = 1.0, iterations: int = 3,
                 min_fill: float = 10.0) -> None:
        if not 0 < update_period <= 1.0:
            raise ValueError(f"update_period must be > 0 and at most 1 s, got {update_period}")
        if iterations < 1 or iterations * period > update_period:
            raise ValueError("iterations must be >= 1 and fit in one update period")
        self.vehicle = vehicle
        self.period = period
        self.n = int(round(window / period))
        self.every = int(round(update_period / period))
        self.iterations = int(iterations)
        self.min_fill = int(round(min_fill / period))
        self._function = window_model(self.n)
        self.reset(prior)

    def reset(self, prior: DriverParams) -> None:
        """Forget the window; start again from ``prior``."""
        self.prior = prior
        self._theta_prior = prior.to_vector() / _SCALE
        self._theta = self._theta_prior.copy()
        self._buffer = np.zeros((len(WINDOW_SIGNALS), self.n))
        self._weight = np.zeros(self.n)
        self._count = 0
        self._since = 0
        self._work: tuple[np.ndarray, np.ndarray] | None = None
        self._iter_left = 0
        self._update_ms = 0.0
        self._update_cpu_ms = 0.0
        self.last_step_ms = 0.0
        self.last_step_cpu_ms = 0.0
        self.slice_ms: list[float] = []
        self.update_ms: list[float] = []
        self.update_cpu_ms: list[float] = []
        self.identifiable = np.zeros(len(_NAMES), dtype=bool)
        self.rel_std = np.full(len(_NAMES), np.inf)
        self.estimate: DriverParams = prior

    def step(self, meas: np.ndarray, gamma_a: float, h: float, *, engaged: bool = True
             ) -> DriverParams | None:
        """Add one accepted sample (measurements in ``MEASUREMENTS`` order, the assist
        torque applied over the last period, N·m, the time since the last sample, s) and do
        this step's slice of work; the new estimate when an update completes, else None."""
        start, start_cpu = time.perf_counter(), time.thread_time()
        sample = [meas[_MEAS[name]] if name in _MEAS else 0.0 for name in WINDOW_SIGNALS]
        sample[WINDOW_SIGNALS.index("gamma_a")] = gamma_a
        sample[WINDOW_SIGNALS.index("h")] = h
        self._buffer = np.roll(self._buffer, -1, axis=1)
        self._weight = np.roll(self._weight, -1)
        self._buffer[:, -1] = sample
        self._weight[-1] = 1.0 if engaged else 0.0
        self._count += 1
        self._since += 1
        published = None
        if self._iter_left > 0:
            self._iterate()
            self._iter_left -= 1
            if self._iter_left == 0:
                published = self._publish()
        elif self._since >= self.every and self._count >= self.min_fill:
            self._since = 0
            self._snapshot()
        self.last_step_ms = 1e3 * (time.perf_counter() - start)
        self.last_step_cpu_ms = 1e3 * (time.thread_time() - start_cpu)
        self._update_ms += self.last_step_ms
        self._update_cpu_ms += self.last_step_cpu_ms
        self.slice_ms.append(self.last_step_ms)
        if published is not None:
            self.update_ms.append(self._update_ms)
            self.update_cpu_ms.append(self._update_cpu_ms)
        return published

    def _snapshot(self) -> None:
        """Freeze the window an update works on (the next steps iterate on it)."""
        U = self._buffer.copy()
        weight = self._weight.copy()
        filled = min(self._count, self.n)
        if filled < self.n:
            # Before the window is full: pad with the first sample, filters at rest.
            U[:, : self.n - filled] = U[:, [self.n - filled]]
            U[WINDOW_SIGNALS.index("h"), : self.n - filled] = self.period
            weight[: self.n - filled] = 0.0
        burn = self.n - filled + int(round(BURN_IN / self.period))
        weight[:burn] = 0.0
        self._work = (U, weight)
        self._iter_left = self.iterations
        self._update_ms = 0.0
        self._update_cpu_ms = 0.0

    def _iterate(self) -> None:
        """One guarded Gauss–Newton iteration on the snapshot window."""
        U, weight = self._work
        p = self._theta * _SCALE
        gamma_hat, J = (np.array(a) for a in self._function(p, U))
        residual = U[WINDOW_SIGNALS.index("gamma_d")] - gamma_hat.ravel()
        # Huber weights (iteratively reweighted): a sample the 25 Hz model cannot
        # explain, such as a jump of the tangent point between two samples, must not drag
        # the estimate (without them it makes excursions at every bend change).
        used_r = np.abs(residual[weight > 0])
        spread = 1.4826 * float(np.median(used_r)) if used_r.size else 1.0
        limit = HUBER * max(spread, 1e-6)
        robust = np.minimum(1.0, limit / np.maximum(np.abs(residual), 1e-12))
        sw = np.sqrt(weight * robust)
        r = sw * residual
        Js = (J * _SCALE) * sw[:, None]  # d gamma_hat / d theta, weighted
        used = max(int(np.count_nonzero(weight)), 1)
        info = Js.T @ Js
        eigval, eigvec = np.linalg.eigh(0.5 * (info + info.T))
        sigma2 = float(r @ r) / max(used - len(_NAMES), 1)
        top = max(float(eigval[-1]), 1e-300)
        keep = eigval > RANK_TOLERANCE * top
        # Relative standard deviation of each eigen-direction (theta is p/scale ≈ 1).
        rel_std = np.where(keep, np.sqrt(sigma2 / np.maximum(eigval, 1e-300)), np.inf)
        good = keep & (rel_std <= UNIDENTIFIABLE_REL_STD)
        gradient = Js.T @ r
        step = np.zeros_like(self._theta)
        for i in np.flatnonzero(good):
            # Along what the window cannot determine the estimate does not move: it stays
            # at the prior, or at what earlier windows determined.
            v = eigvec[:, i]
            step += v * (v @ gradient) / eigval[i]
        largest = float(np.max(np.abs(step)))
        if largest > MAX_STEP:
            step *= MAX_STEP / largest
        self._theta = np.clip(self._theta + step, _LOWER / _SCALE, _UPPER / _SCALE)
        # A parameter is identifiable when it lies (almost) in the determined subspace.
        bad = eigvec[:, ~good]
        self.identifiable = np.sum(bad**2, axis=1) < 0.1
        cov = (eigvec[:, good] / eigval[good]) @ eigvec[:, good].T * sigma2
        self.rel_std = np.where(self.identifiable,
                                np.sqrt(np.maximum(np.diag(cov), 0))
                                / np.maximum(np.abs(self._theta), 0.05),
                                np.inf)

    def _publish(self) -> DriverParams:
        values = self._theta * _SCALE
        # The positive parameters must stay above 0 for a valid parameter set.
        values = np.maximum(values, _LOWER)
        self.estimate = DriverParams.from_vector(values, name=f"online({self.prior.name})")
        return self.estimate

    def identified(self) -> dict[str, dict[str, float | bool]]:
        """Per parameter: the estimate, whether the window determines it and its relative
        standard deviation (``inf`` when it does not)."""
        values = self.estimate.to_vector()
        return {name: {"value": float(values[i]), "identifiable": bool(self.identifiable[i]),
                       "rel_std": float(self.rel_std[i])} for i, name in enumerate(_NAMES)}
