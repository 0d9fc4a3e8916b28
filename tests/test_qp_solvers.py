"""The QP solvers of the controller: DAQP (soft lane rows, no slack variables) solves the
same QPs as OSQP (slack variables), checked against an independent interior-point solver
(Clarabel) on a recorded closed-loop QP sequence; the solver choice is a setting."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.sparse as sp

from mpc_share.codegen._reference import record_reference_run
from mpc_share.experiments._peer import qp_sequence
from mpc_share.mpc import MPCSettings, QPOptions, SharedControlMPC
from mpc_share.mpc._formulation import OSQP_INFTY
from mpc_share.mpc._solvers import (
    QP_STATUS,
    DAQPSolver,
    OSQPSolver,
    daqp_layout,
    make_solver,
)
from mpc_share.params import ParameterError, load_driver, load_vehicle
from mpc_share.road import load_track

VEHICLE = load_vehicle()
S4 = load_driver("paper:S4")
ARC = load_track("distraction")


@pytest.fixture(scope="module")
def recorded():
    """The QPs of 10 s of the distraction scenario's closed loop (t = 8–18 s: the lane
    rows become active), as the controller built them, and the controller."""
    controller = SharedControlMPC("partner", track=ARC, vehicle=VEHICLE, driver=S4)
    run = record_reference_run(controller, ARC, VEHICLE, S4, duration=18.0,
                               speed=60 / 3.6, dropouts=())
    qps = [qp for qp in qp_sequence(run, controller) if qp[0] >= 200]
    return controller, qps


def _clarabel(f, P_x, A_x, q, lo, up):
    import clarabel

    A = sp.csr_matrix(f.A_matrix(A_x))
    upper, lower = up < 1e20, lo > -1e20
    rows = sp.vstack([A[upper], -A[lower]]).tocsc()
    b = np.concatenate([up[upper], -lo[lower]])
    settings = clarabel.DefaultSettings()
    settings.verbose = False
    settings.tol_gap_abs = settings.tol_gap_rel = settings.tol_feas = 1e-10
    solution = clarabel.DefaultSolver(f.P_matrix(P_x), q, rows, b,
                                      [clarabel.NonnegativeConeT(int(b.size))],
                                      settings).solve()
    assert str(solution.status) == "Solved"
    return np.array(solution.x)


def _sequence(solver, qps):
    """Solve the sequence warm-started as the controller does: plans and iterations."""
    plans, iterations, last = [], [], None
    for _, (P_x, A_x), (q, lo, up) in qps:
        if last is None or not np.array_equal(P_x, last):
            assert solver.set_matrices(P_x, A_x)
            last = P_x
        result = solver.solve(q, np.maximum(lo, -OSQP_INFTY), np.minimum(up, OSQP_INFTY))
        assert result is not None and result.status == QP_STATUS["solved"]
        plans.append(result.x[:solver.formulation.n_torques].copy())
        iterations.append(result.iterations)
    return np.array(plans), np.array(iterations)


def test_daqp_and_osqp_solve_the_same_qps_as_clarabel(recorded):
    controller, qps = recorded
    f, st = controller.formulation, controller.settings
    daqp_plans, daqp_iter = _sequence(DAQPSolver(f, st), qps)
    osqp_plans, _ = _sequence(OSQPSolver(f, st.replace(qp=QPOptions(solver="osqp"))), qps)
    nb = f.n_torques
    for i in range(0, len(qps), 25):
        _, (P_x, A_x), (q, lo, up) = qps[i]
        truth = _clarabel(f, P_x, A_x, q, lo, up)[:nb]
        # DAQP is exact to its primal tolerance; OSQP stops at eps 1e-3.
        np.testing.assert_allclose(daqp_plans[i], truth, atol=1e-5)
        np.testing.assert_allclose(osqp_plans[i], truth, atol=0.1)
    assert np.max(np.abs(daqp_plans - osqp_plans)) < 0.1
    assert daqp_iter.max() <= st.qp.daqp.iter_limit


def test_daqp_layout_gathers_the_condensed_qp(recorded):
    """The dense DAQP data are the torque block of P, the lane and rate rows of A and the
    matching bounds: the soft QP has the slack QP's torques (Clarabel on both)."""
    controller, qps = recorded
    f = controller.formulation
    lay = daqp_layout(f)
    assert (lay.n, lay.m, lay.ms) == (10, 70, 10) and lay.soft.sum() == f.horizon
    _, (P_x, A_x), _ = qps[0]
    P = f.P_matrix(P_x).toarray()
    H = np.where(lay.H_index >= 0, P_x[np.maximum(lay.H_index, 0)], 0.0)
    np.testing.assert_array_equal(H, np.triu(P[:10, :10]) + np.triu(P[:10, :10], 1).T)
    A = f.A_matrix(A_x).toarray()
    A_d = np.where(lay.A_index >= 0, A_x[np.maximum(lay.A_index, 0)], 0.0)
    rows = f.row_blocks
    np.testing.assert_array_equal(A_d, np.vstack([A[rows["lane_upper"], :10],
                                                  A[rows["rate"], :10]]))


def test_solver_is_a_setting():
    assert MPCSettings().qp.solver == "daqp"
    assert MPCSettings.from_mapping({"qp": {"solver": "osqp"}}).qp.solver == "osqp"
    assert MPCSettings.from_mapping({"qp": {"daqp": {"iter_limit": 7}}}).qp.daqp.iter_limit == 7
    with pytest.raises(ParameterError, match="solver"):
        QPOptions(solver="gurobi")
    with pytest.raises(ParameterError, match="condensed"):
        QPOptions(structure="sparse")
    with pytest.raises(ParameterError, match="iter_limit"):
        MPCSettings.from_mapping({"qp": {"daqp": {"iter_limit": 0}}})
    f = SharedControlMPC("partner", track=ARC, vehicle=VEHICLE, driver=S4).formulation
    assert isinstance(make_solver(f, MPCSettings()), DAQPSolver)
    assert isinstance(make_solver(f, MPCSettings(qp=QPOptions(solver="osqp"))), OSQPSolver)
