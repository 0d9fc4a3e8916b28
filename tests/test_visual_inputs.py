"""The visual-input checks. Near point: a driver whose near point is twice as far as the
logged angle's is found (the independent generator's driver) and the warning names every
free driver parameter and the side; a log without the lateral offset is not tested.
Far-angle timing: a driver who processes the far angle 0.2 s later than the near angle
is found, with the side. A driver of the model's own structure passes both."""

import pytest

from mpc_share.identification import identify
from mpc_share.identification._visual_inputs import (
    VISUAL_INPUT_LEVEL,
    VisualInputTest,
    visual_input_warnings,
)
from mpc_share.params import DriverParams, load_vehicle
from tests._bench import confident_wrong, identified_drive

NAMES = tuple(DriverParams.names())


def test_each_warning_names_every_free_driver_parameter_and_the_side():
    farther = VisualInputTest("near_point", 25.0, 0.5 * VISUAL_INPUT_LEVEL, "farther", 5.0)
    later = VisualInputTest("far_timing", 30.0, 0.5 * VISUAL_INPUT_LEVEL, "later")
    near_warning, far_warning = visual_input_warnings((farther, later), NAMES[:6])
    assert near_warning.code == "near_point" and near_warning.params == NAMES[:6]
    assert "farther than the log's 5 m" in near_warning.message
    assert far_warning.code == "far_timing" and far_warning.params == NAMES[:6]
    assert "acts later" in far_warning.message
    quiet = (VisualInputTest("near_point", 1.0, 0.3, "nearer", 5.0),
             VisualInputTest("far_timing", 0.2, 0.6, "sooner"), None)
    assert visual_input_warnings(quiet, NAMES) == []
    # The result entries: the near-point test carries the logged angle's distance.
    assert farther.to_dict() == {"statistic": 25.0, "p_value": 0.0025, "side": "farther",
                                 "l_s": 5.0, "level": VISUAL_INPUT_LEVEL}
    assert "l_s" not in later.to_dict()


@pytest.mark.slow
@pytest.mark.parametrize(("variant", "key", "side"), [
    # seed 1 was confidently wrong on T_I and Kr before the check
    ({"seed": 1, "near_scale": 2.0}, "near_point", "farther"),
    # seed 0 on T_I, T_L and tau_p
    ({"seed": 0, "far_delay": 0.2}, "far_timing", "later"),
], ids=["near point twice as far", "far angle 0.2 s later"])
def test_a_driver_acting_on_other_angles_is_found(variant, key, side):
    result, truth = identified_drive("paper:S1", **variant)
    check = result.data["adequacy"][key]
    assert check["p_value"] < check["level"] and check["side"] == side
    (warned,) = [w for w in result.warnings if w.code == key]
    assert set(warned.params) >= {"Kc", "T_I", "Kr"}
    assert confident_wrong(result, truth) == []


@pytest.mark.slow
def test_the_models_angles_pass_and_a_log_without_offset_is_not_tested(clean_result, varying_log):
    result = clean_result
    assert result.data["adequacy"]["near_point"]["p_value"] > VISUAL_INPUT_LEVEL
    assert "near_point" not in {w.code for w in result.warnings}
    assert result.data["adequacy"]["far_timing"]["p_value"] > VISUAL_INPUT_LEVEL
    assert "far_timing" not in {w.code for w in result.warnings}
    bare = {k: v for k, v in varying_log.items() if k != "y_cg"}
    result = identify(bare, load_vehicle(), ident_range=(0.0, 40.0), valid_range=(40.0, 59.9))
    assert result.data["adequacy"]["near_point"] is None
