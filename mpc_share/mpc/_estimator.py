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

from mpc_share.dynamics._driver import TAU_P_FLOOR, visual_command
from mpc_share.params import DriverParams, VehicleParams

__all__ = ["MEASUREMENTS", "DriverStateEstimator", "foh_lowpass"]

# Order of the measurement vector of the CasADi estimator Function (units: m/s, rad, rad,
# rad, rad/s, N·m, rad/s, N·m, m, rad).
MEASUREMENTS = ("v", "theta_near", "theta_far", "delta", "delta_dot", "gamma_s", "r",
                "gamma_d", "y_cg", "psi_l")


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
    >>> round(float(x0[6]), 6)  # x1 starts at its steady state, theta_near
    0.01
    """

    def __init__(self, vehicle: VehicleParams, driver: DriverParams) -> None:
        self.vehicle = vehicle
        self.driver = driver
        self.state: np.ndarray | None = None

    def _symbols(self):
        meas = ca.SX.sym("meas", len(MEASUREMENTS))
        return meas, {name: meas[i] for i, name in enumerate(MEASUREMENTS)}

    def _visual_command(self, x1, m: dict):
        """``w`` (rad) (docs/model.md) from the filter state and the measured angles."""
        pd = {name: getattr(self.driver, name) for name in DriverParams.names()}
        return visual_command(x1, m["theta_near"], m["theta_far"], pd, m["v"])

    @cached_property
    def function(self) -> ca.Function:
        """``mpc_estimator(est[4], meas[10], h) -> (est_next[4], x0[9])``.

        ``est = (x1, x2, theta_near_prev, w_prev)`` (rad), ``meas`` in :data:`MEASUREMENTS`
        order, ``h > 0`` the time since the previous update (s); ``x0`` is the DVR state
        ``(beta, r, psi_L, y_L, delta, delta_dot, x1, x2, gamma_d)``.
        """
        veh, drv = self.vehicle, self.driver
        est = ca.SX.sym("est", 4)
        h = ca.SX.sym("h")
        meas, m = self._symbols()
        x1_prev, x2_prev, near_prev, w_prev = (est[i] for i in range(4))
        x1 = foh_lowpass(x1_prev, near_prev, m["theta_near"], drv.T_I, h)
        w = self._visual_command(x1, m)
        x2 = foh_lowpass(x2_prev, w_prev, w, 0.5 * max(drv.tau_p, TAU_P_FLOOR), h)
        beta = m["delta"] / veh.Rs - veh.lf * m["r"] / m["v"] - m["gamma_s"] / veh.T_sb
        y_l = m["y_cg"] + veh.l_s * m["psi_l"]
        x0 = ca.vertcat(beta, m["r"], m["psi_l"], y_l, m["delta"], m["delta_dot"], x1, x2,
                        m["gamma_d"])
        return ca.Function("mpc_estimator", [est, meas, h],
                           [ca.vertcat(x1, x2, m["theta_near"], w), x0],
                           ["est", "meas", "h"], ["est_next", "x0"])

    @cached_property
    def init_function(self) -> ca.Function:
        """``mpc_estimator_init(meas[10]) -> est[4]``: filters at steady state."""
        meas, m = self._symbols()
        w = self._visual_command(m["theta_near"], m)
        return ca.Function("mpc_estimator_init", [meas],
                           [ca.vertcat(m["theta_near"], w, m["theta_near"], w)],
                           ["meas"], ["est"])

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
            return np.array([measurement[name] for name in MEASUREMENTS], dtype=float)
        return np.asarray(measurement, dtype=float).ravel()
