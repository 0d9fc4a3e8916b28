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
blocks). The column's Coulomb friction is a torque held over each sample at the steering
rate the sample ends with (implicit, backward-Euler friction: :func:`_implicit_friction`),
a scalar equation solved inside the step. The right-hand side is a view of the one
driver–vehicle model
(:func:`mpc_share.dynamics.derivatives`); no equation is repeated here.

The step and its Jacobian are compiled to native code once (:mod:`mpc_share._compiled`);
``dt``, the driver and the vehicle parameters are inputs, so one library serves every log.
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Iterator
from dataclasses import dataclass
from functools import lru_cache

import casadi as ca
import numpy as np

from mpc_share._buffered import Buffered
from mpc_share._compiled import compile_function
from mpc_share.dynamics import DRIVER_STATES, ModelView, SignalLayout, derivatives, unpack
from mpc_share.params import DRIVER_PARAMETERS, DriverParams, VehicleParams

__all__ = ["MODES", "THREADS_VARIABLE", "NUISANCE", "MODEL_PARAMS", "PARAM_SCALE", "IdentModel",
           "StepExpression", "assemble_model", "build_ident_model", "model_params",
           "mapped", "SampleMap", "sample_map", "set_solver_threads", "solver_threads",
           "solver_threads_set", "step_expression",
           "AUTO_OFFSETS"]

THREADS_VARIABLE = "MPC_SHARE_THREADS"
SIM_CHUNK = 250  # samples per call of the compiled accumulated step (IdentModel.simulate)
MAP_CHUNK = 500  # samples per call of a mapped step or Jacobian (SampleMap)

MODES = ("both", "torque")

# Radau IIA, 2 stages: nodes c, coefficients A; stiffly accurate (the last stage is the step).
_RADAU_C = np.array([1.0 / 3.0, 1.0])
_RADAU_A = np.array([[5.0 / 12.0, -1.0 / 12.0], [3.0 / 4.0, 1.0 / 4.0]])

NUISANCE: dict[str, tuple[str, float]] = {
    # name: (unit, typical magnitude). Sensor offsets: the logged value minus the true one.
    "gamma_d_offset": ("N·m", 0.1),
    "delta_sw_offset": ("rad", 0.01),
    "theta_near_offset": ("rad", 0.01),
    "theta_far_offset": ("rad", 0.01),
    # Smooth Coulomb friction of the column, friction·tanh(delta_dot/friction_eps), N·m.
    "friction": ("N·m", 0.1),
    "friction_eps": ("rad/s", 0.01),
}
"""Nuisance terms of the identification model besides the driver parameters: constant
sensor offsets and the column's Coulomb friction (see docs/identification.md)."""

# Offsets identification estimates by default, in the order they are kept when the data cannot tell
# them apart (the first of a confounded set absorbs their common effect).
AUTO_OFFSETS = ("theta_far_offset", "delta_sw_offset", "theta_near_offset")
MODEL_PARAMS = SignalLayout(tuple(DriverParams.names()) + tuple(NUISANCE))
"""The identification model's parameter vector: the driver parameters, then
:data:`NUISANCE`."""

PARAM_SCALE = np.array([DRIVER_PARAMETERS[name].scale for name in DriverParams.names()]
                       + [scale for _, scale in NUISANCE.values()])
"""Typical magnitude of each entry of :data:`MODEL_PARAMS` (the driver's from
:data:`mpc_share.params.DRIVER_PARAMETERS`): the NLP works with ``p / PARAM_SCALE``."""

_N_DRIVER = len(DriverParams.names())
_N_PARAMS = len(MODEL_PARAMS)
# No offsets, no friction (friction_eps only keeps tanh finite).
_NO_NUISANCE = SignalLayout(NUISANCE).pack({"friction_eps": 0.01}, default=0.0)


def model_params(params: np.ndarray) -> np.ndarray:
    """A full :data:`MODEL_PARAMS` vector: a driver vector alone (8 entries) gets no
    offsets and no friction."""
    params = np.asarray(params, dtype=float).ravel()
    if params.size == _N_DRIVER:
        return np.concatenate([params, _NO_NUISANCE])
    if params.size != _N_PARAMS:
        raise ValueError(f"parameter vector of {params.size} entries; expected {_N_DRIVER} "
                         f"(driver) or {_N_PARAMS} (driver and nuisance terms)")
    return params
_N_VEHICLE = len(VehicleParams.names())


@dataclass(frozen=True, eq=False)
class IdentModel:
    """A discretised identification model (see the module docstring).

    Attributes
    ----------
    mode : str
        ``"both"`` or ``"torque"``.
    states : SignalLayout
        State names, in vector order.
    inputs : SignalLayout
        Log columns that drive the model, one row of the input matrix each (SI units).
    outputs : SignalLayout
        Log columns the model reproduces.
    output_states : tuple of int
        Index in ``states`` of each output.
    rhs : casadi.Function
        ``(z, u, p_d, p_v) -> z_dot``: the continuous-time model with driver parameters
        only (no offsets, no friction; not compiled).
    step : casadi.Function
        ``(z, u0, u1, p_d, p_v, dt) -> z_next``: one sample of ``dt`` seconds with inputs
        ``u0`` at the start and ``u1`` at the end of the sample.
    step_jacobian : casadi.Function
        ``(z, u0, u1, p_d, p_v, dt) -> (z_next, A, B)`` with ``A = ∂z_next/∂z`` and
        ``B = ∂z_next/∂p_d`` (dense).
    step_chunk : casadi.Function
        ``step`` accumulated over :data:`SIM_CHUNK` samples (every argument but the first
        given per sample), compiled: what :meth:`simulate` calls.
    a_pattern, b_pattern : numpy.ndarray of bool
        Structural non-zeros of ``A`` and ``B``.
    """

    mode: str
    states: SignalLayout
    inputs: SignalLayout
    outputs: SignalLayout
    output_states: tuple[int, ...]
    rhs: ca.Function
    step: ca.Function
    step_jacobian: ca.Function
    step_chunk: ca.Function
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
            Parameter vectors (orders of :data:`MODEL_PARAMS`, or ``DriverParams.names()``
            for no nuisance terms, and ``VehicleParams.names()``).
        dt : float
            Sample time, s.

        Returns
        -------
        numpy.ndarray of shape (nx, n)
            The state at every sample, the first column being ``z0``.
        """
        inputs = np.asarray(inputs, dtype=float)
        n, nx = inputs.shape[1], self.nx
        z0 = np.asarray(z0, dtype=float).ravel()
        out = np.empty((nx, n))
        out[:, 0] = z0
        if n < 2:
            return out
        # SIM_CHUNK steps per call of the compiled accumulation: the interpreter's cost per
        # step (arguments copied in and out) is paid once per chunk. The last chunk is
        # padded with its last inputs; the padding's states are dropped.
        chunk = Buffered(self.step_chunk)
        chunk.args[3][:] = np.tile(model_params(driver), SIM_CHUNK)
        chunk.args[4][:] = np.tile(np.asarray(vehicle, dtype=float), SIM_CHUNK)
        chunk.args[5][:] = dt
        u0 = np.empty((SIM_CHUNK, inputs.shape[0]))
        u1 = np.empty_like(u0)
        state = z0
        for first in range(0, n - 1, SIM_CHUNK):
            m = min(SIM_CHUNK, n - 1 - first)
            u0[:m], u1[:m] = inputs[:, first:first + m].T, inputs[:, first + 1:first + 1 + m].T
            u0[m:], u1[m:] = u0[m - 1], u1[m - 1]
            chunk.args[0][:], chunk.args[1][:], chunk.args[2][:] = state, u0.ravel(), u1.ravel()
            chunk.trigger()
            states = chunk.res[0].reshape(SIM_CHUNK, nx)[:m]
            out[:, first + 1:first + 1 + m] = states.T
            state = states[-1].copy()
        return out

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
        (A, B) : arrays of shape (n−1, nx, nx) and (n−1, nx, len(MODEL_PARAMS))
            ``∂z_{k+1}/∂z_k`` and ``∂z_{k+1}/∂p`` for every sample ``k``.
        """
        n, nx = inputs.shape[1], self.nx
        _, a_all, b_all = sample_map(self.step_jacobian)(
            n - 1, trajectory[:, :-1], inputs[:, :-1], inputs[:, 1:], model_params(driver),
            np.asarray(vehicle, dtype=float), np.array([dt]))
        # Column-major: A's entry (i, j) of sample k at (k·nx + j)·nx + i.
        a = a_all.reshape(n - 1, nx, nx).transpose(0, 2, 1)
        b = b_all.reshape(n - 1, _N_PARAMS, nx).transpose(0, 2, 1)
        return a, b


# Threads set by :func:`set_solver_threads` (None: the environment decides). Explicit
# process state, like python-control's ``config.defaults``: never written to os.environ.
_solver_threads: int | None = None


def set_solver_threads(threads: int | None) -> None:
    """Use ``threads`` threads for the mapped model evaluations from now on in this
    process (batch workers take 1: they already share the cores); ``None`` goes back to
    ``$MPC_SHARE_THREADS`` or the default."""
    global _solver_threads
    if threads is not None and (isinstance(threads, bool) or not isinstance(threads, int)
                                or threads < 1):
        raise ValueError(f"solver threads must be a whole number >= 1, got {threads!r}")
    _solver_threads = threads


@contextlib.contextmanager
def solver_threads_set(threads: int | None) -> Iterator[None]:
    """Within the block, :func:`set_solver_threads` ``(threads)`` (``None``: unchanged);
    the previous setting afterwards."""
    global _solver_threads
    previous = _solver_threads
    if threads is not None:
        set_solver_threads(threads)
    try:
        yield
    finally:
        _solver_threads = previous


def solver_threads() -> int:
    """Threads of the mapped model evaluations: those of :func:`set_solver_threads`, else
    ``$MPC_SHARE_THREADS``, default 2 (the machine's cores)."""
    if _solver_threads is not None:
        return _solver_threads
    try:
        return max(1, int(os.environ.get(THREADS_VARIABLE, "2")))
    except ValueError:
        return 2


def mapped(function: ca.Function, n: int) -> ca.Function:
    """``function`` mapped over ``n`` samples on :func:`solver_threads` threads (cached)."""
    return _mapped_with(function, n, solver_threads())


class SampleMap:
    """``function`` (one sample's inputs to its outputs) over any number of samples.

    One map of :data:`MAP_CHUNK` samples serves every length: creating a map costs a few
    microseconds per sample (its sparsity patterns), as much as evaluating it, and every
    window, segment and check has its own length. The samples go through the map a chunk
    at a time (the last chunk padded with its last sample), on :func:`solver_threads`
    threads. Arguments and results are flat, column-major arrays (CasADi's layout): a
    sample's block after the other's; an argument of one sample's size is shared.
    """

    def __init__(self, function: ca.Function, threads: int | None = None) -> None:
        threads = solver_threads() if threads is None else threads
        self._buffer = Buffered(_mapped_with(function, MAP_CHUNK, threads))
        self._sizes_in = [function.nnz_in(i) for i in range(function.n_in())]
        self._sizes_out = [function.nnz_out(i) for i in range(function.n_out())]

    def __call__(self, n: int, *args: np.ndarray) -> list[np.ndarray]:
        """The outputs (flat) of ``n`` samples of ``args`` (flat)."""
        buffer, chunk = self._buffer, MAP_CHUNK
        per_sample = []
        for index, (arg, size) in enumerate(zip(args, self._sizes_in, strict=True)):
            arg = np.asarray(arg, dtype=float).ravel(order="F")
            if arg.size == size and n != 1:
                buffer.args[index][:] = np.tile(arg, chunk)
            else:
                per_sample.append((index, arg, size))
        outs = [np.empty(size * n) for size in self._sizes_out]
        for first in range(0, n, chunk):
            m = min(chunk, n - first)
            for index, arg, size in per_sample:
                target = buffer.args[index]
                target[:m * size] = arg[first * size:(first + m) * size]
                if m < chunk:
                    target[m * size:] = np.tile(arg[(first + m - 1) * size:(first + m) * size],
                                                chunk - m)
            buffer.trigger()
            for out, res, size in zip(outs, buffer.res, self._sizes_out, strict=True):
                out[first * size:(first + m) * size] = res[:m * size]
        return outs


def sample_map(function: ca.Function) -> SampleMap:
    """The :class:`SampleMap` of ``function`` on :func:`solver_threads` threads (one per
    function and thread count: its buffers are reused)."""
    return _sample_map(function, solver_threads())


@lru_cache(maxsize=16)
def _sample_map(function: ca.Function, threads: int) -> SampleMap:
    return SampleMap(function, threads)


@lru_cache(maxsize=16)
def _mapped_with(function: ca.Function, n: int, threads: int) -> ca.Function:
    return function.map(n, "thread", threads)


# The two views of the driver–vehicle model that identification fits (module docstring);
# inputs and outputs are named by model signal, ``delta`` being the log's ``delta_sw``.
_VIEWS = {
    "both": ModelView("ident_rhs_both", DRIVER_STATES + ("delta", "delta_dot"),
                      SignalLayout(("v", "theta_near", "theta_far", "gamma_s", "gamma_a")),
                      SignalLayout(("gamma_d", "delta"))),
    "torque": ModelView("ident_rhs_torque", DRIVER_STATES,
                        SignalLayout(("v", "theta_near", "theta_far", "gamma_s", "gamma_a",
                                      "delta")),
                        SignalLayout(("gamma_d",))),
}
# Log column of each model signal whose name differs.
_LOG_COLUMN = {"delta": "delta_sw"}
# The sensor offset (a nuisance term) of each logged model signal.
_OFFSET = {"gamma_d": "gamma_d_offset", "delta": "delta_sw_offset",
           "theta_near": "theta_near_offset", "theta_far": "theta_far_offset"}


def _log_columns(names: tuple[str, ...]) -> SignalLayout:
    return SignalLayout(_LOG_COLUMN.get(name, name) for name in names)


def _rhs(view: ModelView, z, u, p, p_v, friction_torque):
    """The right-hand side of ``view`` on logged signals.

    The model's ``gamma_d`` (and ``delta``) states and the visual-angle inputs are in the
    log's frame, each off by its constant sensor offset: the true signals the model's
    equations take are the logged ones minus the offsets. Keeping the states in the log's
    frame keeps the fit residuals linear in the nodes. ``friction_torque`` (N·m, opposing
    a positive steering rate) is the column friction over the sample (see
    :func:`_implicit_friction`), a torque on the wheel: the column and the driver's
    torque feedback take it with the assist torque. The ``"torque"`` view ignores it.
    """
    named = MODEL_PARAMS.unpack(p)
    logged = view.states.unpack(z) | view.inputs.unpack(u)
    true = {name: value - named[_OFFSET[name]] if name in _OFFSET else value
            for name, value in logged.items()}
    speed = true.pop("v")
    if "delta_dot" in view.states:
        # Friction is a torque on the wheel like the assist's: it brakes the column, and
        # the driver's reflex feels it as it feels the aligning and assist torques.
        true["gamma_a"] = true["gamma_a"] - friction_torque
    driver = {name: named[name] for name in DriverParams.names()}
    dot, _ = derivatives(view.states, true, unpack(p_v), driver, speed)
    return view.states.pack(dot)


# Bisection steps, then Newton steps, of the scalar friction equation of one sample: the
# bisection brackets the root to 2·F·2⁻²⁰; the Newton steps make it exact to rounding and
# give its derivatives those of the implicit function (bisection's are zero).
_FRICTION_BISECTIONS = 20
_FRICTION_NEWTON = 2


def _implicit_friction(free_rate, rate_per_torque, level, eps):
    """The column friction torque held over a sample, at the steering rate it leaves.

    Coulomb friction ``F·tanh(δ'/ε)`` with ``ε`` far below the change of the steering
    rate over one sample is stiff and switches within the sample; evaluated at (or
    linearised about) the rate at the start of the sample it keeps pushing after the
    wheel has stopped or reversed, and biases every driver parameter. Implicit
    (backward-Euler) friction is the stable treatment of Coulomb friction in time
    stepping: the torque ``τ`` held over the sample solves ``τ = F·tanh(δ'_end(τ)/ε)``,
    where ``δ'_end = free_rate + rate_per_torque·τ`` is the rate at the end of the sample
    (exactly affine in ``τ``: the step is linear in its states and in the torque). The
    wheel then sticks while the net torque stays below ``F`` and slides against ``F``
    otherwise. ``rate_per_torque < 0``, so ``τ − F·tanh(δ'_end/ε)`` increases strictly and
    has one root in ``[−F, F]``.
    """
    def excess(tau):
        return tau - level * ca.tanh((free_rate + rate_per_torque * tau) / eps)

    lo, hi = -level, level
    for _ in range(_FRICTION_BISECTIONS):
        mid = 0.5 * (lo + hi)
        above = excess(mid) > 0
        lo, hi = ca.if_else(above, lo, mid), ca.if_else(above, mid, hi)
    tau = 0.5 * (lo + hi)
    for _ in range(_FRICTION_NEWTON):
        slope = 1 - level * rate_per_torque / eps * (
            1 - ca.tanh((free_rate + rate_per_torque * tau) / eps) ** 2)
        tau = tau - excess(tau) / slope
    return tau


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


@dataclass(frozen=True)
class StepExpression:
    """The symbolic step of a view: ``z_next(z, u0, u1, p_d, p_v, dt)`` (CasADi SX)."""

    z: ca.SX
    u0: ca.SX
    u1: ca.SX
    p_d: ca.SX
    p_v: ca.SX
    dt: ca.SX
    z_next: ca.SX


def step_expression(mode: str) -> StepExpression:
    """The symbolic Radau step of the ``mode`` view (module docstring), not compiled."""
    if mode not in _VIEWS:
        raise ValueError(f"identification outputs must be one of {', '.join(MODES)}, "
                         f"got {mode!r}")
    view = _VIEWS[mode]
    nx, n_stages = len(view.states), len(_RADAU_C)
    z = view.states.sym("z")
    u0 = view.inputs.sym("u0")
    u1 = view.inputs.sym("u1")
    p_d = MODEL_PARAMS.sym("p")
    p_v = ca.SX.sym("p_v", _N_VEHICLE)
    dt = ca.SX.sym("dt")
    tau = ca.SX.sym("tau")  # the column friction torque held over the sample, N·m
    # Collocation: slopes K_i = f(z + dt·Σ_j A_ij K_j, u(t + c_i·dt), τ), linear in K and τ.
    slopes = ca.SX.sym("K", nx, n_stages)
    residual = []
    for i in range(n_stages):
        stage_state = z + dt * ca.mtimes(slopes, ca.DM(_RADAU_A[i]))
        stage_input = (1 - _RADAU_C[i]) * u0 + _RADAU_C[i] * u1
        residual.append(slopes[:, i] - _rhs(view, stage_state, stage_input, p_d, p_v, tau))
    residual = ca.vertcat(*residual)
    unknowns = ca.vec(slopes)
    matrix = ca.jacobian(residual, unknowns)
    offset = ca.substitute(residual, ca.vertcat(unknowns, tau),
                           ca.DM.zeros(unknowns.numel() + 1))
    # Two right-hand sides: the step without friction and its response to a unit torque.
    both = _block_triangular_solve(matrix, -ca.horzcat(offset, ca.jacobian(residual, tau)))
    weights = ca.DM(_RADAU_A[-1])
    free_next = z + dt * ca.mtimes(ca.reshape(both[:, 0], nx, n_stages), weights)
    per_torque = dt * ca.mtimes(ca.reshape(both[:, 1], nx, n_stages), weights)
    if "delta_dot" in view.states:
        rate = view.states.slot("delta_dot")
        named = MODEL_PARAMS.unpack(p_d)
        held = _implicit_friction(free_next[rate], per_torque[rate], named["friction"],
                                  named["friction_eps"])
        z_next = free_next + per_torque * held
    else:
        z_next = free_next
    return StepExpression(z, u0, u1, p_d, p_v, dt, z_next)


def assemble_model(mode: str, name: str, expression: StepExpression, u0: ca.SX, u1: ca.SX,
                   inputs: SignalLayout) -> IdentModel:
    """An :class:`IdentModel` of the ``mode`` view whose step is ``expression.z_next``
    with the inputs ``u0``, ``u1`` (laid out as ``inputs``), compiled."""
    view = _VIEWS[mode]
    e = expression
    jac_z = ca.jacobian(e.z_next, e.z)
    jac_p = ca.jacobian(e.z_next, e.p_d)
    a_pattern = np.array(ca.DM(jac_z.sparsity(), 1)) != 0
    b_pattern = np.array(ca.DM(jac_p.sparsity(), 1)) != 0
    names_in = ["z", "u0", "u1", "p_d", "p_v", "dt"]
    args = [e.z, u0, u1, e.p_d, e.p_v, e.dt]
    step = ca.Function(f"{name}_{mode}", args, [e.z_next], names_in, ["z_next"])
    step_jacobian = ca.Function(
        f"{name}_jac_{mode}", args, [e.z_next, ca.densify(jac_z), ca.densify(jac_p)],
        names_in, ["z_next", "A", "B"])
    # The continuous model of the driver alone (no offsets, no friction).
    z, u = view.states.sym("z"), view.inputs.sym("u")
    driver_only = ca.SX.sym("p_d", _N_DRIVER)
    full = ca.vertcat(driver_only, ca.DM(_NO_NUISANCE))
    p_v = ca.SX.sym("p_v", _N_VEHICLE)
    continuous = ca.Function(f"ident_rhs_{mode}", [z, u, driver_only, p_v],
                             [_rhs(view, z, u, full, p_v, 0.0)], ["z", "u", "p_d", "p_v"],
                             ["z_dot"])
    return IdentModel(
        mode=mode, states=view.states, inputs=inputs, outputs=_log_columns(view.outputs),
        output_states=tuple(view.states.slot(n) for n in view.outputs), rhs=continuous,
        step=compile_function(step), step_jacobian=compile_function(step_jacobian),
        step_chunk=compile_function(step.mapaccum(f"{name}_{mode}_sim", SIM_CHUNK)),
        a_pattern=a_pattern, b_pattern=b_pattern)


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
    expression = step_expression(mode)
    return assemble_model(mode, "ident_step", expression, expression.u0, expression.u1,
                          _log_columns(_VIEWS[mode].inputs))
