"""``mpc_qp_vectors`` of the condensed QP as short loops (CasADi MX) instead of one SX graph.

The vectors ``(q, l, u)`` of the condensed transcription (:mod:`~mpc_share.mpc._formulation`)
are affine in the step data; written as one SX expression, every scalar operation of the
Markov sums becomes a line of generated C (hundreds of kilobytes of straight-line code run
every step, whose instruction-cache misses dominate the step of a periodic task). Here the
same numbers come from three recurrences over the horizon on small dense matrices, each a
``casadi_mtimes`` loop in C and the same routine in CasADi's virtual machine, so Python and
C still compute alike:

1. the free response of the prediction model with the assist torque at zero from now on,
   ``x_{k+1} = Ad x_k + B_exo e_k`` from the measured state (``k = 0 … N−1``);
2. the lane offsets ``y_cg,k`` of that response and the output gradients
   ``mu_k = Cᵀ(W_k C z_{k+1} + c_k)`` with ``z = (x, 0)``;
3. the adjoint ``lambda_{N−1} = mu_{N−1}``, ``lambda_j = Āᵀ lambda_{j+1} + mu_j``, whose
   projections ``2 B̄ᵀ lambda_j = 2 Σ_{k ≥ j} M_{k−j}ᵀ (W_k F_k + c_k)`` are the gradient in
   the increments.

Starting the free response from zero torque instead of ``gamma_a_prev`` is the
``−P_du[:, 0]·gamma_a_prev`` and ``−G_y[:, 0]·gamma_a_prev`` terms of the SX form folded
in (by linearity: ``z_1 = Ā z_0 − B̄ gamma_a_prev + Ē e_0`` has a zero torque entry); what
remains of them is the rate cost of the first increment, ``2 r_rate/dt²·gamma_a_prev``.
With the driver-alone forecast (``disturbance``, ``forecast = "model"``) a fourth
recurrence, the DVR model from ``x0`` with ``gamma_a = 0``, gives the driver torque first.
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from mpc_share.mpc._mx import Products
from mpc_share.mpc._settings import MPCSettings
from mpc_share.mpc._step_matrices import torque_map

__all__ = ["condensed_vectors"]

OSQP_INFTY = 1e30  # OSQP's infinity: bounds at or beyond it are treated as absent


def _bounds(st: MPCSettings, y_max: ca.SX, N: int, lane_offset: ca.SX, torque_offset: ca.SX,
            rate_offset: ca.SX, rate_open: ca.DM | None = None):
    """Lower and upper bounds of the rows lane_upper, lane_lower, slack, torque, rate.

    The offsets are the parts of ``y_cg`` (N), ``gamma_a`` and ``du`` (one per torque
    row, one per rate row) that do not depend on the decision vector (free response,
    previous torque). ``rate_open`` (one per rate row, default all 1) is 1 where the
    torque may move and 0 where a rate row holds it (inside a move-blocking block).
    """
    inf, ones = OSQP_INFTY, ca.DM.ones(N)
    n_t, n_r = torque_offset.shape[0], rate_offset.shape[0]
    rate = st.rate_step * (ca.DM.ones(n_r) if rate_open is None else rate_open)
    lower = ca.vertcat(-inf * ones, -y_max * ones - lane_offset, ca.DM.zeros(N),
                       -st.gamma_a_max * ca.DM.ones(n_t) - torque_offset, -rate - rate_offset)
    upper = ca.vertcat(y_max * ones - lane_offset, inf * ones, inf * ones,
                       st.gamma_a_max * ca.DM.ones(n_t) - torque_offset, rate - rate_offset)
    return lower, upper


def _columns(matrix: ca.MX, count: int) -> list[ca.MX]:
    """The ``count`` columns of ``matrix``, dense (one split node, not ``count`` slices).

    Dense because ``mac(A, x, z)`` keeps the pattern of ``z``: a structural zero of a
    column (a state no cost or input reaches directly) would drop that entry of the sum.
    """
    return ca.horzsplit(ca.densify(matrix), list(range(count + 1)))


def _free_response(Ad: ca.MX, drive: ca.MX, x: ca.MX, N: int) -> ca.MX:
    """``[x_1 … x_N]`` of ``x_{k+1} = Ad x_k + drive[:, k]`` from ``x_0 = x``."""
    states = []
    for column in _columns(drive, N):
        x = ca.mac(Ad, x, column)
        states.append(x)
    return ca.horzcat(*states)


def _exogenous(names: tuple[str, ...], rows: dict[str, ca.MX]) -> ca.MX:
    """``[e_0 … e_{N−1}]`` (one row per name) from the previewed rows."""
    return ca.vertcat(*(rows[name] for name in names))


def condensed_vectors(pb, st: MPCSettings, model: ca.SX) -> ca.Function:
    """``mpc_qp_vectors(x0, gamma_a_prev, rho, theta_far, y_max, model) -> (q, l, u)``.

    Parameters
    ----------
    pb : _Problem
        The problem of :func:`~mpc_share.mpc._formulation._problem` (its matrices are SX
        in the symbols of ``model``).
    st : MPCSettings
        Settings (horizon, weights, limits, move blocking).
    model : casadi.SX
        The symbols of the ``model`` vector, in its order.

    Returns
    -------
    casadi.Function
        An MX Function with the inputs and outputs of the SX form (same sizes and units:
        ``x0`` DVR state SI, ``gamma_a_prev`` N·m, ``rho`` 1/m, ``theta_far`` rad,
        ``y_max`` m); equal to it to rounding.
    """
    N, nz, dt = pb.N, pb.nz, st.dt
    nx = nz - 1
    C = ca.SX(pb.C_out)
    Q, Q_T = (ca.mtimes(C.T, ca.mtimes(W, C)) for W in (pb.W, pb.W_T))
    # The model-dependent matrices of the loops, from the model vector: selections and
    # products with constants only (a few hundred assignments), one call per step.
    mats = {"Ad": pb.A_bar[:nx, :nx], "B_exo": pb.B_exo, "A_bar_T": pb.A_bar.T,
            "B_bar_T": pb.B_bar.T, "Q": Q[:, :nx], "Q_T": Q_T[:, :nx],
            "c_y": C[pb.row_y, :nx], "c_gamma": pb.c_gamma * C[pb.row_gamma, :].T}
    if pb.solo is not None:
        mats["Ad_solo"], mats["B_solo"] = pb.solo[0], pb.solo[1]
    unpack = ca.Function("mpc_qp_step_matrices", [model], list(mats.values()), ["model"],
                         list(mats))

    names = ["x0", "gamma_a_prev", "rho", "theta_far", "y_max", "model"]
    x0, gamma_prev = ca.MX.sym("x0", 9), ca.MX.sym("gamma_a_prev")
    rho, theta_far = ca.MX.sym("rho", N), ca.MX.sym("theta_far", N)
    y_max, model_in = ca.MX.sym("y_max"), ca.MX.sym("model", model.numel())
    m = dict(zip(mats, unpack(model_in), strict=True))
    product = Products()

    rows = {"rho": rho.T, "theta_far": theta_far.T}
    gamma_d_next = None  # driver torque at the ends of the intervals, k = 1 … N
    if "gamma_d" in pb.exo_names:
        from mpc_share.dynamics._model import DVR_STATES

        i_gd = DVR_STATES.slot("gamma_d")
        measured = x0[i_gd]
        if pb.solo is None:  # the measured torque held
            rows["gamma_d"] = ca.repmat(measured, 1, N)
            gamma_d_next = rows["gamma_d"]
        else:  # the driver alone on the previewed road, mean of each interval's ends
            drive = product(m["B_solo"], _exogenous(pb.solo[2], rows))
            gamma_d_next = _free_response(m["Ad_solo"], drive, x0, N)[i_gd, :]
            ends = ca.horzcat(measured, gamma_d_next)
            rows["gamma_d"] = 0.5 * (ends[:, :N] + ends[:, 1:])

    # 1. Free response with zero torque from now on.
    x_start = x0[list(pb.x_index)]
    X = _free_response(m["Ad"], product(m["B_exo"], _exogenous(pb.exo_names, rows)),
                       x_start, N)
    # 2. Lane offsets and output gradients.
    lane_offset = product(m["c_y"], X).T
    mu = product(m["Q"], X[:, :N - 1])
    mu_last = product(m["Q_T"], X[:, N - 1])
    if gamma_d_next is not None and pb.c_gamma != 0.0:
        mu = mu + product(m["c_gamma"], gamma_d_next[:, :N - 1])
        mu_last = mu_last + m["c_gamma"] * gamma_d_next[:, N - 1]
    # 3. Adjoint recurrence, backwards.
    lam, adjoint = mu_last, [mu_last]
    for column in reversed(_columns(mu, N - 1)):
        lam = ca.mac(m["A_bar_T"], lam, column)
        adjoint.append(lam)
    q_du = 2 * product(m["B_bar_T"], ca.horzcat(*reversed(adjoint))).T
    first = np.zeros(N)
    first[0] = 2 * st.r_rate / dt**2
    q_du = q_du - ca.DM(first) * gamma_prev

    # du = D·gamma_a − e_0·gamma_a_prev and gamma_a = T·g, as in the SX form.
    DT, starts = torque_map(N, st.torque_moves)
    nb = starts.size
    q = ca.vertcat(product(ca.DM(ca.sparsify(ca.DM(DT.T))), q_du),
                   st.lane_penalty * ca.DM.ones(N))
    rate_first = ca.DM.zeros(nb)
    rate_first[0] = 1
    lower, upper = _bounds(st, y_max, N, lane_offset, ca.MX(nb, 1), -rate_first * gamma_prev)
    return ca.Function("mpc_qp_vectors", [x0, gamma_prev, rho, theta_far, y_max, model_in],
                       [q, lower, upper], names, ["q", "l", "u"])
