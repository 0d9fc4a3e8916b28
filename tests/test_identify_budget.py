"""The excitation check before the fit and the one CPU budget of an identification:
a near-straight road is refused at once, a clean log is not, and a budget that runs out
after the main fit converged still gives a result that says what it skipped."""

from __future__ import annotations

import time

import numpy as np
import pytest

import mpc_share.identification._identify as identify_module
from mpc_share.identification import identify
from mpc_share.logs import LogError, write_log
from mpc_share.params import load_driver, load_vehicle
from mpc_share.road import load_track
from mpc_share.sim import simulate
from tests._cli import run_cli as run

VEH = load_vehicle()

# Bends of 4–8 km radius between straights: a road that hardly turns the driver.
GENTLE = """name = "gentle"
lane_width = 3.75
[[segment]]
kind = "straight"
length = 150.0
[[segment]]
kind = "arc"
length = 500.0
radius = 5000.0
[[segment]]
kind = "straight"
length = 150.0
[[segment]]
kind = "arc"
length = 500.0
radius = -7000.0
"""


@pytest.fixture(scope="module")
def gentle_log(tmp_path_factory):
    folder = tmp_path_factory.mktemp("gentle")
    track_file = folder / "gentle.toml"
    track_file.write_text(GENTLE)
    log = simulate(load_track(str(track_file)), VEH, load_driver("paper:S1"), 20.0,
                   duration=60.0, motor_noise=0.5, measurement_noise=0.01, seed=3).log
    path = folder / "gentle.parquet"
    write_log(path, log)
    return path


def test_a_near_straight_road_is_refused_in_one_line(capsys, gentle_log, tmp_path):
    out_file = tmp_path / "r.json"
    code, _, err = run(capsys, "identify", gentle_log, "--out", out_file)
    assert code == 2
    lines = [line for line in err.splitlines() if line.strip()]
    assert len(lines) == 1 and "too little excitation" in lines[0], err
    assert "bends" in lines[0] and "--fix" in lines[0]
    assert "Traceback" not in err and not out_file.exists()


def test_with_most_of_the_driver_fixed_the_check_leaves_it_to_the_fit(gentle_log):
    # Four parameters known: the rest may be determined, so the fit decides (here it has
    # no time to: the budget's refusal, not the excitation's).
    fix = {"Kp": 3.4, "Kc": 15.0, "Kr": 1.0, "Kt": 12.0}
    with pytest.raises(LogError) as refused:
        identify(gentle_log, VEH, fix=fix, time_limit=0.5)
    assert "did not converge" in str(refused.value)
    with pytest.raises(LogError, match="too little excitation"):
        identify(gentle_log, VEH, fix=dict(list(fix.items())[:3]), time_limit=0.5)


@pytest.mark.slow
def test_the_check_leaves_a_clean_log_and_records_its_numbers(varying_log):
    # meander: bends of 100-300 m; the check lets it through with room to spare.
    result = identify(varying_log, VEH, ident_range=(0.0, 40.0), valid_range=(40.0, 59.9),
                      adequacy=False)
    found = result.data["excitation"]
    assert found["far_rms_rad"] > 2 * found["far_rms_min_rad"]
    assert found["torque_snr"] > 2 * found["torque_snr_min"]
    budget = result.data["budget"]
    assert budget["skipped"] == [] and budget["cross_checked"] is True
    assert 0 < budget["cpu_s"] < budget["time_limit_cpu_s"] == 40.0
    assert "budget" not in {w.code for w in result.warnings}


@pytest.mark.slow
def test_a_budget_spent_after_the_main_fit_gives_a_result_that_says_so(
        varying_log, monkeypatch):
    # The main fit converges; then the clock jumps past the budget, as if the fit had
    # taken all of it: the profiles cannot run, the result is still returned.
    real_clock, jump = time.process_time, [0.0]
    monkeypatch.setattr(time, "process_time", lambda: real_clock() + jump[0])
    real_fit = identify_module.fit_rounds

    def main_fit_then_spent(*args, **kwargs):
        fit = real_fit(*args, **kwargs)
        jump[0] = 1e6
        return fit

    monkeypatch.setattr(identify_module, "fit_rounds", main_fit_then_spent)
    result = identify(varying_log, VEH, ident_range=(0.0, 40.0), valid_range=(40.0, 59.9),
                      profile="all", time_limit=5.0)
    assert result.solver["success"]
    warned = {w.code: w for w in result.warnings}
    assert "budget" in warned, sorted(warned)
    assert "profiles" in warned["budget"].message and "not cross-checked" in (
        warned["budget"].message)
    assert result.data["budget"]["cross_checked"] is False
    assert result.profiles == {}
    # Every free driver parameter is named: its interval was not checked.
    assert set(warned["budget"].params) == set(result.params)
    assert all(np.isfinite(e.value) for e in result.params.values())


def test_after_a_main_fit_that_does_not_converge_no_check_is_run(varying_log):
    # Two iterations cannot converge: the stages that check an optimum are skipped, and
    # the budget warning says why (not that the time ran out).
    result = identify(varying_log, max_iter=2, ident_range=(0.0, 40.0),
                      valid_range=(40.0, 59.9))
    assert not result.solver["success"]
    budget = result.data["budget"]
    assert "the window refits" in budget["skipped"]
    assert not budget["cross_checked"]
    assert result.data["adequacy"]["windows"] is None
    (warning,) = [w for w in result.warnings if w.code == "budget"]
    assert "did not converge" in warning.message and "not run" in warning.message
