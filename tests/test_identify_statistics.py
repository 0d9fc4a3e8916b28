"""The autocorrelation-corrected (sandwich) covariance against analytic truth."""

import numpy as np
import pytest

from mpc_share.identification._statistics import (
    fixed_b_critical,
    information,
    score_covariance,
)


def _ar1(rng: np.random.Generator, n: int, rho: float) -> np.ndarray:
    """A unit-variance AR(1) series (stationary from its first sample)."""
    e = rng.standard_normal(n) * np.sqrt(1.0 - rho ** 2)
    x = np.empty(n)
    x[0] = rng.standard_normal()
    for k in range(1, n):
        x[k] = rho * x[k - 1] + e[k]
    return x


def _regression(rng, n, rho_x, rho_e, beta=2.0):
    """y = beta·x + e with AR(1) x and e: sensitivities (n, 1, 1), residuals (n, 1) at
    the least-squares estimate, and the estimate."""
    x, e = _ar1(rng, n, rho_x), _ar1(rng, n, rho_e)
    y = beta * x + e
    b = float(x @ y / (x @ x))
    return x[:, None, None], (y - b * x)[:, None], b


def test_sandwich_matches_the_analytic_variance_of_an_ar1_regression():
    # Independent AR(1) regressor and error, both of unit variance: the least-squares
    # slope has the variance (1/n)·(1 + ρx·ρe)/(1 − ρx·ρe) (the white-noise formula
    # would give 1/n, here 6.6 times too small).
    rng = np.random.default_rng(3)
    n, rho_x, rho_e = 200_000, 0.9, 0.8
    g, r, _ = _regression(rng, n, rho_x, rho_e)
    info = information([g])
    cov = score_covariance([g], [r]) / info ** 2
    analytic = (1.0 + rho_x * rho_e) / (1.0 - rho_x * rho_e) / n
    assert cov[0, 0] == pytest.approx(analytic, rel=0.15)
    white = float(r[:, 0] @ r[:, 0]) / n / info[0, 0]
    assert white < analytic / 4  # what the plain Gauss–Newton covariance would say


def test_sandwich_intervals_cover_at_their_level():
    # 95 % intervals with the fixed-b critical value over 400 short AR(1) regressions:
    # the coverage is within binomial error (sd 1.1 %) of 95 %, where the white-noise
    # interval covers about 55 %.
    rng = np.random.default_rng(5)
    beta, hits, white_hits, reps = 2.0, 0, 0, 400
    for _ in range(reps):
        g, r, b = _regression(rng, 2000, 0.9, 0.8, beta)
        info = information([g])[0, 0]
        std = float(np.sqrt(score_covariance([g], [r])[0, 0])) / info
        hits += abs(b - beta) <= fixed_b_critical([r]) * std
        white_hits += abs(b - beta) <= 1.96 * np.sqrt(float(r[:, 0] @ r[:, 0]) / 2000 / info)
    assert 0.91 <= hits / reps <= 0.985
    assert white_hits / reps < 0.75


def test_missing_dynamics_widen_each_side_by_twice_the_shift():
    from mpc_share.identification._adequacy import DynamicsCheck, dynamics_widened
    from mpc_share.identification._model import MODEL_PARAMS
    from mpc_share.identification._result import ParamEstimate

    lower = np.full(len(MODEL_PARAMS), -np.inf)
    upper = np.full(len(MODEL_PARAMS), np.inf)
    lower[MODEL_PARAMS.index("Kt")] = 9.5  # a user's bound the interval may not pass
    estimates = {"T_N": ParamEstimate(0.18, 0.01, (0.16, 0.20), False, False, 0.005),
                 "Kt": ParamEstimate(10.0, 0.5, (9.0, 11.0), False, False, 0.3)}
    shift = {"T_N": -0.03, "Kt": 0.1}
    fired = DynamicsCheck(("a",), 50.0, 4, 1e-9, shift, {"T_N": 3.0, "Kt": 0.2})
    out, widened = dynamics_widened(fired, estimates, (lower, upper))
    assert sorted(widened) == ["Kt", "T_N"]
    assert out["T_N"].ci95 == pytest.approx((0.10, 0.26))
    assert out["T_N"].std == pytest.approx(0.01 * (0.02 + 0.06) / 0.02)
    assert out["Kt"].ci95 == pytest.approx((9.5, 11.2))  # clipped at the bound
    assert not fired.warned  # 3 standard errors: widened, not warned about
    quiet = DynamicsCheck(("a",), 2.0, 4, 0.7, shift, {"T_N": 3.0, "Kt": 0.2})
    assert dynamics_widened(quiet, estimates, (lower, upper)) == (estimates, [])


def test_window_spread_warns_only_where_the_widened_interval_still_claims_precision():
    from mpc_share.identification._adequacy import WindowCheck

    check = WindowCheck([(0.0, 40.0)], {}, {"Kc": 9.0, "T_N": 9.0, "Kt": 3.0},
                        {"Kc": 1e-6, "T_N": 1e-6, "Kt": 0.2}, ["Kc", "T_N", "Kt"],
                        {"Kc": 1.4, "T_N": 0.3, "Kt": 0.1})
    # Kc's widened interval is ±140 %: it says itself that the data leave Kc open.
    assert check.warned == ["T_N"]
