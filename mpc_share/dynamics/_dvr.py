"""Coupled driver–vehicle–road (DVR) model, its linearisation and ZOH discretisation.

Equations: docs/model.md.

States ``(beta, r, psi_L, y_L, delta, delta_dot, x1, x2, gamma_d)``; control input
``gamma_a``; disturbances ``rho`` (road curvature) and ``f_w`` (lateral wind force). With
the linear far angle ``theta_far = D_far·rho`` (docs/model.md) the model is linear in the states
for a given speed, i.e. a linear parameter-varying system in ``v``.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import casadi as ca
import numpy as np
import scipy.linalg

from mpc_share.dynamics._driver import DRIVER_STATES, driver_rhs
from mpc_share.dynamics._vehicle import VEHICLE_STATES, unpack, vehicle_rhs
from mpc_share.params import DriverParams, VehicleParams

__all__ = [
    "DVR_STATES",
    "DVR_INPUTS",
    "dvr_rhs",
    "build_dvr",
    "LinearDVR",
    "linearize",
    "discretize",
    "steady_state",
]

DVR_STATES = VEHICLE_STATES + DRIVER_STATES
DVR_INPUTS = ("gamma_a", "rho", "f_w")
NX = len(DVR_STATES)


def theta_near_of(psi_L, y_L, l_s):
    """Near angle, rad: ``psi_L + y_L/l_s`` (docs/model.md, the heading error enters twice)."""
    return psi_L + y_L / l_s


def dvr_rhs(x, gamma_a, rho, f_w, p_v, p_d, v):
    """DVR dynamics with the linear far angle.

    Returns
    -------
    (xdot, outputs) : state derivative and the vector
        ``(y_cg [m], theta_near [rad], theta_far [rad], gamma_s [N·m], delta_ref [rad])``.
    """
    pv = unpack(p_v)
    xv, xd = x[:6], x[6:]
    psi_L, y_L, delta = x[2], x[3], x[4]
    gamma_d = xd[2]
    # gamma_s does not depend on the driver torque, so evaluate the vehicle once with it.
    xdot_v, gamma_s = vehicle_rhs(xv, ca.vertcat(gamma_d, gamma_a, rho, f_w), p_v, v)
    theta_near = theta_near_of(psi_L, y_L, pv["l_s"])
    theta_far = pv["D_far"] * rho
    xdot_d, delta_ref = driver_rhs(
        xd, ca.vertcat(theta_near, theta_far, delta, gamma_s, gamma_a), p_d, v
    )
    y_cg = y_L - pv["l_s"] * psi_L
    outputs = ca.vertcat(y_cg, theta_near, theta_far, gamma_s, delta_ref)
    return ca.vertcat(xdot_v, xdot_d), outputs


@lru_cache(maxsize=1)
def build_dvr() -> ca.Function:
    """``dvr(x[9], gamma_a, rho, f_w, p_v, p_d, v) -> (xdot[9], out[5])``."""
    x = ca.SX.sym("x", NX)
    gamma_a, rho, f_w, v = ca.SX.sym("gamma_a"), ca.SX.sym("rho"), ca.SX.sym("f_w"), ca.SX.sym("v")
    p_v = ca.SX.sym("p_v", len(VehicleParams.names()))
    p_d = ca.SX.sym("p_d", len(DriverParams.names()))
    xdot, out = dvr_rhs(x, gamma_a, rho, f_w, p_v, p_d, v)
    return ca.Function(
        "dvr", [x, gamma_a, rho, f_w, p_v, p_d, v], [xdot, out],
        ["x", "gamma_a", "rho", "f_w", "p_v", "p_d", "v"], ["xdot", "out"],
    )


@lru_cache(maxsize=1)
def build_dvr_jacobians() -> ca.Function:
    """``dvr_lin(p_v, p_d, v) -> (A[9x9], B[9x3], C[5x9], D[5x3])``.

    B/D columns are (gamma_a, rho, f_w).
    The DVR model is linear in (x, u) at a fixed speed, so the Jacobians are exact.
    """
    x = ca.SX.sym("x", NX)
    u = ca.SX.sym("u", 3)
    v = ca.SX.sym("v")
    p_v = ca.SX.sym("p_v", len(VehicleParams.names()))
    p_d = ca.SX.sym("p_d", len(DriverParams.names()))
    xdot, out = dvr_rhs(x, u[0], u[1], u[2], p_v, p_d, v)
    jac = [ca.substitute(ca.jacobian(e, w), ca.vertcat(x, u), np.zeros(NX + 3))
           for e in (xdot, out) for w in (x, u)]
    return ca.Function("dvr_lin", [p_v, p_d, v], jac, ["p_v", "p_d", "v"], ["A", "B", "C", "D"])


@dataclass(frozen=True)
class LinearDVR:
    """Continuous-time linear DVR model at one speed.

    ``x' = A x + B u``, ``out = C x + D u`` with ``u = (gamma_a [N·m], rho [1/m], f_w [N])``
    and ``out = (y_cg, theta_near, theta_far, gamma_s, delta_ref)``.
    """

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    D: np.ndarray
    v: float

    states: tuple[str, ...] = DVR_STATES
    inputs: tuple[str, ...] = DVR_INPUTS
    outputs: tuple[str, ...] = ("y_cg", "theta_near", "theta_far", "gamma_s", "delta_ref")

    def poles(self) -> np.ndarray:
        """Eigenvalues of ``A``, rad/s, sorted by real part then imaginary part."""
        eig = np.linalg.eigvals(self.A)
        return eig[np.lexsort((eig.imag, eig.real))]

    def to_ss(self):
        """As a :class:`control.StateSpace` (inputs gamma_a, rho, f_w; the five outputs)."""
        import control

        return control.ss(self.A, self.B, self.C, self.D,
                          states=list(self.states), inputs=list(self.inputs),
                          outputs=list(self.outputs))


def linearize(vehicle: VehicleParams, driver: DriverParams, v: float) -> LinearDVR:
    """Linear DVR model at speed ``v`` (m/s), linear far angle (docs/model.md)."""
    if not v > 0:
        raise ValueError(f"speed must be > 0 m/s, got {v}")
    A, B, C, D = build_dvr_jacobians()(vehicle.to_vector(), driver.to_vector(), float(v))
    return LinearDVR(np.array(A), np.array(B), np.array(C), np.array(D), float(v))


def discretize(A: np.ndarray, B: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Exact zero-order-hold discretisation: ``(Ad, Bd)`` for a sample time ``dt`` (s)."""
    n, m = B.shape
    block = np.zeros((n + m, n + m))
    block[:n, :n] = A
    block[:n, n:] = B
    phi = scipy.linalg.expm(block * dt)
    return phi[:n, :n], phi[:n, n:]


def steady_state(model: LinearDVR, rho: float, f_w: float = 0.0, gamma_a: float = 0.0):
    """Steady state in a bend of constant curvature ``rho`` (1/m).

    Returns
    -------
    (x, out) : state vector and outputs ``(y_cg, theta_near, theta_far, gamma_s, delta_ref)``.
    """
    u = np.array([gamma_a, rho, f_w])
    x = np.linalg.solve(model.A, -model.B @ u)
    return x, model.C @ x + model.D @ u
