"""Cybernetic driver model of Mars et al. (2011), Figure 1 (docs/model.md).

States ``x_d = (x1, x2, gamma_d)``: lead-lag compensation state, Padé delay state,
driver torque. Inputs ``(theta_near, theta_far, delta, gamma_s, gamma_a)`` and the speed.
"""

from __future__ import annotations

from functools import lru_cache

import casadi as ca
import numpy as np

from mpc_share.params import DriverParams

__all__ = [
    "DRIVER_STATES",
    "DRIVER_INPUTS",
    "TAU_P_FLOOR",
    "effective_tau_p",
    "visual_command",
    "driver_rhs",
    "build_driver",
    "linearize_driver",
]

DRIVER_STATES = ("x1", "x2", "gamma_d")
DRIVER_INPUTS = ("theta_near", "theta_far", "delta", "gamma_s", "gamma_a")

# Below this processing delay (s) the Padé block is evaluated at the floor: its pole
# −2/TAU_P_FLOOR = −2000 rad/s is far outside the driver's bandwidth, so the block is
# the identity (delta_ref = w) for every practical purpose, while every consumer
# (integrators, linearisation, identification gradients) stays finite at tau_p = 0.
TAU_P_FLOOR = 1e-3


def _unpack(p) -> dict:
    return {name: p[i] for i, name in enumerate(DriverParams.names())}


def effective_tau_p(tau_p):
    """The delay used by the dynamics: ``max(tau_p, TAU_P_FLOOR)``, s."""
    return ca.fmax(tau_p, TAU_P_FLOOR)


def visual_command(x1, theta_near, theta_far, pd: dict, v):
    """Visual command ``w`` (rad): anticipation minus lead-lag compensation (docs/model.md)."""
    g = pd["Kc"] / v
    a = pd["T_L"] / pd["T_I"]
    return pd["Kp"] * theta_far - g * (a * theta_near + (1 - a) * x1)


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
    pd = _unpack(p)
    x1, x2, gamma_d = x[0], x[1], x[2]
    theta_near, theta_far, delta, gamma_s, gamma_a = (u[i] for i in range(5))
    tau = effective_tau_p(pd["tau_p"])
    w = visual_command(x1, theta_near, theta_far, pd, v)
    delta_ref = 2 * x2 - w
    k = pd["Kr"] * v + pd["Kt"]
    xdot = ca.vertcat(
        (theta_near - x1) / pd["T_I"],
        (2 / tau) * (w - x2),
        (-gamma_d + k * delta_ref - pd["Kt"] * delta - gamma_s + gamma_a) / pd["T_N"],
    )
    return xdot, delta_ref


def build_driver() -> ca.Function:
    """``driver(x[3], u[5], p[8], v) -> (xdot[3], delta_ref)`` as a CasADi Function."""
    x = ca.SX.sym("x", 3)
    u = ca.SX.sym("u", 5)
    p = ca.SX.sym("p", len(DriverParams.names()))
    v = ca.SX.sym("v")
    xdot, delta_ref = driver_rhs(x, u, p, v)
    return ca.Function(
        "driver", [x, u, p, v], [xdot, delta_ref], ["x", "u", "p", "v"], ["xdot", "delta_ref"]
    )


@lru_cache(maxsize=1)
def _driver_jacobians() -> ca.Function:
    driver = build_driver()
    x, u, p, v = driver.sx_in()
    xdot, delta_ref = driver(x, u, p, v)
    y = ca.vertcat(x[2], delta_ref)
    zero = ca.vertcat(x, u)
    mats = [ca.substitute(ca.jacobian(e, w), zero, ca.DM.zeros(8))
            for e in (xdot, y) for w in (x, u)]
    return ca.Function("driver_lin", [p, v], mats, ["p", "v"], ["A", "B", "C", "D"])


def linearize_driver(driver: DriverParams, v: float) -> tuple[np.ndarray, ...]:
    """The driver alone as ``(A, B, C, D)`` at speed ``v`` (m/s); it is linear.

    Inputs ``DRIVER_INPUTS``; outputs ``(gamma_d [N·m], delta_ref [rad])``.
    """
    return tuple(np.array(m) for m in _driver_jacobians()(driver.to_vector(), float(v)))
