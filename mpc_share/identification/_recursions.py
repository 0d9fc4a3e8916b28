"""The two linear recursions of the lifted Gauss–Newton step, over every sample.

- forward, the nodes' sensitivities: ``M[k+1] = A[k] @ M[k] + F[k]``;
- backward, the continuity constraints' multipliers: ``λ[n−2] = G[n−1]``,
  ``λ[k−1] = A[k]ᵀ @ λ[k] + G[k]``.

Thousands of products of 5×5 matrices: a Python loop pays a few microseconds of numpy
overhead on each, the small C kernel here (compiled once, cached like the model's step)
well under one. Without a C compiler the numpy loops give the same numbers.
"""

from __future__ import annotations

import ctypes

import numpy as np

__all__ = ["forward", "backward"]

KERNEL_SOURCE = r"""
/* The scaled sensitivities of the nodes along one segment of n samples:
   As[k] = diag(1/zsc) A_k diag(zsc) and M[k+1] = As[k] M[k] + [0, B~_k, g_k], where
   B~_k = diag(1/zsc) B_k[:, free] diag(psc); M (n, nx, nc = nx + nf + 1) row-major with
   M[0] given. A_k and B_k come transposed, as CasADi's column-major buffers hold them:
   At[k][j][i] = A_k[i][j], Bt[k][p][i] = B_k[i][p]; gap (n-1, nx). */
void forward(long n, long nx, long np_all, long nf, const double *At, const double *Bt,
             const long *free, const double *zsc, const double *psc, const double *gap,
             double *M, double *As) {
    long nc = nx + nf + 1;
    for (long k = 0; k + 1 < n; ++k) {
        const double *at = At + k * nx * nx, *bt = Bt + k * np_all * nx;
        const double *m = M + k * nx * nc;
        double *a = As + k * nx * nx, *next = M + (k + 1) * nx * nc;
        for (long i = 0; i < nx; ++i) {
            for (long j = 0; j < nx; ++j) a[i * nx + j] = at[j * nx + i] * zsc[j] / zsc[i];
            double *row = next + i * nc;
            for (long c = 0; c < nx; ++c) row[c] = 0.0;
            for (long c = 0; c < nf; ++c) row[nx + c] = bt[free[c] * nx + i] * psc[c] / zsc[i];
            row[nc - 1] = gap[k * nx + i];
            for (long j = 0; j < nx; ++j) {
                double aij = a[i * nx + j];
                const double *mj = m + j * nc;
                for (long c = 0; c < nc; ++c) row[c] += aij * mj[c];
            }
        }
    }
}

/* L[n-2] = G[n-1]; L[k-1] = A[k]^T L[k] + G[k], k = n-2 .. 1; A (n-1, nx, nx),
   G (n, nx), L (n-1, nx), row-major. */
void backward(long n, long nx, const double *A, const double *G, double *L) {
    if (n < 2) return;
    for (long i = 0; i < nx; ++i) L[(n - 2) * nx + i] = G[(n - 1) * nx + i];
    for (long k = n - 2; k >= 1; --k) {
        const double *a = A + k * nx * nx, *l = L + k * nx;
        double *prev = L + (k - 1) * nx;
        for (long j = 0; j < nx; ++j) {
            double sum = G[k * nx + j];
            for (long i = 0; i < nx; ++i) sum += a[i * nx + j] * l[i];
            prev[j] = sum;
        }
    }
}
"""

_kernel: list = []


def _load_kernel() -> ctypes.CDLL | None:
    """The compiled kernel, or ``None`` without a C compiler."""
    if not _kernel:
        from mpc_share._compiled import compiled_c_library

        library = compiled_c_library("lifted_recursions", KERNEL_SOURCE)
        functions = None
        if library is not None:
            functions = ctypes.CDLL(str(library))
            functions.forward.restype = functions.backward.restype = None
            functions.forward.argtypes = [ctypes.c_long] * 4 + [ctypes.c_void_p] * 8
            functions.backward.argtypes = [ctypes.c_long] * 2 + [ctypes.c_void_p] * 3
        _kernel.append(functions)
    return _kernel[0]


def forward(a_t: np.ndarray, b_t: np.ndarray, free: np.ndarray, z_scale: np.ndarray,
            p_scale: np.ndarray, gap: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The scaled sensitivities along one segment of n samples.

    Parameters
    ----------
    a_t : (n−1, nx, nx), ``a_t[k] = A_kᵀ`` (∂z_{k+1}/∂z_k, transposed).
    b_t : (n−1, n_params, nx), ``b_t[k] = B_kᵀ`` (∂z_{k+1}/∂p, transposed).
    free : indices of the free parameters in ``B``.   z_scale, p_scale : their scales.
    gap : (n−1, nx), the scaled continuity gaps.

    Returns
    -------
    (M, As) : (n, nx, nx + n_free + 1) and (n−1, nx, nx)
        ``M[0] = [I, 0, 0]``, ``M[k+1] = As[k] M[k] + [0, B~_k, gap_k]``, with the scaled
        ``As[k] = diag(1/z_scale) A_k diag(z_scale)`` and ``B~_k = diag(1/z_scale)
        B_k[:, free] diag(p_scale)``.
    """
    n, nx, n_free = a_t.shape[0] + 1, z_scale.size, free.size
    out = np.zeros((n, nx, nx + n_free + 1))
    out[0, :, :nx] = np.eye(nx)
    scaled = np.empty((n - 1, nx, nx))
    kernel = _load_kernel()
    if kernel is not None:
        arrays = [np.ascontiguousarray(x, dtype=float) for x in (a_t, b_t)]
        index = np.ascontiguousarray(free, dtype=np.int64)
        rest = [np.ascontiguousarray(x, dtype=float) for x in (z_scale, p_scale, gap)]
        kernel.forward(n, nx, b_t.shape[1], n_free, *(x.ctypes.data for x in arrays),
                       index.ctypes.data, *(x.ctypes.data for x in rest), out.ctypes.data,
                       scaled.ctypes.data)
        return out, scaled
    scaled[:] = a_t.transpose(0, 2, 1) * (z_scale[None, None, :] / z_scale[None, :, None])
    forcing = np.zeros((n - 1, nx, nx + n_free + 1))
    forcing[:, :, nx:nx + n_free] = (b_t.transpose(0, 2, 1)[:, :, free]
                                     * (p_scale[None, None, :] / z_scale[None, :, None]))
    forcing[:, :, -1] = gap
    for k in range(n - 1):
        np.matmul(scaled[k], out[k], out=out[k + 1])
        out[k + 1] += forcing[k]
    return out, scaled


def backward(a: np.ndarray, gradient: np.ndarray) -> np.ndarray:
    """The multipliers ``λ`` (n−1, nx) from ``a`` (n−1, nx, nx) and the objective's
    gradient at each node ``gradient`` (n, nx)."""
    n, nx = gradient.shape
    out = np.empty((max(n - 1, 0), nx))
    if n < 2:
        return out
    kernel = _load_kernel()
    if kernel is not None:
        a, gradient = (np.ascontiguousarray(x, dtype=float) for x in (a, gradient))
        kernel.backward(n, nx, a.ctypes.data, gradient.ctypes.data, out.ctypes.data)
        return out
    out[n - 2] = gradient[n - 1]
    a_t = a.transpose(0, 2, 1)
    for k in range(n - 2, 0, -1):
        np.matmul(a_t[k], out[k], out=out[k - 1])
        out[k - 1] += gradient[k]
    return out
