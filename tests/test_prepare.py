"""``prepare``: lane polynomials and a map-matched pose to the log format, checked against
the simulator's own angles (the truth a car never logs) and against closed forms."""

import math
import warnings

import numpy as np
import pytest

from mpc_share.cli import main
from mpc_share.dynamics import sideslip_from_aligning_torque
from mpc_share.experiments import gnss_pose_log, lane_camera_log, yaw_rate
from mpc_share.logs import LogError, LogWarning, read_log, write_log
from mpc_share.params import load_driver, load_vehicle
from mpc_share.prepare import (
    PrepareOptions,
    lane_geometry,
    prepare_log,
    shift_polynomial,
    sideslip,
)
from mpc_share.road import CentreLine, load_track, tangent_angle_on_circle, track_from_curvature
from mpc_share.sim import simulate


@pytest.fixture(scope="module")
def drive():
    track, vehicle = load_track("meander"), load_vehicle()
    profile = ([0.0, 15.0, 30.0], [14.0, 22.0, 14.0])
    log = simulate(track, vehicle, load_driver("paper:S1"), profile, s_start=0.0,
                   s_end=560.0, motor_noise=0.5, seed=3).log
    return track, vehicle, log


def _rms(a):
    return float(np.sqrt(np.nanmean(np.square(a))))


def _error(prepared, log, name):
    """Prepared column minus the simulator's, on the prepared log's rows."""
    return prepared[name] - np.interp(prepared["t"], log["t"], log[name])


def _quietly(function, *args, **kwargs):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", LogWarning)
        return function(*args, **kwargs)


def test_lane_geometry_on_a_straight_and_a_circle():
    # A straight lane 0.3 m to the right, turned 0.02 rad to the right of the car.
    straight = np.array([[-0.3, -0.02, 0.0, 0.0]])
    geometry = lane_geometry(straight, np.array([3.5]), 50.0)
    angle = math.atan(0.02)
    assert geometry.psi_l[0] == pytest.approx(angle, abs=1e-12)
    assert geometry.y_cg[0] == pytest.approx(0.3 * math.cos(angle), abs=1e-9)
    assert geometry.roads[0].tangent_far_angle(0.0, geometry.y_cg)[0] == 0.0
    # A left circle of radius 200 m, the car 0.4 m left of the centre, parallel to it:
    # the cubic that fits the circle within 1 mm over 30 m gives the closed-form angle.
    radius, offset = 200.0, 0.4
    x = np.linspace(0.0, 30.0, 300)
    y = (radius - offset) - np.sqrt(radius**2 - x**2)
    cubic = np.polynomial.polynomial.polyfit(x, y, 3)[None, :]
    geometry = lane_geometry(cubic, np.array([3.5]), 30.0)
    assert geometry.y_cg[0] == pytest.approx(offset, abs=2e-3)
    assert geometry.rho[0] == pytest.approx(1 / radius, rel=0.02)
    expected = tangent_angle_on_circle(radius - 1.75, 1.75 - offset)
    far = geometry.roads[0].tangent_far_angle(0.0, geometry.y_cg)[0]
    assert far == pytest.approx(expected, rel=0.01)


def test_camera_polynomial_is_the_cg_polynomial_moved():
    rng = np.random.default_rng(0)
    about_cg = rng.normal(0, [0.5, 0.02, 1e-3, 1e-5], size=(5, 4))
    about_camera = shift_polynomial(about_cg, -1.8)  # the same line, origin 1.8 m ahead
    x = np.linspace(0.0, 40.0, 9)
    cg = np.polynomial.polynomial.polyval(x, about_cg.T)
    camera = np.polynomial.polynomial.polyval(x - 1.8, about_camera.T)
    np.testing.assert_allclose(camera, cg, atol=1e-10)
    np.testing.assert_allclose(shift_polynomial(about_camera, 1.8), about_cg, atol=1e-12)


def test_sideslip_from_yaw_rate_and_steering(drive):
    _, vehicle, log = drive
    pv = {name: getattr(vehicle, name) for name in vehicle.names()}
    r = yaw_rate(log)
    truth = sideslip_from_aligning_torque(log["gamma_s"], r, log["delta_sw"], pv, log["v"])
    dynamic = sideslip(dict(log, r=r), vehicle, "dynamic")
    steady = sideslip(dict(log, r=r), vehicle, "steady")
    assert _rms(dynamic - truth) < 1e-3 * _rms(truth)
    # The steady relation ignores the lateral lag (a fraction of a second): close, not exact.
    assert 1e-3 * _rms(truth) < _rms(steady - truth) < 0.2 * _rms(truth)


def test_lanes_give_the_simulators_angles(drive):
    track, vehicle, log = drive
    raw = lane_camera_log(log, track, rate=20.0, latency=0.06, seed=1)
    prepared = _quietly(prepare_log, raw, PrepareOptions(), vehicle=vehicle)
    report = prepared.report
    assert report.sensor_rate_hz == pytest.approx(20.0, rel=1e-3)
    assert report.latency_estimate_s == pytest.approx(0.06, abs=0.01)
    assert report.gamma_s.startswith("vehicle model")
    out = prepared.log
    for name, share in (("theta_near", 0.1), ("theta_far", 0.1), ("y_cg", 0.1),
                        ("psi_l", 0.1), ("gamma_s", 0.01)):
        assert _rms(_error(out, log, name)) < share * _rms(log[name]), name
    # The last report describes the road 60 ms before it came: the rows after it, which
    # nothing describes, are dropped.
    assert out["t"][-1] == pytest.approx(raw["t"][-1] - 0.06, abs=0.06)
    assert np.isfinite(out["theta_near"][[0, -1]]).all()


def test_marking_polynomials_are_the_centre_line_and_the_width(drive):
    track, vehicle, log = drive
    raw = lane_camera_log(log, track, seed=1)
    centre = _quietly(prepare_log, raw, PrepareOptions(lane_width=3.0, latency=0.06)).log
    markings = {name: values for name, values in raw.items() if not name.startswith("lane_c")}
    for k in range(4):
        markings[f"lane_left_c{k}"] = raw[f"lane_c{k}"] + (1.5 if k == 0 else 0.0)
        markings[f"lane_right_c{k}"] = raw[f"lane_c{k}"] - (1.5 if k == 0 else 0.0)
    from_markings = _quietly(prepare_log, markings, PrepareOptions(latency=0.06)).log
    for name in ("theta_near", "theta_far", "y_cg"):
        np.testing.assert_allclose(from_markings[name], centre[name], atol=1e-12,
                                   equal_nan=True)


def test_dropouts_and_low_confidence(drive):
    track, vehicle, log = drive
    raw = lane_camera_log(log, track, seed=1)
    t = raw["t"]
    blind = (t > 10.0) & (t < 12.0)
    raw["lane_confidence"] = np.where(blind, 0.1, 0.9)
    prepared = _quietly(prepare_log, raw, PrepareOptions(latency=0.06))
    out = prepared.log
    t = out["t"]
    assert np.isnan(out["theta_near"][(t > 10.1) & (t < 11.9)]).all()
    assert np.isfinite(out["theta_near"][(t > 13.0) & (t < 20.0)]).all()
    assert prepared.report.dropouts >= 1
    span = raw["t"][-1] - raw["t"][0]
    assert prepared.report.low_confidence_share == pytest.approx(2.0 / span, abs=0.01)


def test_pose_on_a_track_and_on_its_surveyed_centre_line(drive):
    track, vehicle, log = drive
    raw = gnss_pose_log(log, rate=10.0, position_sigma=0.1, heading_sigma=0.005, seed=2)
    options = PrepareOptions(source="pose", position_sigma=0.1, heading_sigma=0.005)
    on_track = _quietly(prepare_log, raw, options, road=track, vehicle=vehicle).log
    for name, share in (("theta_near", 0.1), ("theta_far", 0.05), ("y_cg", 0.1),
                        ("psi_l", 0.1), ("rho", 0.01)):
        assert _rms(_error(on_track, log, name)) < share * _rms(log[name]), name
    # The same road as a polyline every 5 m in another world frame (rotated, shifted).
    table = track.table
    angle, shift = 0.7, np.array([1200.0, -350.0])
    rotation = np.array([[math.cos(angle), -math.sin(angle)],
                         [math.sin(angle), math.cos(angle)]])
    points = (rotation @ np.vstack([table["x"], table["y"]])[:, ::50]).T + shift
    moved = dict(raw)
    moved["x"], moved["y"] = ((rotation @ np.vstack([raw["x"], raw["y"]])).T + shift).T
    moved["heading"] = raw["heading"] + angle
    line = CentreLine(points[:, 0], points[:, 1], smoothing=0.0)
    on_line = _quietly(prepare_log, moved, options, road=line, vehicle=vehicle).log
    for name in ("theta_near", "theta_far", "y_cg"):
        assert _rms(_error(on_line, on_track, name)) < 0.02 * _rms(log[name]), name
    # Not told the noise: prepare estimates it from the fixes and reports it.
    auto = _quietly(prepare_log, raw, PrepareOptions(source="pose"), road=track,
                    vehicle=vehicle)
    assert auto.report.position_sigma == pytest.approx(0.1, rel=0.15)
    assert auto.report.heading_sigma == pytest.approx(0.005, rel=0.2)
    assert auto.report.yaw_rate_noise > 2e-4  # the gyro's 2e-4 rad/s/√Hz and the model's
    assert "pose noise: positions" in auto.report.describe()
    assert _rms(_error(auto.log, log, "y_cg")) < 0.1 * _rms(log["y_cg"])


def test_track_from_curvature_matches_the_segments():
    track = load_track("meander")
    knots = np.concatenate([np.linspace(a, b, 20) for a, b in
                            zip(track.segment_starts[:-1], track.segment_starts[1:],
                                strict=True)])
    knots = np.unique(knots)
    rebuilt = track_from_curvature(knots, track.curvature(knots), track.lane_width)
    s = np.linspace(0.0, track.length, 400)
    np.testing.assert_allclose(rebuilt.curvature(s), track.curvature(s), atol=1e-6)
    far_truth = track.tangent_far_angle(s[:-20], 0.3)
    np.testing.assert_allclose(rebuilt.tangent_far_angle(s[:-20], 0.3), far_truth, atol=1e-5)


def test_cli_prepare_writes_a_log_identify_reads(drive, tmp_path, capsys):
    track, vehicle, log = drive
    raw = lane_camera_log(log, track, seed=1)
    # A logger's own names and units, read through a mapping.
    raw["SWA_deg"] = np.degrees(raw.pop("delta_sw"))
    write_log(tmp_path / "car.csv", raw)
    (tmp_path / "map.toml").write_text('[columns.delta_sw]\ncolumn = "SWA_deg"\nunit = "deg"\n')
    out, plot = tmp_path / "prepared.csv", tmp_path / "prepared.png"
    code = main(["prepare", str(tmp_path / "car.csv"), "--from", "lanes", "--out", str(out),
                 "--map", str(tmp_path / "map.toml"), "--plot", str(plot)])
    captured = capsys.readouterr()
    assert code == 0, captured.err
    assert "lane camera" in captured.out or "sensor reports: 20.0 Hz" in captured.out
    prepared = read_log(out, fill="split")
    assert _rms(_error(prepared, log, "theta_near")) < 0.1 * _rms(log["theta_near"])
    assert plot.stat().st_size > 10_000


@pytest.mark.parametrize("arguments, message", [
    (["--from", "gps"], "--from must be lanes or pose"),
    (["--from", "pose"], "--from pose needs --road"),
    (["--from", "lanes", "--latency", "soon"], "--latency must be auto"),
    (["--from", "lanes", "--lane-width", "0.2"], "lane width must be within"),
])
def test_cli_prepare_bad_input(drive, tmp_path, capsys, arguments, message):
    track, _, log = drive
    write_log(tmp_path / "car.csv", lane_camera_log(log, track, seed=1))
    out = tmp_path / "prepared.csv"
    code = main(["prepare", str(tmp_path / "car.csv"), "--out", str(out), *arguments])
    err = capsys.readouterr().err
    assert code == 2
    assert message in err and "Traceback" not in err
    assert len(err.strip().splitlines()) == 1
    assert not out.exists()


def test_missing_lanes_and_yaw_rate_are_named(drive):
    track, _, log = drive
    raw = lane_camera_log(log, track, seed=1)
    no_lanes = {name: values for name, values in raw.items() if not name.startswith("lane")}
    with pytest.raises(LogError, match="lane_c0, lane_c1, lane_c2"):
        prepare_log(no_lanes)
    no_yaw = {name: values for name, values in raw.items() if name != "r"}
    with pytest.raises(LogError, match="no gamma_s and no yaw rate r"):
        _quietly(prepare_log, no_yaw, PrepareOptions(latency=0.0))


def test_pose_latency_is_removed_only_when_it_stands_out(drive):
    """No latency: none removed, on each of several noise draws; 30 ms and 100 ms: removed,
    within 3 ms (the peak of the smoother's likelihood of the fixes, far sharper than the
    heading's correlation with the yaw rate)."""
    track, vehicle, log = drive
    options = PrepareOptions(source="pose", position_sigma=0.1, heading_sigma=0.005)
    for seed in range(3):
        raw = gnss_pose_log(log, rate=10.0, position_sigma=0.1, heading_sigma=0.005, seed=seed)
        report = _quietly(prepare_log, raw, options, road=track, vehicle=vehicle).report
        assert report.latency_s is None, (seed, report.latency_estimate_s)
        assert report.latency_error_s > 0
    for latency in (0.03, 0.1):
        raw = gnss_pose_log(log, rate=10.0, latency=latency, position_sigma=0.1,
                            heading_sigma=0.005, seed=5)
        report = _quietly(prepare_log, raw, options, road=track, vehicle=vehicle).report
        assert report.latency_s == pytest.approx(latency, abs=0.003)
        assert report.latency_likelihood_ratio > 100.0
        assert "likelihood peaks at" in report.describe()


def test_pose_latency_the_heading_suggests_but_the_fixes_refute():
    """A GNSS without latency whose heading noise happens to correlate with the yaw rate
    at 15 ± 6 ms (the drive and draw of benchmarks/prepare_roundtrip.py where this
    happened): removing it would put every fix 15 ms early against the gyro, a heading
    error of the latency times the yaw rate in every bend, and several centimetres of
    offset error. The fixes' likelihood refutes it, and the offset stays at the fixes'
    own limit (about 1.3 cm rms)."""
    track, vehicle = load_track("meander"), load_vehicle()

    def speed(t):
        return (65.0 + 25.0 * np.sin(2.0 * np.pi * np.asarray(t) / 40.0)) / 3.6

    log = simulate(track, vehicle, load_driver("paper:default"), speed, s_start=0.0,
                   s_end=1300.0, motor_noise=0.5, measurement_noise=0.01, seed=1).log
    raw = gnss_pose_log(log, rate=10.0, position_sigma=0.1, heading_sigma=0.005, seed=3002)
    prepared = _quietly(prepare_log, raw, PrepareOptions(source="pose"), road=track,
                        vehicle=vehicle)
    report = prepared.report
    # The premise: the correlation alone would have removed a latency.
    assert report.latency_estimate_s > 0.01
    assert report.latency_estimate_s > 2.0 * report.latency_error_s
    assert report.latency_s is None
    assert report.latency_likelihood_s < 0.003
    assert not any("latency" in message for message in report.warnings)
    assert _rms(_error(prepared.log, log, "y_cg")) < 0.02
    # Forced, the same latency costs the offset several times that.
    forced = _quietly(prepare_log, raw, PrepareOptions(source="pose",
                                                       latency=report.latency_estimate_s),
                      road=track, vehicle=vehicle)
    assert _rms(_error(forced.log, log, "y_cg")) > 2.0 * _rms(_error(prepared.log, log, "y_cg"))


def test_cli_prepare_pose_on_an_opendrive_lane(tmp_path, capsys):
    from pathlib import Path

    road = Path(__file__).parent / "data" / "opendrive" / "velodrome.xodr"
    track, vehicle = load_track(road, "1", -1), load_vehicle()
    log = simulate(track, vehicle, load_driver("paper:S1"), 16.0, s_start=0.0,
                   s_end=500.0, seed=3).log
    write_log(tmp_path / "gnss.csv", gnss_pose_log(log, rate=10.0, position_sigma=0.1,
                                                   heading_sigma=0.005, seed=1))
    out = tmp_path / "prepared.csv"
    code = main(["prepare", str(tmp_path / "gnss.csv"), "--from", "pose", "--out", str(out),
                 "--road", str(road), "--road-id", "1", "--lane", "-1",
                 "--position-sigma", "0.1", "--heading-sigma", "0.005", "--quiet"])
    assert code == 0, capsys.readouterr().err
    prepared = read_log(out, fill="split")
    # 0.1 m fixes at 10 Hz leave about 1.5 cm of slow offset error after smoothing (the
    # near angle sees it over its 5 m): bounds at twice that.
    for name, bound in (("y_cg", 0.03), ("theta_near", 0.006), ("theta_far", 0.006),
                        ("psi_l", 0.001)):
        assert _rms(_error(prepared, log, name)) < bound, name
    # A lane of a centre-line CSV does not exist.
    write_log(tmp_path / "line.csv", {"x": log["x"], "y": log["y"]})
    code = main(["prepare", str(tmp_path / "gnss.csv"), "--from", "pose", "--out",
                 str(tmp_path / "other.csv"), "--road", str(tmp_path / "line.csv"),
                 "--lane", "-1"])
    err = capsys.readouterr().err
    assert code == 2 and "--road-id and --lane" in err and "Traceback" not in err
    assert not (tmp_path / "other.csv").exists()


def test_the_pose_offsets_mean_error_is_reported_and_warned(drive):
    from mpc_share.prepare._prepare import MEAN_OFFSET_LIMIT

    track, vehicle, log = drive
    means, reports = [], []
    for seed in range(8):
        raw = gnss_pose_log(log, rate=10.0, position_sigma=0.1, heading_sigma=0.005,
                            seed=40 + seed)
        prepared = _quietly(prepare_log, raw, PrepareOptions(source="pose"), road=track,
                            vehicle=vehicle)
        means.append(float(np.nanmean(_error(prepared.log, log, "y_cg"))))
        reports.append(prepared.report)
    sigma = reports[0].offset_mean_sigma
    # Independent truth: the spread of the drive-averaged error over noise draws. The
    # smoother also has the heading and the gyro, so it does a little better than the
    # fixes alone (the reported figure), never far better: what it averages is theirs.
    assert 0.3 * sigma < np.std(means) < 1.5 * sigma
    assert sigma > MEAN_OFFSET_LIMIT
    for report in reports:
        assert any("offset averaged over the log" in w and "Kc" in w for w in report.warnings)
        assert "its mean over the log to ±" in report.describe()
    # An RTK-grade pose: no warning.
    raw = gnss_pose_log(log, rate=10.0, position_sigma=0.02, heading_sigma=0.002, seed=7)
    rtk = _quietly(prepare_log, raw, PrepareOptions(source="pose"), road=track,
                   vehicle=vehicle).report
    assert rtk.offset_mean_sigma < MEAN_OFFSET_LIMIT
    assert not any("offset averaged" in w for w in rtk.warnings)
