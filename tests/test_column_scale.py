"""The column balance's scales in the sensor check: on a log that matches the vehicle
file both are 1; a torque sensor's gain scales the damping term and the aligning torque
alike, a steering-angle gain the damping term alone, and the warning says which, naming
every driver parameter. Truth: the package simulator's log, rescaled."""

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
