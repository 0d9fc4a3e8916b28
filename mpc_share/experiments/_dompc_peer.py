"""The benchmark's do-mpc peer: the MPC's own QPs posed through do-mpc's MPC class.

do-mpc formulates an MPC from a model, a cost and constraints and solves it with IPOPT
through CasADi. Here its model has the QP's decision vector ``w`` as its input (one
stage, ``n_horizon = 1``) and the QP data of each step as time-varying parameters (the
nonzeros of ``P`` and ``A`` in their fixed patterns, ``q``, the finite sides of ``l`` and
``u``); its stage cost is ``½wᵀPw + qᵀw`` and its nonlinear constraints ``Aw ≤ u`` and
``l ≤ Aw``: the same QP as the controller's, solved by ``MPC.make_step``. ``make_step``
is what a do-mpc user calls each control period, so it is what is timed (its IPOPT
solve, warm-started at its previous solution, and do-mpc's bookkeeping).
"""

from __future__ import annotations

import time
import warnings
from collections.abc import Iterator, Sequence
from contextlib import contextmanager

import casadi as ca
import numpy as np

from mpc_share.experiments._scheduling import PAUSE_US, Pinned

__all__ = ["DOMPC_PEER_NAME", "DOMPC_IPOPT_OPTIONS", "dompc_peer", "dompc_missing"]

DOMPC_PEER_NAME = "do-mpc"
DOMPC_IPOPT_OPTIONS = {"ipopt.print_level": 0, "print_time": False, "ipopt.sb": "yes",
                       "ipopt.tol": 1e-8, "ipopt.linear_solver": "mumps"}


@contextmanager
def _dompc_quiet() -> Iterator[None]:
    """do-mpc applies numpy functions to CasADi values (in its set-up), which this CasADi
    notes once as a FutureWarning about its legacy behaviour (the behaviour do-mpc
    expects): not the user's to act on, so not printed."""
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=r"\s*casadi: a numpy function",
                                category=FutureWarning)
        yield


def _import_dompc():
    with warnings.catch_warnings():  # do-mpc warns about its optional extras on import
        warnings.simplefilter("ignore")
        import do_mpc
    return do_mpc


def dompc_missing() -> str | None:
    """Why the do-mpc peer cannot run here (one line), or ``None`` when it can.

    do-mpc is an optional extra (``mpc-share[peer]``): without it the benchmark times
    the other implementations and says which peer it skipped.
    """
    try:
        _import_dompc()
    except ImportError as exc:
        if exc.name not in (None, "do_mpc"):  # do-mpc there, one of its own imports not
            return f"do-mpc cannot be imported (it needs {exc.name})"
        return "do-mpc is not installed (pip install 'mpc-share[peer]')"
    return None


def _build(f, has_l: np.ndarray, has_u: np.ndarray):
    """do-mpc's MPC of the QP of ``f`` and the dict its time-varying parameters come from."""
    do_mpc = _import_dompc()
    n, m = f.n, f.m
    model = do_mpc.model.Model("discrete", "SX")
    model.set_variable("_x", "x_dummy", shape=(1, 1))  # do-mpc needs a state
    w = model.set_variable("_u", "w", shape=(n, 1))
    P_x = model.set_variable("_tvp", "P_x", shape=(int(f.P_pattern[0].size), 1))
    A_x = model.set_variable("_tvp", "A_x", shape=(int(f.A_pattern[0].size), 1))
    q = model.set_variable("_tvp", "q", shape=(n, 1))
    lo = model.set_variable("_tvp", "l", shape=(int(has_l.sum()), 1))
    up = model.set_variable("_tvp", "u", shape=(int(has_u.sum()), 1))
    P = ca.SX(ca.Sparsity(n, n, f.P_pattern[1].tolist(), f.P_pattern[0].tolist()), P_x)
    A = ca.SX(ca.Sparsity(m, n, f.A_pattern[1].tolist(), f.A_pattern[0].tolist()), A_x)
    # Upper triangle stored: ½wᵀPw = wᵀ(P_u w) − ½ Σ P_ii w_i².
    model.set_expression("cost", ca.dot(w, ca.mtimes(P, w))
                         - 0.5 * ca.dot(ca.diag(P), w * w) + ca.dot(q, w))
    Aw = ca.mtimes(A, w)
    model.set_expression("upper", Aw[np.flatnonzero(has_u).tolist()] - up)
    model.set_expression("lower", lo - Aw[np.flatnonzero(has_l).tolist()])
    model.set_rhs("x_dummy", model.x["x_dummy"])
    model.setup()
    mpc = do_mpc.controller.MPC(model)
    mpc.settings.n_horizon = 1
    mpc.settings.t_step = f.settings.dt
    mpc.settings.store_full_solution = False
    mpc.settings.nlpsol_opts = dict(DOMPC_IPOPT_OPTIONS)
    mpc.set_objective(lterm=model.aux["cost"], mterm=ca.DM(0))
    mpc.set_rterm(w=0.0)
    mpc.set_nl_cons("upper", model.aux["upper"], ub=0.0)
    mpc.set_nl_cons("lower", model.aux["lower"], ub=0.0)
    template = mpc.get_tvp_template()
    current: dict[str, np.ndarray] = {}

    def tvp_fun(t_now: float):
        for k in range(mpc.settings.n_horizon + 1):
            for name, value in current.items():
                template["_tvp", k, name] = value
        return template

    return mpc, current, tvp_fun


def dompc_peer(controller, qps: Sequence[tuple[int, tuple, tuple]], every: int,
               cores: set[int], realtime: bool = False) -> dict:
    """Solve every ``every``-th QP of ``qps`` through do-mpc; times (µs) and first torques.

    The first ``make_step`` (do-mpc's initial guess, IPOPT's first solve from zero) is
    timed but reported apart (``first_step_us``), as the Python controller's set-up step
    is: a controller pays it once.
    """
    f = controller.formulation
    _, _, (_, l0, u0) = qps[0]
    has_l, has_u = l0 > -1e20, u0 < 1e20  # which sides are finite is fixed by the rows
    times, first, steps, statuses = [], [], [], []
    x_dummy = np.zeros((1, 1))
    with _dompc_quiet():
        mpc, current, tvp_fun = _build(f, has_l, has_u)

        def load(qp) -> None:
            _, (P_x, A_x), (q, lo, up) = qp
            current.update(P_x=P_x, A_x=A_x, q=q, l=lo[has_l], u=up[has_u])

        load(qps[0])
        mpc.set_tvp_fun(tvp_fun)
        mpc.setup()
        mpc.set_initial_guess()  # zeros, do-mpc's default: said explicitly, it does not warn
        with Pinned(cores, realtime):
            for qp in qps[::every]:
                load(qp)
                t0 = time.perf_counter()
                w = np.ravel(mpc.make_step(x_dummy))
                times.append(1e6 * (time.perf_counter() - t0))
                first.append(float(f.torque_plan(w)[0]))
                steps.append(qp[0])
                statuses.append(mpc.solver_stats["return_status"])
                time.sleep(PAUSE_US * 1e-6)
    return {"step_us": np.array(times[1:]), "first_step_us": float(times[0]),
            "gamma_plan0": np.array(first), "steps": np.array(steps), "statuses": statuses}
