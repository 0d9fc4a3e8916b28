"""The column balance's scales in the sensor check: on a log that matches the vehicle
file both are 1; a torque sensor's gain scales the damping term and the aligning torque
alike, a steering-angle gain the damping term alone, and the warning says which, naming
every driver parameter; a column driven mostly by fast torque noise (a slow drive) still
balances at 1. Truth: the package simulator's log, rescaled, and a column integrated
here from its equation."""

import numpy as np
import pytest

from mpc_share.identification import check_torque_sensor
from mpc_share.identification._diagnostics import sensor_warnings
from mpc_share.identification._sensor import SCALE_TOLERANCE
from mpc_share.params import DriverParams, load_vehicle

VEH = load_vehicle()


def _scaled(log, channel, factor):
    out = {k: np.array(v, dtype=float) for k, v in log.items()}
    out[channel] = factor * out[channel]
    return out


def _codes(check):
    return [w.code for w in sensor_warnings([check], None)]


def test_a_log_of_the_vehicle_file_balances_at_scale_one(varying_log):
    found = check_torque_sensor(varying_log, VEH)
    assert found.damping_scale == pytest.approx(1.0, abs=SCALE_TOLERANCE / 2)
    assert found.aligning_scale == pytest.approx(1.0, abs=SCALE_TOLERANCE / 2)
    assert not found.scale_off("damping") and not found.scale_off("aligning")
    assert "column_scale" not in _codes(found)


def test_a_torque_sensor_gain_scales_both_terms_alike(varying_log):
    found = check_torque_sensor(_scaled(varying_log, "gamma_d", 0.8), VEH)
    assert found.aligning_scale == pytest.approx(0.8, abs=0.02)
    assert found.damping_scale == pytest.approx(0.8, abs=0.04)
    (warning,) = [w for w in sensor_warnings([found], None) if w.code == "column_scale"]
    assert "torque sensor's gain" in warning.message and "0.80 times" in warning.message
    assert warning.params == tuple(DriverParams.names())


def test_a_steering_angle_gain_scales_the_damping_term_alone(varying_log):
    found = check_torque_sensor(_scaled(varying_log, "delta_sw", 0.85), VEH)
    assert found.damping_scale == pytest.approx(1 / 0.85, abs=0.04)
    assert found.aligning_scale == pytest.approx(1.0, abs=0.02)
    (warning,) = [w for w in sensor_warnings([found], None) if w.code == "column_scale"]
    assert "steering angle logged at 0.8" in warning.message  # 0.85 within the fit


def test_the_scales_are_reported(varying_log):
    entry = check_torque_sensor(varying_log, VEH).to_dict()
    assert {"damping_scale", "damping_scale_std", "aligning_scale",
            "aligning_scale_std"} <= set(entry)
    assert 0 < entry["damping_scale_std"] < 0.02


def _noisy_column(seed: int) -> dict:
    """120 s of ``Is·δ'' = Γd − Bs·δ' − Γs``, ``Γs = K·δ``, driven by a slow steering
    torque and a fast (10 ms) torque noise stronger than it, integrated finely."""
    rng = np.random.default_rng(seed)
    dt, sub, stiffness = 0.01, 20, 20.0
    t = np.arange(0.0, 120.0, dt)
    decay = np.exp(-dt / 0.01)
    noise = np.zeros(t.size)
    for k in range(1, t.size):  # Ornstein–Uhlenbeck, 10 ms, 0.5 N·m
        noise[k] = noise[k - 1] * decay + 0.5 * np.sqrt(1 - decay ** 2) * rng.normal()
    torque = 0.3 * np.sin(2 * np.pi * 0.1 * t) + 0.2 * np.sin(2 * np.pi * 0.37 * t) + noise
    delta, rate, angle, h = np.zeros(t.size), 0.0, 0.0, dt / sub
    for k in range(t.size - 1):
        for j in range(sub):  # the torque linear over the sample, semi-implicit Euler
            drive = torque[k] + (torque[k + 1] - torque[k]) * j / sub
            rate += h * (drive - VEH.Bs * rate - stiffness * angle) / VEH.Is
            angle += h * rate
        delta[k + 1] = angle
    return {"t": t, "delta_sw": delta, "gamma_d": torque, "gamma_s": stiffness * delta}


def test_a_column_driven_mostly_by_fast_noise_balances_at_scale_one():
    """A column whose torque is mostly fast noise, as at 35 km/h: every term of the
    balance goes through one filter (the angle through its derivatives), so the scales
    stay at 1 (within 3 % on each of three drives, 2 % in the median). The
    Savitzky–Golay derivative kernels, which are not the smoothing kernel's derivatives,
    read the damping at 0.45 on these drives."""
    found = [check_torque_sensor(_noisy_column(seed), VEH) for seed in range(3)]
    damping = [f.damping_scale for f in found]
    assert np.median(damping) == pytest.approx(1.0, abs=0.02)
    assert damping == pytest.approx([1.0] * 3, abs=0.03)
    assert [f.aligning_scale for f in found] == pytest.approx([1.0] * 3, abs=0.01)
