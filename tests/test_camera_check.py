"""The camera timing check: visual angles logged late against the steering, found from
the vehicle's own motion and moved earlier before the fit."""

import numpy as np
import pytest

from mpc_share.identification import identify
from mpc_share.identification._camera import (
    FLOOR,
    camera_rows,
    check_camera_timing,
    compensate_camera,
)
from mpc_share.params import load_driver, load_vehicle
from mpc_share.sim import simulate

VEH = load_vehicle()


def _late(log, lag):
    t = log["t"]
    return {**log, **{c: np.interp(t - lag, t, log[c]) for c in ("theta_near", "theta_far")}}


@pytest.mark.parametrize("name", ["varying_log", "constant_log"])
def test_a_clean_log_has_no_latency(name, request):
    found = check_camera_timing(request.getfixturevalue(name), VEH)
    assert abs(found.lag) < 0.003 and not found.significant
    assert found.explained > 0.99


@pytest.mark.parametrize("lag", [0.02, 0.05, 0.12])
def test_a_latency_is_measured_and_removed(varying_log, lag):
    late = _late(varying_log, lag)
    found = check_camera_timing(late, VEH)
    assert found.lag == pytest.approx(lag, abs=0.003)
    assert found.significant and found.lag_std < 0.003
    fixed = compensate_camera(late, found)
    assert abs(check_camera_timing(fixed, VEH).lag) < 0.003
    assert fixed["delta_sw"] is late["delta_sw"]  # only the camera's channels move


def test_a_late_steering_angle_is_not_taken_for_the_camera(varying_log):
    t = varying_log["t"]
    log = {**varying_log, "delta_sw": np.interp(t - 0.05, t, varying_log["delta_sw"])}
    found = check_camera_timing(log, VEH)
    assert found.lag == pytest.approx(-0.05, abs=0.005) and not found.significant
    assert compensate_camera(log, found)["theta_near"] is log["theta_near"]


def test_without_road_curvature_or_enough_data_there_is_no_check(varying_log):
    no_rho = {k: v for k, v in varying_log.items() if k != "rho"}
    assert camera_rows(no_rho).size == 0 and check_camera_timing(no_rho, VEH) is None
    short = {k: v[:800] for k, v in varying_log.items()}  # 8 s
    assert check_camera_timing(short, VEH) is None


def test_a_floor_keeps_small_findings_from_moving_the_angles(varying_log):
    found = check_camera_timing(_late(varying_log, 0.5 * FLOOR), VEH)
    assert found.lag == pytest.approx(0.5 * FLOOR, abs=0.002) and not found.significant


@pytest.mark.slow
def test_identify_moves_late_angles_back_and_recovers_the_delay(meander):
    # paper:default has a 40 ms processing delay: a 60 ms camera left in would make it
    # look like a driver reacting before the road moves.
    driver = load_driver("paper:default")
    log = simulate(meander, VEH, driver, lambda t: (65 + 20 * np.sin(np.asarray(t) / 6)) / 3.6,
                   duration=60.0, s_start=meander.marker("P1"), motor_noise=0.5,
                   measurement_noise=0.005, seed=5).log
    result = identify(_late(log, 0.06), VEH, ident_range=(0.0, 40.0), valid_range=(40.0, 59.9))
    (warning,) = [w for w in result.warnings if w.code == "camera_latency"]
    assert warning.params == ("tau_p",) and "ms late against the steering" in warning.message
    (check,) = result.data["camera_check"]
    assert check["compensated"] and check["lag_s"] == pytest.approx(0.06, abs=0.003)
    assert result.params["tau_p"].value == pytest.approx(driver.tau_p, abs=0.01)
    assert result.params["T_N"].value == pytest.approx(driver.T_N, rel=0.1)
    assert "bound_pull" not in {w.code for w in result.warnings}


def test_a_wrong_curvature_column_is_not_trusted(varying_log):
    # Zeros on a winding road: the prediction misses the road's share of the angle's
    # motion, which reads as a lag; the check sees the poor fit and does not act.
    late = _late(varying_log, 0.05)
    found = check_camera_timing({**late, "rho": np.zeros_like(late["rho"])}, VEH)
    assert found.explained < 0.98 and not found.significant
