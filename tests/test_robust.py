"""Robust stability of shared control over a box of drivers (``analyze --robust``)."""

from __future__ import annotations

import json

import numpy as np
import pytest
from scipy.linalg import expm

from mpc_share.dynamics import linearize
from mpc_share.experiments._robust import (
    closed_loop,
    confirm_worst,
    feedback_law,
    loop_spectrum,
    parameter_box,
    robust_analysis,
)
from mpc_share.mpc import SharedControlMPC
from mpc_share.params import DriverParams, load_driver, load_vehicle
from mpc_share.road import Track

V = 60 / 3.6


@pytest.fixture(scope="module")
def law():
    return feedback_law("mpc-partner", load_vehicle(), load_driver("paper:S1"), V)


def test_the_law_is_the_mpcs_solution_while_no_constraint_is_active(law):
    vehicle, driver = load_vehicle(), load_driver("paper:S1")
    track = Track.from_dict({"name": "straight", "segment": [
        {"kind": "straight", "length": 500.0}]}, source="test")
    mpc = SharedControlMPC("partner", track=track, vehicle=vehicle, driver=driver)
    assert mpc.set_speed(V)
    N = mpc.settings.horizon
    rng = np.random.default_rng(1)
    for _ in range(3):
        # Small states: far from the lane bound and the torque limits.
        x0 = rng.normal(0, 1, 9) * np.array([2e-3, 2e-3, 2e-3, 2e-3, 1e-3, 1e-3, 1e-3,
                                             1e-3, 2e-2])
        prev = float(rng.normal(0, 0.05))
        q, lower, upper = mpc._vectors(x0, prev, np.zeros(N), np.zeros(N), mpc.y_max,
                                       mpc.model_values)
        solved = mpc._solver.solve(q, np.maximum(lower, -1e30), np.minimum(upper, 1e30))
        torque = float(mpc.formulation.torque_plan(solved.x)[0])
        assert torque == pytest.approx(law.K_x @ x0 + law.K_p * prev,
                                       abs=1e-6 + 1e-4 * abs(torque))


def test_the_closed_loop_is_the_zoh_plant_fed_back_by_the_law(law):
    vehicle, truth = load_vehicle(), load_driver("paper:S3")
    lin = linearize(vehicle, truth, V)
    n = lin.A.shape[0]
    # Independent discretisation (matrix exponential of the augmented matrix).
    block = np.zeros((n + 1, n + 1))
    block[:n, :n], block[:n, n:] = lin.A * law.dt, lin.B[:, :1] * law.dt
    E = expm(block)
    Ad, Bd = E[:n, :n], E[:n, n:]
    closed = np.block([[Ad + Bd @ law.K_x[None, :], Bd * law.K_p],
                       [law.K_x[None, :], np.array([[law.K_p]])]])
    expected = np.sort_complex(np.linalg.eigvals(closed))
    got = np.sort_complex(np.asarray(closed_loop(vehicle, truth, law).poles()))
    np.testing.assert_allclose(got, expected, rtol=1e-8, atol=1e-10)
    sp = loop_spectrum(vehicle, truth, law)
    assert sp["abscissa"] == pytest.approx(np.max(np.log(np.abs(expected))) / law.dt,
                                           rel=1e-8)


def test_the_linear_plant_matches_finite_differences_of_the_nonlinear_model():
    from mpc_share.dynamics import DVR, DVR_INPUTS, DVR_STATES

    vehicle, driver = load_vehicle(), load_driver("paper:S2")
    f = DVR.function()
    x0, u0 = np.zeros(len(DVR_STATES)), np.zeros(len(DVR_INPUTS))

    def xdot(x, u):
        return np.array(f(x, u, vehicle.to_vector(), driver.to_vector(), V)[0]).ravel()

    eps = 1e-6
    A = np.column_stack([(xdot(x0 + eps * e, u0) - xdot(x0 - eps * e, u0)) / (2 * eps)
                         for e in np.eye(x0.size)])
    b = (xdot(x0, u0 + eps * np.eye(u0.size)[0]) - xdot(x0, u0 - eps * np.eye(u0.size)[0])
         ) / (2 * eps)
    lin = linearize(vehicle, driver, V)
    np.testing.assert_allclose(lin.A, A, rtol=1e-6, atol=1e-6 * np.abs(A).max())
    np.testing.assert_allclose(lin.B[:, 0], b, rtol=1e-6, atol=1e-9)


def _result_json(tmp_path, driver: DriverParams, intervals: dict) -> str:
    params = {name: {"value": value, "std": None, "fixed": False, "at_bound": False,
                     "ci95": intervals.get(name)} for name, value in driver.as_dict().items()}
    path = tmp_path / "result.json"
    path.write_text(json.dumps({"params": params}))
    return str(path)


def test_a_box_holding_an_unstable_driver_is_found_and_the_run_shows_it(tmp_path):
    vehicle, driver = load_vehicle(), load_driver("paper:S1")
    path = _result_json(tmp_path, driver, {"Kc": [10.0, 60.0], "T_N": [0.1, 0.14]})
    nominal, box, held = parameter_box(path)
    assert box["Kc"] == (10.0, 60.0) and "Kp" in held and box["Kp"] == (3.32, 3.32)
    report = robust_analysis(vehicle, nominal, box, "mpc-partner", V)
    assert report["nominal"]["abscissa"] < 0 < report["worst"]["abscissa"]
    assert not report["stable"] and report["margin"] < 0
    assert report["worst"]["params"]["Kc"] > 40.0
    worst = DriverParams(name="worst", **report["worst"]["params"])
    run = confirm_worst(vehicle, nominal, worst, "mpc-partner", V, duration=15.0)
    assert run["unstable"] and run["growth_rate"] > 0
    # The stable nominal decays in the same nonlinear run.
    calm = confirm_worst(vehicle, nominal, nominal, "mpc-partner", V, duration=15.0)
    assert not calm["unstable"] and calm["growth_rate"] < 0


def test_analyze_robust_on_an_identify_result_writes_json_and_figure(tmp_path, capsys):
    from mpc_share.cli import main
    from mpc_share.identification import identify
    from mpc_share.road import load_track
    from mpc_share.sim import simulate

    vehicle = load_vehicle()
    log = simulate(load_track("meander"), vehicle, load_driver("paper:S3"), V,
                   duration=40.0, motor_noise=1.0, seed=2).log
    result = tmp_path / "S3.json"
    result.write_text(identify(log, vehicle).to_json())
    plots = tmp_path / "plots"
    code = main(["analyze", "--robust", "--assist", "mpc-adaptive", "--driver", str(result),
                 "--speed-kmh", "60", "--plots", str(plots), "--json"])
    out = capsys.readouterr()
    assert code == 0, out.err
    report = json.loads(out.out)
    assert report["stable"] and report["margin"] > 0
    assert report["margin"] == pytest.approx(-report["worst"]["abscissa"])
    assert report["worst"]["abscissa"] >= report["nominal"]["abscissa"]
    assert report["confirmation"]["agrees"]
    assert (plots / "analyze_robust_poles.png").stat().st_size > 10_000
    assert main(["analyze", "--robust", "--driver", str(result)]) == 2
    err = capsys.readouterr().err
    assert "--assist" in err and len(err.strip().splitlines()) == 1
