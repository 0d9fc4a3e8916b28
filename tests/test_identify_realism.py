"""Identification on logs with the defects real logs have: the sensor check, nuisance
offsets, excluded windows and bound-stuck parameters, each against the known truth."""

import numpy as np
import pytest

from mpc_share.identification import check_torque_sensor, format_report, identify
from mpc_share.params import load_driver, load_vehicle
from mpc_share.sim import simulate
from tests.conftest import varying_speed

VEH = load_vehicle()
NAMES = ("Kp", "Kc", "T_I", "T_L", "Kr", "Kt", "T_N")
S2 = load_driver("paper:S2")


def _copy(log):
    return {k: np.array(v, dtype=float) for k, v in log.items()}


def _late(log, seconds):
    out = _copy(log)
    out["gamma_d"] = np.interp(log["t"] - seconds, log["t"], log["gamma_d"])
    return out


def _identified(log, **options):
    return identify(log, VEH, ident_range=(0.0, 40.0), valid_range=(40.0, 59.9), **options)


def _within(result, truth, rel, tau_abs=0.010, skip=()):
    for name in NAMES:
        if name not in skip:
            assert result.params[name].value == pytest.approx(getattr(truth, name), rel=rel), \
                name
    assert abs(result.params["tau_p"].value - truth.tau_p) <= tau_abs


def _codes(result):
    return {w.code for w in result.warnings}


def test_sensor_check_finds_a_torque_lag_and_offset(varying_log):
    """40 ms late and +0.3 N·m: the column regression recovers both (5 ms, 20 %)."""
    log = _late(varying_log, 0.04)
    log["gamma_d"] += 0.3
    found = check_torque_sensor(log, VEH)
    assert found.lag == pytest.approx(0.04, abs=0.005)
    assert found.offset == pytest.approx(0.3, rel=0.2)
    assert found.significant("lag") and found.significant("offset")
    clean = check_torque_sensor(varying_log, VEH)
    assert not clean.significant("lag") and not clean.significant("offset")


def test_a_late_torque_channel_is_compensated_not_taken_for_the_driver_delay(varying_log):
    result = _identified(_late(varying_log, 0.05))
    assert "torque_lag" in _codes(result)
    _within(result, S2, rel=0.10)


@pytest.mark.slow
def test_a_steering_angle_offset_is_estimated_beside_the_driver(varying_log):
    log = _copy(varying_log)
    log["delta_sw"] += 0.02
    result = _identified(log)
    test = result.data["offset_test"]
    assert test["kept"] and test["p_value"] < test["level"], test
    assert not result.nuisance["delta_sw_offset"].fixed
    assert "kept: the log calls for them" in format_report(result)
    _within(result, S2, rel=0.10)


@pytest.mark.slow
def test_a_clean_log_is_reported_without_the_offsets_it_does_not_call_for(varying_log):
    """On a clean log the offsets' joint test does not reject: the driver is reported as
    fitted without them, by one Gauss–Newton step from the joint optimum. Independent
    truths: the solve with no offsets at all (``nuisance="none"``) — the same estimates
    within a tenth of their standard deviation and the same fit — and the solve with the
    offsets named (always estimated), whose standard deviations the report keeps. (The
    adequacy checks, whose window refits may widen intervals, are left out: the three
    runs' windows differ in their offsets.)"""
    result = _identified(varying_log, adequacy=False)
    test = result.data["offset_test"]
    assert not test["kept"] and test["p_value"] >= test["level"], test
    assert set(test["offsets"]) == {"delta_sw_offset", "theta_near_offset", "theta_far_offset"}
    for name in test["offsets"]:
        assert result.nuisance[name].fixed and result.nuisance[name].value == 0.0
    without = _identified(varying_log, nuisance="none", adequacy=False)
    joint = _identified(varying_log, nuisance=test["offsets"], adequacy=False)
    for name in (*NAMES, "tau_p"):
        est, ref = result.params[name], without.params[name]
        assert abs(est.value - ref.value) <= 0.1 * ref.std, name
        assert est.std == pytest.approx(joint.params[name].std, rel=1e-9), name
    for window in ("identification", "validation"):
        assert result.fit[window]["gamma_d"]["fit_percent"] == pytest.approx(
            without.fit[window]["gamma_d"]["fit_percent"], abs=0.05)
    assert not {"at_bound", "sensor_offset"} & _codes(result)
    assert "not called for by the log" in format_report(result)
    _within(result, S2, rel=0.05)


def test_offsets_that_stand_for_one_another_stay_small_when_named(varying_log):
    """Named offsets are always estimated. On a clean log of varying speed the
    steering-angle and near-angle offsets shift the driver's torque alike: their split is
    the prior's (small, far from the search bounds, no warning about them) and the result
    lists them as alike."""
    result = _identified(varying_log, nuisance=["delta_sw_offset", "theta_near_offset",
                                                "theta_far_offset"])
    assert "offset_test" not in result.data
    alike = result.data["offsets_alike"]
    assert any({"delta_sw_offset", "theta_near_offset"} <= set(g) for g in alike), alike
    for name in ("delta_sw_offset", "theta_near_offset"):
        est = result.nuisance[name]
        assert abs(est.value) < 0.02 and not est.at_bound, name  # bounds ±0.1, ±0.05 rad
    assert not {"at_bound", "sensor_offset"} & _codes(result)
    _within(result, S2, rel=0.05)


@pytest.mark.slow
def test_hands_off_while_the_assist_holds_the_wheel_is_found_and_left_out(varying_log):
    """5 s in which the logged driver torque is only sensor noise while the assist applies
    what the driver did: the window is named and excluded, the estimate stays close."""
    log = _copy(varying_log)
    rows = (log["t"] >= 15.0) & (log["t"] < 20.0)
    log["gamma_a"] = np.where(rows, log["gamma_d"], log.get("gamma_a", 0.0 * log["t"]))
    log["gamma_d"] = np.where(rows, np.random.default_rng(3).normal(0, 0.02, rows.size),
                              log["gamma_d"])
    result = _identified(log)
    windows = [(a, b) for _, a, b in result.excluded]
    assert any(a < 20.0 and b > 15.0 for a, b in windows), windows
    assert "excluded_window" in _codes(result)
    _within(result, S2, rel=0.10)


def test_constant_speed_group_is_flagged_with_kr_far_from_its_truth(constant_log):
    """Kr held far from its truth by its bounds (3–5 against 1.05): at constant speed the
    data cannot tell Kr·v from Kp and Kc, so the group is reported wherever Kr ends; the
    parameters at a bound (tau_p here) take part in the analysis."""
    result = identify(constant_log, VEH, bounds={"Kr": (3.0, 5.0)})
    groups = [set(g) for g in result.identifiability.groups]
    assert any("Kr" in g and g & {"Kp", "Kc"} for g in groups), groups
    assert "unidentifiable" in _codes(result)
    assert result.params["tau_p"].at_bound and "tau_p" in result.identifiability.names


@pytest.mark.slow
def test_profile_likelihood_finds_the_flat_direction_at_constant_speed(constant_log):
    """Kp, Kc and Kr are not separable at one speed: Kr's profile stays below the 95 %
    level over its whole search range, so the reported interval is the profile's."""
    result = identify(constant_log, VEH, profile=["Kr", "Kt"])
    kr, kt = result.profiles["Kr"], result.profiles["Kt"]
    assert kr.flat_low or kr.flat_high
    assert "profile_ci" in _codes(result)
    assert tuple(result.params["Kr"].ci95) == kr.interval
    # Kt is determined: a closed profile interval around the estimate, close to Wald's.
    assert not (kt.flat_low or kt.flat_high)
    assert kt.interval[0] < result.params["Kt"].value < kt.interval[1]



class _ColumnFriction:
    """Coulomb friction of the column as a simulator hook (torque on the column): held
    over each 10 ms period at the steering rate the period ends with, found by bisection
    on the column's first-order response."""

    period = 0.01

    def __init__(self, level, eps):
        self.level, self.eps = level, eps
        self.decay = np.exp(-self.period * VEH.Bs / VEH.Is)

    def step(self, t, m):
        net, start = m["gamma_d"] - m["gamma_s"], m["delta_dot"]
        lo, hi = -self.level, self.level
        for _ in range(40):
            f = 0.5 * (lo + hi)
            end = start * self.decay + (net + f) / VEH.Bs * (1 - self.decay)
            lo, hi = (lo, f) if f + self.level * np.tanh(end / self.eps) > 0 else (f, hi)
        return 0.5 * (lo + hi)


@pytest.mark.slow
def test_physical_column_friction_is_modelled_and_the_driver_recovered(meander):
    """0.4 N·m of friction in the column, which the driver feels on the wheel and which
    no channel logs: the fit models it, estimates its level and recovers the driver."""
    log = simulate(meander, VEH, S2, varying_speed, duration=60.0,
                   s_start=meander.marker("P1"), motor_noise=0.5, measurement_noise=0.005,
                   seed=21, assist=_ColumnFriction(0.4, 0.015)).log
    log["gamma_a"] = np.zeros_like(log["t"])
    result = _identified(log)
    assert "column_friction" in _codes(result)
    assert result.sensor_check.friction == pytest.approx(0.4, rel=0.2)
    _within(result, S2, rel=0.10)


@pytest.mark.slow
def test_prediction_error_recovers_the_driver_on_a_closed_loop_log(varying_log):
    """PEM on S2 with 0.5 N·m of motor noise: within 5 %, its noise model estimated and
    the method recorded in the result."""
    result = _identified(varying_log, method="pem")
    _within(result, S2, rel=0.05)
    data = result.to_dict()
    assert data["solver"]["method"] == "pem"
    assert 0.0 < data["solver"]["noise"]["process_gamma_d"] < 0.5
    with pytest.raises(ValueError, match="method"):
        _identified(varying_log, method="ls")
