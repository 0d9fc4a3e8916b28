"""Multiple-shooting transcription of output-error identification, solved by lifted
Gauss–Newton (:mod:`mpc_share.identification._lifted`) or IPOPT.

The structure of CasADi's ``sysid.py`` example: a shooting node at every sample, whose
states are decision variables initialised from the data (``gamma_d``, ``delta_sw`` and
its derivative measured; the lead-lag and Padé states simulated from the logged angles);
the continuity gaps ``z_{k+1} − step(z_k, u_k, u_{k+1}, p)`` are equality constraints; the
parameters enter the step Function as an input and the step is ``map``-ped over all
samples on two threads. Because the residuals are the measured states of the nodes minus
the data, they are linear in the decision variables: the Gauss–Newton Hessian is constant
and diagonal. The constraint Jacobian is gathered from the compiled step Jacobian
(:mod:`mpc_share.identification._model`) into its sparsity pattern. Every variable is scaled to
order one (parameters by :data:`PARAM_SCALE`, states by the spread of the data).
"""

from __future__ import annotations

import contextlib
import math
import pickle
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass

import casadi as ca
import numpy as np

from mpc_share._blas import single_blas_thread
from mpc_share._forked import can_fork, run_forked
from mpc_share.identification._lifted import LiftedProblem, lifted_solve
from mpc_share.identification._model import (
    MODEL_PARAMS,
    NUISANCE,
    PARAM_SCALE,
    IdentModel,
    sample_map,
    solver_threads,
    solver_threads_set,
)
from mpc_share.logs import LogError

__all__ = ["PARAM_SCALE", "Progress", "Segment", "initial_states", "MultipleShooting",
           "refit_parts", "refit_tasks", "refits_shared", "run_refits", "SOLVERS",
           "solver_set"]

_N_PARAMS = len(MODEL_PARAMS)
_OFFSETS = tuple(n for n in NUISANCE if n.endswith("_offset"))

OFFSET_PRIOR_RESIDUAL = 1e-2
"""Weight of the sensor offsets' prior: each offset is a priori zero-mean Gaussian with
its typical magnitude (:data:`~mpc_share.identification.NUISANCE`) as standard deviation,
weighed as at a normalised residual variance of 0.01 (a 90 % NRMSE fit). Where the data
determine an offset the prior is negligible (their information grows with the samples);
along a direction they cannot determine — offsets that stand for one another, such as
``delta_sw`` and ``theta_near`` on most logs — it keeps the offsets at the smallest split
of their common effect instead of letting the search wander to a bound with part of the
driver's motor noise."""

# MUMPS's ordering (ICNTL(7)) per identification model. With both outputs the nodes'
# five states and the parameters' dense columns factorise cheapest under QAMD (6); with
# the torque alone (three states, the angle an input) AMD (0) takes half of QAMD's time
# and a third of METIS's or MUMPS's automatic choice, on the package's and the independent
# generator's logs alike.
_MUMPS_ORDERING = {"both": 6, "torque": 0}

MIN_SOLVE_S = 0.5  # CPU s a solve gets even past the deadline (to report a state)
TIMED_OUT = "Maximum_CpuTime_Exceeded"  # IPOPT's status at the deadline
LIFTED_SUCCESS = "Solve_Succeeded"  # the lifted solver's status: IPOPT's, converged either way
SOLVERS = ("auto", "ipopt")
"""``"auto"``: each solve by lifted Gauss–Newton (:mod:`mpc_share.identification._lifted`),
IPOPT from the same start where it does not converge; ``"ipopt"``: IPOPT throughout."""
ALGORITHMS = {"lifted": "lifted Gauss-Newton", "ipopt": "IPOPT",
              "quasi_newton": "IPOPT quasi-Newton"}  # solver["algorithm"]
# IPOPT statuses of a Gauss–Newton search that stalled rather than ran out of time: far
# from the data (a model that does not explain the driver) the constraints' curvature,
# which the Gauss–Newton Hessian leaves out, is large, and the search can cycle along a
# valley of nearly unidentifiable combinations or run away. A limited-memory
# quasi-Newton Hessian learns that curvature; it searches once more from the same start.
# Only the main fit gets that second search (stall_rescue): the checks after it (the
# window fits, the refits of nested models) read a search that does not converge as
# evidence against the model, as they did before.
_STALLED = frozenset({"Maximum_Iterations_Exceeded", "Diverging_Iterates",
                      "Restoration_Failed"})
_rescue_stalled = False
# The solver of this process's solves (solver_set): explicit process state, as the
# model's threads (forked children inherit it).
_solver = "auto"


@contextlib.contextmanager
def solver_set(name: str) -> Iterator[None]:
    """Within the block, the solves use ``name`` (of :data:`SOLVERS`); the previous
    choice afterwards."""
    global _solver
    if name not in SOLVERS:
        raise ValueError(f"solver must be one of {', '.join(SOLVERS)}, got {name!r}")
    previous, _solver = _solver, name
    try:
        yield
    finally:
        _solver = previous


@contextlib.contextmanager
def stall_rescue() -> Iterator[None]:
    """Within the block a stalled IPOPT search (:data:`_STALLED`) is searched once more
    from the same start with a limited-memory quasi-Newton Hessian."""
    global _rescue_stalled
    previous, _rescue_stalled = _rescue_stalled, True
    try:
        yield
    finally:
        _rescue_stalled = previous


# IPOPT's warm start: a start next to the optimum keeps its primal point and skips the
# least-squares multiplier estimate (the constraints' multipliers start at zero).
_WARM_START = {"warm_start_init_point": "yes"}

Progress = Callable[[int, float, float], None]
"""``progress(iteration, objective, infeasibility)`` called at every solver iteration."""


@dataclass
class Segment:
    """Samples of one log over an identification or validation range.

    Attributes
    ----------
    kind : ``"identification"`` or ``"validation"``.   log_index : which input log.
    t : time, s.   inputs : model inputs (nu, n).   measured : model outputs (ny, n).
    delta_dot : derivative of the logged steering angle, rad/s.
    scored_from : first sample that counts for the fit (after a warm-up).
    weight : 0/1 weight of each output sample (ny, n); 0 leaves a sample out of the fit
        (an outlier, a clipped sample). None: every sample counts.
    """

    kind: str
    log_index: int
    t: np.ndarray
    inputs: np.ndarray  # (nu, n)
    measured: np.ndarray  # (ny, n)
    delta_dot: np.ndarray  # (n,) rad/s, from the logged steering angle
    scored_from: int = 0  # first sample that counts for the fit (after a warm-up)
    weight: np.ndarray | None = None  # (ny, n) 0/1: samples left out of the fit

    def output_weight(self) -> np.ndarray:
        """The sample weights (ny, n), ones where none are set."""
        return np.ones(self.measured.shape) if self.weight is None else self.weight


def initial_states(model: IdentModel, segment: Segment, driver: np.ndarray,
                    vehicle: np.ndarray, dt: float) -> np.ndarray:
    """Node states from the data: the measured states from the log, the others simulated.

    Returns
    -------
    numpy.ndarray of shape (nx, n)
        ``x1``, ``x2`` simulated with ``driver`` from the logged angles (they depend on
        nothing else); ``gamma_d``, ``delta`` and ``delta_dot`` from the log.
    """
    from_log = {"gamma_d": segment.measured[model.outputs.index("gamma_d")],
                "delta_dot": segment.delta_dot}
    if "delta_sw" in model.outputs:
        from_log["delta"] = segment.measured[model.outputs.index("delta_sw")]
    z0 = np.array([from_log[name][0] if name in from_log else 0.0 for name in model.states])
    z0[model.states.index("x1")] = segment.inputs[model.inputs.index("theta_near"), 0]
    trajectory = model.simulate(z0, segment.inputs, driver, vehicle, dt)
    for i, name in enumerate(model.states):
        if name in from_log:
            trajectory[i] = from_log[name]
    return trajectory


class _IterationCallback(ca.Callback):
    """IPOPT iteration callback reporting ``(iteration, objective, max |gap|)``."""

    def __init__(self, n_x: int, n_g: int, report: Progress) -> None:
        ca.Callback.__init__(self)
        self._n_x, self._n_g, self._report = n_x, n_g, report
        self.iteration = 0
        self.construct("ident_progress", {})

    def get_n_in(self) -> int:
        return ca.nlpsol_n_out()

    def get_n_out(self) -> int:
        return 1

    def get_name_in(self, i: int) -> str:
        return ca.nlpsol_out(i)

    def get_name_out(self, i: int) -> str:
        return "ret"

    def get_sparsity_in(self, i: int) -> ca.Sparsity:
        name = ca.nlpsol_out(i)
        if name == "f":
            return ca.Sparsity.scalar()
        if name in ("x", "lam_x"):
            return ca.Sparsity.dense(self._n_x)
        if name in ("g", "lam_g"):
            return ca.Sparsity.dense(self._n_g)
        return ca.Sparsity(0, 0)

    def eval(self, arg: list) -> list:
        gaps = np.asarray(arg[2]).ravel()
        infeasibility = float(np.max(np.abs(gaps))) if gaps.size else 0.0
        self._report(self.iteration, float(arg[1]), infeasibility)
        self.iteration += 1
        return [0]


class MultipleShooting:
    """The NLP over all identification segments, built once, solvable from any start.

    Parameters
    ----------
    model : IdentModel
    segments : list of Segment
        Identification segments (one per log); each has its own nodes.
    vehicle : array
        Vehicle parameter vector.
    dt : float
        Sample time, s.
    free : list of int
        Indices (in :data:`MODEL_PARAMS` order) of the parameters to estimate.
    fixed_values : array
        Values of all of :data:`MODEL_PARAMS` (the fixed ones and the default start).
    output_weight : array, optional
        Weight of each output's residual, 1/output unit (default: 1/its spread over the
        data).
    """

    def __init__(self, model: IdentModel, segments: list[Segment], vehicle: np.ndarray,
                 dt: float, free: list[int], fixed_values: np.ndarray,
                 output_weight: np.ndarray | None = None) -> None:
        self.model, self.segments, self.vehicle, self.dt = model, segments, vehicle, dt
        self.free, self.fixed_values = free, fixed_values
        nx = model.nx
        lengths = [s.t.size for s in segments]
        self.offsets = np.concatenate([[0], np.cumsum(lengths)]).astype(int)
        n_nodes = int(self.offsets[-1])
        self.n_nodes = n_nodes
        inputs = np.hstack([s.inputs for s in segments])
        measured = np.hstack([s.measured for s in segments])
        counted = np.hstack([s.output_weight() for s in segments])
        # Transitions k -> k+1 inside each segment.
        starts = np.concatenate([np.arange(o, o + n - 1) for o, n in
                                 zip(self.offsets[:-1], lengths, strict=True)])
        self.transitions = starts
        n_free, n_tr = len(free), starts.size
        spread = np.array([measured[o, counted[o] > 0].std() if np.any(counted[o] > 0)
                           else 0.0 for o in range(measured.shape[0])])
        for name, value in zip(model.outputs, spread, strict=True):
            if not value > 0:
                raise LogError(f"{name} is constant over the identification range")
        self.output_weight = (1.0 / spread if output_weight is None
                              else np.asarray(output_weight, dtype=float))
        self.z_scale = self._state_scale(segments, spread)
        self.p_scale = PARAM_SCALE[free]

        self.inputs, self.measured, self.counted = inputs, measured, counted
        # Residuals, linear in the node states: weight·(z_out·scale − y)/sqrt(N·ny).
        n_res = measured.size
        self.res_scale = (self.output_weight * self.z_scale[list(model.output_states)]
                          / math.sqrt(n_res))
        # The sensor offsets' weak prior (OFFSET_PRIOR_RESIDUAL): in the objective's units,
        # a weight on each scaled offset, constant like the rest of the Hessian.
        self.prior = np.array([OFFSET_PRIOR_RESIDUAL / n_res if MODEL_PARAMS[i] in _OFFSETS
                               else 0.0 for i in free])
        self.n_x, self.n_g = n_free + nx * n_nodes, nx * n_tr
        self._nlp: tuple[dict, dict] | None = None  # built at IPOPT's first use
        self._lifted_problem: LiftedProblem | None = None  # built at the first solve

    def _ipopt_nlp(self, quasi_newton: bool = False) -> tuple[dict, dict]:
        """IPOPT's NLP and options (built once, when a solve first needs IPOPT): with the
        Gauss–Newton Hessian, or (``quasi_newton``) a limited-memory quasi-Newton one."""
        if self._nlp is None:
            self._nlp = self._gauss_newton_nlp()
        if not quasi_newton:
            return self._nlp
        nlp, base = self._nlp
        options = {k: v for k, v in base.items() if k != "hess_lag"}
        ipopt = {k: v for k, v in base["ipopt"].items() if k != "hessian_constant"}
        return nlp, {**options, "ipopt": {**ipopt, "hessian_approximation": "limited-memory"}}

    def _gauss_newton_nlp(self) -> tuple[dict, dict]:
        """The NLP and IPOPT's options with the constant Gauss–Newton Hessian."""
        model, free, nx, n_nodes = self.model, self.free, self.model.nx, self.n_nodes
        n_free, starts, fixed_values = len(free), self.transitions, self.fixed_values
        inputs, measured, counted, vehicle, dt = (self.inputs, self.measured, self.counted,
                                                  self.vehicle, self.dt)
        n_tr = starts.size
        V = ca.MX.sym("V", n_free + nx * n_nodes)
        vp = V[:n_free]
        nodes = ca.reshape(V[n_free:], nx, n_nodes)
        p_full = ca.vertcat(*[vp[free.index(i)] * PARAM_SCALE[i] if i in free
                              else ca.MX(float(fixed_values[i])) for i in range(_N_PARAMS)])
        physical = ca.mtimes(ca.diag(ca.DM(self.z_scale)), nodes)
        u0, u1 = ca.DM(inputs[:, starts]), ca.DM(inputs[:, starts + 1])
        here = physical[:, starts.tolist()]
        after = nodes[:, (starts + 1).tolist()]
        inv_scale = ca.diag(ca.DM(1.0 / self.z_scale))

        def gaps_of(z_next: ca.MX) -> ca.MX:
            return ca.vec(ca.mtimes(inv_scale, z_next) - after)

        step_map = model.step.map(n_tr, "thread", solver_threads())
        gaps = gaps_of(step_map(here, u0, u1, p_full, vehicle, dt))
        out_idx, n_res, res_scale = list(model.output_states), measured.size, self.res_scale
        mask = ca.DM(counted)
        residual = mask * (ca.mtimes(ca.diag(ca.DM(res_scale)), nodes[out_idx, :])
                           - ca.DM((measured * self.output_weight[:, None]) / math.sqrt(n_res)))
        prior = self.prior
        objective = 0.5 * ca.sumsqr(residual) + 0.5 * ca.sumsqr(ca.DM(np.sqrt(prior)) * vp)

        jac_g = self._jacobian_function(V, gaps_of, (here, u0, u1, p_full, vehicle, dt))
        hess_lag = self._hessian_function(V, gaps, res_scale, prior)
        nlp = {"x": V, "f": objective, "g": gaps}
        options = {
            "jac_g": jac_g, "hess_lag": hess_lag, "print_time": False, "no_nlp_grad": True,
            "ipopt": {"print_level": 0, "sb": "yes", "tol": 1e-8, "max_iter": 200,
                      "hessian_constant": "yes", "mu_strategy": "adaptive",
                      # No MUMPS scaling (the NLP is scaled), and the fill-reducing
                      # ordering that factorises this model's banded KKT system cheapest
                      # (_MUMPS_ORDERING).
                      "linear_solver": "mumps", "mumps_scaling": 0,
                      "mumps_pivot_order": _MUMPS_ORDERING.get(model.mode, 6),
                      # MUMPS reserves 1000 % over its workspace estimate by default; the
                      # pages of that reserve are a large share of the solve time here. IPOPT
                      # grows it again if a factorisation ever needs more.
                      "mumps_mem_percent": 20,
                      # The variables are scaled to O(1): iterates a thousand times the
                      # largest a fit reaches are a diverging search, whose ill-conditioned
                      # systems can make MUMPS grow its workspace again and again inside one
                      # iteration, where no time limit is checked.
                      "diverging_iterates_tol": 1e5,
                      # The start is the data (the nodes) and a guess inside the bounds:
                      # the least-squares estimate of the multipliers a cold start makes
                      # costs a factorisation and leads the first steps astray.
                      "warm_start_init_point": "yes"},
        }
        return nlp, options

    def _jacobian_function(self, V: ca.MX, gaps_of: Callable[[ca.MX], ca.MX],
                           step_args: tuple) -> ca.Function:
        """``nlp_jac_g``: the compiled step Jacobian over all samples (its ``z_next`` gives
        the gaps), gathered into the sparsity pattern of the scaled constraint Jacobian."""
        nx, n_tr = self.model.nx, self.transitions.size
        jac_map = self.model.step_jacobian.map(n_tr, "thread", solver_threads())
        z_next, a_all, b_all = jac_map(*step_args)
        gaps = gaps_of(z_next)
        rows, cols, source, factor = self._jacobian_pattern(len(self.free), n_tr)
        # Entries unique and in column-major order: the compressed-column constructor
        # takes them as they are (a third of the time of a triplet's sort).
        colind = np.concatenate([[0], np.cumsum(np.bincount(cols, minlength=V.numel()))])
        pattern = ca.Sparsity(nx * n_tr, V.numel(), colind.tolist(), rows.tolist())
        stacked = ca.vertcat(ca.vec(a_all), ca.vec(b_all), ca.MX(-1.0))
        values = stacked[source.tolist()] * ca.DM(factor)
        return ca.Function("nlp_jac_g", [V, ca.MX.sym("p", 0)], [gaps, ca.MX(pattern, values)],
                           ["x", "p"], ["g", "jac_g_x"])

    def _hessian_function(self, V: ca.MX, gaps: ca.MX, res_scale: np.ndarray,
                          prior: np.ndarray) -> ca.Function:
        """``nlp_hess_l``: the Gauss–Newton Hessian, constant and diagonal because the
        residuals are linear in the node states."""
        nx, n_free = self.model.nx, len(self.free)
        diagonal = np.zeros(V.numel())
        diagonal[:n_free] = prior  # the offsets' prior, on the scaled parameters
        for o, state in enumerate(self.model.output_states):
            diagonal[n_free + state + nx * np.arange(self.n_nodes)] = (res_scale[o] ** 2
                                                                       * self.counted[o])
        sigma = ca.MX.sym("lam_f")
        hessian = ca.DM(ca.Sparsity.diag(V.numel()), diagonal)
        return ca.Function("nlp_hess_l", [V, ca.MX.sym("p", 0), sigma,
                                          ca.MX.sym("lam_g", gaps.numel())],
                           [sigma * hessian], ["x", "p", "lam_f", "lam_g"], ["hess_gamma_x_x"])

    def _state_scale(self, segments: list[Segment], spread: np.ndarray) -> np.ndarray:
        model = self.model
        inputs = np.hstack([s.inputs for s in segments])
        steering = (np.hstack([s.measured[model.outputs.index("delta_sw")] for s in segments])
                    if "delta_sw" in model.outputs
                    else inputs[model.inputs.index("delta_sw")])
        typical = {
            "x1": np.std(inputs[model.inputs.index("theta_near")]),
            "x2": np.std(steering),
            "gamma_d": spread[model.outputs.index("gamma_d")],
            "delta": np.std(steering),
            "delta_dot": np.std(np.concatenate([s.delta_dot for s in segments])),
        }
        return np.array([max(float(typical[name]), 1e-6) for name in model.states])

    def _jacobian_pattern(self, n_free: int, n_tr: int):
        """Rows, columns (CCS order), source index and scale of every Jacobian non-zero."""
        nx, a_pat, b_pat = self.model.nx, self.model.a_pattern, self.model.b_pattern
        tr = np.arange(n_tr)
        node = self.transitions
        n_a = nx * nx * n_tr
        rows, cols, source, factor = [], [], [], []
        for i in range(nx):
            for jj, j in enumerate(self.free):
                if b_pat[i, j]:
                    rows.append(nx * tr + i)
                    cols.append(np.full(n_tr, jj))
                    source.append(n_a + (_N_PARAMS * tr + j) * nx + i)
                    factor.append(np.full(n_tr, PARAM_SCALE[j] / self.z_scale[i]))
            for j in range(nx):
                if a_pat[i, j]:
                    rows.append(nx * tr + i)
                    cols.append(n_free + nx * node + j)
                    source.append((nx * tr + j) * nx + i)
                    factor.append(np.full(n_tr, self.z_scale[j] / self.z_scale[i]))
            rows.append(nx * tr + i)
            cols.append(n_free + nx * (node + 1) + i)
            source.append(np.full(n_tr, n_a + _N_PARAMS * nx * n_tr))
            factor.append(np.ones(n_tr))
        rows, cols = np.concatenate(rows), np.concatenate(cols)
        source, factor = np.concatenate(source), np.concatenate(factor)
        order = np.lexsort((rows, cols))
        return rows[order], cols[order], source[order], factor[order]

    def initial_guess(self, driver: np.ndarray) -> np.ndarray:
        """Scaled decision variables: ``driver`` and the data-initialised nodes."""
        nodes = [initial_states(self.model, s, driver, self.vehicle, self.dt)
                 for s in self.segments]
        scaled = np.hstack(nodes) / self.z_scale[:, None]
        return np.concatenate([driver[self.free] / self.p_scale, scaled.ravel(order="F")])

    def solve(self, driver0: np.ndarray, lower: np.ndarray, upper: np.ndarray,
              progress: Progress | None, max_iter: int, deadline: float | None = None,
              nodes0: np.ndarray | None = None, rescue: bool = True
              ) -> tuple[np.ndarray, np.ndarray, dict]:
        """Solve from ``driver0``; returns (driver vector, node states (nx, N), stats).

        ``deadline`` (a :func:`time.process_time` value: CPU seconds of the process, all
        threads) bounds IPOPT's CPU time: the solve stops there with status
        :data:`TIMED_OUT`. CPU time, unlike wall time, does not depend on what else the
        machine runs. ``nodes0`` (nx, N), in the states' units, starts the nodes there
        (e.g. a solution of a related problem) instead of at the data, with IPOPT's warm
        start. ``rescue=False``: no quasi-Newton search after a stall even within
        :func:`stall_rescue` (a solve whose failure has a cheaper way out).
        """
        n_free = len(self.free)
        lbx = np.full(self.n_x, -np.inf)
        ubx = np.full(self.n_x, np.inf)
        lbx[:n_free] = lower[self.free] / self.p_scale
        ubx[:n_free] = upper[self.free] / self.p_scale
        if nodes0 is None:
            x0 = self.initial_guess(driver0)
        else:
            scaled = np.asarray(nodes0, dtype=float) / self.z_scale[:, None]
            x0 = np.concatenate([driver0[self.free] / self.p_scale, scaled.ravel(order="F")])
        driver = self.fixed_values.copy()
        found = None
        if _solver == "auto":
            with single_blas_thread():
                found = lifted_solve(self._lifted(), x0[:n_free],
                                     x0[n_free:].reshape(self.model.nx, self.n_nodes,
                                                         order="F"),
                                     lbx[:n_free], ubx[:n_free], max_iter, deadline, progress)
        if found is not None:
            vp, zs, stats = found
            driver[self.free] = np.clip(vp * self.p_scale, lower[self.free], upper[self.free])
            info = {"status": LIFTED_SUCCESS, "iterations": stats["iterations"],
                    "success": True, "objective": stats["objective"],
                    "algorithm": ALGORITHMS["lifted"]}
            return driver, zs * self.z_scale[:, None], info
        x, info = self._ipopt_solve(x0, lbx, ubx, progress, max_iter, deadline,
                                    warm=nodes0 is not None)
        if rescue and _rescue_stalled and info["status"] in _STALLED:
            again, rescued = self._ipopt_solve(x0, lbx, ubx, progress, max_iter, deadline,
                                               warm=nodes0 is not None, quasi_newton=True)
            if rescued["success"]:
                x, info = again, rescued
        driver[self.free] = np.clip(x[:n_free] * self.p_scale, lower[self.free],
                                    upper[self.free])
        nodes = x[n_free:].reshape(self.model.nx, self.n_nodes, order="F") * self.z_scale[:, None]
        return driver, nodes, info

    def _ipopt_solve(self, x0: np.ndarray, lbx: np.ndarray, ubx: np.ndarray,
                     progress: Progress | None, max_iter: int, deadline: float | None,
                     warm: bool, quasi_newton: bool = False) -> tuple[np.ndarray, dict]:
        """One IPOPT search from ``x0`` (scaled variables): its end point and stats."""
        nlp, base = self._ipopt_nlp(quasi_newton)
        ipopt = {**base["ipopt"], "max_iter": max_iter}
        if warm:
            ipopt.update(_WARM_START)
        if deadline is not None:
            ipopt["max_cpu_time"] = max(deadline - time.process_time(), MIN_SOLVE_S)
        options = {**base, "ipopt": ipopt}
        if progress is not None:
            options["iteration_callback"] = _IterationCallback(self.n_x, self.n_g, progress)
        solver = ca.nlpsol("identify", "ipopt", nlp, options)
        # MUMPS's fronts are small: IPOPT's OpenBLAS (loaded with the solver) on one thread.
        with single_blas_thread():
            solution = solver(x0=x0, lbx=lbx, ubx=ubx, lbg=0.0, ubg=0.0)
        stats = solver.stats()
        info = {"status": str(stats.get("return_status", "unknown")),
                "iterations": int(stats.get("iter_count", 0)),
                "success": bool(stats.get("success", False)),
                "objective": float(solution["f"]),
                "algorithm": ALGORITHMS["quasi_newton" if quasi_newton else "ipopt"]}
        return np.array(solution["x"]).ravel(), info

    def _lifted(self) -> LiftedProblem:
        """The pieces of this NLP the lifted Gauss–Newton step needs (built once)."""
        if self._lifted_problem is None:
            self._lifted_problem = self._lifted_pieces()
        return self._lifted_problem

    def _lifted_pieces(self) -> LiftedProblem:
        model, vehicle, dt = self.model, self.vehicle, self.dt
        pieces = [(self.inputs[:, a:b - 1], self.inputs[:, a + 1:b])
                  for a, b in zip(self.offsets[:-1], self.offsets[1:], strict=True)]
        free, fixed = np.asarray(self.free, dtype=int), self.fixed_values

        def p_full(vp: np.ndarray) -> np.ndarray:
            values = np.array(fixed, dtype=float)
            values[free] = vp * PARAM_SCALE[free]
            return values

        jacobians, steps = sample_map(model.step_jacobian), sample_map(model.step)
        shared = (np.asarray(vehicle, dtype=float), np.array([dt]))

        def linearise(j: int, here: np.ndarray, p: np.ndarray) -> tuple[np.ndarray, ...]:
            n, nx = here.shape[1], model.nx
            z_next, a_all, b_all = jacobians(n, here, *pieces[j], p, *shared)
            # Column-major results: A's entry (i, j) of sample k at (k·nx + j)·nx + i, i.e.
            # the transposed A_k in row-major order.
            return (z_next.reshape(n, nx).T, a_all.reshape(n, nx, nx),
                    b_all.reshape(n, _N_PARAMS, nx))

        def step(j: int, here: np.ndarray, p: np.ndarray) -> np.ndarray:
            return steps(here.shape[1], here, *pieces[j], p, *shared)[0].reshape(
                here.shape[1], model.nx).T

        target = self.measured * self.output_weight[:, None] / math.sqrt(self.measured.size)
        return LiftedProblem(linearise, step, p_full, free, self.offsets, self.z_scale,
                             self.p_scale, list(model.output_states), self.res_scale, target,
                             self.counted, self.prior)


def _nodes_of(problem: MultipleShooting, nodes: np.ndarray, part: Sequence[Segment]
              ) -> np.ndarray | None:
    """The node states (nx, n) of ``nodes`` (a solution of ``problem``) at the samples of
    ``part`` (pieces of the problem's segments); None when a piece is not one."""
    out = []
    for piece in part:
        for k, segment in enumerate(problem.segments):
            if segment.log_index != piece.log_index or segment.kind != piece.kind:
                continue
            start = int(np.searchsorted(segment.t, piece.t[0]))
            rows = slice(start, start + piece.t.size)
            if np.array_equal(segment.t[rows], piece.t):
                first = int(problem.offsets[k]) + start
                out.append(nodes[:, first:first + piece.t.size])
                break
        else:
            return None
    return np.hstack(out)


def refits_shared(count: int) -> bool:
    """Whether ``count`` refits run concurrently here: more than one, the process may use
    more than one thread (:func:`solver_threads`) and can fork."""
    return count > 1 and solver_threads() > 1 and can_fork()


def run_refits(tasks: dict[str, Callable[[], bytes]], shared: bool) -> dict[str, bytes]:
    """``tasks``' bytes: concurrently (:func:`mpc_share._forked.run_forked`) when
    ``shared`` (:func:`refits_shared`), else one after another here."""
    return run_forked(tasks) if shared else {name: task() for name, task in tasks.items()}


def refit_tasks(problem: MultipleShooting, parts: Sequence[Sequence[Segment]],
                free: Sequence[int], driver: np.ndarray, nodes: np.ndarray | None,
                bounds: tuple[np.ndarray, np.ndarray], max_iter: int,
                deadline: float | None, *, shared: bool) -> dict[str, Callable[[], bytes]]:
    """One task per part of ``parts`` (``part0``, ``part1``, ...): the pickled parameters
    re-estimated on it (:func:`refit_parts`), with one model thread where the tasks are
    ``shared`` between processes (:func:`refits_shared`)."""
    lower, upper = bounds
    budget = None if deadline is None else deadline - time.process_time()

    def refit(part: Sequence[Segment]) -> bytes:
        with solver_threads_set(1 if shared else None):
            local = None if budget is None else time.process_time() + budget
            window = MultipleShooting(problem.model, list(part), problem.vehicle, problem.dt,
                                      list(free), driver, output_weight=problem.output_weight)
            start = None if nodes is None else _nodes_of(problem, nodes, part)
            value, _, info = window.solve(driver, lower, upper, None, max_iter, local, start)
            if start is not None and not info["success"] and info["status"] != TIMED_OUT:
                value, _, _ = window.solve(driver, lower, upper, None, max_iter, local)
        return pickle.dumps(value)

    return {f"part{k}": (lambda part=part: refit(part)) for k, part in enumerate(parts)}


def refit_parts(problem: MultipleShooting, parts: Sequence[Sequence[Segment]],
                free: Sequence[int], driver: np.ndarray, nodes: np.ndarray | None,
                bounds: tuple[np.ndarray, np.ndarray], max_iter: int,
                deadline: float | None) -> list[np.ndarray]:
    """The parameters re-estimated on each of ``parts`` (pieces of ``problem``'s segments).

    Each part is a problem of its own (``problem``'s model, vehicle, sample time and
    output weights; ``free`` estimated), started from ``problem``'s solution ``driver``
    and, where given, its node states ``nodes`` (IPOPT's warm start; a warm solve that
    does not converge is done again from the data). The parts are solved concurrently,
    by this process and forked ones (:func:`mpc_share._forked.run_forked`) with one model
    thread each, where :func:`refits_shared`; else one after another. ``deadline`` (a
    :func:`time.process_time` value) bounds the CPU time of each.

    Returns
    -------
    list of numpy.ndarray
        The full parameter vector of each part, in order.
    """
    shared = refits_shared(len(parts))
    tasks = refit_tasks(problem, parts, free, driver, nodes, bounds, max_iter, deadline,
                        shared=shared)
    found = run_refits(tasks, shared)
    return [pickle.loads(found[name]) for name in tasks]
