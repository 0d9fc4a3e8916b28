"""Adaptive authority: the partner MPC scheduled by the driver's engagement (docs/mpc.md).

The prediction model is the partner's DVR model with the driver's neuromuscular equation
scaled by the scheduled engagement ``e`` in [0, 1],

    gamma_d' = e·(−gamma_d + (Kr·v + Kt)·delta_ref − Kt·delta − gamma_s + gamma_a)/T_N,

so that an engaged driver (``e = 1``) is today's partner and a disengaged one (``e = 0``)
is predicted to hold the torque they apply now; and the sharing weight is ``e·w_share``,
so that authority shifts to the automation (lane keeping and the torque cost alone) as
the engagement drops, within the same torque and rate limits (they are constraints of the
QP and of the final projection, whatever ``e``).

The driver parameters are arguments of the model Function too, so that an online
estimate (:mod:`mpc_share.mpc._online`) changes the QP without rebuilding it:

``mpc_model(v, engagement, share, p_d) -> model``
    ZOH discretisation at speed ``v`` of the DVR model above, and the sharing factor
    ``share`` (``e·(1 − r)``, see below) as the last entry of ``model``.
``mpc_qp_matrices(model)``, ``mpc_qp_vectors(…, model)``
    As in :mod:`mpc_share.mpc._formulation` (same patterns, the sharing weight read
    from ``model``).

The matrices are rebuilt when the speed moves (``speed_tolerance``), when the scheduled
engagement or the sharing factor moves by :data:`ENGAGEMENT_STEP` or reaches 0 or 1,
and when the online estimate of a parameter moves by more than :data:`PARAM_TOLERANCE`
(relative).

The schedule: the engagement the MPC uses follows the detector's estimate
(:mod:`mpc_share.mpc._engagement`) at most :data:`SCHEDULE_RATE_DOWN` per second
downwards (authority is taken within a fraction of a second) and
:data:`SCHEDULE_RATE_UP` upwards (it is handed back over 5 s), so that the QP data
never jump; the torque itself can never step beyond the rate limit.

The lane risk (:mod:`mpc_share.mpc._risk`, settings ``risk_onset``, ``risk_full``,
``risk_preview`` of :class:`~mpc_share.mpc.AdaptiveSettings`) is the second reason to take
authority: when
the predicted offset of an engaged driver's own line comes close to the lane margin, the
sharing factor becomes ``share = e·(1 − r)`` with the scheduled risk ``r`` (same rates),
while the driver's prediction keeps the engagement ``e``: an engaged driver still reacts
to the assist, only the term that lets the driver's line prevail fades.

After a lapse in a bend, the sharing factor is handed back at the end of the bend
(:mod:`mpc_share.mpc._handback`, settings ``handback_curvature``, ``handback_share``):
it is ``min(e·(1 − r), ceiling)``, the ceiling at ``handback_share`` while the previewed
road still turns the way it turned during the lapse.
"""

from __future__ import annotations

import functools
import time
from dataclasses import replace

import casadi as ca
import numpy as np

from mpc_share._buffered import Buffered
from mpc_share._modes import ADAPTIVE, PARTNER
from mpc_share.dynamics import DVR_STATES
from mpc_share.mpc._controller import SharedControlMPC
from mpc_share.mpc._engagement import EngagementDetector, EngagementSettings
from mpc_share.mpc._estimator import MEASUREMENTS, DriverStateEstimator
from mpc_share.mpc._follow import follow
from mpc_share.mpc._formulation import (
    QPFormulation,
    _condensed,
    _problem,
    _sparse,
    qp_functions,
)
from mpc_share.mpc._handback import BendHandback
from mpc_share.mpc._innovation import InnovationCalibration
from mpc_share.mpc._prediction import PREDICTION_VIEWS, TAYLOR_ORDER, expm_taylor, taylor_squarings
from mpc_share.mpc._risk import LaneRiskSchedule
from mpc_share.mpc._settings import MPCSettings
from mpc_share.mpc._step_matrices import condensed_matrices
from mpc_share.mpc._step_vectors import condensed_vectors
from mpc_share.params import DriverParams, VehicleParams
from mpc_share.road import Track
from mpc_share.sim import lane_half_margin

__all__ = ["ENGAGEMENT_STEP", "PARAM_TOLERANCE", "SCHEDULE_RATE_DOWN", "SCHEDULE_RATE_UP",
           "AdaptiveSharedControlMPC", "build_adaptive_formulation"]

ENGAGEMENT_STEP = 0.1  # the QP is rebuilt when the scheduled engagement moved this much
PARAM_TOLERANCE = 0.01  # … or a driver parameter moved this much (relative)
SCHEDULE_RATE_DOWN = 5.0  # 1/s: from engaged to disengaged in 0.2 s at the fastest
# 1/s: authority is handed back over 5 s at the fastest. Measured on the distraction arc:
# handed back within 1 s, the automation lets go while the driver is still catching up
# with the bend (|y_cg| 0.49 m 2.5 s after the distraction, 0.13 m with 5 s).
SCHEDULE_RATE_UP = 0.2
_GAMMA_D = DVR_STATES.slot("gamma_d")
_IDX = {name: MEASUREMENTS.slot(name) for name in ("v", "theta_near", "theta_far", "gamma_s")}


class _SymbolicDriver:
    """The attributes of a :class:`DriverParams` as the entries of a symbol vector."""

    def __init__(self, p_d: ca.SX) -> None:
        self._values = {name: p_d[i] for i, name in enumerate(DriverParams.names())}

    def __getattr__(self, name: str):
        try:
            return self.__dict__["_values"][name]
        except KeyError:
            raise AttributeError(name) from None

    def as_dict(self) -> dict[str, ca.SX]:
        return dict(self._values)


def _scheduled_dvr(vehicle: VehicleParams, v: ca.SX, e: ca.SX, p_d: ca.SX):
    """Continuous ``(A, B)`` of the DVR prediction model with the driver torque equation
    scaled by ``e`` (inputs ``gamma_a, rho, theta_far``)."""
    view = PREDICTION_VIEWS["dvr"]
    x, u = view.states.sym("x"), view.inputs.sym("u")
    xdot, _ = view.rhs(x, u, ca.DM(vehicle.to_vector()), p_d, v)
    scale = ca.SX.ones(xdot.shape[0])
    scale[_GAMMA_D] = e
    xdot = xdot * scale
    return ca.jacobian(xdot, x), ca.jacobian(xdot, u)


def build_adaptive_formulation(vehicle: VehicleParams, driver: DriverParams,
                               settings: MPCSettings | None = None,
                               loops: bool = True) -> QPFormulation:
    """The QP of the ``adaptive`` mode (module doc); ``driver`` sets the squarings of the
    discretisation (the prior), any driver can then be passed to ``mpc_model``.
    ``loops`` as in :func:`~mpc_share.mpc._formulation.build_formulation` (the QP's
    Functions; ``mpc_model`` stays SX, it runs in Python only)."""
    st = settings or MPCSettings()
    N = st.horizon
    v, e, share_in = ca.SX.sym("v"), ca.SX.sym("engagement"), ca.SX.sym("share")
    p_d = ca.SX.sym("p_d", len(DriverParams.names()))
    A, B = _scheduled_dvr(vehicle, v, e, p_d)
    nx, nu = B.shape
    M = ca.blockcat([[A, B], [ca.SX(nu, nx), ca.SX(nu, nu)]]) * st.dt
    norm = ca.Function("norm", [v, e, p_d], [M])
    # One squaring more than the prior needs: an identified driver may be stiffer.
    norms = [np.abs(np.array(norm(vi, 1.0, driver.to_vector()))).sum(0).max()
             for vi in np.linspace(st.v_min, st.v_max, 12)]
    squarings = taylor_squarings(np.array(norms)) + 1
    E = expm_taylor(M, TAYLOR_ORDER, squarings)
    Ad, Bd = E[:nx, :nx], E[:nx, nx:]
    Ad_sym = ca.SX.sym("Ad_dvr", Ad.sparsity())
    Bd_sym = ca.SX.sym("Bd_dvr", Bd.sparsity())
    share = ca.SX.sym("share")
    model_fn = ca.Function("mpc_model", [v, e, share_in, p_d],
                           [ca.vertcat(*Ad.nonzeros(), *Bd.nonzeros(), share_in)],
                           ["v", "engagement", "share", "p_d"], ["model"])
    model = ca.vertcat(*Ad_sym.nonzeros(), *Bd_sym.nonzeros(), share)

    params = {"x0": DVR_STATES.sym("x0"), "gamma_a_prev": ca.SX.sym("gamma_a_prev"),
              "rho": ca.SX.sym("rho", N), "theta_far": ca.SX.sym("theta_far", N),
              "y_max": ca.SX.sym("y_max")}
    pb = _problem(PARTNER, vehicle, driver, st, params, {"dvr": (Ad_sym, Bd_sym)})
    # The sharing block of the stage weight, times the sharing factor.
    rows = [pb.row_gamma, pb.row_gamma + 1]  # gamma_a, gamma_d in the partner outputs
    sharing = np.zeros(pb.W.shape)
    sharing[np.ix_(rows, rows)] = st.weights.w_share * np.outer([1.0, -st.alpha2],
                                                                [1.0, -st.alpha2])
    W = ca.SX(pb.W) + (share - 1) * ca.DM(sharing)
    W_T = ca.SX(pb.W_T) + (share - 1) * ca.DM(sharing)
    pb = replace(pb, W=W, W_T=W_T)
    P, q, Amat, lower, upper = (_condensed if st.qp.structure == "condensed" else _sparse)(
        pb, st, params)
    qp_matrices, qp_vectors, pattern = qp_functions(P, q, Amat, lower, upper, params, model)
    if st.qp.structure == "condensed" and loops:  # the same numbers (the SX form: the patterns)
        qp_matrices = condensed_matrices(pb, st, model, pattern)
        qp_vectors = condensed_vectors(pb, st, model)
    return QPFormulation(mode=ADAPTIVE, structure=st.qp.structure, settings=st, vehicle=vehicle,
                         driver=driver, nx=nx, n=int(P.shape[0]), m=int(Amat.shape[0]),
                         P_pattern=pattern[0], A_pattern=pattern[1], model=model_fn,
                         qp_matrices=qp_matrices, qp_vectors=qp_vectors,
                         squarings=(squarings,))


def _parametric_estimator(vehicle: VehicleParams) -> ca.Function:
    """``mpc_estimator(est, meas, h, p_d) -> (est_next, x0)``: the state estimator with
    the driver parameters as an argument."""
    p_d = ca.SX.sym("p_d", len(DriverParams.names()))
    estimator = DriverStateEstimator(vehicle, _SymbolicDriver(p_d))  # type: ignore[arg-type]
    est, meas, h, est_next, x0 = estimator._update_expressions()
    return ca.Function("mpc_estimator", [est, meas, h, p_d], [est_next, x0],
                       ["est", "meas", "h", "p_d"], ["est_next", "x0"])


# Shared by the controllers of one model in this process, as the other modes' QPs are
# (mpc_share.mpc._controller): the driver parameters are inputs of its Functions.
_shared_adaptive_formulation = functools.lru_cache(maxsize=8)(build_adaptive_formulation)


class AdaptiveSharedControlMPC(SharedControlMPC):
    """The ``adaptive`` mode: partner MPC whose prediction and sharing weight follow the
    driver's engagement (module doc), optionally with online-identified parameters.

    Parameters
    ----------
    track, vehicle : as :class:`SharedControlMPC`.
    driver : DriverParams
        The controller's driver model at start-up (and the prior of the online
        identification).
    settings : MPCSettings, optional
    engagement : EngagementSettings, optional
        Tuning of the engagement detector.
    calibration : InnovationCalibration or None
        The innovation level of ``driver`` measured on its identification log (an
        identification result's ``innovation`` block, :func:`~mpc_share.mpc.load_calibration`)
        for the engagement detector (until an online estimate replaces that model);
        ``None``: learnt during the run only.
    online : OnlineIdentifier or None
        Online driver identification (:class:`~mpc_share.mpc.OnlineIdentifier`) whose
        estimate replaces the driver model as it converges; ``None``: fixed parameters.

    Notes
    -----
    The log extras add to those of :class:`SharedControlMPC` the detector's
    (``driver_engagement``, ``engagement_flag``, ``engagement_statistic``,
    ``torque_innovation``), ``authority_engagement`` (the scheduled engagement the QP
    uses, -), the lane risk's (``lane_risk``, ``lane_risk_level``, ``lane_risk_distance``,
    :meth:`~mpc_share.mpc._risk.LaneRiskSchedule.extras`), the hand-back's
    (``handback_hold``, ``authority_ceiling``,
    :meth:`~mpc_share.mpc._handback.BendHandback.extras`), ``authority_share`` (the
    sharing factor ``min(e·(1 − r), ceiling)`` of the QP, -), ``step_ms`` and
    ``step_cpu_ms`` (wall and thread CPU time of the whole step, identification
    included, ms) and, with online identification, ``param_<name>`` per driver
    parameter and ``ident_update_ms`` (wall time of the identification work done in
    the step, ms) and ``ident_window_ms``, ``ident_window_cpu_ms`` (at the step that
    publishes an update: the wall and CPU time of all the work on its window, ms; empty
    otherwise).
    """

    def __init__(self, *, track: Track, vehicle: VehicleParams, driver: DriverParams,
                 settings: MPCSettings | None = None,
                 engagement: EngagementSettings | None = None, online=None,
                 compiled: bool = False,
                 calibration: InnovationCalibration | None = None) -> None:
        self.detector = EngagementDetector(driver, engagement, calibration)
        self.calibration = calibration
        self.online = online
        self.prior = driver
        st = settings or MPCSettings()
        # Authority is taken and handed back at the rates of the engagement schedule.
        self.risk = LaneRiskSchedule(
            margin=lane_half_margin(track.lane_width, vehicle.width), l_s=vehicle.l_s,
            onset=st.adaptive.risk_onset, full=st.adaptive.risk_full,
            preview=st.adaptive.risk_preview,
            rate_up=SCHEDULE_RATE_DOWN, rate_down=SCHEDULE_RATE_UP)
        self.handback = BendHandback(curvature=st.adaptive.handback_curvature,
                                     share_max=st.adaptive.handback_share, rate_up=SCHEDULE_RATE_UP,
                                     rate_down=SCHEDULE_RATE_DOWN)
        super().__init__(ADAPTIVE, track=track, vehicle=vehicle, driver=driver,
                         settings=settings, compiled=compiled)
        self._estimate_p = Buffered(_parametric_estimator(vehicle))

    def _build_formulation(self, mode: str, vehicle: VehicleParams,
                           driver: DriverParams) -> QPFormulation:
        return _shared_adaptive_formulation(vehicle, driver, self.settings)

    def reset(self) -> None:
        super().reset()
        self.detector.calibration = self.calibration
        self.detector.set_driver(self.prior)
        self.detector.reset()
        self.driver = self.prior
        self._p_d = self.prior.to_vector()
        self._p_model: np.ndarray | None = None  # parameters of the current matrices
        self.scheduled = 1.0  # engagement the QP is scheduled with, -
        self.share = 1.0  # sharing factor e·(1 − r) of the QP, -
        self._e_model: float | None = None
        self._share_model: float | None = None
        self.risk.reset()
        self.handback.reset()
        self._ident_ms = 0.0
        self._window_ms: tuple[float, float] | None = None
        if self.online is not None:
            self.online.reset(self.prior)

    # -- hooks of SharedControlMPC ---------------------------------------------------------
    def _model_vector(self, v: float) -> np.ndarray:
        self._e_model, self._share_model = self.scheduled, self.share
        self._p_model = self._p_d.copy()
        return self._model(v, self.scheduled, self.share, self._p_d)[0].copy()

    def _needs_model(self, v: float) -> bool:
        if (super()._needs_model(v) or self._e_model is None or self._share_model is None
                or self._p_model is None):
            return True
        for now, then in ((self.scheduled, self._e_model), (self.share, self._share_model)):
            if abs(now - then) >= ENGAGEMENT_STEP - 1e-12 or (now != then
                                                                and now in (0.0, 1.0)):
                return True
        scale = np.maximum(np.abs(self._p_model), 1e-3)
        return bool(np.any(np.abs(self._p_d - self._p_model) > PARAM_TOLERANCE * scale))

    def _update_state(self, meas: np.ndarray, h: float) -> np.ndarray:
        est_next, x0 = self._estimate_p(self._est, meas, h, self._p_d)
        self._est = est_next.copy()
        x0 = x0.copy()
        engagement = self.detector.update(
            x0, v=float(meas[_IDX["v"]]), theta_near=float(meas[_IDX["theta_near"]]),
            theta_far=float(meas[_IDX["theta_far"]]), gamma_s=float(meas[_IDX["gamma_s"]]),
            gamma_a=self.gamma_a, h=h)
        self.scheduled = follow(self.scheduled, engagement, SCHEDULE_RATE_UP,
                                SCHEDULE_RATE_DOWN, h)
        risk = self.risk.update(x0, float(meas[_IDX["v"]]), h)
        self.share = self.handback.update(self.detector.flag, self._rho_preview,
                                          self.scheduled * (1.0 - risk), h)
        if self.online is not None:
            # The identification learns from engaged driving only.
            estimate = self.online.step(meas, self.gamma_a, h, engaged=not self.detector.flag
                                        and engagement > 0.5)
            self._ident_ms = self.online.last_step_ms
            self._window_ms = ((self.online.update_ms[-1], self.online.update_cpu_ms[-1])
                               if estimate is not None else None)
            if estimate is not None:
                self.driver = estimate
                self._p_d = estimate.to_vector()
                self.detector.set_driver(estimate)
                # The calibration was measured with the prior model, not this one.
                self.detector.calibration = None
        return x0

    def step(self, t: float, measurement: dict[str, float]) -> tuple[float, dict[str, float]]:
        start, start_cpu = time.perf_counter(), time.thread_time()
        self._window_ms = None
        gamma_a, extras = super().step(t, measurement)
        extras["step_ms"] = 1e3 * (time.perf_counter() - start)
        extras["step_cpu_ms"] = 1e3 * (time.thread_time() - start_cpu)
        extras |= self.detector.extras()
        extras["authority_engagement"] = self.scheduled
        extras |= self.risk.extras()
        extras |= self.handback.extras()
        extras["authority_share"] = self.share
        if self.online is not None:
            extras |= {f"param_{name}": float(value)
                       for name, value in zip(DriverParams.names(), self._p_d, strict=True)}
            extras["ident_update_ms"] = self._ident_ms
            if self._window_ms is not None:  # an update was published in this step
                extras["ident_window_ms"], extras["ident_window_cpu_ms"] = self._window_ms
        return gamma_a, extras
