"""Hand-back of authority after a lapse of mpc-adaptive: at the end of the bend."""

from __future__ import annotations

import numpy as np
import pytest

from mpc_share.experiments import builtin_scenario, run_scenario, standard_scenarios
from mpc_share.mpc import AdaptiveSettings, MPCSettings
from mpc_share.mpc._adaptive import SCHEDULE_RATE_DOWN, SCHEDULE_RATE_UP
from mpc_share.mpc._handback import BendHandback
from mpc_share.params import ParameterError

ST = MPCSettings()
H = 0.04  # control period, s
LEFT = np.full(50, 1 / 120)  # a left bend over the whole horizon, 1/m
STRAIGHT = np.zeros(50)
RIGHT = -LEFT
INTO_LEFT = np.r_[np.zeros(30), np.full(20, 1 / 120)]  # a straight, the bend ahead


def _handback(**changes) -> BendHandback:
    kw = {"curvature": ST.adaptive.handback_curvature, "share_max": 0.5,
          "rate_up": SCHEDULE_RATE_UP, "rate_down": SCHEDULE_RATE_DOWN} | changes
    return BendHandback(**kw)


def _run(hb: BendHandback, flagged: bool, rho: np.ndarray, share, steps: int) -> np.ndarray:
    return np.array([hb.update(flagged, rho, share, H) for _ in range(steps)])


def test_no_lapse_never_holds():
    hb = _handback()
    for share in (1.0, 0.3, 0.6, 1.0):  # the lane risk moves the share, no lapse
        assert hb.update(False, LEFT, share, H) == share
        assert not hb.holding and hb.ceiling == 1.0


def test_lapse_in_a_bend_holds_until_the_bend_is_over():
    hb = _handback()
    # Flagged before the bend (the bend is ahead): the ceiling falls to 0.5 at the
    # schedule's rate while the driver is out (share 0).
    assert np.all(_run(hb, True, INTO_LEFT, 0.0, 25) == 0.0)
    assert hb.holding and hb.direction == 1.0 and hb.ceiling == 0.5
    # The driver is back (share 1): half of the authority is handed back, the rest
    # waits for the end of the bend however long it lasts.
    back = _run(hb, False, LEFT, 1.0, 500)
    assert np.all(back == 0.5) and hb.holding
    # A lower share (the lane risk) passes below the ceiling.
    assert hb.update(False, LEFT, 0.2, H) == 0.2
    # The bend is over (the next one turns the other way): the rest at the rate.
    rest = _run(hb, False, RIGHT, 1.0, int(round(0.5 / (SCHEDULE_RATE_UP * H))) + 5)
    assert not hb.holding and hb.direction == 0.0
    assert np.diff(rest).max() <= SCHEDULE_RATE_UP * H + 1e-12
    assert rest[0] == pytest.approx(0.5 + SCHEDULE_RATE_UP * H) and rest[-1] == 1.0
    # A later bend the same way without a new lapse holds nothing.
    assert hb.update(False, LEFT, 1.0, H) == 1.0 and not hb.holding


def test_ceiling_never_jumps():
    hb = _handback(share_max=0.0)
    ceilings = []
    for flagged, rho, steps in ((True, LEFT, 10), (False, LEFT, 50), (False, STRAIGHT, 200)):
        for _ in range(steps):
            hb.update(flagged, rho, 1.0, H)
            ceilings.append(hb.ceiling)
    step = np.diff(np.r_[1.0, ceilings])
    assert step.min() >= -SCHEDULE_RATE_DOWN * H - 1e-12
    assert step.max() <= SCHEDULE_RATE_UP * H + 1e-12
    assert min(ceilings) == 0.0 and ceilings[-1] == 1.0


def test_lapse_on_a_straight_holds_nothing():
    hb = _handback()
    assert hb.update(True, STRAIGHT, 0.0, H) == 0.0 and not hb.holding
    assert hb.update(False, STRAIGHT, 0.8, H) == 0.8
    # The bend comes once the driver is back: no lapse in it, nothing held.
    assert hb.update(False, LEFT, 0.9, H) == 0.9 and not hb.holding and hb.ceiling == 1.0


def test_zero_curvature_disables_the_hold():
    hb = _handback(curvature=0.0)
    assert not hb.enabled
    hb.update(True, LEFT, 0.0, H)
    assert hb.update(False, LEFT, 0.7, H) == 0.7 and not hb.holding


@pytest.mark.parametrize("changes", [{"handback_curvature": -1e-3}, {"handback_share": -0.1},
                                     {"handback_share": 1.5}])
def test_bad_handback_settings(changes):
    with pytest.raises(ParameterError, match=next(iter(changes))):
        AdaptiveSettings(**changes)


def test_handback_at_the_end_of_the_arc_keeps_the_engaged_driver_in():
    # Without the hold the S4 driver, back from the lapse, takes the car back to its own
    # line in the arc (0.522 m, as with the partner); with half of the authority handed
    # back within the bend the car stays within 0.40 m, with all of it held at the centre.
    arc = builtin_scenario("distraction-arc")
    off = run_scenario(arc, "mpc-adaptive", settings=MPCSettings(
        adaptive=AdaptiveSettings(handback_curvature=0.0)))
    on = run_scenario(arc, "mpc-adaptive")
    held = run_scenario(arc, "mpc-adaptive", settings=MPCSettings(
        adaptive=AdaptiveSettings(handback_share=0.0)))
    assert off.metrics["max_abs_y"] == pytest.approx(0.522, abs=0.005)
    assert on.metrics["max_abs_y"] <= 0.40
    assert on.metrics["max_abs_gamma_a"] <= ST.limits.gamma_a_max + 1e-12
    log = on.result.log
    late = log["t"] >= 20.0  # the driver is back (the detector's estimate is 1)
    assert np.all(log["driver_engagement"][late] == 1.0)
    assert np.all(log["handback_hold"][late] == 1.0)
    np.testing.assert_allclose(log["authority_share"][late], ST.adaptive.handback_share, atol=1e-12)
    y_late = {name: np.max(np.abs(o.result.log["y_cg"][late]))
              for name, o in (("off", off), ("on", on), ("held", held))}
    assert y_late["held"] < 0.05 < y_late["on"] < y_late["off"] - 0.1
    # The price: more conflict with the driver who is back than handing all back.
    assert (held.metrics["conflict_energy"] > on.metrics["conflict_energy"]
            > off.metrics["conflict_energy"])


def test_nominal_meander_never_holds():
    nominal = next(s for s in standard_scenarios() if s.name == "meander/nominal")
    log = run_scenario(nominal, "mpc-adaptive").result.log
    assert np.all(log["handback_hold"] == 0.0) and np.all(log["authority_ceiling"] == 1.0)
    np.testing.assert_allclose(log["authority_share"],
                               log["authority_engagement"] * (1 - log["lane_risk"]),
                               rtol=0, atol=1e-12)


def test_bad_handback_settings_file_exits_2(capsys, tmp_path):
    from mpc_share.cli import main

    path = tmp_path / "mpc.toml"
    path.write_text("[adaptive]\nhandback_share = 2.0\n")
    code = main(["simulate", "--assist", "mpc-adaptive", "--mpc-settings", str(path)])
    _, err = capsys.readouterr()
    assert code == 2 and err.count("\n") == 1 and "handback_share must be within 0–1" in err
    assert "Traceback" not in err
    path.write_text("handback_share = 0.3\n")  # the flat layout: the new place is named
    code = main(["simulate", "--assist", "mpc-adaptive", "--mpc-settings", str(path)])
    _, err = capsys.readouterr()
    assert code == 2 and "moved to [adaptive] handback_share" in err and err.count("\n") == 1
