"""Linear single-track vehicle with steering column in the road frame (docs/model.md).

Pure functions of CasADi expressions (``x``, ``u``, ``p``, ``v``) plus a builder that
returns a named :class:`casadi.Function`. The parameter vector ``p`` follows
:meth:`mpc_share.params.VehicleParams.names`; speed ``v`` (m/s) is an input, never a
baked-in constant, because the plant is parameter-varying in ``v``.
"""

from __future__ import annotations

import casadi as ca

from mpc_share.params import VehicleParams

__all__ = [
    "VEHICLE_STATES",
    "VEHICLE_INPUTS",
    "unpack",
    "self_aligning_torque",
    "chassis_rhs",
    "column_rhs",
    "vehicle_rhs",
    "build_vehicle",
]

VEHICLE_STATES = ("beta", "r", "psi_L", "y_L", "delta", "delta_dot")
VEHICLE_INPUTS = ("gamma_d", "gamma_a", "rho", "f_w")


def unpack(p: ca.SX | ca.MX, cls: type = VehicleParams) -> dict[str, ca.SX | ca.MX]:
    """Name the entries of a symbolic parameter vector (order of ``cls.names()``)."""
    return {name: p[i] for i, name in enumerate(cls.names())}


def self_aligning_torque(beta, r, delta, pv: dict, v):
    """Self-aligning torque at the wheel, N·m: ``T_sb·(delta/Rs − beta − lf·r/v)``."""
    cf = pv["mu"] * pv["cf0"]
    t_sb = 2 * pv["Km"] * cf * pv["eta_t"] / pv["Rs"]
    return t_sb * (delta / pv["Rs"] - beta - pv["lf"] * r / v)


def chassis_rhs(beta, r, delta, f_w, pv: dict, v):
    """Sideslip and yaw-rate derivatives (rad/s, rad/s²) of the single-track model."""
    cf = pv["mu"] * pv["cf0"]
    cr = pv["mu"] * pv["cr0"]
    M, J, lf, lr, Rs = pv["M"], pv["J"], pv["lf"], pv["lr"], pv["Rs"]
    beta_dot = (
        -2 * (cf + cr) / (M * v) * beta
        + (-1 + 2 * (lr * cr - lf * cf) / (M * v**2)) * r
        + 2 * cf / (M * v * Rs) * delta
        + f_w / (M * v)
    )
    r_dot = (
        2 * (lr * cr - lf * cf) / J * beta
        - 2 * (lr**2 * cr + lf**2 * cf) / (J * v) * r
        + 2 * cf * lf / (J * Rs) * delta
        + pv["lw"] * f_w / J
    )
    return beta_dot, r_dot


def column_rhs(delta_dot, gamma_d, gamma_a, gamma_s, pv: dict):
    """Steering-wheel angular acceleration, rad/s²: ``Is·δ'' = Γd + Γa − Γs − Bs·δ'``."""
    return (gamma_d + gamma_a - gamma_s - pv["Bs"] * delta_dot) / pv["Is"]


def vehicle_rhs(x, u, p, v):
    """Road-frame vehicle + column dynamics.

    Parameters
    ----------
    x : states ``(beta, r, psi_L, y_L, delta, delta_dot)`` (rad, rad/s, rad, m, rad, rad/s).
    u : inputs ``(gamma_d, gamma_a, rho, f_w)`` (N·m, N·m, 1/m, N).
    p : vehicle parameter vector.   v : speed, m/s.

    Returns
    -------
    (xdot, gamma_s) : state derivative and self-aligning torque (N·m).
    """
    pv = unpack(p)
    beta, r, psi_L, y_L, delta, delta_dot = (x[i] for i in range(6))
    gamma_d, gamma_a, rho, f_w = (u[i] for i in range(4))
    l_s = pv["l_s"]
    gamma_s = self_aligning_torque(beta, r, delta, pv, v)
    beta_dot, r_dot = chassis_rhs(beta, r, delta, f_w, pv, v)
    xdot = ca.vertcat(
        beta_dot,
        r_dot,
        r - v * rho,
        v * beta + l_s * r + v * psi_L - l_s * v * rho,
        delta_dot,
        column_rhs(delta_dot, gamma_d, gamma_a, gamma_s, pv),
    )
    return xdot, gamma_s


def build_vehicle() -> ca.Function:
    """``vehicle(x[6], u[4], p, v) -> (xdot[6], gamma_s)`` as a CasADi Function."""
    x = ca.SX.sym("x", 6)
    u = ca.SX.sym("u", 4)
    p = ca.SX.sym("p", len(VehicleParams.names()))
    v = ca.SX.sym("v")
    xdot, gamma_s = vehicle_rhs(x, u, p, v)
    return ca.Function(
        "vehicle", [x, u, p, v], [xdot, gamma_s], ["x", "u", "p", "v"], ["xdot", "gamma_s"]
    )
