"""The intermittent-command check: a residual whose line at the update rate follows the
steering rate is found at that rate, white residuals are flagged at the scan's stated
false-alarm rate, an additive line is not a hold; a hold the scan misses is as fast as the
rate it predicts to resolve (Monte Carlo), and that rate extends tau_p's interval with a
note; on logs, a driver holding the command at 6 Hz is warned about and its tau_p
interval reaches the generating delay, one holding at 10 Hz (below what the scan sees) is
covered by the resolved rate's extension, and a continuous driver is not warned about."""

import math

import numpy as np
import pytest

from mpc_share.identification._intermittent import (
    INTERMITTENT_LEVEL,
    IntermittentCheck,
    _scan_p_value,
    intermittent_check,
    intermittent_widened,
)
from mpc_share.identification._result import ParamEstimate
from mpc_share.identification._shooting import Segment
from tests._bench import confident_wrong, identified_drive
from tests._estimates import wald_estimate

DT = 0.01


def _segments(residual, fitted, t0=0.0, log_index=0, inputs=None):
    t = t0 + DT * np.arange(residual.size)
    segment = Segment("identification", log_index, t,
                      np.zeros((1, t.size)) if inputs is None else inputs,
                      fitted[None, :] + residual[None, :], np.zeros(t.size))
    return [segment], [fitted[None, :]]


# A driver whose torque is its far angle: Kp = 1, no compensation, no delay, k = Kr·v + Kt
# = 1 and a neuromuscular lag far above the band, so that the held command's error is the
# torque's rate times the sawtooth, as in the tests above.
UNIT_DRIVER = {"Kp": 1.0, "Kc": 0.0, "T_I": 1.0, "T_L": 1.0, "tau_p": 0.0, "Kr": 0.0,
               "Kt": 1.0, "T_N": 1e-4}
INPUTS = ("v", "theta_near", "theta_far", "gamma_s", "gamma_a")


def _held_drive(rate, noise, rng, n=6000):
    """A fitted torque (the far angle) and the residual of a driver holding it at
    ``rate`` (Hz, 0: continuous) at a random phase, with white noise of std ``noise``."""
    t = DT * np.arange(n)
    fitted = _steering(t, rng)
    inputs = np.zeros((len(INPUTS), n))
    inputs[0], inputs[2] = 20.0, fitted
    residual = noise * rng.normal(size=n)
    if rate:
        since = np.mod(t + rng.uniform(0, 1 / rate), 1.0 / rate) - 0.5 / rate
        residual -= np.gradient(fitted, DT) * since
    return _segments(residual, fitted, inputs=inputs)


def _steering(t, rng):
    """A smooth fitted torque (N·m): white noise through three 0.5 s moving averages
    (a spectrum below about 1 Hz, without lines)."""
    x = rng.normal(size=t.size + 150)
    for _ in range(3):
        x = np.convolve(x, np.full(50, 1 / 50), mode="valid")
    return 10.0 * x[:t.size]


def test_a_held_command_leaves_a_line_at_its_rate():
    rng = np.random.default_rng(1)
    t = DT * np.arange(12000)
    fitted = _steering(t, rng)
    rate = 6.0
    # The held command's error: the rate times the time since the last update.
    since = np.mod(t, 1.0 / rate) - 0.5 / rate
    residual = -np.gradient(fitted, DT) * since + 0.05 * rng.normal(size=t.size)
    check = intermittent_check(*_segments(residual, fitted), ["gamma_d"], DT)
    assert check.found and check.rate_hz == pytest.approx(rate, abs=0.01)
    assert check.p_value < 1e-6 and check.raw_ratio < check.ratio


def test_an_additive_line_is_not_a_hold():
    """A vibration in the torque: a line in the residual itself, not only in its product
    with the steering rate."""
    rng = np.random.default_rng(2)
    t = DT * np.arange(12000)
    fitted = _steering(t, rng)
    residual = 0.3 * np.sin(2 * math.pi * 7.3 * t) + 0.05 * rng.normal(size=t.size)
    check = intermittent_check(*_segments(residual, fitted), ["gamma_d"], DT)
    assert not check.found and check.raw_ratio > 100.0


def test_white_residuals_alarm_at_the_stated_rate():
    """The scan's p-value is calibrated: on white residuals p < 0.1 in about a tenth of
    the logs (binomial 99 % range for 150 logs: 7 to 24)."""
    rng = np.random.default_rng(3)
    t = DT * np.arange(6000)
    below = 0
    for _ in range(150):
        fitted = _steering(t, rng)
        check = intermittent_check(*_segments(rng.normal(size=t.size), fitted), ["gamma_d"], DT)
        below += check.p_value < 0.1
    assert 7 <= below <= 24


def test_the_p_value_of_several_logs_is_the_gamma_tail():
    # One log: the largest of M exponential ratios to their median ln 2.
    assert _scan_p_value(10.0, 1, 100) == pytest.approx(1 - (1 - 2.0 ** -10) ** 100)
    # Two logs: Gamma(2) power; the tail exp(−s)(1 + s) at s = ratio · median.
    median = 2 * (1 - 1 / 18) ** 3
    s = 8.0 * median
    assert _scan_p_value(8.0, 2, 1) == pytest.approx(math.exp(-s) * (1 + s))


def test_short_or_slow_data_are_not_scanned():
    rng = np.random.default_rng(4)
    short = rng.normal(size=1500)  # 15 s
    assert intermittent_check(*_segments(short, 0 * short), ["gamma_d"], DT) is None
    slow = rng.normal(size=1000)  # 200 s at 5 Hz: the band lies above 0.4 × the rate
    assert intermittent_check(*_segments(slow, 0 * slow), ["gamma_d"], 0.2) is None


def test_the_tau_p_interval_reaches_down_by_the_mean_hold():
    estimates = {"tau_p": wald_estimate(0.125, 0.008), "T_N": wald_estimate(0.1, 0.01)}
    bounds = {"tau_p": (0.0, 0.5)}
    found = IntermittentCheck("gamma_d", 6.0, 40.0, 25.0, 1e-9)
    out, (warning,) = intermittent_widened(found, estimates, bounds)
    assert out["tau_p"].ci95[0] == pytest.approx(estimates["tau_p"].ci95[0] - 1 / 12)
    assert out["tau_p"].ci95[1] == estimates["tau_p"].ci95[1]
    assert out["T_N"] == estimates["T_N"]
    assert warning.code == "intermittent_command" and warning.params == ("tau_p",)
    assert "6.00 Hz" in warning.message and "83 ms" in warning.message
    quiet = IntermittentCheck("gamma_d", 6.0, 12.0, 8.0, 10 * INTERMITTENT_LEVEL)
    vibration = IntermittentCheck("gamma_d", 6.0, 300.0, 400.0, 1e-9)
    assert intermittent_widened(vibration, estimates, bounds) == (estimates, [])
    assert intermittent_widened(quiet, estimates, bounds) == (estimates, [])
    assert intermittent_widened(None, estimates, bounds) == (estimates, [])


def test_a_hold_the_scan_misses_is_faster_than_the_resolved_rate():
    """The check predicts, from the fitted driver and the log's noise, the slowest rate it
    finds with probability 0.95. On drives holding at rates around it (random rate, phase
    and steering), a hold is either found or at least as fast as that drive's resolved
    rate (what extends tau_p) in all but about 5 % of the drives: at most 5 of 80 (54 are
    found, one of the 26 missed is slower: seed 5); both outcomes occur."""
    rng = np.random.default_rng(5)
    noise = 2.0  # N·m: resolved rates of 2.5–4 Hz, inside the band
    out = []
    for rate in rng.uniform(2.5, 4.5, 80):
        check = intermittent_check(*_held_drive(rate, noise, rng), ["gamma_d"], DT,
                                   driver=UNIT_DRIVER, inputs=INPUTS)
        out.append((check.found, check.resolved_hz <= rate))
    found = sum(f for f, _ in out)
    uncovered = sum(not f and not covered for f, covered in out)
    assert 10 <= found <= 70
    assert uncovered <= 5


def test_the_resolved_rate_extends_tau_p_with_a_note():
    estimates = {"tau_p": wald_estimate(0.08, 0.006), "T_N": wald_estimate(0.1, 0.01)}
    bounds = {"tau_p": (0.0, 0.5)}
    unseen = IntermittentCheck("gamma_d", 8.9, 9.0, 12.0, 0.4, resolved_hz=10.0)
    out, (note,) = intermittent_widened(unseen, estimates, bounds)
    assert out["tau_p"].ci95[0] == pytest.approx(estimates["tau_p"].ci95[0] - 0.05)
    assert out["tau_p"].ci95[1] == estimates["tau_p"].ci95[1]
    assert note.code == "hold_unresolved" and note.params == ("tau_p",)
    assert "10.0 Hz" in note.message and "50 ms" in note.message
    # At its bound already: nothing to extend, nothing said.
    at_zero = {"tau_p": ParamEstimate(0.0, 0.004, (0.0, 0.008), False, True)}
    assert intermittent_widened(unseen, at_zero, bounds) == (at_zero, [])
    # A hold found: its own rate, and the warning.
    found = IntermittentCheck("gamma_d", 6.0, 40.0, 25.0, 1e-9, resolved_hz=10.0)
    out, (warning,) = intermittent_widened(found, estimates, bounds)
    assert warning.code == "intermittent_command"
    assert out["tau_p"].ci95[0] == 0.0  # 83 ms below, cut at the search bound


@pytest.mark.slow
def test_a_driver_updating_at_10_hz_is_covered_by_the_resolved_rate():
    """Seed 0 of paper:S1 holding at 10 Hz: the line is below what the scan sees (no
    warning), tau_p comes out some 60 ms above the generating 0, and the resolved rate's
    extension brings its interval down to it."""
    result, truth = identified_drive("paper:S1", 0, intermittent=10.0)
    check = result.data["adequacy"]["intermittent"]
    assert not check["found"] and check["resolved_hz"] < 10.0
    assert result.params["tau_p"].value > 0.04
    assert result.params["tau_p"].ci95[0] <= truth["driver"]["tau_p"] + 0.01
    assert "hold_unresolved" in {n["code"] for n in result.data["notes"]}
    assert confident_wrong(result, truth) == []


@pytest.mark.slow
def test_a_driver_updating_at_6_hz_is_warned_about_and_covered():
    """The independent generator's driver holds the delayed command at 6 Hz: tau_p comes
    out about 85 ms above the generating 40 ms; the warning names it and its interval
    reaches the generating value."""
    result, truth = identified_drive("paper:default", 0, intermittent=6.0)
    check = result.data["adequacy"]["intermittent"]
    assert check["found"] and check["rate_hz"] == pytest.approx(6.0, abs=0.02)
    tau = truth["driver"]["tau_p"]
    assert result.params["tau_p"].value > tau + 0.05
    assert result.params["tau_p"].ci95[0] <= tau
    assert "intermittent_command" in {w.code for w in result.warnings}
    assert confident_wrong(result, truth) == []


@pytest.mark.slow
def test_a_continuous_driver_is_not_warned_about(clean_result):
    result = clean_result
    check = result.data["adequacy"]["intermittent"]
    assert not check["found"] and check["p_value"] > INTERMITTENT_LEVEL
    assert "intermittent_command" not in {w.code for w in result.warnings}
