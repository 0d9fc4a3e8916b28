"""Closed-loop simulator: analytic steady state, lane keeping, events, noise, assist hook."""

import numpy as np
import pytest

from mpc_share.cli._events import parse_distraction, parse_gust
from mpc_share.dynamics import linearize, steady_state
from mpc_share.logs import REQUIRED_COLUMNS, read_log, write_log
from mpc_share.params import load_driver, load_vehicle
from mpc_share.road import Segment, Track, load_track
from mpc_share.sim import (
    Distraction,
    Gust,
    closed_loop_metrics,
    simulate,
)

VEH = load_vehicle()
LONG_ARC = Track("arc", (Segment("straight", 50.0), Segment("arc", 3000.0, 1 / 200, 1 / 200)))
STRAIGHT = Track("straight", (Segment("straight", 2000.0),))


def test_long_arc_settles_to_spec_steady_state():
    drv = load_driver("paper:default")
    result = simulate(LONG_ARC, VEH, drv, 18.0, far_point="linear", s_end=2500.0)
    x, out = steady_state(linearize(VEH, drv, 18.0), 1 / 200)
    log = result.log
    for column, expected in (("delta_sw", 0.2371), ("gamma_d", 2.0434), ("gamma_s", 2.0434),
                             ("y_cg", 0.1047), ("psi_l", 0.00389)):
        assert log[column][-1] == pytest.approx(expected, rel=0.01), column
    assert log["delta_sw"][-1] == pytest.approx(x[4], rel=0.01)
    assert log["y_cg"][-1] == pytest.approx(out[0], rel=0.01)


def test_meander_s1_stays_in_lane_and_log_is_spec_valid(tmp_path):
    track = load_track("meander")
    result = simulate(track, VEH, load_driver("paper:S1"), 60 / 3.6)
    assert result.info["completed"]
    assert result.metrics["lane_exit_s"] == 0.0
    assert result.metrics["max_abs_y"] < 0.5 * (track.lane_width - VEH.width)
    path = tmp_path / "log.parquet"
    write_log(path, result.log)
    back = read_log(path)
    assert set(REQUIRED_COLUMNS) <= set(back)
    for column in ("gamma_a", "y_cg", "psi_l", "rho", "s", "x", "y", "heading"):
        assert column in back
    np.testing.assert_allclose(back["gamma_d"], result.log["gamma_d"])
    assert np.all(np.diff(back["t"]) > 0)


def test_world_pose_matches_track_projection():
    track = load_track("meander")
    result = simulate(track, VEH, load_driver("paper:S2"), 15.0, duration=40.0)
    log = result.log
    idx = np.arange(0, log["t"].size, 250)
    s, offset, psi = track.project(log["x"][idx], log["y"][idx], log["heading"][idx])
    np.testing.assert_allclose(s, log["s"][idx], atol=1e-3)
    np.testing.assert_allclose(offset, log["y_cg"][idx], atol=1e-3)
    np.testing.assert_allclose(psi, log["psi_l"][idx], atol=1e-6)
    # near angle of docs/model.md
    l_s = VEH.l_s
    np.testing.assert_allclose(log["theta_near"], 2 * log["psi_l"] + log["y_cg"] / l_s,
                               atol=1e-12)


def test_distraction_freezes_visual_inputs():
    track = load_track("distraction")  # 200 m straight, then a left arc of R = 120 m
    drv = load_driver("paper:S4")
    nominal = simulate(track, VEH, drv, 60 / 3.6, duration=25.0)
    distracted = simulate(track, VEH, drv, 60 / 3.6, duration=25.0,
                          distractions=[Distraction(10.0, 3.0)])
    before = nominal.log["t"] < 10.0
    np.testing.assert_array_equal(nominal.log["y_cg"][before], distracted.log["y_cg"][before])
    assert distracted.metrics["max_abs_y"] > nominal.metrics["max_abs_y"] + 0.3


def test_gust_pushes_the_car_downwind():
    result = simulate(STRAIGHT, VEH, load_driver("paper:S1"), 20.0, duration=12.0,
                      gusts=[Gust(2.0, 2.0, 1500.0)])
    log = result.log
    window = (log["t"] > 2.0) & (log["t"] < 3.0)
    assert np.all(log["f_w"][window] == 1500.0)
    assert log["y_cg"][window].max() > 0.02  # pushed left (positive)
    assert abs(log["y_cg"][-1]) < 0.05  # and recovered


def test_noise_is_seeded():
    drv = load_driver("paper:S3")
    kw = dict(duration=10.0, motor_noise=0.5, measurement_noise=0.02)
    a = simulate(STRAIGHT, VEH, drv, 20.0, seed=1, **kw).log
    b = simulate(STRAIGHT, VEH, drv, 20.0, seed=1, **kw).log
    c = simulate(STRAIGHT, VEH, drv, 20.0, seed=2, **kw).log
    np.testing.assert_array_equal(a["gamma_d"], b["gamma_d"])
    assert not np.allclose(a["gamma_d"], c["gamma_d"])
    assert np.std(a["y_cg"]) > 0  # motor noise moves the car on a straight


class ConstantAssist:
    period = 0.04

    def __init__(self):
        self.calls = []

    def step(self, t, measurement):
        self.calls.append((t, dict(measurement)))
        return 1.0, {"qp_status": 1.0}


def test_assist_hook_supplies_gamma_a_every_period():
    hook = ConstantAssist()
    result = simulate(STRAIGHT, VEH, load_driver("paper:S1"), 20.0, duration=4.0, assist=hook)
    times = np.array([t for t, _ in hook.calls])
    np.testing.assert_allclose(np.diff(times), 0.04, atol=1e-9)
    assert np.all(result.log["gamma_a"] == 1.0)
    assert np.all(result.log["qp_status"] == 1.0)
    keys = set(hook.calls[0][1])
    assert {"theta_near", "theta_far", "delta", "gamma_s", "gamma_d", "v", "r"} <= keys
    # +1 N·m on the wheel steers left against the driver's reflex
    assert result.log["y_cg"][-1] > 0.0
    # the measurement handed to the controller is the state at that instant
    t_mid, meas = hook.calls[50]
    k = int(round(t_mid / 0.01))
    assert meas["delta"] == pytest.approx(result.log["delta_sw"][k], abs=1e-12)
    assert meas["y_cg"] == pytest.approx(result.log["y_cg"][k], abs=1e-12)
    # ... and the perceived signals are the log's own: fresh projection, same gamma_s
    for key, column in (("s", "s"), ("gamma_s", "gamma_s"), ("theta_near", "theta_near")):
        assert meas[key] == pytest.approx(result.log[column][k], abs=1e-12), key


def test_speed_profile_and_tau_p():
    t = np.linspace(0, 60, 61)
    v = 15 + 5 * np.sin(t / 10)
    drv = load_driver("paper:default")
    result = simulate(load_track("meander"), VEH, drv, (t, v), duration=30.0)
    np.testing.assert_allclose(result.log["v"], np.interp(result.log["t"], t, v))
    assert result.metrics["max_abs_y"] < 0.85


def test_metrics_by_hand():
    log = {"t": np.arange(4) * 0.5, "y_cg": np.array([0.0, 1.0, -0.9, 0.2]),
           "delta_sw": np.zeros(4), "gamma_d": np.array([1.0, -1.0, 2.0, 0.0]),
           "gamma_a": np.array([0.05, 0.5, -1.0, 1.0])}
    m = closed_loop_metrics(log, 3.5, 1.8)
    assert m["max_abs_y"] == 1.0
    assert m["lane_exit_s"] == pytest.approx(1.0)  # two samples beyond 0.85 m
    assert m["conflict_ratio"] == pytest.approx(0.5)  # samples 1 and 2 oppose
    assert m["conflict_energy"] == pytest.approx((0.5 + 2.0) * 0.5)


@pytest.mark.parametrize("text", ["3", "a:b", "1:-2", "nan:1"])
def test_bad_event_strings(text):
    with pytest.raises(ValueError):
        parse_distraction(text)
    with pytest.raises(ValueError):
        parse_gust(text + ":5")
