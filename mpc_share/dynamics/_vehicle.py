"""Linear single-track vehicle with steering column in the road frame (docs/model.md).

Each physical relation of the vehicle is written here once, as a pure function of named
scalars (CasADi expressions or floats): the self-aligning torque and its inverse, the
chassis (sideslip and yaw), the steering column, the road-frame and world-frame
kinematics, and the geometry of the near point and of the visual angles. The models of
:mod:`mpc_share.dynamics._model` assemble them; ``vehicle_rhs`` and ``build_vehicle`` are
the vehicle alone. The parameter vector ``p`` follows
:meth:`mpc_share.params.VehicleParams.names`; speed ``v`` (m/s) is an input, never a
baked-in constant, because the plant is parameter-varying in ``v``.
"""

from __future__ import annotations

import casadi as ca

from mpc_share.dynamics._signals import SignalLayout
from mpc_share.params import VehicleParams

__all__ = [
    "VEHICLE_STATES",
    "VEHICLE_INPUTS",
    "unpack",
    "aligning_gain",
    "self_aligning_torque",
    "sideslip_from_aligning_torque",
    "chassis_rhs",
    "column_rhs",
    "column_friction",
    "road_frame_rhs",
    "world_frame_rhs",
    "cg_offset",
    "near_point_offset",
    "near_angle",
    "linear_far_angle",
    "vehicle_rhs",
    "build_vehicle",
]

VEHICLE_STATES = SignalLayout(("beta", "r", "psi_L", "y_L", "delta", "delta_dot"))
VEHICLE_INPUTS = SignalLayout(("gamma_d", "gamma_a", "rho", "f_w"))


def unpack(p: ca.SX | ca.MX, cls: type = VehicleParams) -> dict[str, ca.SX | ca.MX]:
    """Name the entries of a symbolic parameter vector (order of ``cls.names()``)."""
    return {name: p[i] for i, name in enumerate(cls.names())}


def aligning_gain(pv: dict):
    """Self-aligning torque gain at the wheel, N·m/rad: ``T_sb = 2·Km·mu·cf0·eta_t/Rs``."""
    cf = pv["mu"] * pv["cf0"]
    return 2 * pv["Km"] * cf * pv["eta_t"] / pv["Rs"]


def self_aligning_torque(beta, r, delta, pv: dict, v):
    """Self-aligning torque at the wheel, N·m: ``T_sb·(delta/Rs − beta − lf·r/v)``.

    Examples
    --------
    >>> pv = {n: getattr(VehicleParams(), n) for n in VehicleParams.names()}
    >>> round(self_aligning_torque(0.0, 0.0, 0.16, pv, 20.0), 4)  # T_sb·0.01 N·m
    1.5633
    """
    return aligning_gain(pv) * (delta / pv["Rs"] - beta - pv["lf"] * r / v)


def sideslip_from_aligning_torque(gamma_s, r, delta, pv: dict, v):
    """Sideslip angle, rad, that gives the self-aligning torque ``gamma_s`` (N·m).

    :func:`self_aligning_torque` solved for ``beta``: ``delta/Rs − lf·r/v − gamma_s/T_sb``.
    """
    return delta / pv["Rs"] - pv["lf"] * r / v - gamma_s / aligning_gain(pv)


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


def column_friction(delta_dot, friction, friction_eps):
    """Smooth Coulomb friction torque of the column, N·m: ``friction·tanh(δ'/friction_eps)``.

    ``friction`` is the friction level (N·m) and ``friction_eps`` (rad/s) the steering
    rate over which it builds up; the default vehicle has none (the torque the driver
    spends against it is what the sensor check of a log measures).
    """
    return friction * ca.tanh(delta_dot / friction_eps)


def road_frame_rhs(beta, r, psi_L, rho, pv: dict, v):
    """Heading-error and near-point offset derivatives (rad/s, m/s) in the road frame.

    ``psi_L' = r − v·rho``, ``y_L' = v·beta + l_s·r + v·psi_L − l_s·v·rho``.
    """
    l_s = pv["l_s"]
    return r - v * rho, v * beta + l_s * r + v * psi_L - l_s * v * rho


def world_frame_rhs(psi, beta, r, v):
    """Position and heading derivatives (m/s, m/s, rad/s) of the CoG in world coordinates."""
    return v * ca.cos(psi + beta), v * ca.sin(psi + beta), r


def cg_offset(psi_L, y_L, l_s):
    """Lateral offset of the centre of gravity, m: ``y_cg = y_L − l_s·psi_L``."""
    return y_L - l_s * psi_L


def near_point_offset(y_cg, psi_L, l_s):
    """Lateral offset of the near point ``l_s`` ahead, m: :func:`cg_offset` solved for ``y_L``."""
    return y_cg + l_s * psi_L


def near_angle(psi_L, y_L, l_s):
    """Near angle, rad: ``psi_L + y_L/l_s`` (the heading error enters twice, since ``y_L``
    carries it once more; docs/model.md)."""
    return psi_L + y_L / l_s


def linear_far_angle(rho, pv: dict):
    """Far angle of the linear (synthesis) model, rad: ``D_far·rho`` (docs/model.md)."""
    return pv["D_far"] * rho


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
    from mpc_share.dynamics._model import VEHICLE

    xdot, out = VEHICLE.rhs(x, u, p, None, v)
    return xdot, out


def build_vehicle() -> ca.Function:
    """``vehicle(x, u, p, v) -> (xdot, gamma_s)`` as a CasADi Function.

    ``x`` in :data:`VEHICLE_STATES`, ``u`` in :data:`VEHICLE_INPUTS`, ``p`` in
    ``VehicleParams.names()`` order, ``v`` the speed (m/s).
    """
    from mpc_share.dynamics._model import VEHICLE

    return VEHICLE.single_parameter_function()
