"""Uncertainty and identifiability of an output-error estimate from its sensitivities.

The estimator minimises ``½·Σ_k ‖r_k‖²`` over parameters ``θ`` (driver parameters and the
initial states, which are nuisance parameters), with weighted residuals ``r_k`` (one
entry per output) and sensitivities ``G_k = ∂ŷ_k/∂θ`` (weighted the same way). Then

- the Fisher (Gauss–Newton) information is ``F = Σ_k G_kᵀ G_k``;
- the plain Gauss–Newton covariance ``s²·F⁻¹`` assumes white residuals of one variance;
- process noise on the driver torque makes the residuals coloured, so the score
  ``Σ_k G_kᵀ r_k`` has the variance ``V = Σ_l Σ_k G_kᵀ R(l) G_{k+l}`` with ``R(l)`` the
  residual autocovariance at lag ``l``, and ``Cov(θ̂) = F⁻¹ V F⁻¹`` (a sandwich
  corrected for the residual autocorrelation). ``R(l)`` is estimated from the residuals
  with a flat-top lag window whose width follows the empirical rule of Politis (2003):
  the first lag after which the residual autocorrelations stay insignificant.

The 95 % intervals use the *fixed-b* critical value of HAC inference (Kiefer & Vogelsang
2005) instead of 1.96: with a lag window that spans a noticeable share ``b`` of the data
(here often a few per cent: the residuals of a closed-loop log stay correlated for over a
second), the estimated score variance is itself uncertain and the normal quantile gives
intervals that are too narrow; the fixed-b quantile accounts for that.

Identifiability is read from the information of the driver parameters in relative units
(``∂ŷ/∂ln p``) after the initial states are eliminated (Schur complement): directions
with a (numerically) zero eigenvalue, or along which the data leave a relative standard
deviation above :data:`UNIDENTIFIABLE_REL_STD`, are combinations the data cannot
separate; the parameters with a large component in such a direction form a group.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

__all__ = [
    "UNIDENTIFIABLE_REL_STD",
    "RANK_TOLERANCE",
    "Identifiability",
    "lag_window_width",
    "information",
    "score_covariance",
    "gauss_newton_variance",
    "analyse_identifiability",
    "effective_fraction",
    "fixed_b_critical",
    "WaldTest",
    "wald_test",
    "chi2_sf",
]

# A combination of parameters whose relative standard deviation exceeds this (i.e. a 95 %
# interval wider than about ±50 %) is reported as not determined by the data.
UNIDENTIFIABLE_REL_STD = 0.25
# Eigenvalues of the relative information below this fraction of the largest one are
# treated as zero (numerical rank): sensitivities are exact (AD) to ~1e-12 relative.
RANK_TOLERANCE = 1e-10
# Component of a unit direction above which a parameter belongs to its group.
GROUP_COMPONENT = 0.2


@dataclass(frozen=True)
class Identifiability:
    """What the data determine.

    Attributes
    ----------
    names : tuple of str
        Parameters analysed (free and not at a bound), in vector order.
    rank : int
        Numerical rank of their information matrix.
    rank_deficient : bool
        Whether ``rank < len(names)``.
    groups : list of list of str
        Groups of parameters the data cannot separate (empty when none).
    weakest_rel_std : list of float
        For each group, the relative standard deviation of its worst-determined
        combination (``inf`` when the information is numerically zero there).
    correlation : numpy.ndarray
        Correlation matrix of the estimates implied by the information (±1 within an
        unidentifiable group).
    """

    names: tuple[str, ...]
    rank: int
    rank_deficient: bool
    groups: list[list[str]]
    weakest_rel_std: list[float]
    correlation: np.ndarray


def lag_window_width(residuals: Sequence[np.ndarray], c: float = 2.0) -> int:
    """Flat-top window half-width ``m`` (samples) from the residual autocorrelation.

    The smallest ``m`` such that every output's autocorrelation stays below
    ``c·sqrt(log10(n)/n)`` for the next ``K = max(5, sqrt(log10 n))`` lags (Politis 2003).

    Parameters
    ----------
    residuals : sequence of arrays of shape (n_i, n_outputs)
        Residuals of each data segment.
    c : float
        Significance constant.
    """
    n = sum(r.shape[0] for r in residuals)
    max_lag = max(1, min(r.shape[0] for r in residuals) // 8)
    cov = _autocovariance(residuals, max_lag + 10)
    variance = np.maximum(np.diagonal(cov[0]), 1e-300)
    rho = np.abs(np.diagonal(cov, axis1=1, axis2=2) / variance)  # (lags, outputs)
    worst = rho.max(axis=1)
    threshold = c * np.sqrt(np.log10(max(n, 10)) / n)
    span = int(max(5, np.ceil(np.sqrt(np.log10(max(n, 10))))))
    for m in range(0, max_lag):
        if np.all(worst[m + 1:m + 1 + span] < threshold):
            return max(m, 1)
    return max_lag


def _autocovariance(residuals: Sequence[np.ndarray], max_lag: int) -> np.ndarray:
    """Pooled biased autocovariance ``R(l) = (1/n)·Σ_k r_k r_{k+l}ᵀ``, shape (L+1, p, p)."""
    n = sum(r.shape[0] for r in residuals)
    p = residuals[0].shape[1]
    cov = np.zeros((max_lag + 1, p, p))
    for r in residuals:
        n_fft = 1 << int(np.ceil(np.log2(2 * r.shape[0])))
        spectrum = np.fft.rfft(r, n_fft, axis=0)
        # Σ_k r_{k,a} r_{k+l,b} is the inverse transform of conj(R_a)·R_b.
        cross = np.fft.irfft(np.conj(spectrum)[:, :, None] * spectrum[:, None, :], n_fft,
                             axis=0)
        lags = min(max_lag + 1, r.shape[0])
        cov[:lags] += cross[:lags]
    return cov / n


def information(sensitivities: Sequence[np.ndarray]) -> np.ndarray:
    """Gauss–Newton information ``Σ_k G_kᵀ G_k`` of sensitivities of shape (n, p, q)."""
    return sum(np.einsum("kaq,kar->qr", g, g) for g in sensitivities)


def score_covariance(sensitivities: Sequence[np.ndarray], residuals: Sequence[np.ndarray],
                     width: int | None = None) -> np.ndarray:
    """Variance of the score ``Σ_k G_kᵀ r_k`` with autocorrelated residuals.

    Parameters
    ----------
    sensitivities : sequence of arrays of shape (n_i, p, q)
        ``G_k`` per segment (same ``q`` columns, zero where a column does not apply).
    residuals : sequence of arrays of shape (n_i, p)
        Weighted residuals ``r_k`` per segment.
    width : int, optional
        Flat-top window half-width, samples (default: :func:`lag_window_width`).

    Returns
    -------
    numpy.ndarray of shape (q, q)
        Symmetric positive semi-definite ``V``.
    """
    m = lag_window_width(residuals) if width is None else int(width)
    max_lag = 2 * m
    lags = np.arange(-max_lag, max_lag + 1)
    window = np.clip(2.0 - np.abs(lags) / m, 0.0, 1.0)
    cov = _autocovariance(residuals, max_lag)
    q = sensitivities[0].shape[2]
    p = sensitivities[0].shape[1]
    result = np.zeros((q, q))
    for g in sensitivities:
        n = g.shape[0]
        for a in range(p):
            filtered = np.zeros((n, q))
            for b in range(p):
                # h(l) = window(l)·R_ab(l), with R_ab(−l) = R_ba(l).
                kernel = np.where(lags >= 0, cov[np.abs(lags), a, b], cov[np.abs(lags), b, a])
                kernel = (window * kernel)[::-1]
                filtered += _convolve_columns(g[:, b, :], kernel)[max_lag:max_lag + n]
            result += g[:, a, :].T @ filtered
    result = 0.5 * (result + result.T)
    eigval, eigvec = np.linalg.eigh(result)
    return (eigvec * np.clip(eigval, 0.0, None)) @ eigvec.T


def _convolve_columns(columns: np.ndarray, kernel: np.ndarray) -> np.ndarray:
    """Full linear convolution of every column of ``columns`` with ``kernel`` (by FFT)."""
    size = columns.shape[0] + kernel.size - 1
    n_fft = 1 << int(np.ceil(np.log2(size)))
    spectrum = np.fft.rfft(columns, n_fft, axis=0) * np.fft.rfft(kernel, n_fft)[:, None]
    return np.fft.irfft(spectrum, n_fft, axis=0)[:size]


def gauss_newton_variance(residuals: Sequence[np.ndarray], n_params: int) -> float:
    """Residual variance ``s² = Σ‖r_k‖² / (N − q)`` of the plain Gauss–Newton covariance."""
    total = sum(float(np.sum(r ** 2)) for r in residuals)
    count = sum(r.size for r in residuals)
    return total / max(count - n_params, 1)


def analyse_identifiability(names: Sequence[str], info_rel: np.ndarray,
                            cov_rel: np.ndarray) -> Identifiability:
    """Groups of parameters the data cannot separate.

    Parameters
    ----------
    names : sequence of str
        Parameter names of the rows of ``info_rel``.
    info_rel : array of shape (q, q)
        Information of the parameters in relative units (initial states eliminated).
    cov_rel : array of shape (q, q)
        Their covariance in relative units (e.g. the sandwich), valid on the identifiable
        subspace.

    Returns
    -------
    Identifiability
    """
    names = tuple(names)
    q = len(names)
    if q == 0:
        return Identifiability(names, 0, False, [], [], np.zeros((0, 0)))
    info_rel = 0.5 * (info_rel + info_rel.T)
    eigval, eigvec = np.linalg.eigh(info_rel)
    top = max(float(eigval[-1]), 1e-300)
    zero = eigval <= RANK_TOLERANCE * top
    rank = int(q - np.count_nonzero(zero))
    weak: list[tuple[set[str], float]] = []
    for i in range(q):
        direction = eigvec[:, i]
        rel_std = np.inf if zero[i] else float(np.sqrt(max(direction @ cov_rel @ direction,
                                                            0.0)))
        if rel_std > UNIDENTIFIABLE_REL_STD:
            members = {names[j] for j in range(q) if abs(direction[j]) >= GROUP_COMPONENT}
            weak.append((members, rel_std))
    groups: list[tuple[set[str], float]] = []
    for members, rel_std in weak:
        merged, worst = set(members), rel_std
        for other in [g for g in groups if g[0] & merged]:
            groups.remove(other)
            merged |= other[0]
            worst = max(worst, other[1])
        groups.append((merged, worst))
    ordered = [([n for n in names if n in members], worst) for members, worst in groups]
    ordered.sort(key=lambda g: names.index(g[0][0]))
    # Correlation from the (slightly regularised) inverse information: ±1 inside a group.
    diag = np.maximum(np.diag(info_rel), 1e-300)
    inverse = np.linalg.pinv(info_rel + 1e-12 * np.diag(diag) + 1e-300 * np.eye(q),
                             rcond=1e-15, hermitian=True)
    scale = np.sqrt(np.maximum(np.diag(inverse), 1e-300))
    corr = np.clip(inverse / np.outer(scale, scale), -1.0, 1.0)
    return Identifiability(names, rank, rank < q, [g[0] for g in ordered],
                           [g[1] for g in ordered], corr)


def effective_fraction(residual: np.ndarray) -> float:
    """Share of a residual's samples that count as independent for a mean-like statistic.

    ``1 / (1 + 2·Σ ρ(l))`` over the autocorrelations ``ρ(l)`` up to the first that is not
    positive (an initial-positive-sequence truncation), at most 1.
    """
    r = np.asarray(residual, dtype=float)
    r = r - r.mean()
    n = r.size
    spectrum = np.fft.rfft(r, 1 << int(np.ceil(np.log2(2 * n))))
    acov = np.fft.irfft(np.abs(spectrum) ** 2)[:max(2, min(n // 4, 2000))] / n
    if acov[0] <= 0:
        return 1.0
    rho = acov[1:] / acov[0]
    stop = np.flatnonzero(rho <= 0.0)
    total = float(np.sum(rho[:stop[0]] if stop.size else rho))
    return 1.0 / max(1.0 + 2.0 * total, 1.0)


# Kiefer & Vogelsang (2005), Econometric Theory 21(6): the 97.5 % quantile of the fixed-b
# limit of a HAC t-statistic with the Bartlett kernel, cv(b) = Σ a_i·b^i for b ≤ 1.
_FIXED_B_BARTLETT = (1.959963984540054, 2.9694, 0.4160, -0.5324)


def fixed_b_critical(residuals: Sequence[np.ndarray]) -> float:
    """Two-sided 95 % critical value of a Wald interval whose variance comes from
    :func:`score_covariance` on ``residuals`` (module docstring).

    The flat-top window of half-width ``m`` weighs lags up to ``2m``; its sum of weights,
    ``3m``, is the bandwidth of the Bartlett window of equal weight, and
    ``b = 3m / n`` with ``n`` the samples of the longest segment (the lags never cross
    segments).
    """
    m = lag_window_width(residuals)
    n = max(r.shape[0] for r in residuals)
    b = min(3.0 * m / max(n, 1), 1.0)
    return float(sum(a * b ** i for i, a in enumerate(_FIXED_B_BARTLETT)))


def chi2_sf(x: float, dof: int) -> float:
    """``P(X > x)`` for ``X ~ χ²(dof)``, integer ``dof ≥ 1`` (closed form, no scipy).

    For even ``dof`` the survival function is ``e^{−x/2}·Σ_{j<dof/2} (x/2)^j/j!``; for odd
    ``dof`` it is ``erfc(√(x/2))`` plus the same sum over half-integer powers.
    """
    if x <= 0.0:
        return 1.0
    half = 0.5 * x
    if dof % 2 == 0:
        term, total = 1.0, 1.0
        for j in range(1, dof // 2):
            term *= half / j
            total += term
        return min(1.0, math.exp(-half) * total)
    total = math.erfc(math.sqrt(half))
    term = math.sqrt(half) * 2.0 / math.sqrt(math.pi)  # (x/2)^{1/2} / Γ(3/2)
    for j in range(1, (dof + 1) // 2):
        total += math.exp(-half) * term
        term *= half / (j + 0.5)
    return min(1.0, total)


def ncx2_sf(x: float, dof: int, noncentrality: float) -> float:
    """``P(X > x)`` for ``X`` noncentral χ² with an even ``dof`` and ``noncentrality`` λ
    (no scipy).

    The Poisson mixture ``Σ_j e^{−λ/2}(λ/2)^j/j! · P(χ²(dof + 2j) > x)``, its weights and
    tails in logarithms (no underflow at a large λ), summed to ten standard deviations
    (and 20 terms) past the Poisson mean ``λ/2``.
    """
    if dof % 2 or dof < 2:
        raise ValueError(f"ncx2_sf: dof must be even and positive, got {dof}")
    if x <= 0.0:
        return 1.0
    half, half_nc = 0.5 * x, 0.5 * max(noncentrality, 0.0)
    # The central tail of χ²(dof + 2j) is e^{−x/2}·Σ_{i<dof/2+j} (x/2)^i/i!: one more term
    # per j. Terms and weights are carried in logarithms from one j to the next.
    log_half = math.log(half)
    log_term = -half  # log of the tail's i-th term, i = 0
    log_tail = log_term
    for i in range(1, dof // 2):
        log_term += log_half - math.log(i)
        log_tail = _log_add(log_tail, log_term)
    log_nc = math.log(half_nc) if half_nc > 0 else 0.0
    log_weight = -half_nc
    stop = half_nc + 10.0 * math.sqrt(half_nc) + 20.0
    total, j = 0.0, 0
    while True:
        total += math.exp(log_weight + min(log_tail, 0.0))
        if half_nc == 0.0 or j > stop:
            return min(1.0, total)
        j += 1
        log_weight += log_nc - math.log(j)
        log_term += log_half - math.log(dof // 2 + j - 1)
        log_tail = _log_add(log_tail, log_term)


def _log_add(a: float, b: float) -> float:
    """``log(e^a + e^b)`` without overflow."""
    return max(a, b) + math.log1p(math.exp(-abs(a - b)))


@dataclass(frozen=True)
class WaldTest:
    """Joint Wald test that a set of estimated terms is zero.

    Attributes
    ----------
    names : tuple of str
        The terms tested.
    statistic : float
        ``θ̂ᵀ C⁺ θ̂`` of their estimates ``θ̂`` with their (sandwich) covariance ``C``,
        divided by the squared ratio of the fixed-b to the normal critical value
        (:func:`fixed_b_critical`: the autocorrelation-corrected variance is itself
        uncertain).
    dof : int
        Rank of ``C`` (directions the data determine): the degrees of freedom.
    p_value : float
        ``P(χ²(dof) > statistic)``: small when the data show the terms are not zero.
    """

    names: tuple[str, ...]
    statistic: float
    dof: int
    p_value: float


def wald_test(names: Sequence[str], values: np.ndarray, cov: np.ndarray,
              critical: float) -> WaldTest:
    """:class:`WaldTest` of ``values`` (any consistent units) with covariance ``cov``,
    whose 95 % intervals use the fixed-b ``critical`` value (:func:`fixed_b_critical`).

    Directions along which the variance is numerically zero relative to the largest one
    carry no information and are left out of the statistic and its degrees of freedom.
    """
    values = np.asarray(values, dtype=float)
    eigval, eigvec = np.linalg.eigh(0.5 * (cov + cov.T))
    keep = eigval > 1e-9 * max(float(eigval[-1]), 1e-300)
    dof = int(np.count_nonzero(keep))
    if dof == 0:
        return WaldTest(tuple(names), 0.0, 0, 1.0)
    projected = eigvec[:, keep].T @ values
    statistic = float(np.sum(projected ** 2 / eigval[keep]))
    statistic /= (critical / _FIXED_B_BARTLETT[0]) ** 2
    return WaldTest(tuple(names), statistic, dof, chi2_sf(statistic, dof))
