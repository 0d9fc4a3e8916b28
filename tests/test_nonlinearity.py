"""The linearity checks: a driver with a dead band on the near angle, or whose torque
saturates (the independent generator's), is told from a linear one, and the warning
names every free driver parameter; the linear driver of the package's simulator passes
both."""


import pytest

from mpc_share.identification._nonlinearity import (
    NONLINEARITY_LEVEL,
    NonlinearityCheck,
    nonlinearity_warning,
    output_nonlinearity_warning,
)
from mpc_share.params import DriverParams
from tests._bench import identified_drive

NAMES = tuple(DriverParams.names())


def test_the_warning_names_every_free_driver_parameter_below_the_level():
    directions = ("theta_near^3", "|theta_near|", "theta_far^3", "|theta_far|")
    rejected = NonlinearityCheck(directions, 30.0, 4, 0.5 * NONLINEARITY_LEVEL)
    (warning,) = nonlinearity_warning(rejected, NAMES[:6])
    assert warning.code == "input_nonlinearity" and warning.params == NAMES[:6]
    assert "theta_near^3" in warning.message
    assert nonlinearity_warning(NonlinearityCheck(directions, 3.0, 4, 0.5), NAMES) == []
    assert nonlinearity_warning(None, NAMES) == []
    assert rejected.to_dict()["level"] == NONLINEARITY_LEVEL


def test_the_output_warning_has_its_own_code():
    directions = ("gamma_d^3", "|gamma_d|", "delta_sw^3", "|delta_sw|")
    (warning,) = output_nonlinearity_warning(
        NonlinearityCheck(directions, 40.0, 4, 0.1 * NONLINEARITY_LEVEL), NAMES)
    assert warning.code == "output_nonlinearity" and warning.params == NAMES
    assert "saturates" in warning.message and "gamma_d^3" in warning.message
    assert output_nonlinearity_warning(NonlinearityCheck(directions, 2.0, 4, 0.7),
                                       NAMES) == []


# key of data.adequacy, warning code
AT_INPUTS = ("nonlinearity", "input_nonlinearity")
AT_OUTPUTS = ("output_nonlinearity", "output_nonlinearity")


@pytest.mark.slow
@pytest.mark.parametrize("driver, seed, variant, check, named", [
    # a 15 mrad dead band on the near angle
    ("paper:S1", 0, {"deadzone": 0.015}, AT_INPUTS, {"Kp", "Kc", "Kt"}),
    # L·tanh(u/L) on the command at 4.5 N·m: without the check, Kp 39 % and Kr 55 % off
    # with narrow intervals and no warning naming Kr
    ("paper:S4", 2, {"torque_limit": 4.5}, AT_OUTPUTS, {"Kp", "Kr", "Kt"}),
], ids=["dead band", "saturating torque"])
def test_a_nonlinear_driver_is_found(driver, seed, variant, check, named):
    result, _ = identified_drive(driver, seed, **variant)
    key, code = check
    test = result.data["adequacy"][key]
    assert test["p_value"] < NONLINEARITY_LEVEL and test["dof"] == 4
    warned = [w for w in result.warnings if w.code == code]
    assert warned and set(warned[0].params) >= named


@pytest.mark.slow
@pytest.mark.parametrize("check", [AT_INPUTS, AT_OUTPUTS], ids=["inputs", "outputs"])
def test_a_linear_driver_passes(clean_result, check):
    key, code = check
    test = clean_result.data["adequacy"][key]
    assert test["p_value"] > NONLINEARITY_LEVEL and test["dof"] == 4
    assert code not in {w.code for w in clean_result.warnings}
