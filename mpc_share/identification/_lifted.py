"""Lifted Gauss–Newton for the multiple-shooting fit: the fast path before IPOPT.

The multiple-shooting NLP of :mod:`mpc_share.identification._shooting` has a node at
every sample, so IPOPT factorises a KKT system of twice the samples' states at every
iteration. Yet the linearised continuity constraints ``Δz_{k+1} = A_k Δz_k + B_k Δp +
g_k`` determine every node's step from the step of each segment's first node and of the
parameters: eliminating them (condensing; Bock's generalised Gauss–Newton, the "lifted"
Newton method of Albersmeyer & Diehl, 2010) leaves a dense least-squares problem with
``nx`` unknowns per segment plus the free parameters, whose box constraints (the
parameters' bounds) DAQP solves exactly. The step is the full-space Gauss–Newton step —
the same one IPOPT's constant Gauss–Newton Hessian gives — at a fraction of its cost.

Globalisation: an ℓ1 merit (objective + ν·Σ|gap|), ν above the constraints' multipliers
(from the adjoint recursion of the condensed solution), Armijo backtracking, and a
Levenberg–Marquardt term that grows when steps are cut. Whenever it does not converge —
an iteration limit, a merit that does not decrease, a non-finite value — the caller falls
back to IPOPT from the same start: this path only ever makes a solve faster.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from mpc_share.identification._recursions import backward, forward

__all__ = ["LiftedProblem", "lifted_solve"]

MAX_ITERATIONS = 40  # beyond this the caller's IPOPT takes over
GAP_TOL = 1e-9  # max |gap| of the scaled nodes at convergence
STEP_TOL = 1e-9  # predicted decrease, relative to the objective, at convergence
# A solve still this far from feasible after this many steps is one the method struggles
# with (converging ones are feasible to 1e-3 within five): IPOPT takes over sooner.
STALL_ITERATIONS, STALL_GAP = 15, 1e-2
_ARMIJO = 1e-4
_MIN_ALPHA = 1e-3
_LM_START, _LM_MAX = 1e-9, 1e-2  # relative Levenberg–Marquardt term: plain GN, most


@dataclass
class LiftedProblem:
    """The scaled NLP's pieces the condensed step needs (built by ``MultipleShooting``).

    Attributes
    ----------
    linearise : callable
        ``(j, z_phys (nx, n − 1), p_full) -> (z_next (nx, n − 1), Aᵀ (n − 1, nx, nx),
        Bᵀ (n − 1, n_params, nx))``: the step and its Jacobians (transposed, as CasADi's
        column-major results hold them) from the first n − 1 nodes of segment ``j``.
    step : callable
        ``(j, z_phys (nx, n − 1), p_full) -> z_next`` likewise.
    p_full : callable
        Scaled free parameters -> the full parameter vector.
    free : numpy.ndarray of int
        Columns of ``B`` of the free parameters.
    offsets : numpy.ndarray of int
        First node of each segment (and the number of nodes, last).
    z_scale, p_scale : numpy.ndarray
        States' and free parameters' scales (physical = scale · scaled).
    out_states : list of int
        State of each output.
    res_scale : numpy.ndarray
        Residual weight of each output (on the scaled state).
    target : numpy.ndarray (ny, N)
        The weighted, scaled data (residual = mask·(res_scale·z_out − target)).
    mask : numpy.ndarray (ny, N)
        0/1 weight of each sample.
    prior : numpy.ndarray (n_free,)
        The offsets' prior weight on each scaled free parameter.
    """

    linearise: Callable[[int, np.ndarray, np.ndarray],
                        tuple[np.ndarray, np.ndarray, np.ndarray]]
    step: Callable[[int, np.ndarray, np.ndarray], np.ndarray]
    p_full: Callable[[np.ndarray], np.ndarray]
    free: np.ndarray
    offsets: np.ndarray
    z_scale: np.ndarray
    p_scale: np.ndarray
    out_states: list[int]
    res_scale: np.ndarray
    target: np.ndarray
    mask: np.ndarray
    prior: np.ndarray

    def residuals(self, zs: np.ndarray) -> np.ndarray:
        """Weighted residuals (ny, N) of the scaled nodes ``zs`` (nx, N)."""
        return self.mask * (self.res_scale[:, None] * zs[self.out_states] - self.target)

    def objective(self, vp: np.ndarray, zs: np.ndarray) -> float:
        """The NLP's objective at scaled parameters ``vp`` and nodes ``zs``."""
        return 0.5 * float(np.sum(self.residuals(zs) ** 2) + np.sum(self.prior * vp ** 2))

    def gaps(self, vp: np.ndarray, zs: np.ndarray) -> np.ndarray:
        """Scaled continuity gaps (nx, N): column k is the gap of transition k → k+1
        (zero at the last node of each segment)."""
        out = np.zeros_like(zs)
        p_full = self.p_full(vp)
        for j, (a, b) in enumerate(zip(self.offsets[:-1], self.offsets[1:], strict=True)):
            if b - a < 2:
                continue
            here = zs[:, a:b - 1] * self.z_scale[:, None]
            out[:, a:b - 1] = (self.step(j, here, p_full) / self.z_scale[:, None]
                               - zs[:, a + 1:b])
        return out


def _condensed(problem: LiftedProblem, vp: np.ndarray, zs: np.ndarray
               ) -> tuple[list[np.ndarray], list[np.ndarray], np.ndarray]:
    """Per segment: the sensitivities M_k = [∂Δz_k/∂Δz_first, ∂Δz_k/∂Δp, c_k] (n, nx,
    nx + n_free + 1) and the scaled step Jacobians A~ (n − 1, nx, nx); and the gaps."""
    nx, n_free = zs.shape[0], vp.size
    zsc, psc = problem.z_scale, problem.p_scale
    p_full = problem.p_full(vp)
    sens, jac_a = [], []
    gaps = np.zeros_like(zs)
    for j, (a, b) in enumerate(zip(problem.offsets[:-1], problem.offsets[1:], strict=True)):
        n = b - a
        if n < 2:
            first = np.zeros((1, nx, nx + n_free + 1))
            first[0, :, :nx] = np.eye(nx)
            sens.append(first)
            jac_a.append(np.zeros((0, nx, nx)))
            continue
        z_next, a_t, b_t = problem.linearise(j, zs[:, a:b - 1] * zsc[:, None], p_full)
        gap = z_next / zsc[:, None] - zs[:, a + 1:b]
        gaps[:, a:b - 1] = gap
        m, a_s = forward(a_t, b_t, problem.free, zsc, psc, gap.T)
        sens.append(m)
        jac_a.append(a_s)
    return sens, jac_a, gaps


def lifted_solve(problem: LiftedProblem, vp0: np.ndarray, zs0: np.ndarray,
                 lower: np.ndarray, upper: np.ndarray, max_iter: int,
                 deadline: float | None = None,
                 progress: Callable[[int, float, float], None] | None = None,
                 ) -> tuple[np.ndarray, np.ndarray, dict] | None:
    """Solve the scaled NLP from ``(vp0, zs0)``; None where it does not converge.

    Parameters
    ----------
    problem : LiftedProblem
    vp0 : numpy.ndarray (n_free,)
        Scaled free parameters to start from (inside ``lower``, ``upper``).
    zs0 : numpy.ndarray (nx, N)
        Scaled node states to start from.
    lower, upper : numpy.ndarray (n_free,)
        Scaled bounds of the free parameters.
    max_iter : int
        Iteration limit (at most :data:`MAX_ITERATIONS`).
    deadline : float, optional
        A :func:`time.process_time` value: past it, give up (None).
    progress : callable, optional
        ``progress(iteration, objective, max |gap|)`` at every iteration.

    Returns
    -------
    (vp, zs, info) or None
        The solution and ``{"iterations": …, "objective": …}``; None when the method did
        not converge (the caller solves with IPOPT).
    """
    vp, zs = np.clip(vp0, lower, upper).astype(float), np.array(zs0, dtype=float)
    weight = problem.mask * problem.res_scale[:, None]  # ∂r/∂z_out
    nu, lm = 0.0, _LM_START
    past = _deadline_test(deadline)
    for iteration in range(min(max_iter, MAX_ITERATIONS)):
        if past():
            return None
        sens, jac_a, gaps = _condensed(problem, vp, zs)
        objective = problem.objective(vp, zs)
        if not (np.isfinite(objective) and np.all(np.isfinite(gaps))):
            return None
        infeasibility = float(np.max(np.abs(gaps), initial=0.0))
        if progress is not None:
            progress(iteration, objective, infeasibility)
        if iteration >= STALL_ITERATIONS and infeasibility > STALL_GAP:
            return None  # far from feasible after that many steps: IPOPT does better
        hess, grad = _normal_equations(problem, sens, vp, zs, weight)
        step = _box_step(hess, grad, lm, lower - vp, upper - vp)
        if step is None:
            return None
        dvp, dzs = step[:vp.size], _node_steps(problem, sens, step, zs)
        model_decrease = -(grad @ step + 0.5 * step @ hess @ step)
        if model_decrease <= STEP_TOL * max(objective, 1e-30) and infeasibility <= GAP_TOL:
            return vp, zs, {"iterations": iteration, "objective": objective}
        nu = max(nu, 2.0 * _multiplier_bound(problem, jac_a, zs + dzs, weight))
        # The ℓ1 merit along the step: its slope is the objective's minus ν·Σ|gap|, the
        # linearised gaps vanishing at the full step.
        total_gap = float(np.sum(np.abs(gaps)))
        found = _line_search(problem, vp, zs, dvp, dzs, lower, upper, nu,
                             objective + nu * total_gap, grad @ step - nu * total_gap)
        if found is None:
            return None
        alpha, vp_new, zs_new, new, new_gaps = found
        if (alpha == 1.0 and model_decrease <= STEP_TOL * max(objective, 1e-30)
                and float(np.max(np.abs(new_gaps), initial=0.0)) <= GAP_TOL):
            # A negligible full step that closed the gaps: converged at its end, without
            # the linearisation that would only confirm it.
            return vp_new, zs_new, {"iterations": iteration + 1, "objective": new}
        lm = _LM_START if alpha == 1.0 else min(lm * 10.0, _LM_MAX)
        vp, zs = vp_new, zs_new
    return None


def _normal_equations(problem: LiftedProblem, sens: list[np.ndarray], vp: np.ndarray,
                      zs: np.ndarray, weight: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Gauss–Newton ``(Σ J'J, Σ J'r)`` in the condensed unknowns ``[Δp, Δz_first of each
    segment]``, the offsets' prior included."""
    nx, n_free = zs.shape[0], vp.size
    dim = n_free + nx * (problem.offsets.size - 1)
    hess = np.zeros((dim, dim))
    grad = np.zeros(dim)
    hess[:n_free, :n_free] = np.diag(problem.prior)
    grad[:n_free] = problem.prior * vp
    r0 = problem.residuals(zs)
    cols = np.r_[np.arange(nx, nx + n_free), np.arange(nx)]  # [p, z_first] of M's columns
    for j, (a, b) in enumerate(zip(problem.offsets[:-1], problem.offsets[1:], strict=True)):
        m = sens[j]
        jac = np.concatenate([weight[o, a:b, None] * m[:, s, :][:, cols]
                              for o, s in enumerate(problem.out_states)])
        res = np.concatenate([r0[o, a:b] + weight[o, a:b] * m[:, s, -1]
                              for o, s in enumerate(problem.out_states)])
        idx = np.r_[np.arange(n_free), n_free + nx * j + np.arange(nx)]
        hess[np.ix_(idx, idx)] += jac.T @ jac
        grad[idx] += jac.T @ res
    return hess, grad


def _box_step(hess: np.ndarray, grad: np.ndarray, lm: float, lower: np.ndarray,
              upper: np.ndarray) -> np.ndarray | None:
    """The damped Gauss–Newton step, its first ``lower.size`` entries (the parameters)
    within ``lower``–``upper`` (DAQP's simple bounds); None if DAQP fails."""
    import daqp

    diag = np.diag(hess)
    # Levenberg–Marquardt on the curvature of each unknown, and a floor for a direction
    # with none (it changes nothing in the objective: its step is zero).
    floor = 1e-12 * max(1.0, float(np.max(diag)))
    damped = hess + np.diag(lm * np.maximum(diag, floor) + floor)
    step, _, flag, _ = daqp.solve(damped, grad, np.zeros((0, grad.size)), upper, lower,
                                  np.zeros(lower.size, dtype=np.int32))
    return step if flag >= 1 and np.all(np.isfinite(step)) else None


def _node_steps(problem: LiftedProblem, sens: list[np.ndarray], step: np.ndarray,
                zs: np.ndarray) -> np.ndarray:
    """Every node's step from the condensed one: ``Δz_k = M_k [Δz_first, Δp, 1]``."""
    nx, n_free = zs.shape[0], step.size - zs.shape[0] * (problem.offsets.size - 1)
    out = np.empty_like(zs)
    for j, (a, b) in enumerate(zip(problem.offsets[:-1], problem.offsets[1:], strict=True)):
        d = np.r_[step[n_free + nx * j:n_free + nx * (j + 1)], step[:n_free], 1.0]
        out[:, a:b] = (sens[j] @ d).T
    return out


def _line_search(problem: LiftedProblem, vp: np.ndarray, zs: np.ndarray, dvp: np.ndarray,
                 dzs: np.ndarray, lower: np.ndarray, upper: np.ndarray, nu: float,
                 merit: float, slope: float) -> tuple | None:
    """Armijo backtracking on the ℓ1 merit: ``(alpha, vp, zs, objective, gaps)`` at the
    first step length that decreases it enough; None below :data:`_MIN_ALPHA`."""
    alpha = 1.0
    while alpha >= _MIN_ALPHA:
        vp_new, zs_new = np.clip(vp + alpha * dvp, lower, upper), zs + alpha * dzs
        new = problem.objective(vp_new, zs_new)
        new_gaps = problem.gaps(vp_new, zs_new)
        new_merit = new + nu * float(np.sum(np.abs(new_gaps)))
        if np.isfinite(new_merit) and new_merit <= merit + _ARMIJO * alpha * min(slope, 0.0):
            return alpha, vp_new, zs_new, new, new_gaps
        alpha *= 0.5
    return None


def _deadline_test(deadline: float | None) -> Callable[[], bool]:
    """A test of "past ``deadline``" (a :func:`time.process_time` value) that reads the
    process's CPU clock only when it may be: that read costs milliseconds with the model's
    threads alive, and the CPU time cannot grow faster than the wall time on every core."""
    if deadline is None:
        return lambda: False
    cores = os.cpu_count() or 1
    cpu0, wall0 = time.process_time(), time.perf_counter()

    def past() -> bool:
        if cpu0 + cores * (time.perf_counter() - wall0) <= deadline:
            return False
        return time.process_time() > deadline

    return past


def _multiplier_bound(problem: LiftedProblem, jac_a: list[np.ndarray], zs: np.ndarray,
                      weight: np.ndarray) -> float:
    """max |λ| of the continuity constraints at the linearised solution ``zs``: the
    adjoint recursion λ_{k−1} = ∇_{z_k}F + A~_k'λ_k from each segment's last node."""
    r = problem.residuals(zs)
    grad_z = np.zeros_like(zs)
    for o, s in enumerate(problem.out_states):
        grad_z[s] += weight[o] * r[o]
    largest = 0.0
    for j, (a, b) in enumerate(zip(problem.offsets[:-1], problem.offsets[1:], strict=True)):
        if b - a >= 2:
            lam = backward(jac_a[j], grad_z[:, a:b].T)
            largest = max(largest, float(np.max(np.abs(lam))))
    return largest
