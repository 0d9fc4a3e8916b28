"""The benchmark's peer: the MPC's own QPs solved by IPOPT through CasADi."""

from __future__ import annotations

import time
from collections.abc import Sequence

import casadi as ca
import numpy as np

from mpc_share.codegen import ReferenceRun
from mpc_share.experiments._scheduling import PAUSE_US, Pinned
from mpc_share.mpc import MAX_SAMPLE_GAP, MEASUREMENTS, NO_QP, QP_ERROR, needs_new_model

__all__ = ["IPOPT_OPTIONS", "PEER_NAME", "ipopt_peer", "qp_sequence"]

PEER_NAME = "casadi-ipopt"
# IPOPT on a QP: constant derivatives declared, quiet. Tolerances at IPOPT's defaults.
IPOPT_OPTIONS = {"ipopt.print_level": 0, "print_time": False, "ipopt.sb": "yes",
                 "ipopt.hessian_constant": "yes", "ipopt.jac_c_constant": "yes",
                 "ipopt.jac_d_constant": "yes", "ipopt.tol": 1e-8,
                 "ipopt.linear_solver": "mumps"}


def qp_sequence(run: ReferenceRun, controller) -> list[tuple[int, tuple, tuple]]:
    """The QP data ``(k, (P_x, A_x), (q, l, u))`` of every step of ``run`` that solved one.

    Rebuilt from the recorded measurements with the controller's own Functions, in the
    order :meth:`SharedControlMPC.solve` evaluates them (estimator, re-discretisation
    when the speed moved more than ``speed_tolerance``, vectors). The samples the
    controller rejected (``qp_status`` 0: the run's injected faults) change nothing, as in
    the controller; after a rejected clock jump the next sample's interval is taken from
    the jumped time, as the controller resynchronises.
    """
    st, f, est_fn = controller.settings, controller.formulation, controller.estimator
    out, est, t_last, t_jump, v_model, model = [], None, None, None, None, None
    gamma_prev, mats = 0.0, None
    for k in range(run.steps):
        meas, t = run.measurements[k], float(run.t[k])
        if int(run.qp_status[k]) == NO_QP:
            if t_last is not None and np.all(np.isfinite(meas)):
                t_jump = t  # (only a clock fault resynchronises; others never matter)
            gamma_prev = float(run.gamma_a[k])
            continue
        if t_last is None:
            h = st.dt
        elif 0.0 < t - t_last <= MAX_SAMPLE_GAP or t_jump is None:
            h = t - t_last
        else:
            h = t - t_jump
        t_last, t_jump = t, None
        v = float(MEASUREMENTS.unpack(meas)["v"])
        if est is None:
            est = np.array(est_fn.init_function(meas)).ravel()
        est_next, x0 = est_fn.function(est, meas, h)
        est = np.array(est_next).ravel()
        if needs_new_model(v_model, v, st):
            v_model = min(max(v, st.v_min), st.v_max)
            model = f.model(v_model)
            mats = tuple(np.array(m).ravel() for m in f.qp_matrices(model))
        vecs = tuple(np.array(m).ravel() for m in f.qp_vectors(
            x0, gamma_prev, run.rho[k], run.theta_far[k], controller.y_max, model))
        if int(run.qp_status[k]) != QP_ERROR:
            out.append((k, mats, vecs))
        gamma_prev = float(run.gamma_a[k])
    return out


def ipopt_peer(controller, qps: Sequence[tuple[int, tuple, tuple]], every: int,
               cores: set[int], realtime: bool = False) -> dict:
    """Solve every ``every``-th QP of ``qps`` with IPOPT; times (µs) and first torques.

    The NLP ``min ½wᵀPw + qᵀw s.t. l ≤ Aw ≤ u`` is built once with ``P``, ``q`` and ``A``
    as parameters (their fixed patterns); each solve is warm-started at the previous
    peer solution. Only the solver call is timed.
    """
    f = controller.formulation
    P_pat = ca.Sparsity(f.n, f.n, f.P_pattern[1].tolist(), f.P_pattern[0].tolist())
    A_pat = ca.Sparsity(f.m, f.n, f.A_pattern[1].tolist(), f.A_pattern[0].tolist())
    w = ca.SX.sym("w", f.n)
    P_x, q, A_x = ca.SX.sym("P_x", P_pat.nnz()), ca.SX.sym("q", f.n), ca.SX.sym("A_x",
                                                                               A_pat.nnz())
    P = ca.SX(P_pat, P_x)
    A = ca.SX(A_pat, A_x)
    # Upper triangle stored: ½wᵀPw = wᵀ(P_u w) − ½ Σ P_ii w_i².
    cost = ca.dot(w, ca.mtimes(P, w)) - 0.5 * ca.dot(ca.diag(P), w * w) + ca.dot(q, w)
    nlp = {"x": w, "p": ca.vertcat(P_x, q, A_x), "f": cost, "g": ca.mtimes(A, w)}
    solver = ca.nlpsol("mpc_peer", "ipopt", nlp, IPOPT_OPTIONS)
    times, first, steps, statuses = [], [], [], []
    w0 = np.zeros(f.n)
    with Pinned(cores, realtime):
        for k, (Px, Ax), (qv, lv, uv) in qps[::every]:
            p = np.concatenate([Px, qv, Ax])
            t0 = time.perf_counter()
            sol = solver(x0=w0, p=p, lbg=lv, ubg=uv)
            times.append(1e6 * (time.perf_counter() - t0))
            w0 = np.array(sol["x"]).ravel()
            first.append(float(f.torque_plan(w0)[0]))
            steps.append(k)
            statuses.append(solver.stats()["return_status"])
            time.sleep(PAUSE_US * 1e-6)
    return {"step_us": np.array(times), "gamma_plan0": np.array(first),
            "steps": np.array(steps), "statuses": statuses}
