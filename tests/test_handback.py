"""Hand-back of authority after a lapse of mpc-adaptive: at the end of the bend."""

from __future__ import annotations

import numpy as np
import pytest

from mpc_share.experiments import builtin_scenario, run_scenario, standard_scenarios
from mpc_share.mpc import MPCSettings
from mpc_share.mpc._adaptive import SCHEDULE_RATE_UP
from mpc_share.mpc._handback import BendHandback
from mpc_share.params import ParameterError

ST = MPCSettings()
H = 0.04  # control period, s
LEFT = np.full(50, 1 / 120)  # a left bend over the whole horizon, 1/m
STRAIGHT = np.zeros(50)
RIGHT = -LEFT
INTO_LEFT = np.r_[np.zeros(30), np.full(20, 1 / 120)]  # a straight, the bend ahead


def _handback(**changes) -> BendHandback:
    return BendHandback(**({"curvature": ST.handback_curvature, "rate_up": SCHEDULE_RATE_UP}
                           | changes))


def test_no_lapse_never_holds():
    hb = _handback()
    for share in (1.0, 0.3, 0.6, 1.0):  # the lane risk moves the share, no lapse
        assert hb.update(False, LEFT, share, H) == share
        assert not hb.holding and hb.ceiling == 1.0


def test_lapse_in_a_bend_holds_until_the_bend_is_over():
    hb = _handback()
    hb.update(True, INTO_LEFT, 0.0, H)  # flagged before the bend: its bend is ahead
    assert hb.holding and hb.direction == 1.0 and hb.ceiling == 0.0
    # The driver is back and the schedule hands back; the bend goes on: held at 0.
    for k in range(200):
        assert hb.update(False, LEFT, min(1.0, SCHEDULE_RATE_UP * H * (k + 1)), H) == 0.0
    # A lower share (the lane risk) is followed down, never up.
    hb2 = _handback()
    hb2.update(True, LEFT, 0.5, H)
    assert hb2.update(False, LEFT, 0.2, H) == 0.2
    assert hb2.update(False, LEFT, 0.9, H) == 0.2
    # The bend is over (the next one turns the other way): handed back at the rate.
    shares = [hb.update(False, RIGHT, 1.0, H) for _ in range(int(round(1 / (SCHEDULE_RATE_UP
                                                                             * H))) + 5)]
    assert not hb.holding and hb.direction == 0.0
    assert np.diff(shares).max() <= SCHEDULE_RATE_UP * H + 1e-12
    assert shares[0] == pytest.approx(SCHEDULE_RATE_UP * H) and shares[-1] == 1.0
    # A later bend the same way without a new lapse holds nothing.
    assert hb.update(False, LEFT, 1.0, H) == 1.0 and not hb.holding


def test_lapse_on_a_straight_holds_nothing():
    hb = _handback()
    assert hb.update(True, STRAIGHT, 0.0, H) == 0.0 and not hb.holding
    assert hb.update(False, STRAIGHT, 0.5, H) == 0.5
    # The bend comes once the driver is back: no lapse in it, nothing held.
    assert hb.update(False, LEFT, 0.7, H) == 0.7 and not hb.holding and hb.ceiling == 1.0


def test_zero_curvature_disables_the_hold():
    hb = _handback(curvature=0.0)
    assert not hb.enabled
    hb.update(True, LEFT, 0.0, H)
    assert hb.update(False, LEFT, 0.7, H) == 0.7 and not hb.holding


def test_bad_handback_setting():
    with pytest.raises(ParameterError, match="handback_curvature"):
        MPCSettings(handback_curvature=-1e-3)


def test_handback_at_the_end_of_the_arc_keeps_the_engaged_driver_in():
    # Without the hold the S4 driver, back from the lapse, takes the car back to its own
    # line in the arc (0.522 m, as with the partner); with it the automation finishes the
    # bend (0.24 m) within the torque limit.
    arc = builtin_scenario("distraction-arc")
    off = run_scenario(arc, "mpc-adaptive", settings=MPCSettings(handback_curvature=0.0))
    on = run_scenario(arc, "mpc-adaptive")
    assert off.metrics["max_abs_y"] == pytest.approx(0.522, abs=0.005)
    assert on.metrics["max_abs_y"] <= 0.40
    assert on.metrics["max_abs_gamma_a"] <= ST.gamma_a_max + 1e-12
    log = on.result.log
    late = log["t"] >= 20.0  # the driver is back (the detector's estimate is 1)
    assert np.all(log["driver_engagement"][late] == 1.0)
    assert np.all(log["handback_hold"][late] == 1.0)
    assert np.max(log["authority_share"][late]) < 0.2


def test_nominal_meander_never_holds():
    nominal = next(s for s in standard_scenarios() if s.name == "meander/nominal")
    log = run_scenario(nominal, "mpc-adaptive").result.log
    assert np.all(log["handback_hold"] == 0.0) and np.all(log["authority_ceiling"] == 1.0)
    np.testing.assert_allclose(log["authority_share"],
                               log["authority_engagement"] * (1 - log["lane_risk"]),
                               rtol=0, atol=1e-12)
