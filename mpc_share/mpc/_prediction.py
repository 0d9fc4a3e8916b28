"""The prediction models of the MPC and their exact discretisation in CasADi.

``mpc_model(v)`` (built in :mod:`~mpc_share.mpc._formulation`) discretises the models
here by a zero-order hold computed as a Taylor series of order 12 with scaling and
squaring: symbolic, without branches on values, so that the same Function runs in Python
and as generated C (relative error ~1e-13 against ``scipy.linalg.expm`` over the speed
range).
"""

from __future__ import annotations

import math

import casadi as ca
import numpy as np

from mpc_share.dynamics import DVR_STATES, VEHICLE_STATES, ModelView, SignalLayout
from mpc_share.mpc._mx import Products
from mpc_share.params import DriverParams, VehicleParams

__all__ = ["PREDICTION_VIEWS", "TAYLOR_NORM", "TAYLOR_ORDER", "expm_taylor",
           "prediction_models", "taylor_squarings"]

TAYLOR_ORDER = 12
TAYLOR_NORM = 1.0  # 1-norm of the scaled matrix fed to the Taylor series, at most

PREDICTION_VIEWS = {
    # The DVR model with the far angle as an input instead of D_far·rho, no wind.
    "dvr": ModelView("dvr_model", DVR_STATES, SignalLayout(("gamma_a", "rho", "theta_far"))),
    # The vehicle alone: the driver torque is an input.
    "vehicle": ModelView("vehicle_model", VEHICLE_STATES,
                         SignalLayout(("gamma_a", "rho", "gamma_d"))),
}
"""The views of the driver–vehicle model the MPC predicts with; ``gamma_a`` is the
control input, the other inputs are exogenous (previewed)."""


def prediction_models(vehicle: VehicleParams, driver: DriverParams) -> dict[str, ca.Function]:
    """Continuous linear prediction models ``(v) -> (A, B)`` with the parameters baked in.

    Returns a dict with (inputs as in :data:`PREDICTION_VIEWS`)

    - ``dvr``: the 9 DVR states, inputs ``(gamma_a [N·m], rho [1/m], theta_far [rad])``:
      the DVR model of docs/model.md with the far angle as an input instead of ``D_far·rho``;
    - ``vehicle``: the 6 vehicle + column states, inputs ``(gamma_a, rho, gamma_d [N·m])``.
    """
    v = ca.SX.sym("v")
    p_v, p_d = ca.DM(vehicle.to_vector()), ca.DM(driver.to_vector())
    models = {}
    for key, view in PREDICTION_VIEWS.items():
        x, u = view.states.sym("x"), view.inputs.sym("u")
        xdot, _ = view.rhs(x, u, p_v, p_d, v)
        models[key] = ca.Function(view.name, [v], [ca.jacobian(xdot, x), ca.jacobian(xdot, u)],
                                  ["v"], ["A", "B"])
    return models


def _input_columns(view: ModelView, Bd: ca.SX) -> tuple[ca.SX, ca.SX, tuple[str, ...]]:
    """``(b_gamma, B_exo, exo_names)``: the ``gamma_a`` column of ``Bd`` and the others."""
    exo = tuple(name for name in view.inputs if name != "gamma_a")
    return (Bd[:, view.inputs.slot("gamma_a")], Bd[:, [view.inputs.slot(n) for n in exo]], exo)


def expm_taylor(M: ca.SX | ca.MX, order: int, squarings: int) -> ca.SX | ca.MX:
    """``exp(M)`` by a Taylor series of ``order`` on ``M/2^squarings``, then squarings.

    Works on symbolic matrices (no branching on values), so it can be generated as C.
    ``squarings`` must make ``‖M‖₁/2^squarings`` small (see :func:`taylor_squarings`).
    With ``M`` an MX each product is one matrix-product loop in the generated C (SX
    unrolls every scalar operation: hundreds of kilobytes of code for a 12 × 12 ``M``).
    """
    n = M.shape[0]
    X = M / 2.0**squarings
    eye = type(M).eye(n)
    product = Products()
    R = eye
    for k in range(order, 0, -1):  # Horner: I + X/1 (I + X/2 (I + …))
        R = eye + product(X, R) / k
    for _ in range(squarings):
        R = product(R, R)
    return R


def taylor_squarings(norms: np.ndarray, target: float = TAYLOR_NORM) -> int:
    """Number of squarings that brings the largest 1-norm in ``norms`` under ``target``."""
    largest = float(np.max(norms))
    return max(0, int(math.ceil(math.log2(largest / target)))) if largest > target else 0


def _zoh(model: ca.Function, v: ca.SX | ca.MX, dt: float, v_grid: np.ndarray):
    """Symbolic ``(Ad(v), Bd(v), squarings)`` of a model ``(v) -> (A, B)`` (``v`` SX or MX)."""
    a, b = model(v)
    nx, nu = b.shape
    zero = type(v)
    M = ca.blockcat([[a, b], [zero(nu, nx), zero(nu, nu)]]) * dt
    # One squaring count for the whole speed range: the Function has no branches.
    norm = ca.Function("norm", [v], [M])
    s = taylor_squarings(np.array([np.abs(np.array(norm(vi))).sum(0).max() for vi in v_grid]))
    E = expm_taylor(M, TAYLOR_ORDER, s)
    return E[:nx, :nx], E[:nx, nx:], s
