"""Noise in the visual angles: measured from the log, and where it is large its bias on
the estimates is measured by a refit with the noise doubled and the intervals extended."""

import numpy as np
import pytest

from mpc_share.identification import identify
from mpc_share.identification._input_noise import NOISE_LEVEL, angle_noise
from mpc_share.params import load_vehicle

VEH = load_vehicle()
RANGES = {"ident_range": (0.0, 40.0), "valid_range": (40.0, 59.9)}


def test_angle_noise_recovers_a_white_noise_on_a_smooth_signal():
    rng = np.random.default_rng(3)
    t = np.arange(0.0, 60.0, 0.01)
    smooth = 0.1 * np.sin(2 * np.pi * 0.3 * t) + 0.03 * np.sin(2 * np.pi * 1.1 * t)
    for sigma in (5e-4, 1e-3, 4e-3):
        assert angle_noise(smooth + rng.normal(0.0, sigma, t.size)) == pytest.approx(
            sigma, rel=0.05)
    # A few large spikes do not count.
    spiky = smooth + rng.normal(0.0, 1e-3, t.size)
    spiky[rng.choice(t.size, 30, replace=False)] += 0.5
    assert angle_noise(spiky) == pytest.approx(1e-3, rel=0.1)
    # A smooth signal has (almost) none: far below the level at which the check acts.
    assert angle_noise(smooth) < 0.1 * NOISE_LEVEL * np.sqrt(np.mean(smooth ** 2))


@pytest.mark.slow
def test_a_quiet_log_is_not_refitted(varying_log):
    result = identify(varying_log, VEH, **RANGES)
    check = result.data["adequacy"]["input_noise"]
    assert max(check["relative"].values()) < NOISE_LEVEL
    assert check["bias"] == {} and "input_noise" not in {w.code for w in result.warnings}


@pytest.mark.slow
def test_noisy_angles_extend_the_intervals_by_their_bias(varying_log):
    rng = np.random.default_rng(5)
    log = {k: np.asarray(v, dtype=float).copy() for k, v in varying_log.items()}
    for name in ("theta_near", "theta_far"):
        log[name] += 0.04 * np.sqrt(np.mean(log[name] ** 2)) * rng.normal(size=log[name].size)
    result = identify(log, VEH, **RANGES)
    check = result.data["adequacy"]["input_noise"]
    assert min(check["relative"].values()) == pytest.approx(0.04, rel=0.25)
    assert set(check["bias"]) >= {"Kp", "Kc", "tau_p", "T_N"}
    for name, bias in check["bias"].items():
        est = result.params[name]
        if est.ci95 is None:
            continue
        low, high = est.ci95
        target = min(max(est.value - 2 * bias, low), high)  # clipped by the bounds
        assert low - 1e-12 <= target <= high + 1e-12, name
    # The same log gives the same result: the added noise is seeded.
    again = identify(log, VEH, **RANGES)
    assert again.data["adequacy"]["input_noise"]["bias"] == check["bias"]
