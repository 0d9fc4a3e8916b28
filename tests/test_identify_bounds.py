"""Warnings about parameters the fit leaves on a bound, and the window check's guard
against parts that determine nothing."""

import numpy as np

from mpc_share.identification._adequacy import (
    BoundCheck,
    _bound_dependence,
    _fittable,
    adequacy_warnings,
)
from mpc_share.identification._shooting import Segment


def _check(name, side, bound, p_value, ratio):
    return BoundCheck(name, side, bound, 10.0, p_value, bound, dict(ratio), dict(ratio))


def test_a_natural_bound_makes_no_dependence_warning():
    # tau_p = 0 is a driver without delay: the others are not biased by a search bound.
    assert _bound_dependence([_check("tau_p", "lower", 0.0, 0.5, {"T_N": 5.0})]) is None


def test_estimates_that_lean_on_a_search_bound_are_named():
    checks = [_check("T_L", "upper", 10.0, 0.004, {"Kc": 62.0, "T_N": 0.4}),
              _check("Kr", "upper", 5.0, 0.05, {"Kc": 33.0}),
              _check("tau_p", "lower", 0.0, 0.3, {"Kt": 9.0})]
    warning = _bound_dependence(checks)
    assert warning.code == "bound_dependent" and warning.params == ("Kc",)
    assert "T_L 62" in warning.message and "Kr 33" in warning.message
    assert "tau_p" not in warning.message  # natural: left to the bound_pull test
    codes = [w.code for w in adequacy_warnings([], None, {}, ["Kc"], None, checks)]
    assert codes == ["bound_dependent"]  # no pull is significant at 0.001


def test_a_significant_pull_names_the_parameter_and_what_it_moves():
    (warning,) = adequacy_warnings([], None, {}, [], None,
                                   [_check("tau_p", "lower", 0.0, 1e-9, {"T_N": 6.0,
                                                                        "Kt": 0.5})])
    assert warning.code == "bound_pull" and warning.params == ("tau_p", "T_N")


def _segment(measured, weight=None):
    n = measured.shape[1]
    return Segment(t=np.arange(n) * 0.01, inputs=np.zeros((4, n)), measured=measured,
                   delta_dot=np.zeros(n), log_index=0, kind="identification",
                   weight=weight)


def test_a_part_whose_samples_were_all_left_out_is_not_fitted():
    rng = np.random.default_rng(0)
    measured = rng.standard_normal((2, 300))
    assert _fittable([_segment(measured)])
    left_out = np.ones((2, 300))
    left_out[0] = 0.0  # every gamma_d sample an outlier
    assert not _fittable([_segment(measured, left_out)])
    assert not _fittable([])
