"""Data checks before identification: spikes, clipping, held samples, signs, units."""

import time

import numpy as np
import pytest

from mpc_share.cli import main
from mpc_share.identification import identify
from mpc_share.logs import (
    EXCLUDED_PREFIX,
    LogError,
    check_data,
    describe_log,
    format_description,
    repair_data,
    write_log,
)
from mpc_share.params import load_vehicle


@pytest.fixture(scope="module")
def clean(varying_log):
    return {name: np.asarray(values, dtype=float) for name, values in varying_log.items()}


def _codes(findings):
    return sorted((f.code, f.column) for f in findings)


def test_clean_log_has_no_finding(clean):
    assert check_data(clean) == []


def test_spikes_found_and_interpolated(clean):
    rng = np.random.default_rng(3)
    torque = clean["gamma_d"].copy()
    rows = np.sort(rng.choice(np.arange(100, torque.size - 100), 6, replace=False))
    torque[rows] += 8.0 * np.std(torque) * rng.choice([-1.0, 1.0], rows.size)
    log = {**clean, "gamma_d": torque}
    (finding,) = check_data(log)
    assert (finding.code, finding.column) == ("spikes", "gamma_d")
    np.testing.assert_array_equal(finding.rows, rows)
    repaired = repair_data(log, [finding])
    # Interpolated from the neighbours: back within the sensor noise of the clean signal.
    error = np.abs(repaired["gamma_d"][rows] - clean["gamma_d"][rows])
    assert np.max(error) < 0.05 * np.std(clean["gamma_d"]), error


def test_spike_beyond_the_angle_limit_is_not_taken_for_degrees(clean):
    angle = clean["theta_far"].copy()
    angle[500] = 2.0  # rad: above the degrees limit, but one sample
    assert _codes(check_data({**clean, "theta_far": angle})) == [("spikes", "theta_far")]


def test_clipped_output_left_out_input_becomes_dropout(clean):
    limit = 0.6 * np.max(np.abs(clean["gamma_d"]))
    log = {**clean, "gamma_d": np.clip(clean["gamma_d"], -limit, limit)}
    (finding,) = check_data(log)
    assert (finding.code, finding.column) == ("clipped", "gamma_d")
    at_limit = np.flatnonzero(np.abs(np.abs(log["gamma_d"]) - limit) < 1e-12)
    # Every flat-top sample of a run of at least 2 is found.
    assert set(finding.rows) <= set(at_limit) and finding.rows.size >= 0.9 * at_limit.size
    repaired = repair_data(log, [finding])
    assert repaired[EXCLUDED_PREFIX + "gamma_d"][finding.rows].all()
    np.testing.assert_array_equal(repaired["gamma_d"], log["gamma_d"])  # not altered
    near = clean["theta_near"]
    bound = 0.4 * np.max(near)
    clipped_input = {**clean, "theta_near": np.minimum(near, bound)}
    findings = check_data(clipped_input)
    assert _codes(findings) == [("clipped", "theta_near")]
    assert np.isnan(repair_data(clipped_input, findings)["theta_near"][findings[0].rows]).all()


def _delay(x, truth, dt):
    """Delay (s) of ``x`` behind ``truth`` by least squares: x(t) ≈ truth(t) − delay·truth'(t)."""
    rate = np.gradient(truth, dt)
    inside = slice(10, -10)
    return -np.sum((x - truth)[inside] * rate[inside]) / np.sum(rate[inside] ** 2)


def test_held_channel_interpolated_between_updates():
    hold, dt = 4, 0.01
    t = np.arange(0.0, 60.0, dt)
    angle = 0.1 * np.sin(0.5 * t) + 0.03 * np.sin(2.1 * t)  # rad, a smooth far angle
    log = {"t": t, "theta_far": angle[(np.arange(t.size) // hold) * hold]}
    (finding,) = check_data(log)
    assert (finding.code, finding.column, finding.hold) == ("held", "theta_far", hold)
    repaired = repair_data(log, [finding])["theta_far"]
    # The hold delays the channel by (hold − 1)/2 samples on average; the interpolation
    # removes it.
    assert _delay(log["theta_far"], angle, dt) == pytest.approx((hold - 1) / 2 * dt, rel=0.05)
    assert abs(_delay(repaired, angle, dt)) < 0.05 * dt


def test_quantised_channel_is_not_held(clean):
    step = 0.02 * np.std(clean["gamma_d"])
    assert check_data({**clean, "gamma_d": np.round(clean["gamma_d"] / step) * step}) == []


@pytest.mark.parametrize("column", ["gamma_d", "delta_sw", "gamma_s", "theta_far"])
def test_flipped_sign_is_fatal_and_names_the_column(clean, column):
    findings = check_data({**clean, column: -clean[column]})
    assert findings[0].fatal and findings[0].code == "sign"
    assert f"column {column!r}" in findings[0].message and "sign = -1" in findings[0].message


def test_small_angles_in_degrees_caught_by_their_ratio(clean):
    # A gentle road: every angle within the radian limit even in degrees.
    small = {**clean, "theta_far": np.degrees(0.1 * clean["theta_far"]),
             "theta_near": 0.1 * clean["theta_near"], "delta_sw": 0.1 * clean["delta_sw"],
             "gamma_d": 0.1 * clean["gamma_d"], "gamma_s": 0.1 * clean["gamma_s"]}
    assert np.max(np.abs(small["theta_far"])) < 1.6
    findings = check_data(small)
    assert findings[0].fatal and findings[0].column == "theta_far"
    assert 'unit = "deg"' in findings[0].message


def test_identify_refuses_a_flipped_torque_in_seconds(clean):
    start = time.process_time()
    with pytest.raises(LogError, match="column 'gamma_d' has the opposite sign"):
        identify({**clean, "gamma_d": -clean["gamma_d"]}, load_vehicle())
    assert time.process_time() - start < 10.0  # CPU s: refused before any fit


def test_cli_flipped_torque_exit_2_one_line(clean, tmp_path, capsys):
    path = tmp_path / "flipped.csv"
    write_log(path, {**clean, "gamma_d": -clean["gamma_d"]})
    out = tmp_path / "r.json"
    assert main(["identify", str(path), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "gamma_d" in err and "--map" in err
    assert not out.exists()


def test_inspect_reports_the_checks(clean):
    torque = clean["gamma_d"].copy()
    torque[1000:1003] += 60.0
    description = describe_log({**clean, "gamma_d": torque})
    assert description["usable_for_identification"]
    assert [c["code"] for c in description["data_checks"]] == ["spikes"]
    assert description["data_checks"][0]["times_s"] == pytest.approx(
        list(clean["t"][1000:1003]))
    flipped = describe_log({**clean, "delta_sw": -clean["delta_sw"]})
    assert not flipped["usable_for_identification"]
    assert any("'delta_sw'" in reason for reason in flipped["reasons"])


def test_noisy_held_channel_found_by_the_phase_of_its_steps():
    # A 25 Hz camera in a 100 Hz log, white sensor noise added after the hold: no value
    # repeats exactly, but every step falls on one phase of the 4-sample period.
    hold, dt, phase = 4, 0.01, 2
    t = np.arange(0.0, 60.0, dt)
    angle = 0.1 * np.sin(0.5 * t) + 0.03 * np.sin(2.1 * t)
    frame = np.maximum((np.arange(t.size) - phase) // hold * hold + phase, 0)
    noise = np.random.default_rng(5).normal(0.0, 0.005 * np.std(angle), t.size)
    log = {"t": t, "theta_far": angle[frame] + noise}
    (finding,) = check_data(log)
    assert (finding.code, finding.hold, finding.phase) == ("held", hold, phase)
    repaired = repair_data(log, [finding])["theta_far"]
    assert _delay(log["theta_far"], angle, dt) == pytest.approx((hold - 1) / 2 * dt, rel=0.1)
    assert abs(_delay(repaired, angle, dt)) < 0.1 * dt
    # The same channel sampled at the log's rate, with the same noise, is not held.
    assert check_data({"t": t, "theta_far": angle + noise}) == []


def _dropouts(clean, columns, value):
    """``clean`` with three dropouts of 0.4 s written as ``value`` ("zero": zeros, "last":
    the last value repeated) on every column of ``columns``; the log and the rows."""
    rows = np.concatenate([np.arange(a, a + 40) for a in (900, 2500, 4100)])
    log = dict(clean)
    for name in columns:
        x = clean[name].copy()
        for a in (900, 2500, 4100):
            x[a:a + 40] = 0.0 if value == "zero" else x[a - 1]
        log[name] = x
    return log, rows


def test_dropouts_written_as_zeros_become_dropouts(clean):
    columns = ("theta_near", "theta_far", "delta_sw", "gamma_s", "gamma_d")
    log, rows = _dropouts(clean, columns, "zero")
    findings = check_data(log)
    assert _codes(findings) == sorted(("frozen", c) for c in columns)
    for finding in findings:
        # The stretch plus, at most, a neighbour that happened to hold the same value.
        assert set(rows) <= set(finding.rows) and finding.rows.size <= rows.size + 6
    repaired = repair_data(log, findings)
    assert np.isnan(repaired["gamma_d"][rows]).all()
    assert np.isfinite(np.delete(repaired["gamma_d"], findings[-1].rows)).all()
    stretches = findings[0].to_dict(clean["t"])["stretches_s"]
    assert [a for a, _ in stretches] == pytest.approx(list(clean["t"][[900, 2500, 4100]]),
                                                      abs=0.02)


def test_a_stale_torque_becomes_dropouts_and_identify_says_so(clean):
    log, rows = _dropouts(clean, ("gamma_d",), "last")
    (finding,) = check_data(log)
    assert (finding.code, finding.column) == ("frozen", "gamma_d")
    # Each stretch starts at the last measured value, which is kept.
    assert set(finding.rows) == set(rows) | {899, 2499, 4099}


@pytest.mark.parametrize("quantum", [0.02, 0.1])
def test_a_quantised_channel_resting_on_a_level_is_not_frozen(clean, quantum):
    # Coarse quantisation keeps a slow channel on one level for many samples; it leaves
    # the level by one quantum, not by a jump.
    step = quantum * np.std(clean["delta_sw"])
    quantised = np.round(clean["delta_sw"] / step) * step
    assert np.max(np.diff(np.flatnonzero(np.diff(quantised) != 0))) >= 10  # long levels
    assert check_data({**clean, "delta_sw": quantised}) == []


def test_a_noise_free_drive_resting_at_zero_is_not_frozen():
    from mpc_share.params import load_driver
    from mpc_share.road import load_track
    from mpc_share.sim import simulate

    log = simulate(load_track("meander"), load_vehicle(), load_driver("paper:S1"), 60 / 3.6,
                   duration=20.0).log
    assert np.sum(log["gamma_d"] == 0.0) >= 10  # it starts at rest, exactly
    assert check_data(log) == []


@pytest.mark.parametrize("column", ["theta_near", "theta_far", "delta_sw", "gamma_d",
                                    "gamma_s"])
def test_a_still_channel_is_refused_alone_naming_the_column(clean, column):
    # Constant but for rounding, as a logger's default that went through a mean.
    level = np.full_like(clean[column], 0.3) + np.where(np.arange(clean[column].size) % 2,
                                                        1e-17, 0.0)
    findings = check_data({**clean, column: level})
    assert [(f.code, f.column, f.fatal) for f in findings] == [("still", column, True)]
    assert f"column {column!r} does not move" in findings[0].message
    # A channel the caller does not use may be still.
    others = [c for c in ("theta_near", "theta_far", "delta_sw", "gamma_d", "gamma_s")
              if c != column]
    assert all(f.code != "still" for f in check_data({**clean, column: level}, others))


def test_a_still_steering_angle_is_not_blamed_on_the_speed(clean):
    # The speed's units check reads the aligning torque against the steering angle: a
    # constant angle made it call the speed km/h.
    with pytest.raises(LogError, match="column 'delta_sw' does not move"):
        identify({**clean, "delta_sw": np.full_like(clean["delta_sw"], 0.01)}, load_vehicle())


def test_an_aligning_torque_logged_as_zeros_names_the_way_out(clean):
    description = describe_log({**clean, "gamma_s": np.zeros_like(clean["gamma_s"])})
    assert not description["usable_for_identification"]
    assert any("'gamma_s' does not move" in r and "beta and r" in r
               for r in description["reasons"])
    assert "repaired by identify" not in format_description(description)


def test_a_far_angle_of_zero_throughout_names_a_straight_road(clean):
    # What prepare derives from a pose on a road without bends (docs/from-your-car.md).
    description = describe_log({**clean, "theta_far": np.zeros_like(clean["theta_far"])})
    assert not description["usable_for_identification"]
    assert any("'theta_far' does not move" in r and "straight" in r
               for r in description["reasons"])
    # Any other constant is a field the logger did not record: no talk of roads.
    findings = check_data({**clean, "theta_far": np.full_like(clean["theta_far"], 0.2)})
    assert "straight" not in findings[0].message


def test_the_near_angle_sign_is_not_judged(clean):
    # Its correlation with the other channels depends on how the driver places the car in
    # the bends (strongly negative for a driver anticipating half a second ahead): a
    # near angle anti-correlated with the rest is a driver, not a slip, as far as the
    # samples can tell.
    findings = check_data({**clean, "theta_near": -clean["theta_near"]})
    assert not any(f.fatal for f in findings)
