"""Prediction-error identification: the driver fitted through a Kalman predictor.

Output error (OE) compares the log with the model simulated from the logged inputs; any
torque the driver adds that the model does not produce (motor noise) then stays in the
residual for as long as the neuromuscular and column dynamics remember it. On a
closed-loop log the visual angles respond to that torque a moment later, so the
residuals and the inputs are correlated: OE's estimate is biased and its residuals are
coloured. The prediction-error method (PEM) fits the one-step-ahead *innovations* of a
Kalman predictor on the model instead, which are close to white and uncorrelated with
the past inputs when the noise model is right.

Noise model: white process noise of variance ``q`` on the ``gamma_d`` state (the motor
noise enters the neuromuscular torque) and white measurement noise of variances
``r_gamma_d`` and ``r_delta_sw``. The predictor is

    ẑ⁺_k = ẑ_k + K_k·(y_k − C·ẑ_k),    ẑ_{k+1} = step(ẑ⁺_k, u_k, u_{k+1}, θ)

with ``K_k`` the Kalman filter gain. The procedure (two-stage PEM with the gains held
during the fit):

1. the OE fit (all of its rounds: offsets, windows) gives ``θ₀``;
2. the noise variances maximise the Gaussian innovations likelihood of the Kalman filter
   on the model linearised along its simulation at ``θ₀`` (two ratios searched, the
   common scale in closed form: the gains depend on the ratios only);
3. the gains ``K_k`` along each segment are fed to the predictor as inputs, and ``θ`` is
   re-estimated by multiple shooting on the innovations, each output weighted by its
   innovation standard deviation (the predictor nodes are the decision variables; the
   residuals stay linear in them);
4. uncertainty: the same sandwich as OE's, on the innovations (whose sensitivities
   propagate through ``A_k·(I − K_k·C)``). The gains are treated as known.
"""

from __future__ import annotations

import math
from dataclasses import replace
from functools import lru_cache

import casadi as ca
import numpy as np

from mpc_share._compiled import compile_function
from mpc_share.dynamics import SignalLayout
from mpc_share.identification._analysis import analyse
from mpc_share.identification._model import (
    IdentModel,
    assemble_model,
    build_ident_model,
    step_expression,
)
from mpc_share.identification._shooting import MultipleShooting, Segment

__all__ = ["METHODS", "NoiseModel", "predictor_model", "noise_model", "pem_refit"]

METHODS = ("oe", "pem")
"""``method`` choices of :func:`~mpc_share.identification.identify`."""

_BURN_IN = 50  # samples: the filter's start-up left out of the noise likelihood
_RATIO_BOUND = 12.0  # the log-ratios of the noise variances searched within ±this
_NOISE_SAMPLES = 2000  # samples (all segments together) the noise variances are fitted on
# Nelder–Mead tolerances: log-ratios to 0.1 (10 % in a variance), and −2·log-likelihood
# to 0.5, far below what a difference in the fit would show.
_SEARCH = {"xatol": 0.1, "fatol": 0.5, "maxfev": 80}


@lru_cache(maxsize=2)
def predictor_model(mode: str) -> IdentModel:
    """The Kalman predictor of the identification model ``mode`` (module docstring).

    Its inputs are the model's, then the measured outputs (``pem_y_<output>``), then the
    filter gain by column (``pem_gain_<state>_<output>``), all per sample; its step takes
    the measurement at the start of the sample into the state before stepping.
    """
    plain = build_ident_model(mode)
    e = step_expression(mode)
    nx, ny = plain.nx, len(plain.outputs)
    y0, y1 = ca.SX.sym("y0", ny), ca.SX.sym("y1", ny)
    k0, k1 = ca.SX.sym("k0", nx * ny), ca.SX.sym("k1", nx * ny)
    updated = e.z + ca.mtimes(ca.reshape(k0, nx, ny), y0 - e.z[list(plain.output_states)])
    z_next = ca.substitute(e.z_next, e.z, updated)
    inputs = SignalLayout(tuple(plain.inputs) + tuple(f"pem_y_{o}" for o in plain.outputs)
                          + tuple(f"pem_gain_{s}_{o}" for o in plain.outputs
                                  for s in plain.states))
    return assemble_model(mode, "pem_step", replace(e, z_next=z_next),
                          ca.vertcat(e.u0, y0, k0), ca.vertcat(e.u1, y1, k1), inputs)


class NoiseModel:
    """Noise variances of the predictor, in the units of the states and outputs.

    Attributes
    ----------
    process : float
        Variance of the white noise on the ``gamma_d`` state per sample, N·m².
    measurement : numpy.ndarray
        Variance of each output's white measurement noise (N·m², rad²).
    """

    def __init__(self, process: float, measurement: np.ndarray) -> None:
        self.process = float(process)
        self.measurement = np.asarray(measurement, dtype=float)

    def to_dict(self, outputs: tuple[str, ...]) -> dict[str, float]:
        """Standard deviations for the result file (N·m per sample; output units)."""
        out = {"process_gamma_d": math.sqrt(self.process)}
        out.update({f"measurement_{o}": math.sqrt(v)
                    for o, v in zip(outputs, self.measurement, strict=True)})
        return out


def _affine_steps(model: IdentModel, segment: Segment, estimate: np.ndarray,
                  z0: np.ndarray, vehicle: np.ndarray, dt: float):
    """``z_{k+1} ≈ A_k·z_k + c_k`` along the simulation from ``z0`` (exact without
    friction: the step is affine in its states)."""
    trajectory = model.simulate(z0, segment.inputs, estimate, vehicle, dt)
    a, _ = model.linearise(trajectory, segment.inputs, estimate, vehicle, dt)
    c = trajectory[:, 1:].T - np.einsum("kij,jk->ki", a, trajectory[:, :-1])
    return trajectory, a, c


@lru_cache(maxsize=4)
def _filter_step(nx: int, out_idx: tuple[int, ...], noise_state: int) -> ca.Function:
    """One Kalman filter sample, compiled: ``(x, P, A, c, y, w, qr) -> (x⁺, P⁺, quad,
    logdet, gain, s)`` for ``z_{k+1} = A z_k + c + w_k``, ``y_k = C z_k + v_k``.

    ``x``, ``P`` are the prediction at the sample; ``x⁺``, ``P⁺`` the prediction at the
    next one; ``quad = w·eᵀS⁻¹e`` and ``logdet = w·log det S`` (``w`` is 0 over the
    filter's start-up); ``gain`` the filter gain (column-major) and ``s`` the innovation
    variances; ``qr = (q, r_1, …)``.
    """
    ny = len(out_idx)
    x, c = ca.SX.sym("x", nx), ca.SX.sym("c", nx)
    p = ca.reshape(ca.SX.sym("P", nx * nx), nx, nx)
    a = ca.reshape(ca.SX.sym("A", nx * nx), nx, nx)
    y, weight, qr = ca.SX.sym("y", ny), ca.SX.sym("w"), ca.SX.sym("qr", 1 + ny)
    idx = list(out_idx)
    s = p[idx, idx] + ca.diag(qr[1:])
    s_inv = ca.inv(s)
    e = y - x[idx]
    gain = ca.mtimes(p[:, idx], s_inv)
    x_f = x + ca.mtimes(gain, e)
    p_f = p - ca.mtimes(gain, p[idx, :])
    x_next = ca.mtimes(a, x_f) + c
    p_next = ca.mtimes(ca.mtimes(a, p_f), a.T)
    p_next[noise_state, noise_state] += qr[0]
    p_next = 0.5 * (p_next + p_next.T)
    f = ca.Function("pem_filter_step",
                    [x, ca.vec(p), ca.vec(a), c, y, weight, qr],
                    [x_next, ca.vec(p_next), weight * ca.bilin(s_inv, e, e),
                     weight * ca.log(ca.det(s)), ca.vec(gain), ca.diag(s)],
                    ["x", "P", "A", "c", "y", "w", "qr"],
                    ["x_next", "P_next", "quad", "logdet", "gain", "s"])
    return compile_function(f)


@lru_cache(maxsize=16)
def _filter_run(step: ca.Function, n: int) -> ca.Function:
    return step.mapaccum("pem_filter", n, 2)


class _Filter:
    """The Kalman filter over one segment, the model linearised along a simulation
    (over its first ``samples`` only, when given)."""

    def __init__(self, model: IdentModel, segment: Segment, estimate: np.ndarray,
                 z0: np.ndarray, vehicle: np.ndarray, dt: float,
                 samples: int | None = None) -> None:
        if samples is not None and samples < segment.t.size:
            segment = replace(segment, t=segment.t[:samples],
                              inputs=segment.inputs[:, :samples],
                              measured=segment.measured[:, :samples],
                              delta_dot=segment.delta_dot[:samples])
        trajectory, a, c = _affine_steps(model, segment, estimate, z0, vehicle, dt)
        n, nx = segment.t.size, model.nx
        self.n, self.nx, self.ny = n, nx, len(model.outputs)
        # A_k for k < n−1; the last prediction is not used, so its A and c are zero.
        self.a = np.zeros((nx * nx, n))
        self.a[:, :-1] = a.transpose(0, 2, 1).reshape(n - 1, -1).T  # column-major A_k
        self.c = np.zeros((nx, n))
        self.c[:, :-1] = c.T
        self.y = segment.measured
        self.weight = (np.arange(n) >= min(_BURN_IN, n // 4)).astype(float)[None, :]
        self.x0 = trajectory[:, 0]
        self.p0 = np.diag(np.maximum(np.var(trajectory, axis=1), 1e-12) * 1e-2).ravel()
        self.run = _filter_run(_filter_step(nx, tuple(model.output_states),
                                            model.states.index("gamma_d")), n)
        self.used = float(self.weight.sum())

    def __call__(self, q: float, r: np.ndarray):
        """``(quad, logdet, gains (n, nx, ny), innovation variances (n, ny))``."""
        qr = np.tile(np.concatenate([[q], r])[:, None], (1, self.n))
        _, _, quad, logdet, gain, s = self.run(self.x0, self.p0, self.a, self.c, self.y,
                                               self.weight, qr)
        gains = np.array(gain).T.reshape(self.n, self.ny, self.nx).transpose(0, 2, 1)
        # As arrays first: numpy functions on CasADi matrices warn (legacy behaviour).
        return (float(np.asarray(quad).sum()), float(np.asarray(logdet).sum()), gains,
                np.array(s).T)


def noise_model(filters: list[_Filter], residual_scale: np.ndarray) -> NoiseModel:
    """Noise variances maximising the innovations likelihood of ``filters``.

    Parameters
    ----------
    filters : list of _Filter
        The Kalman filter of each identification segment at the OE estimate.
    residual_scale : array (ny,)
        Typical size of each output's OE residual (start of the search), output units.
    """
    base = np.maximum(np.asarray(residual_scale, dtype=float) ** 2, 1e-18)
    ny = base.size
    used = sum(f.used for f in filters)

    def variances(log_ratios: np.ndarray) -> tuple[float, np.ndarray]:
        # Relative to the first output's measurement variance: the gains depend on the
        # ratios only, and the common scale has a closed form.
        ratios = np.clip(log_ratios, -_RATIO_BOUND, _RATIO_BOUND)
        return (base[0] * math.exp(ratios[0]),
                base * np.exp(np.concatenate([[0.0], ratios[1:]])))

    def evaluate(log_ratios: np.ndarray) -> tuple[float, float]:
        q, r = variances(log_ratios)
        quad = logdet = 0.0
        for f in filters:
            fq, fl, _, _ = f(q, r)
            quad, logdet = quad + fq, logdet + fl
        scale = max(quad / max(used * ny, 1.0), 1e-300)
        return logdet + used * ny * math.log(scale), scale

    # Start from the OE residual sizes, with a simplex a factor e² wide in each ratio.
    simplex = np.vstack([np.zeros(ny), 2.0 * np.eye(ny)])
    from scipy.optimize import minimize  # here: scipy.optimize costs 0.4 s to import

    found = minimize(lambda x: evaluate(x)[0], np.zeros(ny), method="Nelder-Mead",
                     options={**_SEARCH, "initial_simplex": simplex})
    q, r = variances(found.x)
    scale = evaluate(found.x)[1]
    return NoiseModel(q * scale, r * scale)


def _predictor_segments(filters: list[_Filter], segments: list[Segment], noise: NoiseModel
                        ) -> tuple[list[Segment], np.ndarray]:
    """The segments with the measurements and the filter gains as predictor inputs, and
    the typical innovation standard deviation of each output."""
    out, variances = [], []
    for f, s in zip(filters, segments, strict=True):
        _, _, gains, s_all = f(noise.process, noise.measurement)
        flat = gains.transpose(0, 2, 1).reshape(f.n, -1).T  # column-major K per sample
        out.append(replace(s, inputs=np.vstack([s.inputs, s.measured, flat])))
        variances.append(s_all[f.weight[0] > 0])
    return out, np.sqrt(np.median(np.vstack(variances), axis=0))


def pem_refit(fitted, *, model: IdentModel, vehicle: np.ndarray, dt: float, bounds,
              progress, max_iter: int):
    """The prediction-error fit from an OE fit (module docstring).

    Parameters
    ----------
    fitted : Fit
        The OE fit (its free parameters, segments and estimate are kept).
    model : IdentModel
        The plain identification model.
    bounds : (lower, search_lower, upper)

    Returns
    -------
    (Fit, NoiseModel)
        The fit with the PEM estimate, its analysis (innovations; ``simulated`` is the
        plain model's simulation at the PEM estimate, for the fit figures) and solver
        information; the noise model the predictor used.
    """
    lower, search_lower, upper = bounds
    oe = fitted.problem
    estimate = fitted.estimate
    segments = fitted.segments
    nodes0 = [fitted.nodes[:, oe.offsets[k]] for k in range(len(segments))]
    scale = np.std(np.vstack(fitted.analysis.residuals), axis=0) / oe.output_weight
    # Two noise variances need far fewer samples than the driver: the search runs on the
    # start of each segment, the gains are then computed over all of it.
    total = sum(s.t.size for s in segments)
    share = min(1.0, _NOISE_SAMPLES / total)
    noise = noise_model([_Filter(model, s, estimate, z0, vehicle, dt,
                                 samples=max(int(share * s.t.size), 4 * _BURN_IN))
                         for s, z0 in zip(segments, nodes0, strict=True)], scale)
    filters = [_Filter(model, s, estimate, z0, vehicle, dt)
               for s, z0 in zip(segments, nodes0, strict=True)]
    predictor = predictor_model(model.mode)
    pred_segments, innovation_sd = _predictor_segments(filters, segments, noise)
    problem = MultipleShooting(predictor, pred_segments, vehicle, dt, fitted.free, estimate,
                               output_weight=1.0 / innovation_sd)
    new_estimate, nodes, solver_info = problem.solve(estimate, search_lower, upper, progress,
                                                     max_iter)
    if not solver_info["success"]:
        # A predictor fit that does not converge is no better than the OE one it started
        # from: keep that, and say so in the solver information.
        return replace(fitted, solver={**fitted.solver, "pem": "not converged, OE kept"}), \
            noise
    analysis = analyse(problem, new_estimate, nodes, lower, search_lower, upper)
    simulated = []
    out_idx = list(model.output_states)
    for k, s in enumerate(segments):
        z0 = nodes[:, problem.offsets[k]]
        simulated.append(model.simulate(z0, s.inputs, new_estimate, vehicle, dt)[out_idx])
    analysis = replace(analysis, simulated=simulated)
    return replace(fitted, analysis=analysis, problem=problem, estimate=new_estimate,
                   solver={**solver_info, "oe_iterations": fitted.solver["iterations"]},
                   nodes=nodes), noise
