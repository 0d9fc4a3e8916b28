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

from mpc_share.dynamics._model import DVR, DVR_INPUTS, DVR_OUTPUTS, DVR_STATES
from mpc_share.params import DriverParams, VehicleParams

__all__ = [
    "DVR_STATES",
    "DVR_INPUTS",
    "DVR_OUTPUTS",
    "dvr_rhs",
    "build_dvr",
    "LinearDVR",
    "linearize",
    "discretize",
    "steady_state",
]



def dvr_rhs(x, gamma_a, rho, f_w, p_v, p_d, v):
    """DVR dynamics with the linear far angle (:data:`~mpc_share.dynamics._model.DVR`).

    Returns
    -------
    (xdot, outputs) : state derivative and the vector
        ``(y_cg [m], theta_near [rad], theta_far [rad], gamma_s [N·m], delta_ref [rad])``.
    """
    return DVR.rhs(x, DVR_INPUTS.pack({"gamma_a": gamma_a, "rho": rho, "f_w": f_w}), p_v, p_d,
                   v)


@lru_cache(maxsize=1)
def build_dvr() -> ca.Function:
    """``dvr(x, gamma_a, rho, f_w, p_v, p_d, v) -> (xdot, out)``.

    ``x`` in :data:`DVR_STATES`, ``out`` in :data:`DVR_OUTPUTS`; SI units.
    """
    x = DVR_STATES.sym("x")
    u = {name: ca.SX.sym(name) for name in DVR_INPUTS}
    v = ca.SX.sym("v")
    p_v = ca.SX.sym("p_v", len(VehicleParams.names()))
    p_d = ca.SX.sym("p_d", len(DriverParams.names()))
    xdot, out = DVR.rhs(x, DVR_INPUTS.pack(u), p_v, p_d, v)
    return ca.Function(
        "dvr", [x, *u.values(), p_v, p_d, v], [xdot, out],
        ["x", *u, "p_v", "p_d", "v"], ["xdot", "out"],
    )


@lru_cache(maxsize=1)
def build_dvr_jacobians() -> ca.Function:
    """``dvr_lin(p_v, p_d, v) -> (A, B, C, D)`` of :data:`DVR_STATES`, inputs and outputs.

    B/D columns are :data:`DVR_INPUTS` (gamma_a, rho, f_w).
    The DVR model is linear in (x, u) at a fixed speed, so the Jacobians are exact.
    """
    x = DVR_STATES.sym("x")
    u = DVR_INPUTS.sym("u")
    v = ca.SX.sym("v")
    p_v = ca.SX.sym("p_v", len(VehicleParams.names()))
    p_d = ca.SX.sym("p_d", len(DriverParams.names()))
    xdot, out = DVR.rhs(x, u, p_v, p_d, v)
    zero = ca.vertcat(x, u)
    jac = [ca.substitute(ca.jacobian(e, w), zero, ca.DM.zeros(zero.shape))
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
    outputs: tuple[str, ...] = DVR_OUTPUTS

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
    import scipy.linalg  # only the discretisation needs it: keep the package import light

    phi = scipy.linalg.expm(block * dt)
    return phi[:n, :n], phi[:n, n:]


def steady_state(model: LinearDVR, rho: float, f_w: float = 0.0, gamma_a: float = 0.0):
    """Steady state in a bend of constant curvature ``rho`` (1/m).

    ``f_w`` is a constant lateral wind force (N), ``gamma_a`` a constant assist torque (N·m).

    Returns
    -------
    (x, out) : state vector (:data:`DVR_STATES`) and outputs (:data:`DVR_OUTPUTS`:
        ``y_cg`` m, ``theta_near`` rad, ``theta_far`` rad, ``gamma_s`` N·m, ``delta_ref`` rad).

    Examples
    --------
    The default driver in a left bend of radius 200 m at 18 m/s:

    >>> from mpc_share.params import load_driver, load_vehicle
    >>> x, out = steady_state(linearize(load_vehicle(), load_driver(), 18.0), 1 / 200)
    >>> state, signal = DVR_STATES.unpack(x), DVR_OUTPUTS.unpack(out)
    >>> print(f"{state['delta']:.4f} rad, {state['gamma_d']:.4f} N·m, {signal['y_cg']:.4f} m")
    0.2371 rad, 2.0434 N·m, 0.1047 m
    """
    u = DVR_INPUTS.pack({"gamma_a": gamma_a, "rho": rho, "f_w": f_w})
    x = np.linalg.solve(model.A, -model.B @ u)
    return x, model.C @ x + model.D @ u
