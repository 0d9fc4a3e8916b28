"""The neuromuscular order check: the torque-only fit through a second lag on the
driver's inputs. The filter against the lag's analytic response, the profile's accepted
range against a known objective, and on logs: a driver with a second lag is covered by
the intervals, a driver of the model's structure keeps its intervals."""

import dataclasses
import math

import numpy as np
import pytest

from mpc_share.identification._nm_order import (
    NM_LAGS,
    lagged_inputs,
    nm_order_profile,
    nm_order_widened,
)
from mpc_share.identification._profile import CHI2_95
from mpc_share.params import DriverParams
from tests._bench import confident_wrong, identified_drive
from tests._estimates import wald_estimate

NAMES = DriverParams.names()
BOUNDS = {n: (0.0, 100.0) for n in NAMES}



def test_the_filter_is_the_lag_on_a_sine_from_rest():
    t = np.arange(0.0, 20.0, 0.01)
    omega, lag = 2 * math.pi * 0.5, 0.1
    x = np.sin(omega * t)
    y = lagged_inputs({"t": t, "a": x, "b": x}, ["a"], lag)
    # 1/(1 + s·T) on sin(ωt) from y(0) = 0: the steady response and a decaying transient.
    wt = omega * lag
    exact = (np.sin(omega * t) - wt * np.cos(omega * t) + wt * np.exp(-t / lag)) / (1 + wt ** 2)
    assert np.max(np.abs(y["a"] - exact)) < 2e-4
    assert y["b"] is x  # a channel not asked for is the log's own


def test_missing_samples_stay_missing_and_do_not_spread():
    t = np.arange(0.0, 5.0, 0.01)
    x = np.ones_like(t)
    x[100:110] = np.nan
    y = lagged_inputs({"t": t, "a": x}, ["a", "absent"], 0.05)
    assert np.isnan(y["a"][100:110]).all()
    assert np.allclose(y["a"][~np.isnan(x)], 1.0)  # a constant passes unchanged
    assert "absent" not in y


def _fits(t_n_of_lag, objective_of_lag):
    """A base fit and fit_at over a synthetic driver whose estimates move with the lag."""
    def estimates(lag):
        out = {n: wald_estimate(1.0, 0.05) for n in NAMES}
        out["T_N"] = wald_estimate(t_n_of_lag(lag), 0.004, gauss_newton=0.002)  # κ = 4
        out["Kt"] = wald_estimate(10.0 - 20.0 * lag, 0.2)
        return out

    calls = []

    def fit_at(lag):
        calls.append(lag)
        return objective_of_lag(lag), estimates(lag)

    return (objective_of_lag(0.0), estimates(0.0)), fit_at, calls


def test_the_accepted_lags_are_where_the_scaled_loss_is_below_the_chi2_level():
    n, kappa = 6000, 4.0
    j0 = 0.02
    s2 = 2.0 * n * j0 / n  # dof = n below
    # Δ(lag) = 2n·(J − J_min)/(s²κ) = 2·((lag − 0.04)/0.01)² on the grid: minimum at 40 ms.
    def objective(lag):
        return j0 + s2 * kappa * 2.0 * ((lag - 0.04) / 0.01) ** 2 / (2.0 * n) - 1e-9

    base, fit_at, calls = _fits(lambda lag: 0.2 - lag, objective)
    check = nm_order_profile(base, n, n, fit_at)
    assert check.lags == (0.0, *NM_LAGS[:len(check.lags) - 1])
    assert calls[-1] < 0.12  # stopped once rising beyond the level
    best = int(np.argmin(check.delta))
    assert check.delta[best] == 0.0
    # Linear interpolation of Δ between the grid points, as the profiles do.
    delta = np.array(check.delta)
    lags = np.array(check.lags)
    for edge in check.accepted:
        assert np.interp(edge, lags, delta) == pytest.approx(CHI2_95, rel=1e-6) or edge in (
            0.0, lags[-1])
    assert 0.0 < check.accepted[0] < 0.04 < check.accepted[1] < 0.09
    # The moves are those of the torque-only estimates at the range's ends.
    assert check.moved["T_N"] == pytest.approx((-check.accepted[0], -check.accepted[1]))
    assert check.moved["Kt"] == pytest.approx((-20 * check.accepted[0],
                                               -20 * check.accepted[1]))


def test_the_second_lag_stays_the_shorter_one():
    """(T_N, T2) and (T2, T_N) fit alike: the range ends where the lag reaches T_N."""
    base, fit_at, _ = _fits(lambda lag: 0.1 - lag, lambda lag: 0.02)  # a flat profile
    check = nm_order_profile(base, 6000, 6000, fit_at)
    assert check.accepted == pytest.approx((0.0, 0.05))  # 0.1 − T2 = T2


def test_a_model_log_rejects_the_first_lag_and_nothing_moves():
    def objective(lag):
        return 0.02 * (1.0 + 50.0 * lag)

    base, fit_at, calls = _fits(lambda lag: 0.12 - lag, objective)
    check = nm_order_profile(base, 6000, 6000, fit_at)
    assert calls == [NM_LAGS[0]]
    assert check.accepted[0] == 0.0 and check.accepted[1] < 0.01
    estimates = {n: wald_estimate(1.0, 0.05) for n in NAMES} | {"T_N": wald_estimate(0.12, 0.004)}
    out, note = nm_order_widened(check, estimates, BOUNDS)
    assert out["T_N"] == estimates["T_N"] and note == []  # nothing extended, no note


def test_the_intervals_hold_the_estimate_carried_to_either_end():
    base, fit_at, _ = _fits(lambda lag: 0.2 - lag, lambda lag: 0.02)
    check = nm_order_profile(base, 6000, 6000, fit_at)
    estimates = {n: wald_estimate(1.0, 0.05) for n in NAMES}
    estimates["T_N"] = wald_estimate(0.2, 0.004)
    estimates["Kt"] = wald_estimate(10.0, 0.2)
    estimates["Kp"] = dataclasses.replace(estimates["Kp"], fixed=True)
    out, (note,) = nm_order_widened(check, estimates, BOUNDS)
    assert out["T_N"].ci95[0] == pytest.approx(0.2 - check.accepted[1])
    assert out["T_N"].ci95[1] == estimates["T_N"].ci95[1]
    assert out["Kt"].ci95[0] == pytest.approx(10.0 - 20 * check.accepted[1])
    assert out["Kp"] == estimates["Kp"]
    # The note names exactly the parameters whose intervals grew, and the lag.
    assert note.code == "nm_order" and set(note.params) == {"T_N", "Kt"}
    assert "100 ms" in note.message and "T_N down to 0.1 s" in note.message
    assert nm_order_widened(None, estimates, BOUNDS) == (estimates, [])
    # No T_N interval in the torque-only fit: no profile.
    no_std = dict(base[1], T_N=wald_estimate(0.2, 0.0))
    assert nm_order_profile((base[0], no_std), 6000, 6000, fit_at) is None


@pytest.mark.slow
def test_a_driver_with_a_second_lag_is_covered():
    """The independent generator's driver with a second neuromuscular lag of 60 ms: the
    default fit's T_N takes both lags; the interval reaches the first lag's value, and no
    parameter is confidently wrong by the misspecification suite's rule."""
    result, truth = identified_drive("paper:S1", 0, nm2=0.06)
    order = result.data["adequacy"]["nm_order"]
    true_tn = truth["driver"]["T_N"]
    assert result.params["T_N"].value > true_tn + 0.04  # the one lag takes both
    assert order["accepted"][0] > 0.0  # no second lag is rejected
    lo, hi = result.params["T_N"].ci95
    assert lo <= true_tn <= hi
    # A note, not a warning, says so.
    (note,) = [n for n in result.data["notes"] if n["code"] == "nm_order"]
    assert "T_N" in note["params"]
    assert "nm_order" not in {w.code for w in result.warnings}
    assert confident_wrong(result, truth) == []


@pytest.mark.slow
def test_a_log_of_the_model_keeps_its_neuromuscular_interval(clean_result):
    result = clean_result
    order = result.data["adequacy"]["nm_order"]
    assert order["accepted"][0] == 0.0 and order["accepted"][1] < NM_LAGS[0]
    assert order["delta"][1] > CHI2_95
    assert "nm_order" not in {n["code"] for n in result.data["notes"]}
