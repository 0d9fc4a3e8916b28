"""Cybernetic driver model of Mars et al. (2011), Figure 1 (SPEC §3).

States ``x_d = (x1, x2, gamma_d)``: lead-lag compensation state, Padé delay state,
driver torque. Inputs ``(theta_near, theta_far, delta, gamma_s, gamma_a)`` and the speed.
"""

from __future__ import annotations

from functools import lru_cache

import casadi as ca
import numpy as np

from mpc_share.dynamics._signals import SignalLayout
from mpc_share.params import DriverParams

__all__ = [
    "DRIVER_STATES",
    "DRIVER_INPUTS",
    "DRIVER_LINEAR_OUTPUTS",
    "TAU_P_FLOOR",
    "effective_tau_p",
    "pade_time_constant",
    "visual_command",
    "driver_derivatives",
    "driver_rhs",
    "build_driver",
    "linearize_driver",
]

DRIVER_STATES = SignalLayout(("x1", "x2", "gamma_d"))
DRIVER_INPUTS = SignalLayout(("theta_near", "theta_far", "delta", "gamma_s", "gamma_a"))
# Outputs of the linearised driver (:func:`linearize_driver`).
DRIVER_LINEAR_OUTPUTS = SignalLayout(("gamma_d", "delta_ref"))

# Below this processing delay (s) the Padé block is evaluated at the floor: its pole
# −2/TAU_P_FLOOR = −2000 rad/s is far outside the driver's bandwidth, so the block is
# the identity (delta_ref = w) for every practical purpose, while every consumer
# (integrators, linearisation, identification gradients) stays finite at tau_p = 0.
TAU_P_FLOOR = 1e-3


def effective_tau_p(tau_p):
    """The delay used by the dynamics: ``max(tau_p, TAU_P_FLOOR)``, s.

    Examples
    --------
    >>> effective_tau_p(0.0), effective_tau_p(0.04)
    (0.001, 0.04)
    """
    return ca.fmax(tau_p, TAU_P_FLOOR)


def pade_time_constant(tau_p):
    """Time constant of the first-order Padé state ``x2``, s: ``effective_tau_p/2``."""
    return 0.5 * effective_tau_p(tau_p)


def visual_command(x1, theta_near, theta_far, pd: dict, v):
    """Visual command ``w`` (rad): anticipation minus lead-lag compensation (SPEC §3)."""
    g = pd["Kc"] / v
    a = pd["T_L"] / pd["T_I"]
    return pd["Kp"] * theta_far - g * (a * theta_near + (1 - a) * x1)


def driver_derivatives(x1, x2, gamma_d, theta_near, theta_far, delta, gamma_s, gamma_a,
                       pd: dict, v):
    """The driver's equations (docs/model.md) on named signals.

    Returns
    -------
    ((x1', x2', gamma_d'), delta_ref)
        Derivatives (rad/s, rad/s, N·m/s) and the desired steering-wheel angle (rad).
    """
    tau = effective_tau_p(pd["tau_p"])
    w = visual_command(x1, theta_near, theta_far, pd, v)
    delta_ref = 2 * x2 - w
    k = pd["Kr"] * v + pd["Kt"]
    gamma_d_dot = (-gamma_d + k * delta_ref - pd["Kt"] * delta - gamma_s + gamma_a) / pd["T_N"]
    return ((theta_near - x1) / pd["T_I"], (2 / tau) * (w - x2), gamma_d_dot), delta_ref


def driver_rhs(x, u, p, v):
    """Driver dynamics.

    Parameters
    ----------
    x : ``(x1, x2, gamma_d)`` (rad, rad, N·m).
    u : ``(theta_near, theta_far, delta, gamma_s, gamma_a)`` (rad, rad, rad, N·m, N·m).
    p : driver parameter vector (order of ``DriverParams.names()``).   v : speed, m/s.

    Returns
    -------
    (xdot, delta_ref) : state derivative and desired steering-wheel angle (rad).
    """
    from mpc_share.dynamics._model import DRIVER

    return DRIVER.rhs(x, u, None, p, v)


def build_driver() -> ca.Function:
    """``driver(x, u, p, v) -> (xdot, delta_ref)`` as a CasADi Function.

    ``x`` in :data:`DRIVER_STATES`, ``u`` in :data:`DRIVER_INPUTS`, ``p`` in
    ``DriverParams.names()`` order, ``v`` the speed (m/s).
    """
    from mpc_share.dynamics._model import DRIVER

    return DRIVER.single_parameter_function()


@lru_cache(maxsize=1)
def _driver_jacobians() -> ca.Function:
    driver = build_driver()
    x, u, p, v = driver.sx_in()
    xdot, delta_ref = driver(x, u, p, v)
    y = DRIVER_LINEAR_OUTPUTS.pack({"gamma_d": DRIVER_STATES.unpack(x)["gamma_d"],
                                    "delta_ref": delta_ref})
    zero = ca.vertcat(x, u)
    mats = [ca.substitute(ca.jacobian(e, w), zero, ca.DM.zeros(zero.shape))
            for e in (xdot, y) for w in (x, u)]
    return ca.Function("driver_lin", [p, v], mats, ["p", "v"], ["A", "B", "C", "D"])


def linearize_driver(driver: DriverParams, v: float) -> tuple[np.ndarray, ...]:
    """The driver alone as ``(A, B, C, D)`` at speed ``v`` (m/s); it is linear.

    Inputs :data:`DRIVER_INPUTS`; outputs :data:`DRIVER_LINEAR_OUTPUTS`
    (``gamma_d`` N·m, ``delta_ref`` rad).
    """
    return tuple(np.array(m) for m in _driver_jacobians()(driver.to_vector(), float(v)))
