"""Estimates with a symmetric Wald interval, for the tests of the interval checks."""

from mpc_share.identification._result import ParamEstimate


def wald_estimate(value: float, std: float, gauss_newton: float | None = None) -> ParamEstimate:
    """``value ± 1.96·std``, free and inside its bounds; ``gauss_newton`` the standard
    error without the autocorrelation correction (``std_gauss_newton``)."""
    return ParamEstimate(value, std, (value - 1.96 * std, value + 1.96 * std), False, False,
                         std_gauss_newton=gauss_newton)
