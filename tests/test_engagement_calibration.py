"""The engagement detector calibrated by the identification (its ``innovation`` block)."""

from __future__ import annotations

import json
import math
from dataclasses import replace

import numpy as np
import pytest

from mpc_share.dynamics import DVR_STATES
from mpc_share.experiments import Scenario, hands_off_scenario, run_scenario
from mpc_share.experiments._engagement import detection_report
from mpc_share.identification import identify
from mpc_share.mpc import (
    EngagementDetector,
    InnovationCalibration,
    build_assist,
    innovation_calibration,
    load_calibration,
)
from mpc_share.params import HumanVariant, ParameterError, load_driver, load_vehicle
from mpc_share.road import load_track
from mpc_share.sim import simulate

H, V, THETA_FAR = 0.04, 20.0, 0.05


def _drive(detector: EngagementDetector, torque_error, seconds: float,
           hands_off_from: float = math.inf) -> tuple[np.ndarray, np.ndarray]:
    """A steady bend seen by the detector: the driver applies the model's torque plus
    ``torque_error(t)`` (N·m), zero from ``hands_off_from`` s. Returns t and the flag."""
    driver = detector.driver
    w = driver.Kp * THETA_FAR
    command = (driver.Kr * V + driver.Kt) * w  # the model's steady torque, N·m
    x0 = np.zeros(len(DVR_STATES))
    x0[DVR_STATES.slot("x2")] = w
    t = np.arange(int(seconds / H)) * H
    flags = np.zeros(t.size)
    for k, tk in enumerate(t):
        x0[DVR_STATES.slot("gamma_d")] = 0.0 if tk >= hands_off_from else \
            command + torque_error(tk)
        detector.update(x0, v=V, theta_near=0.0, theta_far=THETA_FAR, gamma_s=0.0,
                        gamma_a=0.0, h=H)
        flags[k] = detector.flag
    return t, flags


def _bursts(t: float) -> float:
    """An attentive driver the model explains to ±1.2 N·m bursts of 1 s every 6 s, the
    first one 6 s into the run (after a straight the model explains exactly)."""
    phase = t % 6.0
    return 1.2 * math.sin(2 * math.pi * phase) if t >= 6.0 and phase < 1.0 else 0.0


def test_calibrated_detector_takes_the_fits_bursts_from_the_first_one():
    driver = load_driver("paper:S1")
    calibration = InnovationCalibration(rms=0.45, peak=1.25)
    t, plain = _drive(EngagementDetector(driver), _bursts, 40.0)
    # Learnt during the run only, the first burst is evidence: the rule would take over.
    assert plain[(t >= 6.0) & (t < 7.5)].any()
    t, calibrated = _drive(EngagementDetector(driver, calibration=calibration), _bursts, 40.0,
                           hands_off_from=30.0)
    assert not calibrated[t < 30.0].any()
    first = t[np.flatnonzero(calibrated)[0]]
    assert 30.0 <= first <= 30.5  # the hands leaving the wheel still flag within 0.5 s


def test_calibrated_peak_is_not_raised_by_a_smooth_growth():
    # The innovation grows smoothly from the bursts' size, 25 % per second (a frozen view
    # as the road turns away). A peak learnt from the run would follow it; the calibrated
    # one stays, and the growth is flagged once it is well beyond it.
    driver = load_driver("paper:S1")

    def growing(t: float) -> float:
        return _bursts(t) if t < 20.0 else -1.2 * math.exp(0.25 * (t - 20.0))

    detector = EngagementDetector(driver, calibration=InnovationCalibration(rms=0.45,
                                                                            peak=1.25))
    t, flags = _drive(detector, growing, 30.0)
    assert not flags[t < 20.0].any()
    first = t[np.flatnonzero(flags)[0]]
    # Evidence from |nu| > peak + kappa·c_rel·|gamma_hat| (1.25 + 0.56 N·m, 1.6 s in),
    # the CUSUM's threshold reached 2.7 s later.
    assert 21.6 < first < 25.0
    assert flags[t >= first].all()


def test_calibration_rejects_bad_numbers():
    with pytest.raises(ValueError, match="peak"):
        InnovationCalibration(rms=0.1, peak=float("nan"))
    with pytest.raises(ValueError, match="rms"):
        InnovationCalibration.from_dict({"peak": 1.0})


@pytest.fixture(scope="module")
def nm2_pipeline(tmp_path_factory):
    """S3 with a second neuromuscular lag: a drive with the assist on, identified; the
    result file (with its ``innovation`` block) and the human file."""
    folder = tmp_path_factory.mktemp("nm2")
    track, vehicle = load_track("meander"), load_vehicle()
    human = HumanVariant.from_mapping(load_driver("paper:S3"),
                                      {"neuromuscular_order": 2, "T_N2": 0.08})
    assist = build_assist("mpc-partner", track=track, vehicle=vehicle,
                          driver=load_driver("paper:default"))
    log = simulate(track, vehicle, human, 60 / 3.6, duration=90.0, motor_noise=1.0, seed=2,
                   assist=assist).log
    result = identify(log, vehicle)
    result_file = folder / "S3-nm2.result.json"
    result_file.write_text(result.to_json())
    human_file = folder / "S3-nm2.toml"
    human.to_toml(human_file)
    return log, result, result_file, human_file


def test_identification_result_carries_the_detector_level(nm2_pipeline):
    log, result, result_file, _ = nm2_pipeline
    block = json.loads(result_file.read_text())["innovation"]
    calibration = load_calibration(str(result_file))
    assert calibration == InnovationCalibration.from_dict(block)
    # Independent of the result: the replay on the same log with the same model.
    again = innovation_calibration([log], result.driver)
    assert again.rms == pytest.approx(calibration.rms, rel=0.05)
    assert calibration.peak >= calibration.rms > 0.0
    # The model's own driver (noise-free, alone) is explained far better than this human.
    own = simulate(load_track("meander"), load_vehicle(), load_driver("paper:S3"), 60 / 3.6,
                   duration=40.0).log
    assert innovation_calibration([own], load_driver("paper:S3")).rms < calibration.rms / 3
    assert load_calibration("paper:S3") is None


def test_load_calibration_names_a_bad_block(tmp_path):
    path = tmp_path / "bad.result.json"
    path.write_text(json.dumps({"innovation": {"rms": "x", "peak": 1.0}}))
    with pytest.raises(ParameterError, match="innovation"):
        load_calibration(str(path))


@pytest.mark.slow
def test_identified_model_raises_no_alarm_on_the_nominal_meander(nm2_pipeline):
    _, _, result_file, human_file = nm2_pipeline
    nominal = Scenario("meander/nominal", "meander", 60 / 3.6, str(human_file),
                       str(result_file))
    outcome = run_scenario(nominal, "mpc-adaptive")
    assert detection_report(outcome.result.log)["false_alarms"] == 0
    # The controller's detector started from the result's level (the scenario loads it).
    mismatch = outcome.result.log["innovation_mismatch"]
    assert np.nanmin(mismatch) >= load_calibration(str(result_file)).rms
    assert outcome.metrics["lane_exit_s"] == 0.0
    paper = run_scenario(replace(nominal, controller_driver="paper:S3"), "mpc-adaptive")
    assert outcome.metrics["conflict_energy"] <= paper.metrics["conflict_energy"]
    hands_off = replace(hands_off_scenario(str(human_file)), controller_driver=str(result_file))
    run = run_scenario(hands_off, "mpc-adaptive")
    report = detection_report(run.result.log, hands_off.hands_off)
    assert report["delay_s"] <= 0.5 and report["false_alarms"] == 0


def test_detection_delay_not_measured_when_flagged_before_the_event():
    from mpc_share.sim import Distraction

    t = np.arange(0.0, 20.0, 0.04)
    flag = ((t >= 8.0) & (t < 14.0)).astype(float)
    log = {"t": t, "engagement_flag": flag, "innovation_z": 3.0 * flag}
    report = detection_report(log, (Distraction(10.0, 3.0),))
    assert math.isnan(report["delay_s"]) and report["flagged_at_start"] == 1.0
    assert report["false_alarms"] == 1.0
    late = {"t": t, "engagement_flag": ((t >= 10.4) & (t < 14.0)).astype(float),
            "innovation_z": np.zeros(t.size)}
    report = detection_report(late, (Distraction(10.0, 3.0),))
    assert report["delay_s"] == pytest.approx(0.4) and report["flagged_at_start"] == 0.0


def test_a_log_file_calibrates_a_controller_without_a_result(nm2_pipeline, tmp_path):
    from mpc_share.logs import write_log
    from mpc_share.mpc import calibration_from_log

    log, *_ = nm2_pipeline
    path = tmp_path / "drive.csv"
    write_log(path, log)
    paper = load_driver("paper:S3")
    from_file = calibration_from_log(path, paper, period=0.04)
    direct = innovation_calibration([log], paper, period=0.04)
    assert from_file.rms == pytest.approx(direct.rms, rel=1e-3)
    assert from_file.peak == pytest.approx(direct.peak, rel=1e-3)
    # The paper model explains this human worse than the model identified from the drive.
    assert from_file.rms > load_calibration(str(nm2_pipeline[2])).rms
    with pytest.raises(ParameterError, match="calibration log .*missing.csv"):
        calibration_from_log(tmp_path / "missing.csv", paper)


def test_calibrate_on_is_checked_before_the_run(tmp_path, capsys):
    from tests._cli import run_cli

    out = tmp_path / "run.csv"
    code, _, err = run_cli(capsys, "simulate", "--duration", "2", "--assist", "mpc-partner",
                           "--calibrate-on", tmp_path / "x.csv", "--out", out)
    assert code == 2 and "--calibrate-on" in err and "mpc-adaptive" in err
    code, _, err = run_cli(capsys, "simulate", "--duration", "2", "--assist", "mpc-adaptive",
                           "--calibrate-on", tmp_path / "missing.csv", "--out", out)
    assert code == 2 and "calibration log" in err and len(err.strip().splitlines()) == 1
    assert not out.exists()


@pytest.mark.slow
def test_paper_controller_calibrated_on_the_drive_raises_no_alarm(nm2_pipeline, tmp_path):
    from mpc_share.mpc import MPCSettings

    log, _, _, human_file = nm2_pipeline
    nominal = Scenario("meander/nominal", "meander", 60 / 3.6, str(human_file), "paper:S3")
    plain = run_scenario(nominal, "mpc-adaptive")
    calibration = innovation_calibration([log], load_driver("paper:S3"),
                                         period=MPCSettings().dt)
    calibrated = run_scenario(nominal, "mpc-adaptive", calibration=calibration)
    # Uncalibrated, the paper model's error on this human is taken for lapses.
    assert detection_report(plain.result.log)["false_alarms"] > 0
    assert detection_report(calibrated.result.log)["false_alarms"] == 0
    assert np.nanmin(calibrated.result.log["innovation_mismatch"]) >= calibration.rms
    assert calibrated.metrics["lane_exit_s"] == 0.0


def test_simulate_starts_the_detector_from_the_drivers_own_result(nm2_pipeline, tmp_path,
                                                                  capsys):
    from mpc_share.logs import read_log
    from tests._cli import run_cli

    _, _, result_file, _ = nm2_pipeline
    level = load_calibration(str(result_file)).rms
    for extra in ([], ["--controller-driver", result_file]):
        out = tmp_path / f"run{len(extra)}.csv"
        code, _, err = run_cli(capsys, "simulate", "--duration", "3", "--driver", result_file,
                               "--assist", "mpc-adaptive", *extra, "--out", out)
        assert code == 0, err
        mismatch = read_log(out, required=("innovation_mismatch",))["innovation_mismatch"]
        assert np.nanmin(mismatch) >= level * (1 - 1e-6)


def test_simulate_calibrate_on_a_log(nm2_pipeline, tmp_path, capsys):
    from mpc_share.logs import read_log, write_log
    from mpc_share.mpc import MPCSettings
    from tests._cli import run_cli

    log, _, _, human_file = nm2_pipeline
    drive = tmp_path / "drive.csv"
    write_log(drive, log)
    expected = innovation_calibration([log], load_driver("paper:S3"), period=MPCSettings().dt)
    out = tmp_path / "run.csv"
    code, _, err = run_cli(capsys, "simulate", "--duration", "3", "--driver", human_file,
                           "--assist", "mpc-adaptive", "--controller-driver", "paper:S3",
                           "--calibrate-on", drive, "--out", out)
    assert code == 0, err
    assert f"innovation {expected.rms:.2f} N·m RMS" in err
    mismatch = read_log(out, required=("innovation_mismatch",))["innovation_mismatch"]
    assert np.nanmin(mismatch) >= expected.rms * (1 - 1e-3)
