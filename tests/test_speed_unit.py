"""The km/h check from the self-aligning torque, against simulated drives of known speed."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from mpc_share.identification._speed_unit import KMH_PER_MPS, speed_unit_problem
from mpc_share.logs import LogError
from mpc_share.params import load_vehicle


def _drive(log, kmh_factor: float = 1.0) -> dict:
    table = {name: np.asarray(log[name], dtype=float) for name in
             ("t", "v", "theta_near", "theta_far", "delta_sw", "gamma_s", "gamma_d")}
    table["v"] = table["v"] * kmh_factor
    return table


def test_speed_in_mps_passes_at_every_speed(varying_log, constant_log) -> None:
    # 40–90 km/h and a constant 60 km/h, logged in m/s: no complaint.
    for log in (varying_log, constant_log):
        assert speed_unit_problem(_drive(log), load_vehicle()) is None


def test_speed_in_kmh_below_the_median_rule_is_caught(varying_log, constant_log) -> None:
    # Medians of 60–65 "m/s" pass the plain value check only below 50; these are caught by
    # the aligning torque whatever their median.
    for log in (varying_log, constant_log):
        problem = speed_unit_problem(_drive(log, KMH_PER_MPS), load_vehicle())
        assert problem is not None and "looks like km/h" in problem


def test_a_vehicle_off_by_a_factor_of_two_still_passes_mps(varying_log) -> None:
    # The check must not refuse a log because the vehicle set is only roughly right.
    vehicle = load_vehicle()
    for factor in (0.5, 2.0):
        rough = dataclasses.replace(vehicle, cf0=vehicle.cf0 * factor)
        assert speed_unit_problem(_drive(varying_log), rough) is None


def test_straight_driving_gives_no_verdict(varying_log) -> None:
    table = _drive(varying_log, KMH_PER_MPS)
    table["delta_sw"] = np.zeros_like(table["delta_sw"])
    table["gamma_s"] = np.zeros_like(table["gamma_s"])
    assert speed_unit_problem(table, load_vehicle()) is None


def test_identify_refuses_a_slow_drive_logged_in_kmh(meander) -> None:
    from mpc_share import identify
    from mpc_share.params import load_driver
    from mpc_share.sim import simulate

    log = simulate(meander, load_vehicle(), load_driver("paper:S1"), 35 / 3.6, duration=30.0,
                   s_start=meander.marker("P1"), seed=3).log
    slow = _drive(log, KMH_PER_MPS)
    assert np.median(slow["v"]) < 50  # the plain value check lets it through
    with pytest.raises(LogError, match="looks like km/h"):
        identify(slow)
