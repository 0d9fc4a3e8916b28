"""The shared-control MPC as an assist for the simulator (docs/mpc.md, the ``Assist`` protocol).

Lifecycle of :class:`SharedControlMPC`: the QP of :mod:`mpc_share.mpc._formulation` is set
up in OSQP once; every step updates its vectors (measurements, previewed curvature and far
angle), every speed change of more than ``speed_tolerance`` its matrix values (same
pattern), then solves warm-started from the previous solution. (Shifting that solution by
one step was measured to need about six times more iterations: over a steady bend the
optimal multipliers are nearly the same from one step to the next but vary strongly
along the horizon.)

Faults never produce garbage: a non-finite measurement, a QP that is not solved to
tolerance (iteration cap, infeasibility certificate, NaN) all lead to a fallback torque
that respects the torque and rate limits — the next torque of the last good plan, else a
rate-limited return to zero — and the step reports which one it used.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import casadi as ca
import numpy as np
import osqp

from mpc_share._compiled import compile_function
from mpc_share.mpc._estimator import MEASUREMENTS, DriverStateEstimator
from mpc_share.mpc._formulation import QPFormulation, build_formulation
from mpc_share.mpc._settings import MPCSettings
from mpc_share.params import DriverParams, VehicleParams
from mpc_share.road._track import Track
from mpc_share.sim._metrics import lane_half_margin

__all__ = ["FALLBACK", "NO_QP", "SharedControlMPC", "StepResult", "TrackPreview",
           "needs_new_model", "osqp_settings"]

# ``mpc_fallback`` codes in the log: the QP solution, the shifted previous plan, zero.
FALLBACK = {"none": 0, "plan": 1, "zero": 2}
# ``qp_status`` when no QP was solved (rejected measurement); otherwise OSQP's status_val
# (1 = solved, 2 = solved inaccurate, 7 = iteration cap, …).
NO_QP = 0
SOLVED = int(osqp.SolverStatus.OSQP_SOLVED)


def osqp_settings(settings: MPCSettings) -> dict[str, float | int | bool]:
    """OSQP options of the controller (also what an embedded OSQP must be generated with).

    Measured on closed-loop QP sequences (``benchmarks/mpc_step_timing.py``):
    over-relaxation 1.8 and a rho-update interval of 10 iterations cut the p99 from ~190
    to ~90 iterations (50 free torques); with 10 torque moves, checking termination every
    5th iteration (``check_interval``) instead of every one cuts the p99 solve time from
    ~160 to ~100 µs (a check costs about one iteration), while the median solve, which
    then takes 5 iterations instead of 1, grows from ~9 to ~19 µs. Other rho, sigma,
    scaling and tolerance values were no better. An interval in iterations (OSQP's
    default 0 is based on timing) keeps the iterates deterministic, hence reproducible by
    generated C.
    """
    return {"max_iter": settings.max_iter, "eps_abs": settings.eps_abs,
            "eps_rel": settings.eps_rel, "polishing": False, "warm_starting": True,
            "adaptive_rho": True, "adaptive_rho_interval": settings.rho_interval,
            "check_termination": settings.check_interval, "alpha": 1.8, "scaling": 10,
            "verbose": False}


class _Fast:
    """A CasADi Function evaluated through its buffer interface (no copies, ~0.1 µs)."""

    def __init__(self, function: ca.Function) -> None:
        self.args = [np.zeros(function.nnz_in(i)) for i in range(function.n_in())]
        self.res = [np.zeros(function.nnz_out(i)) for i in range(function.n_out())]
        self._buffer, self._trigger = function.buffer()
        for i, a in enumerate(self.args):
            self._buffer.set_arg(i, memoryview(a))
        for i, r in enumerate(self.res):
            self._buffer.set_res(i, memoryview(r))

    def __call__(self, *args) -> list[np.ndarray]:
        for buf, value in zip(self.args, args, strict=True):
            buf[:] = value
        self._trigger()
        return self.res


class TrackPreview:
    """Road ahead over the horizon: curvature and the far angle the driver will see.

    The values are taken at the middle of each prediction interval, at the arc lengths
    ``s + v·dt·(k + ½)``, ``k = 0 … N−1`` (the ZOH input that best represents the
    interval). The far angle follows ``settings.far_preview`` (see :class:`MPCSettings`).
    """

    def __init__(self, track: Track, vehicle: VehicleParams, settings: MPCSettings) -> None:
        self.track = track
        self.vehicle = vehicle
        self.settings = settings
        table = track.table
        self._s, self._rho = table["s"], table["curvature"]
        self._far_s, self._far_off, self._far = track.far_angle_table()
        self._ahead = settings.dt * (np.arange(settings.horizon) + 0.5)

    def __call__(self, s: float, v: float, y_cg: float,
                 theta_far: float) -> tuple[np.ndarray, np.ndarray]:
        """``(rho[N] [1/m], theta_far[N] [rad])`` from the vehicle at arc length ``s`` (m)."""
        s_pred = s + v * self._ahead
        rho = np.interp(s_pred, self._s, self._rho)
        mode = self.settings.far_preview
        if mode == "linear":
            return rho, self.vehicle.D_far * rho
        if mode == "held":
            return rho, np.full_like(rho, theta_far)
        return rho, self._far_angle(s_pred, y_cg)

    def _far_angle(self, s: np.ndarray, offset: float) -> np.ndarray:
        """Bilinear look-up of the tangent-point table (uniform grids) at ``(s, offset)``."""
        gs, go, tab = self._far_s, self._far_off, self._far
        fs = np.clip((s - gs[0]) / (gs[1] - gs[0]), 0, gs.size - 1 - 1e-9)
        fo = min(max((offset - go[0]) / (go[1] - go[0]), 0), go.size - 1 - 1e-9)
        i, j = fs.astype(int), int(fo)
        a, b = fs - i, fo - j
        return ((1 - a) * ((1 - b) * tab[i, j] + b * tab[i, j + 1])
                + a * ((1 - b) * tab[i + 1, j] + b * tab[i + 1, j + 1]))


@dataclass
class StepResult:
    """What one controller step did (also returned, flattened, as the log extras)."""

    gamma_a: float
    qp_status: int
    qp_iter: int
    fallback: int
    solve_us: float
    plan: np.ndarray = field(default_factory=lambda: np.zeros(0))

    def extras(self) -> dict[str, float]:
        """Log columns: ``qp_status, qp_iter, qp_solve_us, mpc_fallback``."""
        return {"qp_status": float(self.qp_status), "qp_iter": float(self.qp_iter),
                "qp_solve_us": self.solve_us, "mpc_fallback": float(self.fallback)}


def needs_new_model(v_model: float | None, v: float, settings: MPCSettings) -> bool:
    """Whether the QP matrices must be rebuilt for speed ``v`` (m/s).

    ``v_model`` is the (clipped) speed of the current matrices, ``None`` before the first
    step. The comparison is made in the discretised range ``v_min…v_max``: beyond it the
    model cannot change, so no rebuild happens at every step there.
    """
    if v_model is None:
        return True
    return abs(min(max(v, settings.v_min), settings.v_max) - v_model) > settings.speed_tolerance


class SharedControlMPC:
    """Shared-control MPC implementing the simulator's ``Assist`` protocol.

    Parameters
    ----------
    mode : {"partner", "disturbance"}
        The driver as a partner inside the prediction model, or as a predicted
        disturbance (docs/mpc.md).
    track : Track
        Road whose curvature (and tangent-point far angle) is previewed.
    vehicle : VehicleParams
        Vehicle parameters of the prediction model.
    driver : DriverParams
        Driver parameters of the prediction model (e.g. an identified driver).
    settings : MPCSettings, optional
        Defaults if ``None``.
    compiled : bool
        Evaluate the CasADi Functions as native code compiled with ``-O1`` (about 15 s of
        compilation per vehicle/driver/settings, cached; then ~50 µs faster a step)
        instead of CasADi's virtual machine (default); results agree to rounding.

    Attributes
    ----------
    period : float
        Control period, s (``settings.dt``).
    formulation : QPFormulation
        The QP (its Functions are what a C export needs).
    last : StepResult or None
        The result of the latest step.
    """

    def __init__(self, mode: str, *, track: Track, vehicle: VehicleParams,
                 driver: DriverParams, settings: MPCSettings | None = None,
                 compiled: bool = False) -> None:
        self.settings = settings or MPCSettings()
        self.period = self.settings.dt
        self.track = track
        self.formulation: QPFormulation = build_formulation(mode, vehicle, driver, self.settings)
        self.estimator = DriverStateEstimator(vehicle, driver)
        self.preview = TrackPreview(track, vehicle, self.settings)
        self.y_max = lane_half_margin(track.lane_width, vehicle.width) - self.settings.lane_backoff
        f = self.formulation
        wrap = (lambda fn: compile_function(fn, flags=("-O1",))) if compiled else (lambda fn: fn)
        self._model = _Fast(wrap(f.model))
        self._matrices = _Fast(wrap(f.qp_matrices))
        self._vectors = _Fast(wrap(f.qp_vectors))
        self._estimate = _Fast(wrap(self.estimator.function))
        self._estimate_init = _Fast(wrap(self.estimator.init_function))
        self._solver: osqp.OSQP | None = None
        self.reset()

    # -- lifecycle ---------------------------------------------------------------------
    def reset(self) -> None:
        """Back to the state before the first step (solver set up again lazily)."""
        self.gamma_a = 0.0  # torque applied over the last period, N·m
        self.last: StepResult | None = None
        self._plan: np.ndarray | None = None  # torque plan of the last good QP, N·m
        self._plan_index = 0
        # The first solve starts from QPFormulation.initial_iterate(). Later solves start
        # from OSQP's last iterate, converged or not (measured: an unfinished iterate is a
        # better start for the next, similar QP than the last solution, which made capped
        # solves cascade); only a non-finite iterate restarts from the last solution.
        self._good: tuple[np.ndarray, np.ndarray] = self.formulation.initial_iterate()
        self._restart = True
        self._t_last: float | None = None
        self._est: np.ndarray | None = None
        self._v_model: float | None = None
        self._model_values = np.zeros(0)

    @property
    def model_speed(self) -> float | None:
        """Speed of the current QP matrices, m/s (``None`` before the first step)."""
        return self._v_model

    @property
    def model_values(self) -> np.ndarray:
        """The current ``model`` vector (nonzeros of the discretised ``Ad, Bd``)."""
        return self._model_values

    def set_speed(self, v: float) -> None:
        """Re-discretise at ``v`` (m/s, clipped to ``v_min…v_max``) and update ``P``, ``A``.

        Called by :meth:`solve` when the speed moved more than ``speed_tolerance``; the
        first call sets OSQP up.
        """
        st = self.settings
        v = min(max(v, st.v_min), st.v_max)
        self._model_values = self._model(v)[0].copy()
        P_x, A_x = self._matrices(self._model_values)
        if self._solver is None:
            self._setup(P_x, A_x)
        else:
            self._solver.update(Px=P_x, Ax=A_x)
        self._v_model = v

    def _setup(self, P_x: np.ndarray, A_x: np.ndarray) -> None:
        f = self.formulation
        self._solver = osqp.OSQP()
        zeros = np.zeros(f.m)
        self._solver.setup(f.P_matrix(P_x), np.zeros(f.n), f.A_matrix(A_x), zeros, zeros,
                           **osqp_settings(self.settings))

    # -- Assist protocol -----------------------------------------------------------------
    def step(self, t: float, measurement: dict[str, float]) -> tuple[float, dict[str, float]]:
        """Assist torque (N·m) for this control instant and the log extras.

        ``measurement`` holds at least :data:`~mpc_share.mpc._estimator.MEASUREMENTS` and
        ``s`` (arc length, m). See :meth:`solve` for the details.

        A measurement with a missing or non-finite value, ``v ≤ 0`` or a time not after
        the previous accepted one is rejected: ``qp_status = 0`` and the fallback torque.
        """
        result = self.solve(t, measurement)
        return result.gamma_a, result.extras()

    def solve(self, t: float, measurement: dict[str, float]) -> StepResult:
        """One MPC step: estimate, update the QP, solve, apply limits or fall back."""
        meas = np.array([measurement.get(name, np.nan) for name in MEASUREMENTS], dtype=float)
        s = float(measurement.get("s", np.nan))
        h = self.period if self._t_last is None else float(t - self._t_last)
        if not (np.all(np.isfinite(meas)) and np.isfinite(s) and np.isfinite(t)
                and meas[0] > 0 and h > 0):
            return self._fallback(NO_QP, 0, 0.0)  # estimator and clock left untouched
        v = float(meas[0])
        self._t_last = float(t)
        if self._est is None:
            self._est = self._estimate_init(meas)[0].copy()
        est_next, x0 = self._estimate(self._est, meas, h)
        self._est = est_next.copy()
        if needs_new_model(self._v_model, v, self.settings):
            self.set_speed(v)
        rho, theta_far = self.preview(s, v, float(measurement["y_cg"]), float(meas[2]))
        q, l, u = self._vectors(x0, self.gamma_a, rho, theta_far, self.y_max,
                                self._model_values)
        solver = self._solver
        solver.update(q=q, l=l, u=u)
        if self._restart:
            solver.warm_start(x=self._good[0], y=self._good[1])
        result = solver.solve(raise_error=False)
        info = result.info
        status, iters, solve_us = int(info.status_val), int(info.iter), 1e6 * info.run_time
        x = result.x
        finite = bool(np.all(np.isfinite(x)) and np.all(np.isfinite(result.y)))
        self._restart = not finite
        if status != SOLVED or not finite:
            return self._fallback(status, iters, solve_us)
        plan = self.formulation.torque_plan(x)
        self._plan, self._plan_index = plan, 0
        self._good = (x.copy(), result.y.copy())
        gamma_a = self._limit(float(plan[0]))
        self.gamma_a = gamma_a
        self.last = StepResult(gamma_a, status, iters, FALLBACK["none"], solve_us, plan)
        return self.last

    # -- limits and fallback -------------------------------------------------------------
    def _limit(self, target: float) -> float:
        """``target`` projected on the torque box and the rate box around the last torque."""
        st = self.settings
        step = min(max(target - self.gamma_a, -st.rate_step), st.rate_step)
        return min(max(self.gamma_a + step, -st.gamma_a_max), st.gamma_a_max)

    def _fallback(self, status: int, iters: int, solve_us: float) -> StepResult:
        """Next torque of the last good plan, else towards zero, within the limits."""
        self._plan_index += 1
        if self._plan is not None and self._plan_index < self._plan.size:
            target, kind = float(self._plan[self._plan_index]), FALLBACK["plan"]
        else:
            self._plan = None
            target, kind = 0.0, FALLBACK["zero"]
        self.gamma_a = self._limit(target)
        self.last = StepResult(self.gamma_a, status, iters, kind, solve_us)
        return self.last
