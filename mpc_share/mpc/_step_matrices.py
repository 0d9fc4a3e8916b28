"""``mpc_qp_matrices`` of the condensed QP as short loops (CasADi MX) instead of one SX graph.

Evaluated when the speed changes (and at the first step), so its size is the cold start
of the generated C step and the cost of every step of a speed sweep. The numbers are
those of the SX form in :func:`~mpc_share.mpc._formulation._condensed`, in its CSC
patterns:

- the impulse responses ``K_i = Āⁱ B̄`` (``i = 0 … N−1``, one product loop each) and the
  Markov parameters ``M = C_out K`` of the cost outputs;
- the cross products ``R = Mᵀ W M`` and ``R_T = Mᵀ W_T M`` (two dense products);
- in the increments, ``P_du[j1, j2] = 2 Σ_{k ≥ j2} M_{k−j1}ᵀ W_k M_{k−j2}`` for ``j1 ≤ j2``:
  with ``d = j2 − j1`` the stage part is ``h_{j2}[d] = Σ_{i ≤ N−2−j2} R[i + d, i]``, and
  ``h_j = h_{j+1}[:j+1] + R[N−2−j:N−1, N−2−j]`` sums them in ``O(N²)`` additions; the
  terminal part is ``R_T[N−1−j1, N−1−j2]``;
- ``P = (D T)ᵀ P_du (D T)`` and the lane rows ``G = G_y D T`` with the Toeplitz
  ``G_y[k, j] = M_{k−j}[y_cg]``; the other blocks are constant.
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from mpc_share.mpc._blocking import block_map, block_starts
from mpc_share.mpc._settings import MPCSettings

__all__ = ["condensed_matrices", "torque_map"]


def torque_map(N: int, torque_moves: int) -> tuple[np.ndarray, np.ndarray]:
    """``(D·T, starts)``: increments from block torques (N × n_b) and the block starts."""
    blocks, starts = block_map(N, torque_moves), block_starts(N, torque_moves)
    DT = np.zeros((N, starts.size))
    DT[np.arange(N), blocks] = 1.0
    DT[np.arange(1, N), blocks[:-1]] -= 1.0
    return DT, starts


def _in_pattern(M: ca.MX, pattern: tuple[np.ndarray, np.ndarray]) -> ca.MX:
    """The entries of ``M`` at the CSC ``pattern`` (row indices, column pointers), in order.

    Positions that are structural zeros of ``M`` read a 0 (the SX form may keep entries
    MX proves zero, and the reverse: MX entries outside the pattern are exact zeros of
    the SX form and are dropped).
    """
    rows, colind = pattern
    sp = M.sparsity()
    index = [sp.get_nz(int(r), c) for c in range(colind.size - 1)
             for r in rows[colind[c]:colind[c + 1]]]
    source = ca.vertcat(M.nz[:], ca.DM([0.0]))
    zero = source.numel() - 1
    return source[[zero if k < 0 else k for k in index]]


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
    N, dt = pb.N, st.dt
    mats = {"A_bar": pb.A_bar, "B_bar": pb.B_bar, "C": ca.SX(pb.C_out),
            "W": ca.SX(pb.W), "W_T": ca.SX(pb.W_T)}
    unpack = ca.Function("mpc_qp_model_matrices", [model], [ca.densify(m) for m in mats.values()],
                         ["model"], list(mats))
    model_in = ca.MX.sym("model", model.numel())
    m = dict(zip(mats, unpack(model_in), strict=True))

    col, impulse = m["B_bar"], [m["B_bar"]]
    for _ in range(N - 1):
        col = ca.mtimes(m["A_bar"], col)
        impulse.append(col)
    markov = ca.mtimes(m["C"], ca.horzcat(*impulse))  # no × N, column i = M_i
    R = ca.mtimes(markov.T, ca.mtimes(m["W"], markov))
    R_T = ca.mtimes(markov.T, ca.mtimes(m["W_T"], markov))

    # Stage sums h_j (length j + 1), from the last column back; h_{N−1} = 0.
    h = [None] * N
    h[N - 1] = ca.DM.zeros(N)
    for j in range(N - 2, -1, -1):
        h[j] = h[j + 1][:j + 1] + R[N - 2 - j:N - 1, N - 2 - j]
    stage = ca.vertcat(*h)
    offset = np.concatenate([[0], np.cumsum([j + 1 for j in range(N - 1)])])
    r, c = np.meshgrid(np.arange(N), np.arange(N), indexing="ij")
    r, c = r.ravel(order="F"), c.ravel(order="F")  # column-major, as CasADi stores
    low, high = np.minimum(r, c), np.maximum(r, c)
    stage_full = stage[(offset[high] + high - low).tolist()]
    terminal_full = R_T[(N - 1 - low + N * (N - 1 - high)).tolist()]
    rate = np.eye(N).ravel(order="F") * 2 * st.r_rate / dt**2
    P_du = ca.reshape(2 * (stage_full + terminal_full) + ca.DM(rate), N, N)

    DT_np, starts = torque_map(N, st.torque_moves)
    nb = starts.size
    DT = ca.DM(ca.sparsify(ca.DM(DT_np)))
    P_gamma = ca.mtimes(DT.T, ca.mtimes(P_du, DT))
    P = ca.blockcat([[P_gamma, ca.MX(nb, N)],
                     [ca.MX(N, nb), ca.MX(2 * st.lane_penalty_quad * ca.DM.eye(N))]])
    # Lane rows: y_cg,k = Σ_j G_y[k, j] du_j, G_y[k, j] = M_{k−j}[y_cg] (0 above the diagonal).
    y_row = ca.vertcat(markov[pb.row_y, :].T, ca.DM([0.0]))
    toeplitz = np.where(r >= c, r - c, N)
    G = ca.mtimes(ca.reshape(y_row[toeplitz.tolist()], N, N), DT)
    eye, eye_b = ca.DM.eye(N), ca.DM.eye(nb)
    rate_rows = ca.DM(ca.sparsify(ca.DM(DT_np[starts.tolist(), :])))
    A = ca.blockcat([[G, ca.MX(-eye)], [G, ca.MX(eye)], [ca.MX(N, nb), ca.MX(eye)],
                     [ca.MX(eye_b), ca.MX(nb, N)], [ca.MX(rate_rows), ca.MX(nb, N)]])
    return ca.Function("mpc_qp_matrices", [model_in],
                       [_in_pattern(P, patterns[0]), _in_pattern(A, patterns[1])],
                       ["model"], ["P_x", "A_x"])
