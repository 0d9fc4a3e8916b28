"""The pose smoother against a synthetic drive whose road-frame states are known exactly.

The truth is built here, not by the simulator: an offset and heading error chosen as
functions of time on a road of clothoids and arcs, the arc length integrated finely from
the speed, the world pose and yaw rate derived from them; then 10 Hz fixes and a gyro with
known noise.
"""

import math

import numpy as np
import pytest

from mpc_share.prepare import gyro_noise, interpolate_updates, smooth_pose
from mpc_share.road import load_track

POSITION_SIGMA, HEADING_SIGMA, GYRO_SIGMA = 0.1, 0.005, 0.002  # m, rad, rad/s per sample
DT, FINE = 0.01, 20  # s, sub-steps of the truth's integration


def _truth(duration: float = 80.0):
    """Road-frame states, world pose and yaw rate of a drive along ``meander``."""
    track = load_track("meander")
    t_fine = np.arange(0.0, duration + DT / 2, DT / FINE)
    v = 18.0 + 4.0 * np.sin(2 * np.pi * t_fine / 30.0)
    # An offset with slow wander and the driver's faster corrections (m).
    y = (0.25 * np.sin(2 * np.pi * 0.03 * t_fine) + 0.08 * np.sin(2 * np.pi * 0.4 * t_fine + 1)
         + 0.03 * np.sin(2 * np.pi * 1.1 * t_fine + 2))
    y_rate = np.gradient(y, t_fine)
    psi = np.arcsin(y_rate / v)  # y' = v·sin(psi_L) without sideslip
    h = DT / FINE
    s = 40.0 + np.concatenate(([0.0], np.cumsum(h * 0.5 * (v[1:] + v[:-1]))))
    for _ in range(6):  # fixed point of s = s0 + ∫ v·cos(psi_L)/(1 − rho(s)·y) dt
        rate = v * np.cos(psi) / (1 - track.curvature(s) * y)
        s = 40.0 + np.concatenate(([0.0], np.cumsum(h * 0.5 * (rate[1:] + rate[:-1]))))
    x0, y0, road_heading, _ = track.evaluate(s)
    heading = road_heading + psi
    world_x, world_y = x0 - y * np.sin(road_heading), y0 + y * np.cos(road_heading)
    r = np.gradient(np.unwrap(heading), t_fine)
    rows = slice(None, None, FINE)
    truth = {name: values[rows] for name, values in
             (("t", t_fine), ("v", v), ("y_cg", y), ("psi_l", psi), ("s", s), ("x", world_x),
              ("y", world_y), ("heading", heading), ("r", r))}
    return track, truth


@pytest.fixture(scope="module")
def drive():
    track, truth = _truth()
    rng = np.random.default_rng(7)
    t = truth["t"]
    fixes = np.arange(0, t.size, 10)  # 10 Hz
    x = truth["x"][fixes] + POSITION_SIGMA * rng.standard_normal(fixes.size)
    y = truth["y"][fixes] + POSITION_SIGMA * rng.standard_normal(fixes.size)
    heading = truth["heading"][fixes] + HEADING_SIGMA * rng.standard_normal(fixes.size)
    r = truth["r"] + GYRO_SIGMA * rng.standard_normal(t.size)
    s_fix, offset, psi_fix = track.project(x, y, heading)
    return track, truth, fixes, r, s_fix, offset, psi_fix


def _rms(a):
    return float(np.sqrt(np.mean(np.square(a))))


def test_smoother_recovers_the_offset_and_heading_error(drive):
    track, truth, fixes, r, s_fix, offset, psi_fix = drive
    t = truth["t"]
    density = gyro_noise(t, r)
    assert density == pytest.approx(GYRO_SIGMA * math.sqrt(DT), rel=0.1)
    guess = interpolate_updates(t, t[fixes], s_fix, 0.5)
    result = smooth_pose(t, truth["v"], r, np.zeros(t.size), fixes, np.zeros(fixes.size),
                         s_fix, offset, psi_fix, track.curvature, None, None, density,
                         np.nan_to_num(guess))
    inside = slice(200, -200)  # the ends of a smoother see the fixes from one side only
    y_error = (result.y_cg - truth["y_cg"])[inside]
    psi_error = (result.psi_l - truth["psi_l"])[inside]
    # 0.1 m fixes at 10 Hz with a 2e-4 rad/s/√Hz gyro: the optimal smoother's offset
    # error is about 1.1 cm (its spectrum integrated); the heading error's a few 0.1 mrad.
    assert _rms(y_error) < 0.016
    assert _rms(psi_error) < 4e-4
    assert _rms((result.s - truth["s"])[inside]) < 0.03
    # The un-smoothed derivation (the fixes' own offset and heading error, interpolated)
    # is several times worse.
    raw_y = interpolate_updates(t, t[fixes], offset, 0.5)[inside] - truth["y_cg"][inside]
    raw_psi = interpolate_updates(t, t[fixes], psi_fix, 0.5)[inside] - truth["psi_l"][inside]
    assert _rms(y_error) < 0.25 * _rms(raw_y)
    assert _rms(psi_error) < 0.1 * _rms(raw_psi)
    # The fixes' noise, estimated from their residuals.
    assert result.position_sigma == pytest.approx(POSITION_SIGMA, rel=0.1)
    assert result.heading_sigma == pytest.approx(HEADING_SIGMA, rel=0.15)
    assert abs(result.gyro_bias) < 2e-4
    assert result.speed_scale == pytest.approx(1.0, abs=2e-3)
    # The smoother's own uncertainty of the offset matches its actual error.
    assert 0.6 < _rms(y_error) / result.offset_sigma < 1.6


def test_smoother_finds_a_gyro_bias_and_a_speed_scale(drive):
    """A gyro reading 3 mrad/s high and a speed logged 2 % low: both are estimated, and
    the offset stays as good as without them."""
    track, truth, fixes, r, s_fix, offset, psi_fix = drive
    t = truth["t"]
    guess = interpolate_updates(t, t[fixes], s_fix, 0.5)
    result = smooth_pose(t, truth["v"] / 1.02, r + 0.003, np.zeros(t.size), fixes,
                         np.zeros(fixes.size), s_fix, offset, psi_fix, track.curvature,
                         POSITION_SIGMA, HEADING_SIGMA, 3e-4, np.nan_to_num(guess))
    assert result.gyro_bias == pytest.approx(0.003, abs=2e-4)
    assert result.speed_scale == pytest.approx(1.02, abs=2e-3)
    assert _rms((result.y_cg - truth["y_cg"])[200:-200]) < 0.016


def test_smoother_slow_offset_error_is_the_fixes_own(drive):
    """The smoother neither attenuates the offset nor adds a bias to it: regressed on the
    true offset, the smoothed one has a slope of 1, and its mean error over the drive is
    the mean lateral error of the fixes themselves, which no estimator removes (the gyro
    and the heading measure only the offset's derivatives)."""
    track, truth, fixes, r, s_fix, offset, psi_fix = drive
    t = truth["t"]
    guess = interpolate_updates(t, t[fixes], s_fix, 0.5)
    result = smooth_pose(t, truth["v"], r, np.zeros(t.size), fixes, np.zeros(fixes.size),
                         s_fix, offset, psi_fix, track.curvature, None, None,
                         gyro_noise(t, r), np.nan_to_num(guess))
    inside = slice(200, -200)
    slope = np.polyfit(truth["y_cg"][inside], result.y_cg[inside], 1)[0]
    # The offset's 1 cm of slow error correlates with its slow wander by chance: a
    # few per cent of slope either way; an attenuating smoother would sit below.
    assert slope == pytest.approx(1.0, abs=0.03)
    fixes_error = float(np.mean(offset - truth["y_cg"][fixes]))
    smoothed_error = float(np.mean((result.y_cg - truth["y_cg"])[inside]))
    # The fixes' mean error has a standard deviation of 0.1 m/√800 = 3.5 mm; the
    # smoother's follows it to a third of that.
    assert abs(smoothed_error - fixes_error) < POSITION_SIGMA / math.sqrt(fixes.size) / 3


def test_fixes_are_likeliest_at_their_own_time(drive):
    """The smoother's log-likelihood of the fixes (which prepare's pose latency search
    maximises) is highest with each fix at its own time: 20 ms late or early, the yaw rate
    integrated to the fix disagrees with the road's turn in every bend."""
    track, truth, fixes, r, s_fix, offset, psi_fix = drive
    t = truth["t"]

    def log_likelihood(shift: int) -> float:
        rows = np.clip(fixes + shift, 0, t.size - 1)
        guess = interpolate_updates(t, t[rows], s_fix, 0.5)
        return smooth_pose(t, truth["v"], r, np.zeros(t.size), rows, np.zeros(fixes.size),
                           s_fix, offset, psi_fix, track.curvature, POSITION_SIGMA,
                           HEADING_SIGMA, 3e-4, np.nan_to_num(guess)).log_likelihood

    own = log_likelihood(0)
    # 2·Δℓ far beyond the 6.63 that prepare asks of a latency.
    assert 2 * (own - log_likelihood(2)) > 50
    assert 2 * (own - log_likelihood(-2)) > 50
