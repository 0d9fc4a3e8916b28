"""``mpc_qp_vectors`` of the condensed QP as short loops (CasADi MX) instead of one SX graph.

The vectors ``(q, l, u)`` of the condensed transcription (:mod:`~mpc_share.mpc._formulation`)
are affine in the step data; written as one SX expression, every scalar operation of the
Markov sums becomes a line of generated C (hundreds of kilobytes of straight-line code run
every step, whose instruction-cache misses dominate the step of a periodic task). Here the
same numbers come from three recurrences over the horizon: one step of each is a small
SX Function of the model matrices (a kernel of a few hundred operations, straight-line C
of a few kilobytes), called along the horizon by an MX Function. Python evaluates the same
Functions (CasADi's virtual machine), so Python and C still compute alike. (Writing the
steps as MX matrix products instead, ``casadi_mtimes`` loops, made twice the instructions
and sixty times the data-cache misses of these kernels.)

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

from mpc_share.dynamics import DVR_STATES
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
    torque = st.limits.gamma_a_max * ca.DM.ones(n_t)
    lower = ca.vertcat(-inf * ones, -y_max * ones - lane_offset, ca.DM.zeros(N),
                       -torque - torque_offset, -rate - rate_offset)
    upper = ca.vertcat(y_max * ones - lane_offset, inf * ones, inf * ones,
                       torque - torque_offset, rate - rate_offset)
    return lower, upper


def _exogenous(names: tuple[str, ...], rows: dict[str, ca.MX]) -> ca.MX:
    """``[e_0 … e_{N−1}]`` (one row per name) from the previewed rows."""
    return ca.vertcat(*(rows[name] for name in names))


STEPS_PER_CALL = 1
"""Horizon steps per kernel call: straight-line code for this many steps (a few kB per
kernel and step) against one call per group, which CasADi's virtual machine pays for in
Python on every call. One step per call gives the smallest C and the fewest
instructions per step; more steps per call make the Python evaluation cheaper but the C
larger, with more instruction-cache misses (``benchmarks/mpc_step_timing.py``)."""


class _Kernels:
    """The steps of each recurrence as small SX Functions of the model matrices (their
    entries as inputs, in the patterns of the model), for a group of steps; cached by
    kind and group size."""

    def __init__(self, pb, patterns: dict[str, ca.Sparsity], C: ca.SX) -> None:
        self.pb, self.C = pb, C
        self.sym = {name: ca.SX.sym(name, pattern) for name, pattern in patterns.items()}
        self._cache: dict[tuple, ca.Function] = {}

    def forward(self, count: int, terminal: bool) -> ca.Function:
        """``(x, E, gamma_d, Ad, B_exo, W, W_T) -> (x, lane, mu)`` over ``count`` steps of
        the free response; ``terminal``: the last of them is step ``N`` (weight ``W_T``)."""
        key = ("forward", count, terminal)
        if key not in self._cache:
            pb, C, sym = self.pb, self.C, self.sym
            nx = pb.nz - 1
            x0 = x = ca.SX.sym("x", nx)
            E = ca.SX.sym("E", pb.B_exo.shape[1], count)
            gamma_d = ca.SX.sym("gamma_d", 1, count)
            c_dir = ca.DM.zeros(C.shape[0])
            c_dir[pb.row_gamma] = pb.c_gamma
            lane, mu = [], []
            for i in range(count):
                x = ca.mtimes(sym["Ad"], x) + ca.mtimes(sym["B_exo"], E[:, i])
                outputs = ca.mtimes(C[:, :nx], x)
                W = sym["W_T"] if terminal and i == count - 1 else sym["W"]
                mu.append(ca.mtimes(C.T, ca.mtimes(W, outputs) + c_dir * gamma_d[i]))
                lane.append(outputs[pb.row_y])
            self._cache[key] = ca.Function(
                f"mpc_qp_forward{count}{'_terminal' if terminal else ''}",
                [x0, E, gamma_d, sym["Ad"], sym["B_exo"], sym["W"], sym["W_T"]],
                [x, ca.vertcat(*lane), ca.horzcat(*mu)])
        return self._cache[key]

    def adjoint(self, count: int, mu_pattern: ca.Sparsity) -> ca.Function:
        """``(lambda, mu, A_bar_T, B_bar) -> (lambda, q_du)`` over ``count`` steps, backwards;
        ``mu`` in the pattern the forward kernel returns (no densifying copy between)."""
        key = ("adjoint", count, mu_pattern.serialize())
        if key not in self._cache:
            nz, sym = self.pb.nz, self.sym
            lam0 = lam = ca.SX.sym("lam", nz)
            mu = ca.SX.sym("mu", mu_pattern)
            q = [None] * count
            for i in range(count - 1, -1, -1):
                lam = ca.mtimes(sym["A_bar_T"], lam) + mu[:, i]
                q[i] = 2 * ca.dot(sym["B_bar"], lam)
            self._cache[key] = ca.Function(f"mpc_qp_adjoint{count}_{len(self._cache)}",
                                           [lam0, mu, sym["A_bar_T"], sym["B_bar"]],
                                           [lam, ca.vertcat(*q)])
        return self._cache[key]

    def solo(self, count: int) -> ca.Function:
        """``(x, E, Ad_solo, B_solo) -> (x, gamma_d)``: the driver alone, ``count`` steps."""
        key = ("solo", count)
        if key not in self._cache:
            sym = self.sym
            x0 = x = DVR_STATES.sym("x")
            E = ca.SX.sym("E", self.pb.solo[1].shape[1], count)
            gamma_d = []
            for i in range(count):
                x = ca.mtimes(sym["Ad_solo"], x) + ca.mtimes(sym["B_solo"], E[:, i])
                gamma_d.append(x[DVR_STATES.slot("gamma_d")])
            self._cache[key] = ca.Function(f"mpc_qp_solo{count}",
                                           [x0, E, sym["Ad_solo"], sym["B_solo"]],
                                           [x, ca.horzcat(*gamma_d)])
        return self._cache[key]


def _groups(N: int) -> list[tuple[int, int]]:
    """``(start, count)`` of the groups of :data:`STEPS_PER_CALL` steps over the horizon."""
    return [(k, min(STEPS_PER_CALL, N - k)) for k in range(0, N, STEPS_PER_CALL)]


def _split(matrix: ca.MX, N: int) -> list[ca.MX]:
    """The column groups of ``matrix`` (``N`` columns), dense, one split node."""
    offsets = [k for k, _ in _groups(N)] + [N]
    return ca.horzsplit(matrix if matrix.is_dense() else ca.densify(matrix), offsets)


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
    # The model-dependent matrices of the loops, from the model vector: selections only
    # (a few hundred assignments), one call per step.
    mats = {"Ad": pb.A_bar[:nx, :nx], "B_exo": pb.B_exo, "A_bar_T": pb.A_bar.T,
            "B_bar": pb.B_bar, "W": ca.SX(pb.W), "W_T": ca.SX(pb.W_T)}
    if pb.solo is not None:
        mats["Ad_solo"], mats["B_solo"] = pb.solo[0], pb.solo[1]
    unpack = ca.Function("mpc_qp_step_matrices", [model], list(mats.values()), ["model"],
                         list(mats))
    kernels = _Kernels(pb, {name: value.sparsity() for name, value in mats.items()}, C)

    names = ["x0", "gamma_a_prev", "rho", "theta_far", "y_max", "model"]
    x0, gamma_prev = DVR_STATES.sym("x0", ca.MX), ca.MX.sym("gamma_a_prev")
    rho, theta_far = ca.MX.sym("rho", N), ca.MX.sym("theta_far", N)
    y_max, model_in = ca.MX.sym("y_max"), ca.MX.sym("model", model.numel())
    m = dict(zip(mats, unpack(model_in), strict=True))
    product = Products()

    rows = {"rho": rho.T, "theta_far": theta_far.T}
    gamma_d_next = ca.MX(ca.DM.zeros(1, N))  # driver torque at the ends of the intervals
    if "gamma_d" in pb.exo_names:
        measured = x0[DVR_STATES.slot("gamma_d")]
        if pb.solo is None:  # the measured torque held
            gamma_d_next = rows["gamma_d"] = ca.repmat(measured, 1, N)
        else:  # the driver alone on the previewed road, mean of each interval's ends
            x, parts = x0, []
            for (_, count), E in zip(_groups(N), _split(_exogenous(pb.solo[2], rows), N),
                                     strict=True):
                x, gamma_d = kernels.solo(count)(x, E, m["Ad_solo"], m["B_solo"])
                parts.append(gamma_d)
            gamma_d_next = ca.horzcat(*parts)
            ends = ca.horzcat(measured, gamma_d_next)
            rows["gamma_d"] = 0.5 * (ends[:, :N] + ends[:, 1:])

    # 1–2. Free response with zero torque from now on, its lane offsets and gradients.
    x, lane, mu = x0[list(pb.x_index)], [], []
    groups = _groups(N)
    for (k, count), E, gamma_d in zip(groups, _split(_exogenous(pb.exo_names, rows), N),
                                      _split(gamma_d_next, N), strict=True):
        step = kernels.forward(count, terminal=k + count == N)
        x, lane_k, mu_k = step(x, E, gamma_d, m["Ad"], m["B_exo"], m["W"], m["W_T"])
        lane.append(lane_k)
        mu.append(mu_k)
    lane_offset = ca.vertcat(*lane)
    # 3. Adjoint recurrence, backwards.
    lam, q_du = ca.MX(ca.DM.zeros(nz)), [None] * len(groups)
    for g in range(len(groups) - 1, -1, -1):
        step = kernels.adjoint(groups[g][1], mu[g].sparsity())
        lam, q_du[g] = step(lam, mu[g], m["A_bar_T"], m["B_bar"])
    q_du = ca.vertcat(*q_du)
    first = np.zeros(N)
    first[0] = 2 * st.weights.r_rate / dt**2
    q_du = q_du - ca.DM(first) * gamma_prev

    # du = D·gamma_a − e_0·gamma_a_prev and gamma_a = T·g, as in the SX form.
    DT, starts = torque_map(N, st.torque_moves)
    nb = starts.size
    q = ca.vertcat(product(ca.DM(ca.sparsify(ca.DM(DT.T))), q_du),
                   st.limits.lane_penalty * ca.DM.ones(N))
    rate_first = ca.DM.zeros(nb)
    rate_first[0] = 1
    lower, upper = _bounds(st, y_max, N, lane_offset, ca.MX(nb, 1), -rate_first * gamma_prev)
    return ca.Function("mpc_qp_vectors", [x0, gamma_prev, rho, theta_far, y_max, model_in],
                       [q, lower, upper], names, ["q", "l", "u"])
