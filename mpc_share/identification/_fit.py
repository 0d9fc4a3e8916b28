"""Goodness of fit of a simulated output and residual whiteness tests (docs/result-format.md).

All functions take plain 1-D arrays of equal length (any unit; the metrics are unit-free).

>>> import numpy as np
>>> y = np.array([0.0, 1.0, 2.0, 3.0])
>>> fit_metrics(y, y + 0.5)["vaf"]   # a constant offset leaves the variance unexplained by 0
100.0
"""

from __future__ import annotations

from statistics import NormalDist

import numpy as np

__all__ = [
    "fit_percent",
    "r_squared",
    "vaf",
    "fit_metrics",
    "correlation",
    "confidence_band",
]


def _pair(y, y_hat) -> tuple[np.ndarray, np.ndarray]:
    y = np.asarray(y, dtype=float).ravel()
    y_hat = np.asarray(y_hat, dtype=float).ravel()
    if y.shape != y_hat.shape or y.size < 2:
        raise ValueError(f"need two equally long signals of at least 2 samples, got {y.size} "
                         f"and {y_hat.size}")
    return y, y_hat


def fit_percent(y, y_hat) -> float:
    """NRMSE fit, %: ``100·(1 − ‖y − ŷ‖/‖y − mean(y)‖)`` (100 is perfect, may be < 0)."""
    y, y_hat = _pair(y, y_hat)
    spread = np.linalg.norm(y - y.mean())
    return float(100.0 * (1.0 - np.linalg.norm(y - y_hat) / spread)) if spread > 0 else np.nan


def r_squared(y, y_hat) -> float:
    """Coefficient of determination ``1 − SSE/SST`` (1 is perfect, may be < 0)."""
    y, y_hat = _pair(y, y_hat)
    sst = float(np.sum((y - y.mean()) ** 2))
    return float(1.0 - np.sum((y - y_hat) ** 2) / sst) if sst > 0 else np.nan


def vaf(y, y_hat) -> float:
    """Variance accounted for, %: ``100·(1 − var(y − ŷ)/var(y))``."""
    y, y_hat = _pair(y, y_hat)
    variance = float(np.var(y))
    return float(100.0 * (1.0 - np.var(y - y_hat) / variance)) if variance > 0 else np.nan


def fit_metrics(y, y_hat) -> dict[str, float]:
    """``{"fit_percent": …, "r2": …, "vaf": …}`` of a simulated output ``y_hat`` against ``y``."""
    return {"fit_percent": fit_percent(y, y_hat), "r2": r_squared(y, y_hat),
            "vaf": vaf(y, y_hat)}


def correlation(x, u=None, max_lag: int = 100) -> tuple[np.ndarray, np.ndarray]:
    """Normalised auto- (``u`` None) or cross-correlation of ``x`` with ``u``.

    ``c(l) = Σ_k x̃_k ũ_{k−l} / (n·std(x)·std(u))`` with the means removed: a residual
    ``x`` that is independent of a past input ``u`` gives ``c(l) ≈ 0`` for ``l > 0``.

    Returns
    -------
    (lags, values) : arrays
        Lags in samples (``0..max_lag`` for the autocorrelation, ``−max_lag..max_lag`` for
        the cross-correlation) and the correlations in [−1, 1].
    """
    x = np.asarray(x, dtype=float).ravel()
    x = x - x.mean()
    auto = u is None
    u = x if auto else np.asarray(u, dtype=float).ravel() - np.mean(u)
    n = x.size
    max_lag = int(min(max_lag, n - 1))
    scale = n * np.std(x) * np.std(u)
    lags = np.arange(0 if auto else -max_lag, max_lag + 1)
    values = np.array([np.dot(x[lag:], u[:n - lag]) if lag >= 0 else
                       np.dot(x[:n + lag], u[-lag:]) for lag in lags])
    return lags, values / scale if scale > 0 else np.zeros(lags.size)


def confidence_band(n: int, level: float = 0.95) -> float:
    """Half-width of the band a white residual's correlation stays in: ``z/√n``."""
    return float(NormalDist().inv_cdf(0.5 + level / 2.0) / np.sqrt(n))
