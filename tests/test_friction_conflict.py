"""The column friction measured by the column balance against the fit's: when they
disagree, the driver parameters the difference moves get wider intervals and a warning."""

import math

import numpy as np
import pytest

from mpc_share.identification._identify import (
    FRICTION_CONFLICT_Z,
    _friction_conflict,
    _friction_widened,
)
from mpc_share.identification._model import MODEL_PARAMS
from mpc_share.identification._result import ParamEstimate
from mpc_share.params import DriverParams
from tests._estimates import wald_estimate

NAMES = DriverParams.names()



def test_extended_to_holds_the_target_within_the_bounds():
    est = wald_estimate(10.0, 1.0)
    wide = est.extended_to(16.0, 0.0, 30.0)
    assert wide.ci95 == (pytest.approx(10.0 - 1.96), 16.0)
    assert wide.std == pytest.approx(1.0 * (16.0 - 8.04) / 3.92)
    assert est.extended_to(11.0, 0.0, 30.0) is est  # already inside
    assert est.extended_to(40.0, 0.0, 30.0).ci95[1] == 30.0  # clipped to the bound


def test_conflict_needs_a_difference_beyond_its_standard_errors():
    level = wald_estimate(0.60, 0.02)
    spread = math.hypot(0.02, 0.02)
    assert _friction_conflict(level, 0.60 + 1.1 * FRICTION_CONFLICT_Z * spread, 0.02)
    assert not _friction_conflict(level, 0.60 + 0.9 * FRICTION_CONFLICT_Z * spread, 0.02)
    assert not _friction_conflict(level, 0.83, math.inf)  # nothing measured
    # A fit that could not give the friction's standard error: the measurement's alone.
    assert _friction_conflict(ParamEstimate(0.6, None, None, False, False), 0.83, 0.02)


def test_widened_intervals_hold_twice_the_move_and_the_warning_names_the_moved():
    estimates = {n: wald_estimate(1.0, 0.1) for n in NAMES}
    values = np.zeros(len(MODEL_PARAMS))
    for n in NAMES:
        values[MODEL_PARAMS.index(n)] = 1.0
    values[MODEL_PARAMS.index("Kt")] = 1.5  # moved by 5 standard errors
    values[MODEL_PARAMS.index("Kp")] = 1.05  # by half of one
    lower, upper = np.full(len(MODEL_PARAMS), -10.0), np.full(len(MODEL_PARAMS), 10.0)
    out, (warning,) = _friction_widened((0.83, 0.60, values), estimates, (lower, upper))
    assert warning.code == "friction_conflict" and warning.params == ("Kt",)
    assert out["Kt"].ci95[1] == pytest.approx(2.0)  # 1.0 + 2 x 0.5
    assert out["Kp"].ci95 == estimates["Kp"].ci95  # 1.1 already inside
    values[MODEL_PARAMS.index("Kt")] = 1.0
    _, found = _friction_widened((0.83, 0.60, values), estimates, (lower, upper))
    assert found == []
