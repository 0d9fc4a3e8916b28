"""The model that driver identification fits: driver + steering column (docs/model.md).

Driven by logged signals instead of the vehicle: the speed ``v``, the visual angles
``theta_near`` and ``theta_far``, the self-aligning torque ``gamma_s`` and the assist
torque ``gamma_a`` are inputs; the driver torque ``gamma_d`` and the steering-wheel angle
``delta`` are states compared with the log. Two variants:

- ``"both"``: states ``(x1, x2, gamma_d, delta, delta_dot)``, outputs ``gamma_d`` and
  ``delta_sw`` (the column ``Is·delta'' = gamma_d + gamma_a − gamma_s − Bs·delta'`` closes
  the stretch-reflex loop through ``delta``);
- ``"torque"``: states ``(x1, x2, gamma_d)``, the logged ``delta_sw`` is an input and
  ``gamma_d`` the only output (the paper's first, torque-only attempt).

Discretisation. With the Padé delay at its floor (``tau_p → 0``) the model has a pole at
``−2/TAU_P_FLOOR = −2000 rad/s``: stiff at a 10 ms sample time, where RK4 is unstable. The
step is one 2-stage Radau IIA collocation step per sample (order 3, L-stable) with the
inputs interpolated linearly between samples. The model is linear in its states for given
inputs and parameters, so the stage equations are a linear system, solved symbolically
block by block in its block-triangular form (lead-lag, Padé and neuromuscular–column
blocks). The right-hand side is :func:`mpc_share.dynamics._driver.driver_rhs` and
:func:`mpc_share.dynamics._vehicle.column_rhs`; no equation is repeated here.

The step and its Jacobian are compiled to native code once (:mod:`mpc_share._compiled`);
``dt``, the driver and the vehicle parameters are inputs, so one library serves every log.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from functools import lru_cache

import casadi as ca
import numpy as np

from mpc_share._compiled import compile_function
from mpc_share.dynamics._driver import DRIVER_STATES, driver_rhs
from mpc_share.dynamics._vehicle import column_rhs, unpack
from mpc_share.params import DriverParams, VehicleParams

__all__ = ["MODES", "THREADS_VARIABLE", "IdentModel", "build_ident_model", "solver_threads"]

THREADS_VARIABLE = "MPC_SHARE_THREADS"

MODES = ("both", "torque")

# Radau IIA, 2 stages: nodes c, coefficients A; stiffly accurate (the last stage is the step).
_RADAU_C = np.array([1.0 / 3.0, 1.0])
_RADAU_A = np.array([[5.0 / 12.0, -1.0 / 12.0], [3.0 / 4.0, 1.0 / 4.0]])

_N_DRIVER = len(DriverParams.names())
_N_VEHICLE = len(VehicleParams.names())


@dataclass(frozen=True, eq=False)
class IdentModel:
    """A discretised identification model (see the module docstring).

    Attributes
    ----------
    mode : str
        ``"both"`` or ``"torque"``.
    states : tuple of str
        State names, in vector order.
    inputs : tuple of str
        Log columns that drive the model, one row of the input matrix each (SI units).
    outputs : tuple of str
        Log columns the model reproduces.
    output_states : tuple of int
        Index in ``states`` of each output.
    rhs : casadi.Function
        ``(z, u, p_d, p_v) -> z_dot``: the continuous-time model (not compiled).
    step : casadi.Function
        ``(z, u0, u1, p_d, p_v, dt) -> z_next``: one sample of ``dt`` seconds with inputs
        ``u0`` at the start and ``u1`` at the end of the sample.
    step_jacobian : casadi.Function
        ``(z, u0, u1, p_d, p_v, dt) -> (z_next, A, B)`` with ``A = ∂z_next/∂z`` and
        ``B = ∂z_next/∂p_d`` (dense).
    a_pattern, b_pattern : numpy.ndarray of bool
        Structural non-zeros of ``A`` and ``B``.
    """

    mode: str
    states: tuple[str, ...]
    inputs: tuple[str, ...]
    outputs: tuple[str, ...]
    output_states: tuple[int, ...]
    rhs: ca.Function
    step: ca.Function
    step_jacobian: ca.Function
    a_pattern: np.ndarray
    b_pattern: np.ndarray

    @property
    def nx(self) -> int:
        """Number of states."""
        return len(self.states)

    def simulate(self, z0: np.ndarray, inputs: np.ndarray, driver: np.ndarray,
                 vehicle: np.ndarray, dt: float) -> np.ndarray:
        """Simulate from ``z0`` over the samples of ``inputs``.

        Parameters
        ----------
        z0 : array of shape (nx,)
            Initial state (rad, rad, N·m[, rad, rad/s]).
        inputs : array of shape (len(inputs), n)
            Input samples, one column per sample.
        driver, vehicle : arrays
            Parameter vectors (orders of ``DriverParams.names()``, ``VehicleParams.names()``).
        dt : float
            Sample time, s.

        Returns
        -------
        numpy.ndarray of shape (nx, n)
            The state at every sample, the first column being ``z0``.
        """
        inputs = np.asarray(inputs, dtype=float)
        n = inputs.shape[1]
        z0 = np.asarray(z0, dtype=float).reshape(-1, 1)
        if n < 2:
            return z0.copy()
        trajectory = _accumulated(self.step, n - 1)(z0, inputs[:, :-1], inputs[:, 1:],
                                                    driver, vehicle, dt)
        return np.hstack([z0, np.array(trajectory)])

    def linearise(self, trajectory: np.ndarray, inputs: np.ndarray, driver: np.ndarray,
                  vehicle: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
        """Step Jacobians along a trajectory.

        Parameters
        ----------
        trajectory : array of shape (nx, n)
            States at the samples (as returned by :meth:`simulate`).
        inputs, driver, vehicle, dt
            As for :meth:`simulate`.

        Returns
        -------
        (A, B) : arrays of shape (n−1, nx, nx) and (n−1, nx, 8)
            ``∂z_{k+1}/∂z_k`` and ``∂z_{k+1}/∂p_d`` for every sample ``k``.
        """
        n = inputs.shape[1]
        mapped = _mapped(self.step_jacobian, n - 1)
        _, a_all, b_all = mapped(trajectory[:, :-1], inputs[:, :-1], inputs[:, 1:], driver,
                                 vehicle, dt)
        nx = self.nx
        a = np.array(a_all).reshape(nx, n - 1, nx).transpose(1, 0, 2)
        b = np.array(b_all).reshape(nx, n - 1, _N_DRIVER).transpose(1, 0, 2)
        return a, b


@lru_cache(maxsize=16)
def _accumulated(step: ca.Function, n: int) -> ca.Function:
    return step.mapaccum(f"{step.name()}_acc", n)


def solver_threads() -> int:
    """Threads of the mapped model evaluations: ``$MPC_SHARE_THREADS``, default 2 (the
    machine's cores); batch workers set 1 since they already share the cores."""
    try:
        return max(1, int(os.environ.get(THREADS_VARIABLE, "2")))
    except ValueError:
        return 2


def _mapped(function: ca.Function, n: int) -> ca.Function:
    return _mapped_with(function, n, solver_threads())


@lru_cache(maxsize=16)
def _mapped_with(function: ca.Function, n: int, threads: int) -> ca.Function:
    return function.map(n, "thread", threads)


def _rhs_both(z, u, p_d, p_v):
    v, theta_near, theta_far, gamma_s, gamma_a = (u[i] for i in range(5))
    gamma_d, delta, delta_dot = z[2], z[3], z[4]
    driver_dot, _ = driver_rhs(z[:3], ca.vertcat(theta_near, theta_far, delta, gamma_s,
                                                 gamma_a), p_d, v)
    return ca.vertcat(driver_dot, delta_dot,
                      column_rhs(delta_dot, gamma_d, gamma_a, gamma_s, unpack(p_v)))


def _rhs_torque(z, u, p_d, p_v):
    v, theta_near, theta_far, gamma_s, gamma_a, delta = (u[i] for i in range(6))
    driver_dot, _ = driver_rhs(z, ca.vertcat(theta_near, theta_far, delta, gamma_s, gamma_a),
                               p_d, v)
    return driver_dot


_VARIANTS = {
    "both": (DRIVER_STATES + ("delta", "delta_dot"),
             ("v", "theta_near", "theta_far", "gamma_s", "gamma_a"),
             ("gamma_d", "delta_sw"), (2, 3), _rhs_both),
    "torque": (DRIVER_STATES,
               ("v", "theta_near", "theta_far", "gamma_s", "gamma_a", "delta_sw"),
               ("gamma_d",), (2,), _rhs_torque),
}


def _block_triangular_solve(matrix: ca.SX, rhs: ca.SX) -> ca.SX:
    """Solve ``matrix·x = rhs`` symbolically, block by block of its block-triangular form.

    ``ca.solve`` would factorise the whole (permuted) matrix densely; the stage matrix of
    the identification model splits into small diagonal blocks, so this is several times
    cheaper to evaluate and to differentiate.
    """
    n_blocks, rowperm, colperm, rowblock, colblock, _, _ = matrix.sparsity().btf()
    permuted = matrix[rowperm, colperm]
    rhs_perm = rhs[rowperm, :]
    rows = [slice(rowblock[k], rowblock[k + 1]) for k in range(n_blocks)]
    cols = [slice(colblock[k], colblock[k + 1]) for k in range(n_blocks)]
    upper = any(permuted[rows[k], colblock[k + 1]:].nnz() for k in range(n_blocks))
    order = range(n_blocks - 1, -1, -1) if upper else range(n_blocks)
    solved: dict[int, ca.SX] = {}
    for k in order:
        block_rhs = rhs_perm[rows[k], :]
        for j, x_j in solved.items():
            coupling = permuted[rows[k], cols[j]]
            if coupling.nnz():
                block_rhs = block_rhs - ca.mtimes(coupling, x_j)
        solved[k] = ca.solve(permuted[rows[k], cols[k]], block_rhs)
    x_perm = ca.vertcat(*(solved[k] for k in range(n_blocks)))
    x = ca.SX(x_perm.shape[0], x_perm.shape[1])
    x[colperm, :] = x_perm
    return x


@lru_cache(maxsize=len(MODES))
def build_ident_model(mode: str = "both") -> IdentModel:
    """Build (once per process) and compile the identification model.

    Parameters
    ----------
    mode : {"both", "torque"}
        Outputs ``gamma_d`` and ``delta_sw``, or ``gamma_d`` only with ``delta_sw`` as an
        input.

    Returns
    -------
    IdentModel
    """
    if mode not in _VARIANTS:
        raise ValueError(f"identification outputs must be one of {', '.join(MODES)}, "
                         f"got {mode!r}")
    states, inputs, outputs, output_states, rhs = _VARIANTS[mode]
    nx, nu, n_stages = len(states), len(inputs), len(_RADAU_C)
    z = ca.SX.sym("z", nx)
    u0 = ca.SX.sym("u0", nu)
    u1 = ca.SX.sym("u1", nu)
    p_d = ca.SX.sym("p_d", _N_DRIVER)
    p_v = ca.SX.sym("p_v", _N_VEHICLE)
    dt = ca.SX.sym("dt")
    # Collocation: slopes K_i = f(z + dt·Σ_j A_ij K_j, u(t + c_i·dt)), linear in K.
    slopes = ca.SX.sym("K", nx, n_stages)
    residual = []
    for i in range(n_stages):
        stage_state = z + dt * ca.mtimes(slopes, ca.DM(_RADAU_A[i]))
        stage_input = (1 - _RADAU_C[i]) * u0 + _RADAU_C[i] * u1
        residual.append(slopes[:, i] - rhs(stage_state, stage_input, p_d, p_v))
    residual = ca.vertcat(*residual)
    unknowns = ca.vec(slopes)
    matrix = ca.jacobian(residual, unknowns)
    offset = ca.substitute(residual, unknowns, ca.DM.zeros(unknowns.shape))
    solved = ca.reshape(_block_triangular_solve(matrix, -offset), nx, n_stages)
    z_next = z + dt * ca.mtimes(solved, ca.DM(_RADAU_A[-1]))
    jac_z = ca.jacobian(z_next, z)
    jac_p = ca.jacobian(z_next, p_d)
    a_pattern = np.array(ca.DM(jac_z.sparsity(), 1)) != 0
    b_pattern = np.array(ca.DM(jac_p.sparsity(), 1)) != 0
    names_in = ["z", "u0", "u1", "p_d", "p_v", "dt"]
    step = ca.Function(f"ident_step_{mode}", [z, u0, u1, p_d, p_v, dt], [z_next],
                       names_in, ["z_next"])
    step_jacobian = ca.Function(
        f"ident_step_jac_{mode}", [z, u0, u1, p_d, p_v, dt],
        [z_next, ca.densify(jac_z), ca.densify(jac_p)], names_in, ["z_next", "A", "B"])
    continuous = ca.Function(f"ident_rhs_{mode}", [z, u0, p_d, p_v], [rhs(z, u0, p_d, p_v)],
                             ["z", "u", "p_d", "p_v"], ["z_dot"])
    return IdentModel(
        mode=mode, states=tuple(states), inputs=tuple(inputs), outputs=tuple(outputs),
        output_states=tuple(output_states), rhs=continuous, step=compile_function(step),
        step_jacobian=compile_function(step_jacobian), a_pattern=a_pattern,
        b_pattern=b_pattern,
    )
