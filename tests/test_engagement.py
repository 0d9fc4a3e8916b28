"""Attention from the torque, adaptive authority, hands-off events, online identification."""

from __future__ import annotations

import math

import numpy as np
import pytest

from mpc_share.cli import main
from mpc_share.experiments import builtin_scenario, run_scenario
from mpc_share.experiments._engagement import detection_report, identification_report
from mpc_share.experiments._scenarios import MeasurementRecorder
from mpc_share.mpc import MPCSettings, build_assist
from mpc_share.mpc._adaptive import AdaptiveSharedControlMPC
from mpc_share.mpc._engagement import EngagementDetector, EngagementSettings
from mpc_share.mpc._estimator import MEASUREMENTS
from mpc_share.mpc._online import OnlineIdentifier
from mpc_share.params import DRIVER_PARAMETERS, ParameterError, load_driver, load_vehicle
from mpc_share.road import load_track
from mpc_share.sim import Distraction, HandsOff, simulate, sinusoidal_profile

VEHICLE = load_vehicle()
ARC = load_track("distraction")  # 200 m straight, then a left arc of R = 120 m
BEND = load_track("bend150")  # 200 m straight, then a left arc of R = 150 m
SETTINGS = MPCSettings()
PER_STEP = int(round(SETTINGS.dt / 0.01))  # log rows per control step


def _adaptive_run(track, driver, **events):
    assist = build_assist("mpc-adaptive", track=track, vehicle=VEHICLE,
                          driver=load_driver(driver))
    return simulate(track, VEHICLE, load_driver(driver), 60 / 3.6, duration=30.0,
                    assist=assist, **events)


@pytest.fixture(scope="module")
def distracted():
    """S4 on the arc, visual input frozen 3 s from t = 10 s, mpc-adaptive."""
    return _adaptive_run(ARC, "paper:S4", distractions=(Distraction(10.0, 3.0),))


def test_hands_off_zeroes_the_driver_torque():
    log = simulate(BEND, VEHICLE, load_driver("paper:S1"), 60 / 3.6, duration=18.0,
                   hands_off=(HandsOff(12.0, 4.0),)).log
    t, gamma_d = log["t"], log["gamma_d"]
    off = (t >= 12.01) & (t < 16.0)
    assert np.all(gamma_d[off] == 0.0)
    assert np.all(log["hands_off"][off] == 1.0) and log["hands_off"][t < 12.0].max() == 0.0
    # The driver was steering into the bend, and takes the wheel back after the event.
    assert np.abs(gamma_d[(t > 11.0) & (t < 12.0)]).max() > 0.1
    assert np.abs(gamma_d[t > 16.5]).max() > 0.5


def test_detector_flags_the_distraction_quickly(distracted):
    log = distracted.log
    report = detection_report(log, (Distraction(10.0, 3.0),))
    assert report["false_alarms"] == 0 and report["alarms"] >= 1
    # On the straight the frozen view is the real one: no torque evidence before the arc.
    assert report["delay_after_evidence_s"] <= 0.5
    assert report["delay_s"] <= 1.0
    assert set(np.unique(log["engagement_flag"][np.isfinite(log["engagement_flag"])])) <= {0, 1}
    engagement = log["driver_engagement"]
    assert np.nanmin(engagement) >= 0.0 and np.nanmax(engagement) <= 1.0


def test_detector_quiet_on_an_attentive_driver():
    log = _adaptive_run(ARC, "paper:S4").log
    assert detection_report(log)["alarms"] == 0
    assert np.nanmin(log["authority_engagement"]) == 1.0


def test_adaptive_torque_within_limits_and_smooth(distracted):
    log = distracted.log
    gamma_a = log["gamma_a"][::PER_STEP]
    assert np.max(np.abs(gamma_a)) <= SETTINGS.limits.gamma_a_max + 1e-12
    assert np.max(np.abs(np.diff(gamma_a))) <= SETTINGS.rate_step + 1e-9
    scheduled = log["authority_engagement"]
    t = log["t"]
    # Authority is taken during the event and handed back after it, gradually.
    assert scheduled[(t > 12.5) & (t < 13.0)].max() == 0.0
    assert scheduled[t > 28.0].min() == 1.0
    assert np.max(np.abs(np.diff(scheduled[::PER_STEP]))) <= 0.2 + 1e-12


def test_adaptive_keeps_the_lane_hands_off():
    result = _adaptive_run(BEND, "paper:S1", hands_off=(HandsOff(12.0, 4.0),))
    assert result.metrics["max_abs_y"] <= 0.85
    assert np.max(np.abs(result.log["gamma_a"])) <= 5.0 + 1e-12
    assert detection_report(result.log, (HandsOff(12.0, 4.0),))["delay_s"] <= 0.5


def test_detector_innovation_grows_when_the_hands_are_off():
    detector = EngagementDetector(load_driver("paper:S1"))
    x0 = np.zeros(9)
    x0[MEASUREMENTS.slot("delta")] = 0.0
    # The model asks for torque (the driver sees a bend), the measured torque is zero.
    for _ in range(10):
        detector.update(x0, v=16.7, theta_near=0.0, theta_far=0.05, gamma_s=0.0,
                        gamma_a=0.0, h=0.04)
    assert detector.flag and detector.engagement == 0.0


def test_detector_scale_starts_as_a_mean_square():
    # A driver the model explains exactly (no torque, nothing seen): the innovation is 0
    # and the scale is sigma_0's share of the mean square, sigma_0·sqrt(prior/(prior + t)).
    st = EngagementSettings()
    detector = EngagementDetector(load_driver("paper:S1"))
    for _ in range(25):
        detector.update(np.zeros(9), v=16.7, theta_near=0.0, theta_far=0.0, gamma_s=0.0,
                        gamma_a=0.0, h=0.04)
    learnt = 25 * 0.04  # every sample is evidence-free
    expected = st.sigma_0 * np.sqrt(st.scale_prior / (st.scale_prior + learnt))
    assert detector.scale == pytest.approx(expected, rel=1e-9)
    assert detector.innovation == 0.0 and not detector.flag


@pytest.mark.parametrize("far_jerk, blanked", [(0.01, True), (1.0, False)])
def test_detector_blanks_a_kink_of_the_far_angle(far_jerk, blanked):
    # The far angle moves smoothly, then steps by 0.015 rad (below far_jump: a tangent
    # point that jumped late in the period); the kink blanks the evidence.
    st = EngagementSettings(far_jerk=far_jerk)
    detector = EngagementDetector(load_driver("paper:S1"), st)
    far = [0.001 * k for k in range(10)] + [0.024]
    for theta_far in far:
        detector.update(np.zeros(9), v=16.7, theta_near=0.0, theta_far=theta_far,
                        gamma_s=0.0, gamma_a=0.0, h=0.04)
    assert abs(detector.innovation) > 0.01
    assert (detector.normalised == 0.0) == blanked


def test_hold_forecast_keeps_the_lane():
    scenario = builtin_scenario("distraction-arc")
    metrics = run_scenario(scenario, "mpc-disturbance",
                           settings=MPCSettings(forecast="hold")).metrics
    assert metrics["lane_exit_s"] == 0.0 and metrics["max_abs_y"] <= 0.85
    with pytest.raises(ParameterError, match="forecast"):
        MPCSettings(forecast="crystal-ball")


def _recorded(driver: str, duration: float):
    recorder = MeasurementRecorder(SETTINGS.dt)
    profile = sinusoidal_profile(40 / 3.6, 90 / 3.6, 30.0, duration + 5)
    track = load_track("meander")
    simulate(track, VEHICLE, load_driver(driver), profile, duration=duration,
             assist=recorder)
    return [MEASUREMENTS.pack(m) for m in recorder.measurements]


def test_online_identifier_recovers_s4():
    samples = _recorded("paper:S4", 45.0)
    ident = OnlineIdentifier(VEHICLE, load_driver("paper:default"))
    estimate = None
    for meas in samples:
        estimate = ident.step(meas, 0.0, SETTINGS.dt) or estimate
    truth = load_driver("paper:S4")
    assert estimate is not None and len(ident.update_ms) >= 30
    for name in truth.names():
        true = getattr(truth, name)
        ref = abs(true) if true else DRIVER_PARAMETERS[name].scale
        assert abs(getattr(estimate, name) - true) <= 0.1 * ref, name
    # The processing delay (0 for S4) may be undetermined by the last window; it then
    # stays where earlier windows put it.
    assert ident.identifiable.sum() >= 7


def test_online_identifier_keeps_the_prior_without_excitation():
    prior = load_driver("paper:default")
    ident = OnlineIdentifier(VEHICLE, prior)
    meas = MEASUREMENTS.pack(dict.fromkeys(MEASUREMENTS, 0.0) | {"v": 20.0})
    estimate = None
    for _ in range(int(15 / SETTINGS.dt)):
        estimate = ident.step(meas, 0.0, SETTINGS.dt) or estimate
    assert estimate is not None
    np.testing.assert_allclose(estimate.to_vector(), prior.to_vector(), rtol=1e-9)
    assert not ident.identifiable.any()


@pytest.mark.slow
def test_online_identification_in_the_loop():
    scenario = builtin_scenario("mismatch-online")
    outcome = run_scenario(scenario, "mpc-adaptive")
    report = identification_report(outcome.result.log, load_driver("paper:S4"))
    assert report["converged_s"] <= 60.0
    assert outcome.metrics["lane_exit_s"] == 0.0


def test_adaptive_controller_rebuilds_for_new_parameters():
    mpc = AdaptiveSharedControlMPC(track=ARC, vehicle=VEHICLE, driver=load_driver("paper:S1"))
    meas = dict.fromkeys(MEASUREMENTS, 0.0) | {"v": 16.7, "s": 10.0}
    mpc.step(0.0, meas)
    before = mpc.model_values.copy()
    mpc._p_d = load_driver("paper:S4").to_vector()
    mpc.step(0.04, meas)
    assert not np.allclose(mpc.model_values, before)


@pytest.mark.parametrize("args,match", [
    (["simulate", "--hands-off", "12"], "T0:DURATION"),
    (["simulate", "--forecast", "hold", "--assist", "mpc-partner"], "--forecast"),
    (["simulate", "--assist", "mpc-disturbance", "--forecast", "psychic"], "model or hold"),
    (["simulate", "--online-identification"], "mpc-adaptive"),
    (["export", "--mode", "adaptive", "--out", "{tmp}/solver"], "--mode"),
])
def test_bad_engagement_options_exit_2(capsys, tmp_path, args, match):
    code = main([a.replace("{tmp}", str(tmp_path)) for a in args])
    _, err = capsys.readouterr()
    assert code == 2 and err.count("\n") == 1 and match in err and "Traceback" not in err


def test_adaptive_figures_are_labelled(distracted):
    from mpc_share.plotting_adaptive import engagement_figure, online_parameters_figure
    from tests.test_figures import assert_labelled

    assert_labelled(engagement_figure({"mpc-adaptive": distracted.log},
                                      (Distraction(10.0, 3.0),), "distraction arc"))
    truth, prior = load_driver("paper:S4"), load_driver("paper:default")
    t = np.arange(0.0, 10.0, 0.5)
    log = {"t": t} | {f"param_{name}": np.linspace(getattr(prior, name), getattr(truth, name),
                                                   t.size) for name in truth.names()}
    assert_labelled(online_parameters_figure(log, truth, prior, "online identification"))


def test_mismatch_is_logged_as_unreliable_instead_of_taking_over():
    """An attentive driver whose torque the model explains only to ±1.5 N·m bursts: no
    alarm, the innovation marked unreliable; the hands leaving the wheel still flag."""
    from mpc_share.dynamics import DVR_STATES
    from mpc_share.mpc import EngagementDetector
    from mpc_share.params import load_driver

    driver, v, h, theta_far = load_driver("paper:S1"), 20.0, 0.04, 0.05
    det = EngagementDetector(driver)
    w = driver.Kp * theta_far
    command = (driver.Kr * v + driver.Kt) * w  # the model's steady torque, N·m
    x0 = np.zeros(len(DVR_STATES))
    x0[DVR_STATES.slot("x2")] = w
    rng = np.random.default_rng(3)
    flags, unreliable = [], []
    st = det.settings
    plain, plain_max = 0.0, 0.0  # the CUSUM of the rule normalised by the learnt scale
    for k in range(int(80 / h)):
        t = k * h
        # Bursts of 1.5 N·m for 1 s every 6 s (a bend) over 0.2 N·m of noise.
        mismatch = (1.5 * math.sin(2 * math.pi * (t % 6.0)) if t % 6.0 < 1.0 else 0.0) \
            + rng.normal(0, 0.2)
        hands_off = t >= 70.0
        x0[DVR_STATES.slot("gamma_d")] = 0.0 if hands_off else command + mismatch
        det.update(x0, v=v, theta_near=0.0, theta_far=theta_far, gamma_s=0.0, gamma_a=0.0,
                   h=h)
        extras = det.extras()
        flags.append(extras["engagement_flag"])
        unreliable.append(extras["innovation_unreliable"])
        if not hands_off:
            z = abs(det.innovation) / (det.scale + st.c_rel * abs(det.gamma_hat))
            plain = min(st.g_max, max(0.0, plain + (z - st.kappa) * h / st.dt_ref))
            plain_max = max(plain_max, plain)
    flags, unreliable = np.array(flags), np.array(unreliable)
    t = np.arange(flags.size) * h
    assert not flags[t < 70.0].any()
    assert unreliable[(t > 20.0) & (t < 70.0)].all()
    # The bursts are far beyond the learnt scale: the plain rule would flag them.
    assert plain_max >= st.threshold
    first = t[np.flatnonzero(flags)[0]]
    assert 70.0 <= first <= 70.5
