"""The QP solvers of :class:`~mpc_share.mpc._controller.SharedControlMPC` (docs/mpc.md).

Both take the QP of :mod:`~mpc_share.mpc._formulation` as its Functions give it
(``P_x, A_x`` in the fixed CSC patterns, ``q, l, u``) and report in one solver-neutral
status code (:data:`QP_STATUS`), so that the controller, its log and the C export do not
depend on which solver runs:

``daqp`` (:class:`DAQPSolver`, default)
    DAQP, a dual active-set method for small dense QPs, on the condensed QP *without*
    its slack variables: the lane rows become DAQP's native soft constraints with the
    same exact penalty ``lane_penalty·s + lane_penalty_quad·s²`` (DAQP's per-constraint
    weights ``w = lane_penalty``, ``rho = 1/(2·lane_penalty_quad)``), the torque rows
    simple bounds. With the default 10 torque moves: 10 variables and 70 rows (10 of them
    bounds) instead of 60 variables and 170 rows. The dense data are gathered from the
    CSC values by fixed index tables (:func:`daqp_layout`): copies, no arithmetic, so the
    C export builds bit for bit the same problem. Warm start: DAQP keeps its working set
    from one solve to the next.
``osqp`` (:class:`OSQPSolver`)
    OSQP (ADMM) on the full QP, warm-started from its last iterate.

Chosen by measurement on the recorded closed-loop QP sequences
(``benchmarks/qp_solvers.py``, table in ``benchmarks/results/qp_solvers.md``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mpc_share.mpc._formulation import QPFormulation
from mpc_share.mpc._settings import MPCSettings

__all__ = ["QP_STATUS", "DAQP_STATUS", "DAQP_SOFT", "QPSolveResult", "DAQPLayout",
           "DAQPSolver", "OSQPSolver", "daqp_layout", "make_solver", "osqp_code"]

# Solver-neutral ``qp_status`` of a solve (OSQP's numbering, which the logs always used).
QP_STATUS = {
    "solved": 1,              # to tolerance: the torque is applied
    "solved_inaccurate": 2,   # -> fallback
    "infeasible": 3,          # -> fallback (cannot happen: the lane rows are soft)
    "unbounded": 5,           # -> fallback
    "iteration_cap": 7,       # -> fallback (the documented worst case)
    "time_limit": 8,          # -> fallback
    "nonconvex": 9,           # -> fallback
    "unsolved": 11,           # anything else (cycling, numerical failure) -> fallback
}
# DAQP exit flag -> neutral status (1 optimal, 2 optimal with a soft row violated).
DAQP_STATUS = {1: 1, 2: 1, 4: 2, -1: 3, -2: 11, -3: 5, -4: 7, -5: 9, -6: 11, -7: 8, -8: 11}
DAQP_SOFT = 8  # DAQP's sense flag of a soft constraint


@dataclass
class QPSolveResult:
    """One solve: neutral status, iterations, the solver's own time (µs), the solution
    (QP variables whose first ``n_torques`` are the block torques; ``None`` if not
    finite) and the solver's own exit code."""

    status: int
    iterations: int
    solve_us: float
    x: np.ndarray | None
    native_status: int


def osqp_code(solver, method: str, **data: np.ndarray | None) -> int:
    """Call an update of OSQP's extension object and return its error code (0: accepted).

    The ``OSQP.update`` wrapper drops the code, so that a refused update would go unseen.
    """
    native = getattr(solver, "_solver", None)
    if native is None:  # pragma: no cover - another osqp-python layout
        names = {"P_x": "Px", "A_x": "Ax", "P_i": "Px_idx", "A_i": "Ax_idx"}
        solver.update(**{names.get(k, k): v for k, v in data.items() if v is not None})
        return 0
    return int(getattr(native, method)(**data) or 0)


class OSQPSolver:
    """OSQP on the full QP; warm-started from its last iterate (see :meth:`solve`)."""

    name = "osqp"

    def __init__(self, formulation: QPFormulation, settings: MPCSettings) -> None:
        self.formulation = formulation
        self.options = settings.qp.osqp.to_osqp()
        self.reset()

    def reset(self) -> None:
        """Forget everything: the next :meth:`set_matrices` sets OSQP up again (its adapted
        rho and scaling must not be inherited)."""
        self.osqp = None
        # The first solve starts from QPFormulation.initial_iterate(). Later solves start
        # from OSQP's last iterate, converged or not (measured: an unfinished iterate is a
        # better start for the next, similar QP than the last solution, which made capped
        # solves cascade); only a non-finite iterate restarts from the last solution.
        self._good = self.formulation.initial_iterate()
        self._restart = True

    def set_matrices(self, P_x: np.ndarray, A_x: np.ndarray) -> bool:
        """New values of ``P`` and ``A``; ``False`` if OSQP refused them."""
        import osqp

        f = self.formulation
        if self.osqp is None:
            self.osqp = osqp.OSQP()
            zeros = np.zeros(f.m)
            self.osqp.setup(f.P_matrix(P_x), np.zeros(f.n), f.A_matrix(A_x), zeros, zeros,
                            **self.options)
            return True
        return osqp_code(self.osqp, "update_data_mat", P_x=P_x, P_i=None, A_x=A_x,
                         A_i=None) == 0

    def solve(self, q: np.ndarray, l: np.ndarray, u: np.ndarray) -> QPSolveResult | None:
        """Solve with new vectors; ``None`` if OSQP refused them or the warm start."""
        solver = self.osqp
        if osqp_code(solver, "update_data_vec", q=q, l=l, u=u) != 0:
            return None
        if self._restart and solver.warm_start(x=self._good[0], y=self._good[1]) \
                not in (0, None):
            return None
        result = solver.solve(raise_error=False)
        info = result.info
        status = int(info.status_val)
        finite = bool(np.all(np.isfinite(result.x)) and np.all(np.isfinite(result.y)))
        self._restart = not finite
        if status == QP_STATUS["solved"] and finite:
            self._good = (result.x.copy(), result.y.copy())
        return QPSolveResult(status, int(info.iter), 1e6 * info.run_time,
                             result.x if finite else None, status)


@dataclass(frozen=True)
class DAQPLayout:
    """Where DAQP's dense data come from in the QP's values (-1: a structural zero).

    ``H[i, j] = P_x[H_index[i, j]]`` (``n_torques × n_torques``, both triangles),
    ``A[r, j] = A_x[A_index[r, j]]`` (lane rows, then rate rows), ``bupper[k] =
    u[upper_rows[k]]`` and ``blower[k] = l[lower_rows[k]]`` over DAQP's rows (the
    ``n_torques`` simple bounds, then the lane rows, then the rate rows), ``f = q[:n]``.
    ``soft`` marks DAQP's soft rows (the lane rows).
    """

    n: int
    m: int
    ms: int
    H_index: np.ndarray
    A_index: np.ndarray
    upper_rows: np.ndarray
    lower_rows: np.ndarray
    soft: np.ndarray


def daqp_layout(f: QPFormulation) -> DAQPLayout:
    """The gather tables of the DAQP form of the condensed QP ``f`` (see :class:`DAQPLayout`)."""
    if f.structure != "condensed":
        raise ValueError("the DAQP form needs the condensed QP")
    nb, N = f.n_torques, f.horizon
    rows = f.row_blocks
    p_rows, p_ptr = f.P_pattern
    a_rows, a_ptr = f.A_pattern

    def position(rows_: np.ndarray, ptr: np.ndarray, r: int, c: int) -> int:
        hit = np.nonzero(rows_[ptr[c]:ptr[c + 1]] == r)[0]
        return int(ptr[c] + hit[0]) if hit.size else -1

    H_index = np.array([[position(p_rows, p_ptr, min(i, j), max(i, j)) for j in range(nb)]
                        for i in range(nb)], dtype=np.int64)
    A_rows = list(range(rows["lane_upper"].start, rows["lane_upper"].stop)) \
        + list(range(rows["rate"].start, rows["rate"].stop))
    A_index = np.array([[position(a_rows, a_ptr, r, c) for c in range(nb)] for r in A_rows],
                       dtype=np.int64)
    torque = np.arange(rows["torque"].start, rows["torque"].stop)
    rate = np.arange(rows["rate"].start, rows["rate"].stop)
    upper = np.concatenate([torque, np.arange(rows["lane_upper"].start,
                                              rows["lane_upper"].stop), rate])
    lower = np.concatenate([torque, np.arange(rows["lane_lower"].start,
                                              rows["lane_lower"].stop), rate])
    soft = np.zeros(upper.size, dtype=bool)
    soft[nb:nb + N] = True
    return DAQPLayout(n=nb, m=int(upper.size), ms=nb, H_index=H_index, A_index=A_index,
                      upper_rows=upper, lower_rows=lower, soft=soft)


def _gather(values: np.ndarray, index: np.ndarray) -> np.ndarray:
    out = np.where(index >= 0, values[np.maximum(index, 0)], 0.0)
    return np.ascontiguousarray(out, dtype=float)


class DAQPSolver:
    """DAQP on the condensed QP with soft lane rows; warm-started from its working set.

    The workspace is set up at the first solve (DAQP needs the bounds to build its
    working set), with the matrices of the latest :meth:`set_matrices`; afterwards
    matrices and vectors are updated in place (``daqp.Model.update``), in the order the
    generated C step calls ``daqp_update_ldp``. A non-finite solution sets the workspace
    up again at the next solve.
    """

    name = "daqp"

    def __init__(self, formulation: QPFormulation, settings: MPCSettings) -> None:
        self.formulation = formulation
        self.settings = settings
        self.layout = daqp_layout(formulation)
        lay = self.layout
        self.rho = np.where(lay.soft, 1.0 / (2.0 * settings.limits.lane_penalty_quad)
                            if settings.limits.lane_penalty_quad > 0 else 0.0, 0.0)
        self.w = np.where(lay.soft, settings.limits.lane_penalty, 0.0)
        self.sense = np.where(lay.soft, DAQP_SOFT, 0).astype(np.intc)
        self.reset()

    def reset(self) -> None:
        """Forget the workspace and its working set."""
        self.model = None
        self._H = self._A = None

    def set_matrices(self, P_x: np.ndarray, A_x: np.ndarray) -> bool:
        """New values of ``P`` and ``A`` (gathered into DAQP's dense ``H`` and ``A``);
        ``False`` if DAQP refused them."""
        lay = self.layout
        self._H = _gather(P_x, lay.H_index)
        self._A = _gather(A_x, lay.A_index)
        if self.model is None:
            return True
        return self.model.update(H=self._H, A=self._A) >= 0

    def _setup(self, f_: np.ndarray, bu: np.ndarray, bl: np.ndarray) -> bool:
        import daqp

        model = daqp.Model()
        model.settings = self.settings.qp.daqp.to_daqp()
        flag, _ = model.setup(self._H, f_, self._A, bu, bl, self.sense.copy())
        if flag < 0:
            return False
        # Weights in the units of the rows (DAQP scales them with its normalisation).
        model.soft_weights(rho_l=self.rho, rho_u=self.rho, w_l=self.w, w_u=self.w)
        self.model = model
        return True

    def solve(self, q: np.ndarray, l: np.ndarray, u: np.ndarray) -> QPSolveResult | None:
        """Solve with new vectors; ``None`` if DAQP refused them."""
        lay = self.layout
        f_ = np.ascontiguousarray(q[:lay.n], dtype=float)
        bu = np.ascontiguousarray(u[lay.upper_rows], dtype=float)
        bl = np.ascontiguousarray(l[lay.lower_rows], dtype=float)
        if self.model is None:
            if self._H is None or not self._setup(f_, bu, bl):
                return None
        elif self.model.update(f=f_, bupper=bu, blower=bl) < 0:
            return None
        x, _, exitflag, info = self.model.solve()
        finite = bool(np.all(np.isfinite(x)))
        if not finite:
            self.model = None  # set up again from scratch at the next solve
        status = DAQP_STATUS.get(int(exitflag), QP_STATUS["unsolved"])
        return QPSolveResult(status, int(info["iterations"]), 1e6 * info["solve_time"],
                             x if finite else None, int(exitflag))


def make_solver(formulation: QPFormulation, settings: MPCSettings) -> OSQPSolver | DAQPSolver:
    """The solver ``settings.qp.solver`` names, for ``formulation``."""
    return (DAQPSolver if settings.qp.solver == "daqp" else OSQPSolver)(formulation, settings)
