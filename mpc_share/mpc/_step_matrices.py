"""``mpc_qp_matrices`` of the condensed QP as short loops (CasADi MX) instead of one SX graph.

Evaluated when the speed changes (and at the first step), so its size is the cold start
of the generated C step and the cost of every step of a speed sweep. The numbers are
those of the SX form in :func:`~mpc_share.mpc._formulation._condensed`, in its CSC
patterns:

- the impulse responses ``K_i = Āⁱ B̄`` (``i = 0 … N−1``, one product loop each) and the
  Markov parameters ``M = C_out K`` of the cost outputs;
- in the increments, ``P_du[j1, j2] = 2 Σ_{k ≥ j2} M_{k−j1}ᵀ W_k M_{k−j2}`` for ``j1 ≤ j2``:
  with ``d = j2 − j1`` the stage part of column ``j = j2`` is
  ``h_j[d] = Σ_{i ≤ N−2−j} (W M_i)ᵀ M_{i+d}``, summed backwards by
  ``h_j = h_{j+1} + (W M_a)ᵀ [M_a … M_{a+N−1}]`` with ``a = N−2−j`` (a zero-padded row of
  fixed length ``N``, entries ``d > j`` unused); the terminal part is
  ``(W_T M_c)ᵀ M_{c+d}`` with ``c = N−1−j``. Only the columns at block starts are kept:
  ``D·T`` has a +1 at the first step of each block and a −1 at the first step after it;
- ``P = (D T)ᵀ P_du (D T)`` and the lane rows ``G = G_y D T`` (``G_y[k, j] =
  M_{k−j}[y_cg]``) are therefore signed sums of at most four kept entries of ``P_du`` and
  of two entries of the ``y_cg`` row of ``M``: gathers with fixed index tables; the other
  blocks of ``A`` and the slack block of ``P`` are constant.

Work memory: the loop rows have one size, and every product accumulates into a shared
zero (:class:`~mpc_share.mpc._mx.Products`), so CasADi reuses their slots.
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from mpc_share.mpc._blocking import block_map, block_starts
from mpc_share.mpc._mx import Products
from mpc_share.mpc._settings import MPCSettings

__all__ = ["condensed_matrices", "torque_map"]


def torque_map(N: int, torque_moves: int) -> tuple[np.ndarray, np.ndarray]:
    """``(D·T, starts)``: increments from block torques (N × n_b) and the block starts."""
    blocks, starts = block_map(N, torque_moves), block_starts(N, torque_moves)
    DT = np.zeros((N, starts.size))
    DT[np.arange(N), blocks] = 1.0
    DT[np.arange(1, N), blocks[:-1]] -= 1.0
    return DT, starts


def _entries(pattern: tuple[np.ndarray, np.ndarray]) -> list[tuple[int, int]]:
    """``(row, column)`` of every entry of a CSC ``pattern``, in storage order."""
    rows, colind = pattern
    return [(int(r), c) for c in range(colind.size - 1) for r in rows[colind[c]:colind[c + 1]]]


def _packed_index(N: int, starts: np.ndarray, j1: int, j2: int) -> int:
    """Position of ``P_du[j1, j2]`` (any order, both block starts) in the kept columns:
    ``N`` entries per start, ``d = |j2 − j1|`` within its column."""
    low, high = min(j1, j2), max(j1, j2)
    return int(np.searchsorted(starts, high)) * N + high - low


def _ends(DT: np.ndarray, b: int) -> tuple[int, int | None]:
    """Rows of the +1 and −1 of column ``b`` of ``D·T``: the first step of block ``b`` and
    the first after it (``None`` for the last block)."""
    plus, minus = np.flatnonzero(DT[:, b] > 0), np.flatnonzero(DT[:, b] < 0)
    assert plus.size == 1 and minus.size <= 1, "D·T has a +1 and at most one −1 per column"
    return int(plus[0]), (int(minus[0]) if minus.size else None)


def _p_gather(N: int, st: MPCSettings, pattern) -> tuple[list[list[int]], np.ndarray]:
    """Indices ``i1 … i4`` into ``(packed, 0)`` and constants ``c`` with ``P_x = 2·(p[i1] −
    p[i2] − p[i3] + p[i4]) + c``: ``P = (D T)ᵀ P_du (D T)`` on the torque block (``P_du`` =
    2·packed + the rate cost on its diagonal), the slack diagonal constant."""
    DT, starts = torque_map(N, st.torque_moves)
    nb, zero = starts.size, N * starts.size
    rate = 2 * st.weights.r_rate / st.dt**2
    entries = _entries(pattern)
    index = [[zero] * len(entries) for _ in range(4)]
    const = np.zeros(len(entries))
    for k, (a, b) in enumerate(entries):
        if a >= nb or b >= nb:  # slack block: diagonal only
            const[k] = 2 * st.limits.lane_penalty_quad if a == b else 0.0
            continue
        for n, (r, c) in enumerate((r, c) for r in _ends(DT, a) for c in _ends(DT, b)):
            if r is not None and c is not None:
                index[n][k] = _packed_index(N, starts, r, c)
        const[k] = rate * float(DT[:, a] @ DT[:, b])
    return index, const


def _a_gather(N: int, st: MPCSettings, pattern) -> list[list[int]]:
    """Indices ``i1, i2`` into ``(y, 0, 1, −1)`` with ``A_x = s[i1] − s[i2]``, ``y`` the
    y_cg row of the Markov parameters: the lane rows ``G = G_y D T`` (``G_y[k, j] =
    y[k − j]``), the constant entries elsewhere."""
    DT, starts = torque_map(N, st.torque_moves)
    nb = starts.size
    eye, eye_b = np.eye(N), np.eye(nb)
    constant = np.block([[np.zeros((N, nb)), -eye], [np.zeros((N, nb)), eye],
                         [np.zeros((N, nb)), eye], [eye_b, np.zeros((nb, N))],
                         [DT[starts, :], np.zeros((nb, N))]])
    slot = {0.0: N, 1.0: N + 1, -1.0: N + 2}
    first, second = [], []
    for r, b in _entries(pattern):
        if r < 2 * N and b < nb:  # lane_upper, lane_lower: G[r mod N, b]
            row = r % N
            plus, minus = _ends(DT, b)
            first.append(row - plus if row >= plus else N)
            second.append(row - minus if minus is not None and row >= minus else N)
        else:
            first.append(slot[float(constant[r, b])])
            second.append(N)
    return [first, second]


def condensed_matrices(pb, st: MPCSettings, model: ca.SX,
                       patterns: tuple[tuple[np.ndarray, np.ndarray], ...]) -> ca.Function:
    """``mpc_qp_matrices(model) -> (P_x, A_x)`` of the condensed QP as an MX Function.

    Parameters
    ----------
    pb : _Problem
        The problem of :func:`~mpc_share.mpc._formulation._problem` (matrices SX in the
        symbols of ``model``).
    st : MPCSettings
        Settings (horizon, weights, limits, move blocking).
    model : casadi.SX
        The symbols of the ``model`` vector, in its order.
    patterns : tuple
        The CSC patterns ``(P_pattern, A_pattern)`` of the SX form, which the outputs
        follow.

    Returns
    -------
    casadi.Function
        Same inputs and outputs as the SX form (nonzeros of the upper triangle of ``P``
        and of ``A``); equal to it to rounding.
    """
    N = pb.N
    mats = {"A_bar": pb.A_bar, "B_bar": pb.B_bar, "C": ca.SX(pb.C_out),
            "W": ca.SX(pb.W), "W_T": ca.SX(pb.W_T)}
    unpack = ca.Function("mpc_qp_model_matrices", [model], [ca.densify(m) for m in mats.values()],
                         ["model"], list(mats))
    model_in = ca.MX.sym("model", model.numel())
    m = dict(zip(mats, unpack(model_in), strict=True))
    product = Products()

    col, impulse = m["B_bar"], [m["B_bar"]]
    for _ in range(N - 1):
        col = product(m["A_bar"], col)
        impulse.append(col)
    markov = product(m["C"], ca.horzcat(*impulse))  # no × N, column i = M_i
    WM_t = product(m["W"], markov).T  # row i = (W M_i)ᵀ
    WTM_t = product(m["W_T"], markov).T

    # Column j2 = j of the upper triangle of P_du/2, entries d = j2 − j1 = 0 … j: the
    # stage sums h_j (h_{N−1} = 0) plus the terminal products R_T[N−1−j+d, N−1−j]. Row
    # vectors of a fixed length N (entries d > j unused), so that CasADi reuses their
    # work memory; kept only at the block starts, the only columns (D T) reads.
    _, starts = torque_map(N, st.torque_moves)
    padded = ca.horzcat(markov, ca.DM.zeros(markov.shape[0], N))
    kept, h = {}, None
    for j in range(N - 1, -1, -1):
        if j < N - 1:
            a = N - 2 - j
            r = product(WM_t[a, :], padded[:, a:a + N])  # R[a + d, a], d = 0 … N−1
            h = r if h is None else h + r
        if j in set(starts.tolist()):
            c = N - 1 - j
            terminal = product(WTM_t[c, :], padded[:, c:c + N])
            kept[j] = terminal if h is None else h + terminal
    packed = ca.vec(ca.horzcat(*(kept[j] for j in starts.tolist())).T)

    # P and the lane rows: signed sums of entries of the packed P_du and of the y_cg
    # Markov row (D·T has a +1 and at most one −1 per column); the rest is constant.
    p_index, p_const = _p_gather(N, st, patterns[0])
    p = ca.vertcat(packed, ca.DM([0.0]))
    P_x = 2 * (p[p_index[0]] - p[p_index[1]] - p[p_index[2]] + p[p_index[3]]) + ca.DM(p_const)
    a_index = _a_gather(N, st, patterns[1])
    y = ca.vertcat(markov[pb.row_y, :].T, ca.DM([0.0, 1.0, -1.0]))
    A_x = y[a_index[0]] - y[a_index[1]]
    return ca.Function("mpc_qp_matrices", [model_in], [P_x, A_x], ["model"], ["P_x", "A_x"])
