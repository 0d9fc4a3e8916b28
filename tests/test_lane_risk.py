"""Lane-risk authority of mpc-adaptive: the schedule, its settings, its closed-loop effect."""

from __future__ import annotations

import numpy as np
import pytest

from mpc_share.dynamics._model import DVR_STATES
from mpc_share.experiments import builtin_scenario, run_scenario, standard_scenarios
from mpc_share.mpc import AdaptiveSettings, MPCSettings
from mpc_share.mpc._risk import LaneRiskSchedule, lane_risk, predicted_offset
from mpc_share.params import ParameterError, load_vehicle

VEHICLE = load_vehicle()
MARGIN = 0.85  # lane margin of the default vehicle in a 3.5 m lane, m
ST = MPCSettings()


def _state(y_cg: float, psi_l: float = 0.0, beta: float = 0.0) -> np.ndarray:
    """A DVR state with the given offset of the centre of gravity (m) and heading (rad)."""
    x = np.zeros(len(DVR_STATES))
    x[DVR_STATES.slot("psi_L")] = psi_l
    x[DVR_STATES.slot("beta")] = beta
    x[DVR_STATES.slot("y_L")] = y_cg + VEHICLE.l_s * psi_l  # y_cg = y_L − l_s·psi_L
    return x


def _schedule(**changes) -> LaneRiskSchedule:
    kw = dict(margin=MARGIN, l_s=VEHICLE.l_s, onset=ST.adaptive.risk_onset,
              full=ST.adaptive.risk_full, preview=ST.adaptive.risk_preview, rate_up=5.0,
              rate_down=0.2) | changes
    return LaneRiskSchedule(**kw)


def test_lane_risk_rises_smoothly_towards_the_margin():
    onset, full = 0.25, 0.10
    distances = np.linspace(0.5, -0.1, 121)
    risk = np.array([lane_risk(d, onset, full) for d in distances])
    assert np.all(risk[distances > onset] == 0.0) and np.all(risk[distances <= full] == 1.0)
    assert np.all(np.diff(risk) >= 0.0)  # closer to the margin: never less risk
    # The smoothstep 3x² − 2x³ of x = (onset − d)/(onset − full): its midpoint and its flat
    # ends (no kink for the QP data to follow).
    assert lane_risk(0.175, onset, full) == pytest.approx(0.5, abs=1e-12)
    x = 0.01 / 0.15
    assert lane_risk(onset - 0.01, onset, full) == pytest.approx(3 * x**2 - 2 * x**3, rel=1e-12)
    assert lane_risk(full + 0.01, onset, full) == pytest.approx(1 - (3 * x**2 - 2 * x**3),
                                                              rel=1e-12)


def test_predicted_offset_extrapolates_the_lateral_speed():
    v, preview = 20.0, 0.5
    y_cg, y_p = predicted_offset(_state(0.4, psi_l=0.01, beta=0.002), v, VEHICLE.l_s, preview)
    assert y_cg == pytest.approx(0.4, abs=1e-12)
    assert y_p == pytest.approx(0.4 + preview * v * 0.012, abs=1e-12)  # y_cg' = v·(beta + psi_L)


def test_schedule_takes_authority_near_the_margin_and_hands_it_back():
    sched, h = _schedule(), 0.04
    far = _state(0.3)  # 0.55 m from the margin: no risk
    assert sched.update(far, 16.7, h) == 0.0
    near = _state(0.72)  # 0.13 m from the margin
    level = lane_risk(MARGIN - 0.72, ST.adaptive.risk_onset, ST.adaptive.risk_full)
    assert level > 0.8
    first = sched.update(near, 16.7, h)
    assert first == pytest.approx(5.0 * h)  # rate-limited: authority within 0.2 s at most
    for _ in range(25):
        sched.update(near, 16.7, h)
    assert sched.scheduled == pytest.approx(level, abs=1e-12)
    assert sched.extras()["lane_risk_distance"] == pytest.approx(0.13, abs=1e-12)
    for _ in range(25):  # 1 s back in the middle of the lane: handed back at 0.2/s
        sched.update(far, 16.7, h)
    assert sched.scheduled == pytest.approx(level - 0.2, abs=1e-9)


def test_schedule_anticipates_an_offset_moving_out():
    # 0.45 m off centre (0.40 m from the margin, no risk now) but heading out at 1 m/s:
    # 0.5 s later 0.95 m, beyond the margin: full risk.
    sched = _schedule(rate_up=1e9)
    moving = _state(0.45, psi_l=1.0 / 20.0)
    assert sched.update(moving, 20.0, 0.04) == pytest.approx(1.0)
    still = _schedule(rate_up=1e9)
    assert still.update(_state(0.45), 20.0, 0.04) == 0.0


def test_schedule_disabled_by_a_zero_onset():
    sched = _schedule(onset=0.0)
    assert not sched.enabled
    for _ in range(10):
        assert sched.update(_state(0.84), 16.7, 0.04) == 0.0


@pytest.mark.parametrize("changes,match", [
    ({"risk_onset": 0.1, "risk_full": 0.1}, "risk_full"),
    ({"risk_onset": -0.1}, "risk_onset"),
    ({"risk_preview": -1.0}, "risk_preview"),
])
def test_bad_lane_risk_settings(changes, match):
    with pytest.raises(ParameterError, match=match):
        AdaptiveSettings(**changes)
    assert AdaptiveSettings(risk_onset=0.0, risk_full=0.2).risk_onset == 0.0  # disabled: any full


@pytest.mark.slow
def test_lane_risk_lowers_the_offset_of_a_gust_against_the_partner():
    gust = next(s for s in standard_scenarios() if s.name == "highway/gust")
    partner = run_scenario(gust, "mpc-partner").metrics
    off = run_scenario(gust, "mpc-adaptive",
                       settings=MPCSettings(adaptive=AdaptiveSettings(risk_onset=0.0))).metrics
    outcome = run_scenario(gust, "mpc-adaptive")
    log, m = outcome.result.log, outcome.metrics
    # The engaged driver is pushed to 0.735 m (0.115 m from the margin) with the partner;
    # without the lane risk mpc-adaptive is the partner here.
    assert off["max_abs_y"] == pytest.approx(partner["max_abs_y"], abs=1e-6)
    assert m["max_abs_y"] <= partner["max_abs_y"] - 0.02
    assert np.nanmax(log["lane_risk"]) > 0.5
    np.testing.assert_allclose(log["authority_share"],
                               log["authority_engagement"] * (1 - log["lane_risk"]),
                               rtol=0, atol=1e-12)
    gamma_a = log["gamma_a"][::int(round(ST.dt / 0.01))]
    assert np.max(np.abs(gamma_a)) <= ST.limits.gamma_a_max + 1e-12
    assert np.max(np.abs(np.diff(gamma_a))) <= ST.rate_step + 1e-9


def test_earlier_lane_risk_pulls_the_engaged_driver_in_from_the_margin():
    # An onset of 0.55 m (from 0.30 m off centre) brings the engaged S4 driver's own
    # line in the arc (0.522 m with the partner) within 0.42 m; the default does not act
    # there (the nominal S1 lines come closer to the margin in every bend).
    arc = builtin_scenario("distraction-arc")
    partner = run_scenario(arc, "mpc-partner").metrics["max_abs_y"]
    early = run_scenario(arc, "mpc-adaptive",
                         settings=MPCSettings(adaptive=AdaptiveSettings(
                             risk_onset=0.55, risk_full=0.35))).metrics
    assert partner == pytest.approx(0.522, abs=0.005)
    assert early["max_abs_y"] <= 0.42 and early["max_abs_gamma_a"] <= ST.limits.gamma_a_max + 1e-12


def test_bad_lane_risk_settings_file_exits_2(capsys, tmp_path):
    from mpc_share.cli import main

    path = tmp_path / "mpc.toml"
    path.write_text("[adaptive]\nrisk_onset = 0.2\nrisk_full = 0.3\n")
    code = main(["simulate", "--assist", "mpc-adaptive", "--mpc-settings", str(path)])
    _, err = capsys.readouterr()
    assert code == 2 and err.count("\n") == 1 and "risk_full" in err and "Traceback" not in err
