"""Tests of the shared-control MPC (docs/mpc.md): formulation, estimator, controller, scenarios."""

from __future__ import annotations

import json
import math

import numpy as np
import osqp
import pytest
import scipy.sparse as sp

from mpc_share.cli import main
from mpc_share.dynamics import discretize
from mpc_share.experiments import distraction_scenario, run_scenario
from mpc_share.mpc import (
    MEASUREMENTS,
    AdaptiveSettings,
    DAQPOptions,
    DriverStateEstimator,
    Limits,
    MPCSettings,
    OSQPOptions,
    QPOptions,
    SharedControlMPC,
    Weights,
    build_assist,
)
from mpc_share.mpc._controller import FALLBACK, NO_QP, SOLVED, TrackPreview
from mpc_share.mpc._formulation import block_map, block_starts, build_formulation, prediction_models
from mpc_share.mpc._solvers import QP_STATUS
from mpc_share.params import ParameterError, load_driver, load_vehicle
from mpc_share.road import load_track
from mpc_share.sim import Distraction, lane_half_margin, simulate

VEHICLE = load_vehicle()
S1, S4 = load_driver("paper:S1"), load_driver("paper:S4")
ARC = load_track("distraction")  # 200 m straight, then a left arc of R = 120 m
SPEED = 60 / 3.6


def qp_data(formulation, measurement, y_max=None, estimator=None):
    """``(P, q, A, l, u)`` of one step, from the public Functions only."""
    st = formulation.settings
    estimator = estimator or DriverStateEstimator(VEHICLE, formulation.driver)
    x0 = estimator.update(measurement, st.dt)
    preview = TrackPreview(ARC, VEHICLE, st)
    rho, theta_far = preview(measurement["s"], measurement["v"], measurement["y_cg"],
                             measurement["theta_far"])
    model = np.array(formulation.model(measurement["v"])).ravel()
    P_x, A_x = (np.array(a).ravel() for a in formulation.qp_matrices(model))
    if y_max is None:
        y_max = lane_half_margin(ARC.lane_width, VEHICLE.width) - st.limits.lane_backoff
    q, lo, up = (np.array(a).ravel() for a in
                 formulation.qp_vectors(x0, 0.5, rho, theta_far, y_max, model))
    return formulation.P_matrix(P_x), q, formulation.A_matrix(A_x), lo, up


def solve_osqp(P, q, A, lo, up):
    solver = osqp.OSQP()
    solver.setup(P, q, A, lo, up, verbose=False, eps_abs=1e-9, eps_rel=1e-9, max_iter=200000,
                 polishing=True)
    result = solver.solve(raise_error=False)
    assert result.info.status_val == SOLVED
    return result.x, result.y


def solve_clarabel(P, q, A, lo, up):
    """Interior-point solution of ``min ½xᵀPx + qᵀx, lo ≤ Ax ≤ up`` (independent solver)."""
    clarabel = pytest.importorskip("clarabel")
    A = sp.csr_matrix(A)
    eq = lo == up
    upper = ~eq & (up < 1e20)
    lower = ~eq & (lo > -1e20)
    rows = sp.vstack([A[eq], A[upper], -A[lower]]).tocsc()
    b = np.concatenate([up[eq], up[upper], -lo[lower]])
    cones = ([clarabel.ZeroConeT(int(eq.sum()))] if eq.any() else []) + \
        [clarabel.NonnegativeConeT(int(upper.sum() + lower.sum()))]
    settings = clarabel.DefaultSettings()
    settings.verbose = False
    settings.tol_gap_abs = settings.tol_gap_rel = settings.tol_feas = 1e-10
    solution = clarabel.DefaultSolver(sp.triu(P).tocsc(), q, rows, b, cones, settings).solve()
    assert str(solution.status) == "Solved"
    return np.array(solution.x)


# --------------------------------------------------------------------------- formulation
@pytest.mark.parametrize("v", [8.0, 18.0, 35.0])
def test_discretisation_matches_scipy_expm(v):
    formulation = build_formulation("partner", VEHICLE, S1)
    A, B = (np.array(m) for m in prediction_models(VEHICLE, S1)["dvr"](v))
    Ad, Bd = discretize(A, B, formulation.settings.dt)
    # The model vector stacks the nonzeros (column-major) of Ad then Bd.
    model = np.array(formulation.model(v)).ravel()
    expected = np.concatenate([Ad.ravel(order="F"), Bd.ravel(order="F")])
    np.testing.assert_allclose(model, expected, rtol=0, atol=1e-11 * np.abs(expected).max())


@pytest.mark.parametrize("horizon,moves", [(50, 10), (50, 0), (50, 49), (7, 3), (5, 1)])
def test_block_starts_cover_the_horizon(horizon, moves):
    starts = block_starts(horizon, moves)
    expected = horizon if moves <= 0 or moves >= horizon else moves
    assert starts.size == expected and starts[0] == 0 and starts[-1] < horizon
    assert np.all(np.diff(starts) >= 1)
    lengths = np.diff(np.r_[starts, horizon])
    assert np.all(np.diff(lengths) >= -1)  # lengths grow towards the end (rounding aside)
    blocks = block_map(horizon, moves)
    np.testing.assert_array_equal(starts, np.flatnonzero(np.r_[1, np.diff(blocks)]))


def test_move_blocking_equals_the_full_qp_with_held_torques(unassisted):
    """The blocked QP is the full QP plus ``du_k = 0`` inside the blocks (Clarabel)."""
    measurement = unassisted[0][int(13.2 / 0.04)]
    blocked = build_formulation("partner", VEHICLE, S4, MPCSettings(torque_moves=8))
    full = build_formulation("partner", VEHICLE, S4, MPCSettings(torque_moves=0))
    assert blocked.n == 8 + 50 and full.n == 100
    plan = blocked.torque_plan(solve_osqp(*qp_data(blocked, measurement))[0])
    P, q, A, lo, up = qp_data(full, measurement)
    held = np.setdiff1d(np.arange(50), block_starts(50, 8))
    rate = np.arange(full.m)[full.row_blocks["rate"]][held]
    lo[rate] = up[rate] = 0.0  # rows D·gamma_a: the increments inside a block vanish
    x_held = solve_clarabel(P, q, A, lo, up)
    np.testing.assert_allclose(plan, full.torque_plan(x_held), atol=1e-5)
    # Piecewise constant over the blocks, and not the unconstrained full plan.
    np.testing.assert_array_equal(np.diff(plan)[held - 1], 0.0)
    x_free = solve_clarabel(*qp_data(full, measurement))
    assert np.abs(full.torque_plan(x_free) - plan).max() > 1e-3


@pytest.mark.parametrize("moves", [10, 0])
@pytest.mark.parametrize("mode", ["partner", "disturbance"])
def test_qp_solution_matches_clarabel_and_sparse_transcription(mode, moves, unassisted):
    measurement = unassisted[0][int(13.2 / 0.04)]  # in the arc, just after the distraction
    settings = MPCSettings(torque_moves=moves)
    condensed = build_formulation(mode, VEHICLE, S4, settings)
    sparse = build_formulation(mode, VEHICLE, S4, settings, structure="sparse")
    data_c = qp_data(condensed, measurement)
    x_osqp, _ = solve_osqp(*data_c)
    x_clarabel = solve_clarabel(*data_c)
    plan = condensed.torque_plan(x_osqp)
    np.testing.assert_allclose(plan, condensed.torque_plan(x_clarabel), atol=1e-5)
    # The sparse transcription keeps the states as variables: same torques.
    x_sparse = solve_clarabel(*qp_data(sparse, measurement))
    np.testing.assert_allclose(sparse.torque_plan(x_sparse), plan, atol=1e-5)
    assert np.abs(plan).max() > 0.1  # a non-trivial plan


def test_soft_lane_constraint_is_exact(unassisted):
    """With the bound active and satisfiable, the soft QP equals the hard-constrained one."""
    formulation = build_formulation("partner", VEHICLE, S4)
    # 1 s before the distraction, S4 starts cutting the bend ahead: with a lane bound of
    # 0.4 m the plan must hold it back (with lane_penalty = 200 the soft QP violated here).
    measurement = unassisted[0][int(9.0 / 0.04)]
    y_max = 0.4
    P, q, A, lo, up = qp_data(formulation, measurement, y_max=y_max)
    x_soft, y_soft = solve_osqp(P, q, A, lo, up)
    slack_rows = formulation.row_blocks["slack"]
    hard_up = up.copy()
    hard_up[slack_rows] = 0.0  # slacks forced to zero: the lane bound is hard
    x_hard = solve_clarabel(P, q, A, lo, hard_up)
    lane = np.r_[formulation.row_blocks["lane_upper"], formulation.row_blocks["lane_lower"]]
    assert np.abs(y_soft[lane]).max() > 1.0  # the lane bound is active
    assert np.abs(x_soft[formulation.slack_slice]).max() < 1e-6
    np.testing.assert_allclose(formulation.torque_plan(x_soft),
                               formulation.torque_plan(x_hard), atol=1e-5)


# --------------------------------------------------------------------------- estimator
def test_estimator_reproduces_driver_states(unassisted):
    """The reconstructed x1, x2 reproduce the simulated driver torque through its NMS."""
    measurements, result = unassisted
    estimator = DriverStateEstimator(VEHICLE, S4)
    states = np.array([estimator.update(m, 0.04) for m in measurements[:240]])  # 0–9.6 s
    meas = {k: np.array([m[k] for m in measurements[:240]]) for k in measurements[0]}
    # beta, y_L follow from measurements (docs/model.md); check y_L against the definition.
    np.testing.assert_allclose(states[:, 3], meas["y_cg"] + VEHICLE.l_s * meas["psi_l"])
    # x1 against a fine (10 ms) first-order-hold integration of the logged near angle.
    log = result.log
    x1_fine = np.empty_like(log["t"])
    x1_fine[0] = log["theta_near"][0]
    decay = math.exp(-0.01 / S4.T_I)
    for i in range(1, x1_fine.size):
        u0, u1 = log["theta_near"][i - 1], log["theta_near"][i]
        x1_fine[i] = (decay * x1_fine[i - 1] + (1 - decay) * u0
                      + (u1 - u0) * (1 - S4.T_I * (1 - decay) / 0.01))
    x1_ref = np.interp(meas["t"], log["t"], x1_fine)
    assert np.abs(states[:, 6] - x1_ref).max() < 2e-3 * np.abs(x1_ref).max()
    # delta_ref = 2·x2 − w drives the NMS: integrating it must give the logged gamma_d.
    v = meas["v"]
    a = S4.T_L / S4.T_I
    w = S4.Kp * meas["theta_far"] - S4.Kc / v * (a * meas["theta_near"] + (1 - a) * states[:, 6])
    drive = ((S4.Kr * v + S4.Kt) * (2 * states[:, 7] - w) - S4.Kt * meas["delta"]
             - meas["gamma_s"])
    gamma_d = np.empty_like(v)
    gamma_d[0] = meas["gamma_d"][0]
    decay = math.exp(-0.04 / S4.T_N)
    for i in range(1, v.size):
        gamma_d[i] = decay * gamma_d[i - 1] + (1 - decay) * 0.5 * (drive[i - 1] + drive[i])
    error = gamma_d - meas["gamma_d"]
    scale = np.sqrt(np.mean(meas["gamma_d"] ** 2))
    assert scale > 0.3
    assert np.sqrt(np.mean(error**2)) < 0.03 * scale


# --------------------------------------------------------------------------- controller
def limits_respected(log, settings):
    gamma_a = log["gamma_a"][::4]
    assert np.abs(gamma_a).max() <= settings.limits.gamma_a_max + 1e-12
    assert np.abs(np.diff(np.r_[0.0, gamma_a])).max() <= settings.rate_step + 1e-12
    assert np.all(np.isfinite(log["qp_status"]))  # every step recorded its QP status


def test_torque_and_rate_limits_hold_when_saturated():
    settings = MPCSettings(limits=Limits(gamma_a_max=1.5, rate_max=10.0))
    assist = build_assist("mpc-partner", track=ARC, vehicle=VEHICLE, driver=S4,
                          settings=settings)
    result = simulate(ARC, VEHICLE, S4, SPEED, duration=20.0, assist=assist,
                      distractions=[Distraction(10.0, 3.0)])
    limits_respected(result.log, settings)
    gamma_a = result.log["gamma_a"]
    assert np.abs(gamma_a).max() == pytest.approx(1.5)  # the bound was reached
    assert np.abs(np.diff(gamma_a)).max() == pytest.approx(settings.rate_step)


def test_speed_changes_update_the_qp(unassisted):
    """Across 10–30 m/s the controller re-discretises and keeps solving within limits."""
    track = load_track("highway")
    settings = MPCSettings()
    assist = build_assist("mpc-partner", track=track, vehicle=VEHICLE, driver=S1,
                          settings=settings)
    result = simulate(track, VEHICLE, S1, ([0.0, 30.0, 45.0], [10.0, 30.0, 30.0]),
                      duration=40.0, assist=assist)
    limits_respected(result.log, settings)
    assert np.mean(result.log["qp_status"] == SOLVED) > 0.99
    assert assist.model_speed == pytest.approx(30.0, abs=settings.speed_tolerance)
    expected = np.array(assist.formulation.model(30.0)).ravel()
    np.testing.assert_allclose(assist.model_values, expected, rtol=1e-3, atol=1e-9)


def test_speed_beyond_the_model_range_does_not_rebuild(unassisted, monkeypatch):
    """Above v_max the model is clipped: no re-discretisation at every step."""
    controller = SharedControlMPC("partner", track=ARC, vehicle=VEHICLE, driver=S4)
    rebuilt = []
    original = controller.set_speed
    monkeypatch.setattr(controller, "set_speed", lambda v: (rebuilt.append(v), original(v)))
    for k, m in enumerate(measurement_sequence(unassisted, count=6)):
        controller.solve(m["t"], dict(m, v=40.0 + 0.5 * k))  # all beyond v_max = 35 m/s
    assert len(rebuilt) == 1
    assert controller.model_speed == controller.settings.v_max


def measurement_sequence(unassisted, start_s=12.0, count=10):
    measurements = unassisted[0]
    first = int(start_s / 0.04)
    return measurements[first:first + count]


def test_fallback_on_nan_measurement(unassisted):
    settings = MPCSettings()
    controller = SharedControlMPC("partner", track=ARC, vehicle=VEHICLE, driver=S4,
                                  settings=settings)
    sequence = measurement_sequence(unassisted, count=4)
    for m in sequence[:3]:
        good = controller.solve(m["t"], m)
    assert good.qp_status == SOLVED and good.fallback == FALLBACK["none"]
    bad = dict(sequence[3], theta_near=float("nan"))
    out = controller.solve(bad["t"], bad)
    assert out.qp_status == NO_QP and out.fallback == FALLBACK["plan"]
    assert out.gamma_a == pytest.approx(good.plan[1])  # the shifted previous plan
    # Past the end of the plan: back to zero at the rate limit, never a jump.
    previous = out.gamma_a
    for _ in range(settings.horizon + 5):
        out = controller.solve(bad["t"], dict(bad, v=float("inf")))
        assert abs(out.gamma_a - previous) <= settings.rate_step + 1e-12
        previous = out.gamma_a
    assert out.fallback == FALLBACK["zero"] and out.gamma_a == 0.0
    gamma_a, extras = controller.step(bad["t"], bad)  # the Assist protocol view
    assert extras["qp_status"] == NO_QP and extras["mpc_fallback"] == FALLBACK["zero"]


@pytest.mark.parametrize("qp_solver, cap", [("osqp", 5), ("daqp", 1)])
def test_fallback_on_iteration_cap(unassisted, qp_solver, cap):
    # OSQP checks termination every 5 iterations; DAQP's solves take 1–5 iterations here
    settings = MPCSettings(qp=QPOptions(solver=qp_solver, osqp=OSQPOptions(max_iter=5),
                                        daqp=DAQPOptions(iter_limit=cap)))
    controller = SharedControlMPC("partner", track=ARC, vehicle=VEHICLE, driver=S4,
                                  settings=settings)
    outcomes = [controller.solve(m["t"], m) for m in measurement_sequence(unassisted,
                                                                           count=25)]
    capped = [o for o in outcomes if o.qp_status != SOLVED]
    assert capped, "the cap should stop some solves"
    previous = 0.0
    for out in outcomes:
        assert abs(out.gamma_a) <= settings.limits.gamma_a_max
        assert abs(out.gamma_a - previous) <= settings.rate_step + 1e-12
        if out.qp_status != SOLVED:
            assert out.fallback in (FALLBACK["plan"], FALLBACK["zero"])
            assert out.qp_status == QP_STATUS["iteration_cap"]
            assert out.qp_iter == cap
        previous = out.gamma_a


# --------------------------------------------------------------------------- scenarios
def test_distraction_scenario_done_means():
    """Distraction scenario (docs/mpc.md): leaves the lane alone; partner cuts max |y| ≥ 60 %."""
    scenario = distraction_scenario()
    margin = lane_half_margin(ARC.lane_width, VEHICLE.width)
    alone = run_scenario(scenario, "none").metrics
    assert alone["lane_exit_s"] > 0 and alone["max_abs_y"] > margin
    partner = run_scenario(scenario, "mpc-partner").metrics
    assert partner["max_abs_y"] <= 0.4 * alone["max_abs_y"]
    assert partner["max_abs_gamma_a"] <= 5.0 + 1e-12
    strong = run_scenario(scenario, "mpc-partner",
                          settings=MPCSettings(limits=Limits(gamma_a_max=10.0))).metrics
    assert strong["max_abs_y"] <= margin and strong["lane_exit_s"] == 0.0


def test_compare_command_json(tmp_path, capsys):
    code = main(["compare", "--tracks", "distraction", "--scenarios", "nominal,mismatch",
                 "--modes", "none,mpc-partner", "--json", "--plots", str(tmp_path)])
    assert code == 0
    data = json.loads(capsys.readouterr().out)
    names = [sc["name"] for sc in data["scenarios"]]
    assert names == ["distraction/nominal", "distraction/mismatch"]
    partner = data["scenarios"][1]["results"]["mpc-partner"]
    assert {"max_abs_y", "conflict_ratio", "conflict_energy", "qp_failures"} <= set(partner)
    assert len(list(tmp_path.glob("*.png"))) == 2


def test_compare_command_rejects_bad_input(capsys):
    assert main(["compare", "--modes", "none,magic"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error:") and "magic" in err[0]


# --------------------------------------------------------------------------- settings
def test_settings_toml_and_validation(tmp_path):
    path = tmp_path / "mpc.toml"
    path.write_text("alpha = 0.3\nhorizon = 40\n[limits]\ngamma_a_max = 8\n"
                    "[weights]\nw_share = 1.5\n[adaptive]\nrisk_onset = 0.0\n")
    settings = MPCSettings.from_toml(path)
    assert settings.alpha2 == pytest.approx(0.3 / 0.7)
    assert settings.horizon == 40 and isinstance(settings.horizon, int)
    assert settings.limits == Limits(gamma_a_max=8.0)
    assert settings.weights == Weights(w_share=1.5)
    assert settings.adaptive == AdaptiveSettings(risk_onset=0.0)
    assert settings.qp == QPOptions()  # untouched parts keep their defaults
    assert settings.rate_step == pytest.approx(settings.limits.rate_max * settings.dt)
    path.write_text("alhpa = 0.3\n")
    with pytest.raises(ParameterError, match="alhpa"):
        MPCSettings.from_toml(path)
    path.write_text("[limits]\ngamma_a_mx = 3\n")
    with pytest.raises(ParameterError, match=r"gamma_a_mx.*expected.*gamma_a_max"):
        MPCSettings.from_toml(path)
    with pytest.raises(ParameterError, match="alpha"):
        MPCSettings(alpha=1.0)
    with pytest.raises(ParameterError, match="far_preview"):
        MPCSettings(far_preview="psychic")
    with pytest.raises(ParameterError, match=r"Limits\.gamma_a_max must be > 0"):
        Limits(gamma_a_max=0.0)
    with pytest.raises(ParameterError, match=r"Weights\.q_y must be > 0"):
        Weights(q_y=0.0)
    with pytest.raises(ParameterError, match="MPCSettings.limits must be Limits"):
        MPCSettings(limits={"gamma_a_max": 3.0})  # type: ignore[arg-type]


@pytest.mark.parametrize("text, key, place", [
    ("w_share = 1.0\n", "w_share", "[weights] w_share"),
    ("gamma_a_max = 8\n", "gamma_a_max", "[limits] gamma_a_max"),
    ("qp_solver = 'osqp'\n", "qp_solver", "[qp] solver"),
    ("structure = 'sparse'\n", "structure", "[qp] structure"),
    ("risk_onset = 0.2\n", "risk_onset", "[adaptive] risk_onset"),
    ("max_iter = 50\n", "max_iter", "[qp.osqp] max_iter"),
    ("[solver]\nmax_iter = 50\n", "solver", "[qp.osqp]"),
    ("[daqp]\niter_limit = 50\n", "daqp", "[qp.daqp]"),
])
def test_the_flat_layout_is_refused_naming_the_new_place(tmp_path, text, key, place):
    path = tmp_path / "old.toml"
    path.write_text(text)
    with pytest.raises(ParameterError) as caught:
        MPCSettings.from_toml(path)
    assert str(caught.value) == f"settings key '{key}' in {path} moved to {place}"
    path.write_text("[qp]\nmax_iter = 50\n")
    with pytest.raises(ParameterError, match=r"'max_iter' of \[qp\].*belongs in \[qp\.osqp\]"):
        MPCSettings.from_toml(path)


def test_solver_options_apart_from_the_problem(tmp_path):
    path = tmp_path / "mpc.toml"
    path.write_text("horizon = 40\n[qp]\nsolver = 'osqp'\n[qp.osqp]\nmax_iter = 50\n"
                    "relaxation = 1.6\n[qp.daqp]\niter_limit = 20\n")
    settings = MPCSettings.from_toml(path)
    assert settings.horizon == 40 and settings.qp.osqp.max_iter == 50
    assert settings.qp.solver == "osqp" and settings.qp.daqp.iter_limit == 20
    assert settings.qp.iteration_cap == 50
    osqp_kwargs = settings.qp.osqp.to_osqp()
    assert osqp_kwargs["max_iter"] == 50 and osqp_kwargs["alpha"] == 1.6
    assert osqp_kwargs["check_termination"] == OSQPOptions().check_interval
    # A TOML round trip through to_dict keeps everything.
    assert MPCSettings.from_mapping(settings.to_dict()) == settings
    import tomli_w

    path.write_text(tomli_w.dumps(settings.to_dict()))
    assert MPCSettings.from_toml(path) == settings
    path.write_text("[mpc]\nhorizon = 30\n[mpc.limits]\nrate_max = 10.0\n")
    assert MPCSettings.from_toml(path) == MPCSettings(horizon=30, limits=Limits(rate_max=10.0))
    changed = settings.replace(qp=settings.qp.replace(osqp=OSQPOptions(max_iter=7)))
    assert changed.qp.osqp.max_iter == 7 and changed.horizon == 40
    with pytest.raises(TypeError, match=r"moved to settings\.limits\.gamma_a_max"):
        settings.replace(gamma_a_max=3.0)
    path.write_text("[qp.osqp]\nmax_itre = 60\n")
    with pytest.raises(ParameterError, match="max_itre"):
        MPCSettings.from_toml(path)
    with pytest.raises(ParameterError, match="relaxation"):
        OSQPOptions(relaxation=2.0)
    with pytest.raises(ParameterError, match="polishing"):
        OSQPOptions(polishing=1)


def test_build_assist_modes():
    assert build_assist("none", track=ARC, vehicle=VEHICLE, driver=S1) is None
    assist = build_assist("mpc-disturbance", track=ARC, vehicle=VEHICLE, driver=S1)
    assert assist.period == pytest.approx(0.04) and assist.formulation.nx == 6
    with pytest.raises(ValueError, match="assist mode"):
        build_assist("mpc", track=ARC, vehicle=VEHICLE, driver=S1)
    assert MEASUREMENTS[0] == "v"
