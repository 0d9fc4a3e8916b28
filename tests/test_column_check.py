"""The column cross-check: the driver fitted with the column's model against the driver
fitted with the logged steering angle as an input. They agree on a log the vehicle file
describes; a column unlike the file's moves the default fit's parameters, which are then
named and their intervals reach the torque-only fit's."""

import dataclasses
import math

import pytest

from mpc_share.identification._column_check import (
    COLUMN_SHARE,
    COLUMN_Z,
    COLUMN_Z_NAMED,
    column_check,
    column_widened,
)
from mpc_share.params import DriverParams
from tests._bench import confident_wrong, identified_drive
from tests._estimates import wald_estimate

NAMES = DriverParams.names()
BOUNDS = {n: (-100.0, 100.0) for n in NAMES}



def test_the_column_is_rejected_by_one_clear_move_and_every_material_move_is_named():
    default = {n: wald_estimate(1.0, 0.01) for n in NAMES}
    torque = {n: wald_estimate(1.0, 0.02) for n in NAMES}
    spread = math.hypot(0.01, 0.02)
    big = 1.2 * max(COLUMN_Z * spread, COLUMN_SHARE)  # beyond both
    torque["Kt"] = wald_estimate(1.0 + 0.9 * COLUMN_Z * spread, 0.02)  # within the noise
    torque["Kc"] = wald_estimate(1.0 + 0.5 * COLUMN_SHARE, 0.02)  # below the share
    # Beyond the share and the naming level, below the rejection level.
    torque["Kp"] = wald_estimate(1.0 + 1.2 * COLUMN_SHARE, 0.06)
    assert COLUMN_Z_NAMED < (1.2 * COLUMN_SHARE) / math.hypot(0.01, 0.06) < COLUMN_Z
    assert column_check(default, torque).moved == ()  # nothing rejects the column
    torque["Kr"] = wald_estimate(1.0 - big, 0.02)
    check = column_check(default, torque)
    assert check.moved == ("Kp", "Kr")
    out, (warning,) = column_widened(check, default, BOUNDS)
    assert warning.code == "column_cross_fit" and warning.params == ("Kp", "Kr")
    assert out["Kr"].ci95[0] == pytest.approx(torque["Kr"].ci95[0])  # the far side
    assert out["Kp"].ci95[1] == pytest.approx(torque["Kp"].ci95[1])
    assert out["Kt"] == default["Kt"] and out["Kc"] == default["Kc"]
    # A large but precise move below the share rejects nothing.
    precise = dict(default, Kr=wald_estimate(1.0, 1e-4))
    torque_precise = dict(torque, Kr=wald_estimate(1.0 - 0.5 * COLUMN_SHARE, 1e-4))
    assert column_check(precise, torque_precise).moved == ()
    # Fixed or unanalysed parameters are left out of the comparison.
    fixed = dict(default, Kr=dataclasses.replace(default["Kr"], fixed=True))
    assert "Kr" not in column_check(fixed, torque).z


@pytest.mark.slow
def test_coulomb_friction_in_the_column_moves_parameters_that_are_named():
    """The independent generator's drive with 0.8 N·m of Coulomb friction in the column
    (the vehicle file has none): the friction the fit estimates with the driver is not
    the column's, and the default fit's Kt (and others) move; they are named, and no
    parameter is confidently wrong by the misspecification suite's rule."""
    result, truth = identified_drive("paper:S4", 0, column_friction=0.8)
    column = result.data["adequacy"]["column"]
    named = {n for w in result.warnings if w.code == "column_cross_fit" for n in w.params}
    assert "Kt" in named and set(column["moved"]) == named
    for name in named:  # the interval reaches the torque-only estimate
        lo, hi = result.params[name].ci95
        assert lo <= column["torque_only"][name] <= hi
    # The torque-only fit does not use the column: its Kt is near the truth, the default
    # fit's far from it.
    true_kt = truth["driver"]["Kt"]
    assert abs(column["torque_only"]["Kt"] - true_kt) < 0.05 * true_kt
    assert abs(result.params["Kt"].value - true_kt) > 0.3 * true_kt
    assert confident_wrong(result, truth) == []


@pytest.mark.slow
def test_a_log_the_vehicle_file_describes_passes(clean_result):
    result = clean_result
    column = result.data["adequacy"]["column"]
    assert column["moved"] == []
    assert max(abs(z) for z in column["z"].values()) < COLUMN_Z
    assert "column_cross_fit" not in {w.code for w in result.warnings}
