"""Shared-control MPC as a QP with a fixed sparsity pattern (docs/mpc.md).

What the problem is (:func:`_problem`), how it is transcribed into a QP (``condensed``
or ``sparse``) and which solver runs it (DAQP or OSQP, :mod:`~mpc_share.mpc._solvers`)
are separate. Every number the solver needs comes from three CasADi Functions of numbers
only (vehicle, driver and settings baked in), so Python and generated C compute the same
(for the condensed QP as MX loops over the horizon, :mod:`~mpc_share.mpc._step_vectors`
and :mod:`~mpc_share.mpc._step_matrices`; the SX forms here are their reference):

``mpc_model(v) -> model``
    Exact zero-order-hold discretisation of the prediction model(s) at speed ``v`` (m/s)
    by a Taylor series of order 12 with scaling and squaring (relative error ~1e-13
    against ``scipy.linalg.expm`` over ``v_min…v_max``); ``model`` stacks the nonzeros of
    ``Ad, Bd``. Evaluated when the speed changes.
``mpc_qp_matrices(model) -> (P_x, A_x)``
    Nonzeros of the upper triangle of ``P`` and of ``A`` in their fixed CSC patterns
    (:attr:`QPFormulation.P_pattern`, :attr:`QPFormulation.A_pattern`). Evaluated when
    the speed changes.
``mpc_qp_vectors(x0, gamma_a_prev, rho, theta_far, y_max, model) -> (q, l, u)``
    From the estimated DVR state ``x0`` (9, SI), the assist torque applied over the last
    period (N·m), the previewed curvature ``rho[N]`` (1/m) and far angle
    ``theta_far[N]`` (rad) at the middle of each prediction interval and the lane bound
    ``y_max`` (m). Evaluated every step.

The problem. Augmented state ``z = (x, gamma_a)`` (``gamma_a`` is the torque applied
over the interval ending at ``z``), input ``du_k`` (torque increment per step, N·m),
``z_{k+1} = Ā z_k + B̄ du_k + Ē e_k`` with exogenous inputs ``e_k``. Cost over ``k = 1…N``
of ``q_y·y_cg² + q_psi·psi_L²`` (times ``terminal_factor`` at ``k = N``),
``w_share·(gamma_a − alpha2·gamma_d)² + r_gamma·gamma_a²``, plus
``r_rate·(du/dt)²`` and ``lane_penalty·s + lane_penalty_quad·s²`` for lane slacks
``s_k ≥ 0``. Constraints:
``−y_max − s_k ≤ y_cg,k ≤ y_max + s_k`` (soft, exact L1 penalty, so every QP is
feasible), ``|gamma_a,k| ≤ gamma_a_max``, ``|du_k| ≤ rate_max·dt``.

Modes:

``partner``
    prediction model = DVR (vehicle, column and driver, 9 states); the driver reacts to
    the assist through ``delta``, ``theta_near`` and the ``gamma_a`` term of its NMS.
    Exogenous inputs ``e = (rho, theta_far)``.
``disturbance``
    prediction model = vehicle + column (6 states); the driver torque is exogenous: the
    DVR model run forward from ``x0`` on the previewed road with ``gamma_a = 0`` (the
    driver does not react to the assist), held over each interval as the mean of its end
    values (``forecast = "model"``), or the measured torque held (``forecast = "hold"``).
    ``e = (rho, gamma_d)``.

Move blocking: :mod:`~mpc_share.mpc._blocking`.

Transcriptions:

``condensed`` (default)
    ``w = (g_1 … g_nb, s_1 … s_N)``, ``n = n_b + N``: the states are eliminated
    through the Markov parameters ``M_i = C_o Ā^i B̄`` of the cost outputs, then the
    increments are replaced by the torque component of the augmented state,
    ``du = D·gamma_a − e_0·gamma_a_prev`` (a unimodular change of variables that halves
    OSQP's iterations on the hard steps: in ``du`` the torque cost has a condition number
    ~N²), and the torques by the block torques, ``gamma_a = T·g`` (``T`` is 0/1).
    Rows lane_upper, lane_lower, slack (N each), torque, rate (one per block:
    ``m = 3N + 2n_b``); the rate row of a block is the torque step at its start. ``P``
    (dense upper triangle for the block torques, diagonal for the slacks) and the lane
    rows of ``A`` change with the speed; the other rows are constant.
``sparse``
    ``w = (z_1 … z_N, du_0 … du_{N−1}, s_1 … s_N)``, ``n = N(nz + 2)``; the dynamics are
    equality rows, first; move blocking bounds ``du`` to 0 inside the blocks. ``P`` is
    constant, only ``A`` changes with the speed.

Chosen by measurement (``benchmarks/mpc_step_timing.py``, closed loop on ``meander``;
the figures are in docs/benchmarks.md): with the dynamics as equality rows ADMM must also
converge on them, on a KKT system many times larger, so the sparse QP takes more
iterations, each dearer.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import casadi as ca
import numpy as np
import scipy.sparse as sp

from mpc_share._modes import DISTURBANCE, MPC_MODES, PARTNER
from mpc_share.dynamics import DVR_STATES, SignalLayout, cg_offset
from mpc_share.mpc._blocking import block_map, block_starts
from mpc_share.mpc._prediction import (
    PREDICTION_VIEWS,
    _input_columns,
    _zoh,
    prediction_models,
)
from mpc_share.mpc._settings import STRUCTURES, MPCSettings
from mpc_share.mpc._step_matrices import condensed_matrices
from mpc_share.mpc._step_vectors import OSQP_INFTY, _bounds, condensed_vectors
from mpc_share.params import DriverParams, VehicleParams

__all__ = [
    "MODES",
    "PREDICTION_VIEWS",
    "STRUCTURES",
    "OSQP_INFTY",
    "QPFormulation",
    "build_formulation",
    "qp_functions",
    "prediction_models",
]

MODES = MPC_MODES
# Which prediction model each mode steers with.
_MODE_MODEL = {PARTNER: "dvr", DISTURBANCE: "vehicle"}


@dataclass
class _Problem:
    """Symbolic ingredients shared by both transcriptions (see the module doc)."""

    N: int
    nz: int
    A_bar: ca.SX          # nz × nz
    B_bar: ca.SX          # nz × 1, the response to du
    z0: ca.SX             # initial augmented state
    exo: list[ca.SX]      # Ē e_k, k = 0…N−1 (nz each)
    C_out: ca.SX          # cost outputs o = C_out z
    W: ca.DM              # stage weight on o
    W_T: ca.DM            # weight at k = N
    c_lin: list[ca.SX]    # linear cost on o_k, k = 1…N (zero in partner mode)
    row_y: int            # index of y_cg in o
    row_gamma: int        # index of gamma_a in o
    # How the per-step data enter, for the loop form of the vectors (_step_vectors):
    x_index: tuple[int, ...] = ()   # entries of the DVR state x0 that form x in z0
    B_exo: ca.SX | None = None      # nx × n_e, Ē without its zero gamma_a row
    exo_names: tuple[str, ...] = ()  # what e_k stacks (rho, theta_far or gamma_d)
    solo: tuple[ca.SX, ca.SX, tuple[str, ...]] | None = None  # (Ad, B_exo, names) of the
    #                                 driver-alone DVR forecast, forecast = "model" only
    c_gamma: float = 0.0            # c_k = c_gamma·gamma_d,k+1 on the gamma_a output


def _problem(mode: str, vehicle: VehicleParams, driver: DriverParams, st: MPCSettings,
             params: dict[str, ca.SX], model_sym: dict[str, tuple[ca.SX, ca.SX]]) -> _Problem:
    """The MPC problem of ``mode`` in terms of the symbolic step data and model."""
    N = st.horizon
    x0, gamma_prev, rho, theta_far = (params[k] for k in ("x0", "gamma_a_prev", "rho",
                                                          "theta_far"))
    solo_model = None
    view = PREDICTION_VIEWS[_MODE_MODEL[mode]]
    Ad, Bd = model_sym[_MODE_MODEL[mode]]
    b_gamma, B_exo, exo_names = _input_columns(view, Bd)
    nx = len(view.states)
    measured = DVR_STATES.unpack(x0)
    previewed = [{"rho": rho[k], "theta_far": theta_far[k]} for k in range(N)]
    if mode == PARTNER:
        gamma_d_pred = None
    elif st.forecast == "hold":
        # The measured driver torque held over the horizon.
        gamma_d_pred = [measured["gamma_d"]] * (N + 1)
        for k in range(N):
            previewed[k]["gamma_d"] = measured["gamma_d"]
    else:
        # The driver alone (gamma_a = 0) on the previewed road: its torque over the horizon.
        solo = PREDICTION_VIEWS["dvr"]
        Ad_s, Bd_s = model_sym["dvr"]
        _, B_solo, solo_exo = _input_columns(solo, Bd_s)
        solo_model = (Ad_s, B_solo, solo_exo)
        x_solo, gamma_d_pred = x0, [measured["gamma_d"]]
        for k in range(N):
            e_solo = ca.vertcat(*(previewed[k][n] for n in solo_exo))
            x_solo = ca.mtimes(Ad_s, x_solo) + ca.mtimes(B_solo, e_solo)
            gamma_d_pred.append(DVR_STATES.unpack(x_solo)["gamma_d"])
        for k in range(N):
            previewed[k]["gamma_d"] = 0.5 * (gamma_d_pred[k] + gamma_d_pred[k + 1])
    e = [ca.vertcat(*(previewed[k][n] for n in exo_names)) for k in range(N)]
    z0 = ca.vertcat(view.states.pack(measured), gamma_prev)
    nz = nx + 1
    A_bar = ca.blockcat([[Ad, b_gamma], [ca.SX(1, nx), ca.SX.ones(1, 1)]])
    B_bar = ca.vertcat(b_gamma, 1)
    exo = [ca.vertcat(ca.mtimes(B_exo, ek), 0) for ek in e]

    # Cost outputs o = C_out z: y_cg, psi_L, gamma_a (and gamma_d in partner mode).
    cost_outputs = SignalLayout(("y_cg", "psi_L", "gamma_a")
                                + (("gamma_d",) if mode == PARTNER else ()))
    z_sym = view.states.sym("z")
    z_named = view.states.unpack(z_sym) | {"gamma_a": ca.SX.sym("gamma_a")}
    z_named["y_cg"] = cg_offset(z_named["psi_L"], z_named["y_L"], vehicle.l_s)
    C_out = ca.jacobian(cost_outputs.pack(z_named), ca.vertcat(z_sym, z_named["gamma_a"]))
    o = {name: cost_outputs.slot(name) for name in cost_outputs}
    tracking = [o["y_cg"], o["psi_L"]]
    W = np.zeros((len(cost_outputs), len(cost_outputs)))
    W[tracking, tracking] = st.weights.q_y, st.weights.q_psi
    W_T = W.copy()
    W_T[np.ix_(tracking, tracking)] *= st.weights.terminal_factor
    if mode == PARTNER:
        sharing = np.ix_([o["gamma_a"], o["gamma_d"]], [o["gamma_a"], o["gamma_d"]])
        share = np.array([1.0, -st.alpha2])
        W[sharing] = W_T[sharing] = (st.weights.w_share * np.outer(share, share)
                                     + np.diag([st.weights.r_gamma, 0.0]))
        c_lin = [ca.SX(len(cost_outputs), 1) for _ in range(N)]
    else:
        W[o["gamma_a"], o["gamma_a"]] = W_T[o["gamma_a"], o["gamma_a"]] = (
            st.weights.w_share + st.weights.r_gamma)
        # w_share·(gamma_a − alpha2·gamma_d)² = … − 2·w_share·alpha2·gamma_d·gamma_a + const
        c_lin = [cost_outputs.pack({"gamma_a": -st.weights.w_share * st.alpha2 * gamma_d_pred[k]},
                                   default=0)
                 for k in range(1, N + 1)]
    return _Problem(N=N, nz=nz, A_bar=A_bar, B_bar=B_bar, z0=z0, exo=exo, C_out=C_out,
                    W=ca.DM(W), W_T=ca.DM(W_T), c_lin=c_lin, row_y=o["y_cg"],
                    row_gamma=o["gamma_a"],
                    x_index=tuple(DVR_STATES.slot(name) for name in view.states),
                    B_exo=B_exo, exo_names=exo_names, solo=solo_model,
                    c_gamma=0.0 if mode == PARTNER else -st.weights.w_share * st.alpha2)


def _condensed(pb: _Problem, st: MPCSettings, params: dict[str, ca.SX]):
    """Condensed transcription: ``(P_triu, q, A, l, u)`` as SX in the step data and model."""
    N, dt = pb.N, st.dt
    # Markov parameters of the cost outputs: M_i = C Ā^i B̄, i = 0…N−1.
    markov, col = [], pb.B_bar
    for _ in range(N):
        markov.append(ca.mtimes(pb.C_out, col))
        col = ca.mtimes(pb.A_bar, col)
    # Free response (du = 0): F_k = C z_k, k = 1…N.
    free, z = [], pb.z0
    for k in range(N):
        z = ca.mtimes(pb.A_bar, z) + pb.exo[k]
        free.append(ca.mtimes(pb.C_out, z))
    # In the increments du: P_du[j1, j2] = 2 Σ_{k > j2} M_{k−1−j1}ᵀ W_k M_{k−1−j2}, j1 ≤ j2.
    # With d = j2 − j1 and i = k − 1 − j2 the stage part is a cumulative sum over i of
    # M_{i+d}ᵀ W M_i, so all of P_du costs O(N²) products instead of O(N³).
    WM = [ca.mtimes(pb.W, m) for m in markov]
    WTM = [ca.mtimes(pb.W_T, m) for m in markov]
    P_du = ca.SX(N, N)
    for d in range(N):
        cumulative = [ca.SX(0)]
        for i in range(N - 1 - d):
            cumulative.append(cumulative[-1] + ca.dot(markov[i + d], WM[i]))
        for j2 in range(d, N):
            j1, i_end = j2 - d, N - 1 - j2
            P_du[j1, j2] = 2 * (cumulative[i_end] + ca.dot(markov[i_end + d], WTM[i_end]))
    for j in range(N):
        P_du[j, j] += 2 * st.weights.r_rate / dt**2
    P_du = ca.triu2symm(P_du)
    # q_du,j = 2 Σ_{k > j} M_{k−1−j}ᵀ (W_k F_k + c_k).
    grad = [ca.mtimes(pb.W_T if k == N - 1 else pb.W, free[k]) + pb.c_lin[k] for k in range(N)]
    q_du = ca.vertcat(*[2 * sum(ca.dot(markov[k - j], grad[k]) for k in range(j, N))
                        for j in range(N)])
    # y_cg,k = y_free,k + Σ_j G_y[k, j] du_j.
    G_y = ca.SX(N, N)
    for k in range(N):
        for j in range(k + 1):
            G_y[k, j] = markov[k - j][pb.row_y]
    y_free = ca.vertcat(*[f[pb.row_y] for f in free])

    # Change of variables du = D·gamma_a − e_0·gamma_a_prev: the decision becomes the
    # torque component of the augmented state (better conditioned, see the module doc).
    gamma_prev = params["gamma_a_prev"]
    D = ca.SX(ca.sparsify(ca.DM(np.eye(N) - np.eye(N, k=-1))))
    # Move blocking gamma_a = T·g: g holds one torque per block (T = I without blocking).
    blocks = block_map(N, st.torque_moves)
    starts = block_starts(N, st.torque_moves)
    nb = starts.size
    T_dm = ca.DM(N, nb)
    for k, b in enumerate(blocks):
        T_dm[k, b] = 1
    T = ca.SX(T_dm)
    # Only the first step of a block moves the torque: its rate rows are the others' zeros.
    DT = ca.mtimes(D, T)[starts.tolist(), :]
    first = ca.DM.zeros(nb)
    first[0] = 1
    eye, eye_b = ca.SX.eye(N), ca.SX.eye(nb)
    P_gamma = ca.mtimes(T.T, ca.mtimes(ca.mtimes(D.T, ca.mtimes(P_du, D)), T))
    P = ca.blockcat([[ca.triu(P_gamma), ca.SX(nb, N)],
                     [ca.SX(N, nb), 2 * st.limits.lane_penalty_quad * eye]])
    q = ca.vertcat(ca.mtimes(T.T, ca.mtimes(D.T, q_du - P_du[:, 0] * gamma_prev)),
                   st.limits.lane_penalty * ca.DM.ones(N))
    # Rows: lane_upper, lane_lower (y_cg ∓ s), slack (s), torque (gamma_a), rate (du).
    G = ca.mtimes(ca.mtimes(G_y, D), T)
    A = ca.blockcat([[G, -eye], [G, eye], [ca.SX(N, nb), eye], [eye_b, ca.SX(nb, N)],
                     [DT, ca.SX(nb, N)]])
    lower, upper = _bounds(st, params["y_max"], N, y_free - G_y[:, 0] * gamma_prev,
                           ca.SX(nb, 1), -first * gamma_prev)
    return P, q, A, lower, upper


def _sparse(pb: _Problem, st: MPCSettings, params: dict[str, ca.SX]):
    """Sparse transcription: ``(P_triu, q, A, l, u)`` with the dynamics as equality rows."""
    N, nz = pb.N, pb.nz
    n = N * nz + 2 * N
    w = ca.SX.sym("w", n)
    Z = [w[k * nz:(k + 1) * nz] for k in range(N)]
    du, slack = w[N * nz:N * nz + N], w[N * nz + N:]
    dyn, prev = [], pb.z0
    for k in range(N):
        dyn.append(Z[k] - (ca.mtimes(pb.A_bar, prev) + pb.B_bar * du[k] + pb.exo[k]))
        prev = Z[k]
    outputs = [ca.mtimes(pb.C_out, z) for z in Z]
    cost = (st.weights.r_rate * ca.sumsqr(du / st.dt) + st.limits.lane_penalty * ca.sum1(slack)
            + st.limits.lane_penalty_quad * ca.sumsqr(slack))
    for k, o in enumerate(outputs):
        W = pb.W_T if k == N - 1 else pb.W
        cost += ca.bilin(W, o, o) + 2 * ca.dot(pb.c_lin[k], o)
    ys = ca.vertcat(*[o[pb.row_y] for o in outputs])
    gammas = ca.vertcat(*[o[pb.row_gamma] for o in outputs])
    g = ca.vertcat(*dyn, ys - slack, ys + slack, slack, gammas, du)
    # A quadratic equals ½ wᵀ∇²J w + ∇J(0)ᵀw + J(0): P and q by differentiation.
    H, grad = ca.hessian(cost, w)
    zero = ca.DM.zeros(n)
    g0 = ca.substitute(g, w, zero)
    # Move blocking: the torque moves only at the first step of a block (du = 0 elsewhere).
    moves = ca.DM.zeros(N)
    moves[block_starts(N, st.torque_moves).tolist()] = 1
    lower, upper = _bounds(st, params["y_max"], N, ca.SX(N, 1), ca.SX(N, 1), ca.SX(N, 1),
                           rate_open=moves)
    lower = ca.vertcat(ca.DM.zeros(N * nz), lower) - g0
    upper = ca.vertcat(ca.DM.zeros(N * nz), upper) - g0
    return ca.triu(H), ca.substitute(grad, w, zero), ca.jacobian(g, w), lower, upper


@dataclass(frozen=True)
class QPFormulation:
    """The QP of one MPC mode for one vehicle, driver model and settings.

    ``min ½ wᵀPw + qᵀw  s.t.  l ≤ A w ≤ u`` with fixed CSC patterns for ``P`` (upper
    triangle) and ``A``; values from the CasADi Functions of the module doc.

    Attributes
    ----------
    mode : ``disturbance`` or ``partner``.   structure : ``condensed`` or ``sparse``.
    settings, vehicle, driver : what the Functions were built from.
    nx : prediction-model states (9 partner, 6 disturbance); ``nz = nx + 1``.
    n, m : number of QP variables and constraint rows.
    P_pattern, A_pattern : ``(row indices, column pointers)`` of the CSC patterns.
    model, qp_matrices, qp_vectors : the CasADi Functions.
    squarings : squarings of the discretisation, per model (for the record).
    """

    mode: str
    structure: str
    settings: MPCSettings
    vehicle: VehicleParams
    driver: DriverParams
    nx: int
    n: int
    m: int
    P_pattern: tuple[np.ndarray, np.ndarray]
    A_pattern: tuple[np.ndarray, np.ndarray]
    model: ca.Function
    qp_matrices: ca.Function
    qp_vectors: ca.Function
    squarings: tuple[int, ...]

    @property
    def horizon(self) -> int:
        """Number of prediction steps ``N``."""
        return self.settings.horizon

    @property
    def nz(self) -> int:
        """Augmented state size ``nx + 1`` (prediction states and gamma_a)."""
        return self.nx + 1

    @cached_property
    def slack_slice(self) -> slice:
        """Slice of the QP variables holding the lane slacks ``s_1 … s_N`` (m); they come last."""
        return slice(self.n - self.horizon, self.n)

    @cached_property
    def row_blocks(self) -> dict[str, slice]:
        """Row slices of ``A``: (dynamics,) lane_upper, lane_lower, slack, torque, rate."""
        N = self.horizon
        sizes = [("dynamics", N * self.nz)] if self.structure == "sparse" else []
        nb = self.n_torques if self.structure == "condensed" else N
        sizes += [(name, N) for name in ("lane_upper", "lane_lower", "slack")]
        sizes += [(name, nb) for name in ("torque", "rate")]
        blocks, start = {}, 0
        for name, size in sizes:
            blocks[name] = slice(start, start + size)
            start += size
        return blocks

    def P_matrix(self, P_x: np.ndarray) -> sp.csc_matrix:
        """Upper triangle of ``P`` with values ``P_x`` in the fixed pattern (zeros kept)."""
        return self._csc(P_x, self.P_pattern, (self.n, self.n))

    def A_matrix(self, A_x: np.ndarray) -> sp.csc_matrix:
        """``A`` with values ``A_x`` in the fixed pattern (zeros kept)."""
        return self._csc(A_x, self.A_pattern, (self.m, self.n))

    @staticmethod
    def _csc(values, pattern, shape) -> sp.csc_matrix:
        indices, indptr = pattern
        return sp.csc_matrix((np.asarray(values, dtype=float).ravel(), indices, indptr),
                             shape=shape)

    @property
    def n_torques(self) -> int:
        """Number of torque variables: ``N``, or the blocks of ``settings.torque_moves``."""
        return self.n - self.horizon if self.structure == "condensed" else self.horizon

    @cached_property
    def torque_index(self) -> np.ndarray:
        """Indices in the QP variables of the torques ``gamma_a,0 … gamma_a,N−1`` (N·m).

        With move blocking, the steps of one block share an index.
        """
        if self.structure == "condensed":
            return block_map(self.horizon, self.settings.torque_moves)
        return np.arange(self.horizon) * self.nz + self.nx

    def initial_iterate(self) -> tuple[np.ndarray, np.ndarray]:
        """``(w, y)`` to warm-start the first solve: zero torque, every slack idle.

        The multiplier of an idle slack's ``s ≥ 0`` row is ``−lane_penalty`` (stationarity
        in ``s``); a cold ADMM needs hundreds of iterations to build it up.
        """
        y = np.zeros(self.m)
        y[self.row_blocks["slack"]] = -self.settings.limits.lane_penalty
        return np.zeros(self.n), y

    def torque_plan(self, w: np.ndarray) -> np.ndarray:
        """Assist torques ``gamma_a`` over the horizon (N·m) from a QP solution ``w``."""
        return w[self.torque_index]


def qp_functions(P: ca.SX, q: ca.SX, A: ca.SX, lower: ca.SX, upper: ca.SX,
                 params: dict[str, ca.SX], model: ca.SX):
    """The QP's CasADi Functions and CSC patterns from its symbolic data.

    Returns ``(qp_matrices, qp_vectors, patterns)``: ``mpc_qp_matrices(model) -> (P_x,
    A_x)``, ``mpc_qp_vectors(x0, gamma_a_prev, rho, theta_far, y_max, model) -> (q, l,
    u)`` and the ``(row, colind)`` patterns of ``P`` and ``A``.
    """
    qp_matrices = ca.Function("mpc_qp_matrices", [model],
                              [ca.vertcat(*P.nonzeros()), ca.vertcat(*A.nonzeros())],
                              ["model"], ["P_x", "A_x"])
    names = ["x0", "gamma_a_prev", "rho", "theta_far", "y_max"]
    qp_vectors = ca.Function("mpc_qp_vectors", [params[k] for k in names] + [model],
                             [q, lower, upper], names + ["model"], ["q", "l", "u"])
    patterns = [(np.array(M.sparsity().row(), dtype=np.int64),
                 np.array(M.sparsity().colind(), dtype=np.int64)) for M in (P, A)]
    return qp_matrices, qp_vectors, patterns


def build_formulation(mode: str, vehicle: VehicleParams, driver: DriverParams,
                      settings: MPCSettings | None = None,
                      structure: str | None = None, loops: bool = True) -> QPFormulation:
    """Build the QP of ``mode`` symbolically, once.

    ``structure`` overrides ``settings.qp.structure`` (``condensed`` or ``sparse``).

    Returns a :class:`QPFormulation` whose Functions are plain CasADi Functions of
    numbers only (parameters baked in), ready for ``casadi.CodeGenerator``. With
    ``loops`` (default) ``mpc_model`` and, for the condensed QP, ``mpc_qp_matrices`` and
    ``mpc_qp_vectors`` are MX Functions of short loops over the horizon
    (:mod:`~mpc_share.mpc._step_vectors`, :mod:`~mpc_share.mpc._step_matrices`): a few
    tens of kilobytes of C instead of a megabyte of straight-line code. ``loops=False``
    gives the SX forms every scalar operation of which is one node (the reference the
    loops are tested against; equal to rounding).
    """
    if mode not in MODES:
        raise ValueError(f"mode must be one of {', '.join(MODES)}, got {mode!r}")
    st = settings or MPCSettings()
    structure = structure or st.qp.structure
    if structure not in STRUCTURES:
        raise ValueError(f"structure must be one of {', '.join(STRUCTURES)}, got {structure!r}")
    N = st.horizon
    models = prediction_models(vehicle, driver)
    v_grid = np.linspace(st.v_min, st.v_max, 12)

    # Discretisation: model vector = nonzeros of (Ad, Bd) of each model used. MX, so
    # that the Taylor series is a dozen matrix-product loops in C, not unrolled.
    v = (ca.MX if loops else ca.SX).sym("v")
    values, symbols, model_sym, squarings = [], [], {}, []
    for name in dict.fromkeys((_MODE_MODEL[mode], "dvr")):
        Ad, Bd, s = _zoh(models[name], v, st.dt, v_grid)
        squarings.append(s)
        Ad_sym = ca.SX.sym(f"Ad_{name}", Ad.sparsity())
        Bd_sym = ca.SX.sym(f"Bd_{name}", Bd.sparsity())
        model_sym[name] = (Ad_sym, Bd_sym)
        values += [Ad.nz[:], Bd.nz[:]]
        symbols += [*Ad_sym.nonzeros(), *Bd_sym.nonzeros()]
    model_fn = ca.Function("mpc_model", [v], [ca.vertcat(*values)], ["v"], ["model"])
    model = ca.vertcat(*symbols)

    params = {"x0": DVR_STATES.sym("x0"), "gamma_a_prev": ca.SX.sym("gamma_a_prev"),
              "rho": ca.SX.sym("rho", N), "theta_far": ca.SX.sym("theta_far", N),
              "y_max": ca.SX.sym("y_max")}
    pb = _problem(mode, vehicle, driver, st, params, model_sym)
    P, q, A, lower, upper = (_condensed if structure == "condensed" else _sparse)(pb, st, params)
    qp_matrices, qp_vectors, pattern = qp_functions(P, q, A, lower, upper, params, model)
    if structure == "condensed" and loops:  # the same numbers (the SX form: the patterns)
        qp_matrices = condensed_matrices(pb, st, model, pattern)
        qp_vectors = condensed_vectors(pb, st, model)
    return QPFormulation(mode=mode, structure=structure, settings=st, vehicle=vehicle,
                         driver=driver, nx=pb.nz - 1, n=int(P.shape[0]), m=int(A.shape[0]),
                         P_pattern=pattern[0], A_pattern=pattern[1], model=model_fn,
                         qp_matrices=qp_matrices, qp_vectors=qp_vectors,
                         squarings=tuple(squarings))
