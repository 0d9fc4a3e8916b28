"""Measurements → DVR state for the MPC (docs/mpc.md).

The vehicle and column states are measured or follow algebraically from measurements:
``y_L = y_cg + l_s·psi_L`` (docs/model.md) and the sideslip from the self-aligning torque,
``beta = delta/Rs − lf·r/v − gamma_s/T_sb`` (docs/model.md solved for ``beta``). The driver
torque ``gamma_d`` is measured. The driver's internal states are reconstructed by running
the driver's own filters (docs/model.md) on the measured angles:

    x1' = (theta_near − x1)/T_I,        x2' = (2/tau_p)(w − x2),
    w   = Kp·theta_far − (Kc/v)(a·theta_near + (1 − a)·x1),

each discretised exactly for an input varying linearly between two samples (first-order
hold), which keeps the fast Padé state ``x2`` (time constant ``tau_p/2``, 0.5 ms at the
``tau_p`` floor) right at the sample instant instead of one period late.

The update is a CasADi Function (``mpc_estimator``) so that it can be generated as C.
Its estimator state is ``(x1, x2, theta_near_prev, w_prev)``; ``mpc_estimator_init``
starts the filters at their steady state for the first measured angles
(``x1 = theta_near``, ``x2 = w``).
"""

from __future__ import annotations

from functools import cached_property

import casadi as ca
import numpy as np

from mpc_share.dynamics import (
    DVR_STATES,
    SignalLayout,
    near_point_offset,
    pade_time_constant,
    sideslip_from_aligning_torque,
    visual_command,
)
from mpc_share.params import DriverParams, VehicleParams

__all__ = ["MEASUREMENTS", "ESTIMATOR_STATES", "DriverStateEstimator", "foh_lowpass"]

# The measurement vector of the CasADi estimator Function (units: m/s, rad, rad, rad,
# rad/s, N·m, rad/s, N·m, m, rad).
MEASUREMENTS = SignalLayout(("v", "theta_near", "theta_far", "delta", "delta_dot", "gamma_s",
                             "r", "gamma_d", "y_cg", "psi_l"))
# The estimator's own state: the two driver filters and the previous filter inputs (rad).
ESTIMATOR_STATES = SignalLayout(("x1", "x2", "theta_near_prev", "w_prev"))


def foh_lowpass(x0, u0, u1, T, h):
    """Exact step of ``x' = (u − x)/T`` over ``h`` (s) with ``u`` linear from ``u0`` to ``u1``.

    Returns ``x(h) = e·x0 + (1 − e)·u0 + (u1 − u0)·(1 − T(1 − e)/h)``, ``e = exp(−h/T)``.
    Works on floats and CasADi expressions.
    """
    symbolic = isinstance(h, (ca.SX, ca.MX)) or isinstance(T, (ca.SX, ca.MX))
    e = ca.exp(-h / T) if symbolic else np.exp(-h / T)
    return e * x0 + (1 - e) * u0 + (u1 - u0) * (1 - T * (1 - e) / h)


class DriverStateEstimator:
    """Reconstructs the 9 DVR states from one sample of measurements.

    Parameters
    ----------
    vehicle, driver : the parameter sets of the controller's model.

    Examples
    --------
    >>> from mpc_share.params import DriverParams, VehicleParams
    >>> est = DriverStateEstimator(VehicleParams(), DriverParams())
    >>> meas = dict.fromkeys(MEASUREMENTS, 0.0) | {"v": 20.0, "theta_near": 0.01}
    >>> x0 = est.update(meas, 0.04)
    >>> from mpc_share.dynamics import DVR_STATES
    >>> round(float(DVR_STATES.unpack(x0)["x1"]), 6)  # x1 starts at steady state, theta_near
    0.01
    """

    def __init__(self, vehicle: VehicleParams, driver: DriverParams) -> None:
        self.vehicle = vehicle
        self.driver = driver
        self.state: np.ndarray | None = None

    def _symbols(self):
        meas = MEASUREMENTS.sym("meas")
        return meas, MEASUREMENTS.unpack(meas)

    def _visual_command(self, x1, m: dict):
        """``w`` (rad) of docs/model.md from the filter state and the measured angles."""
        return visual_command(x1, m["theta_near"], m["theta_far"], self.driver.as_dict(),
                              m["v"])

    @cached_property
    def function(self) -> ca.Function:
        """``mpc_estimator(est, meas, h) -> (est_next, x0)``.

        ``est`` in :data:`ESTIMATOR_STATES` (``x1, x2, theta_near_prev, w_prev``, rad),
        ``meas`` in :data:`MEASUREMENTS` order, ``h > 0`` the time since the previous update
        (s); ``x0`` is the DVR state (:data:`~mpc_share.dynamics.DVR_STATES`).
        """
        est, meas, h, est_next, x0 = self._update_expressions()
        return ca.Function("mpc_estimator", [est, meas, h], [est_next, x0],
                           ["est", "meas", "h"], ["est_next", "x0"])

    def _update_expressions(self):
        """``(est, meas, h, est_next, x0)`` as SX: the update of :attr:`function` (the
        driver parameters may be symbols, see :mod:`mpc_share.mpc._adaptive`)."""
        pv = self.vehicle.as_dict()
        est = ESTIMATOR_STATES.sym("est")
        prev = ESTIMATOR_STATES.unpack(est)
        h = ca.SX.sym("h")
        meas, m = self._symbols()
        x1 = foh_lowpass(prev["x1"], prev["theta_near_prev"], m["theta_near"], self.driver.T_I, h)
        w = self._visual_command(x1, m)
        x2 = foh_lowpass(prev["x2"], prev["w_prev"], w, pade_time_constant(self.driver.tau_p), h)
        x0 = DVR_STATES.pack({
            "beta": sideslip_from_aligning_torque(m["gamma_s"], m["r"], m["delta"], pv, m["v"]),
            "r": m["r"], "psi_L": m["psi_l"],
            "y_L": near_point_offset(m["y_cg"], m["psi_l"], pv["l_s"]),
            "delta": m["delta"], "delta_dot": m["delta_dot"], "x1": x1, "x2": x2,
            "gamma_d": m["gamma_d"]})
        est_next = ESTIMATOR_STATES.pack({"x1": x1, "x2": x2, "theta_near_prev": m["theta_near"],
                                          "w_prev": w})
        return est, meas, h, est_next, x0

    @cached_property
    def init_function(self) -> ca.Function:
        """``mpc_estimator_init(meas) -> est``: filters at steady state."""
        meas, m = self._symbols()
        w = self._visual_command(m["theta_near"], m)
        est = ESTIMATOR_STATES.pack({"x1": m["theta_near"], "x2": w,
                                     "theta_near_prev": m["theta_near"], "w_prev": w})
        return ca.Function("mpc_estimator_init", [meas], [est], ["meas"], ["est"])

    def reset(self) -> None:
        """Forget the filter states; the next update starts them at steady state."""
        self.state = None

    def update(self, measurement: dict[str, float] | np.ndarray, h: float) -> np.ndarray:
        """Advance the filters by ``h`` seconds to this measurement; return the DVR state.

        ``measurement`` is a dict with the :data:`MEASUREMENTS` keys or a vector in that
        order. The first update after :meth:`reset` starts the filters at steady state.
        Returns the 9 DVR states (SI units, :data:`~mpc_share.dynamics._dvr.DVR_STATES`).
        """
        meas = self.vector(measurement)
        if self.state is None:
            self.state = np.array(self.init_function(meas)).ravel()
        est, x0 = self.function(self.state, meas, float(h))
        self.state = np.array(est).ravel()
        return np.array(x0).ravel()

    @staticmethod
    def vector(measurement: dict[str, float] | np.ndarray) -> np.ndarray:
        """The measurement as a float vector in :data:`MEASUREMENTS` order."""
        if isinstance(measurement, dict):
            return MEASUREMENTS.pack(measurement)
        return np.asarray(measurement, dtype=float).ravel()
