"""Driver identification: recovery of known parameters, identifiability, uncertainty, CLI."""

import json

import casadi as ca
import numpy as np
import pytest
from scipy.linalg import expm

from mpc_share.identification import (
    build_ident_model,
    confidence_band,
    correlation,
    fit_metrics,
    identify,
    information,
    resolve_range,
    score_covariance,
)
from mpc_share.logs import LogError, write_log
from mpc_share.params import load_driver, load_vehicle
from mpc_share.road import load_track
from mpc_share.sim import simulate
from tests._cli import run_cli as run
from tests.conftest import varying_speed

VEH = load_vehicle()
TRACK = load_track("meander")
NAMES = ("Kp", "Kc", "T_I", "T_L", "tau_p", "Kr", "Kt", "T_N")


def assert_recovered(result, truth, rel=0.05, tau_abs=0.01, skip=()):
    for name in NAMES:
        if name in skip:
            continue
        value, true = result.params[name].value, getattr(truth, name)
        if name == "tau_p":
            assert abs(value - true) <= tau_abs, (name, value, true)
        else:
            assert value == pytest.approx(true, rel=rel), (name, value, true)


@pytest.fixture(scope="module")
def varying_result(varying_log):
    return identify(varying_log, VEH, ident_range=(0.0, 40.0), valid_range=(40.0, 59.9),
                    files=["s2.csv"])


# --------------------------------------------------------------------------- model


def _continuous_system(model, u, p_d):
    """(A, b) of the model's continuous-time ODE at a constant input: z' = A·z + b."""
    z = ca.SX.sym("z", model.nx)
    rhs = model.rhs(z, u, p_d, VEH.to_vector())
    f = ca.Function("f", [z], [ca.jacobian(rhs, z), ca.substitute(rhs, z, ca.DM.zeros(5))])
    a, b = f(np.zeros(model.nx))
    return np.array(a), np.array(b).ravel()


@pytest.mark.parametrize("tau_p", [0.0, 0.04, 0.3])
def test_step_matches_matrix_exponential_and_is_stable(tau_p):
    model = build_ident_model("both")
    driver = load_driver("paper:S1").replace(tau_p=tau_p).to_vector()
    u = np.array([16.0, 0.02, 0.05, 1.5, 0.3])
    a, b = _continuous_system(model, u, driver)
    dt = 0.01
    # Exact response to a constant input (matrix exponential), from an initial state off
    # equilibrium, at 0.05 s and 0.5 s: the fast modes are damped, not amplified, and the
    # slow ones follow with the collocation's third-order accuracy.
    z_eq = -np.linalg.solve(a, b)
    z0 = z_eq + np.array([0.01, 0.0, 0.5, 0.02, 0.0])
    traj = model.simulate(z0, np.tile(u[:, None], (1, 51)), driver, VEH.to_vector(), dt)
    for k in (5, 50):
        exact = z_eq + expm(a * k * dt) @ (z0 - z_eq)
        error = traj[:, k] - exact
        assert np.all(np.abs(error) <= 1e-4 * (1 + np.abs(exact))), (k, error)
    # Stable at every tau_p: 25 s of constant input reach the exact equilibrium.
    long = model.simulate(z0, np.tile(u[:, None], (1, 2501)), driver, VEH.to_vector(), dt)
    np.testing.assert_allclose(long[:, -1], z_eq, rtol=1e-6, atol=1e-6)
    jac, _ = model.linearise(long[:, :2], np.tile(u[:, None], (1, 2)), driver,
                             VEH.to_vector(), dt)
    assert np.max(np.abs(np.linalg.eigvals(jac[0]))) < 1.0


def test_model_reproduces_the_closed_loop_simulator(varying_log):
    """With the true parameters, the open-loop model driven by the logged inputs tracks
    the (1 ms RK4, world-frame) simulator's outputs; only input interpolation differs."""
    log = simulate(TRACK, VEH, load_driver("paper:S3"), varying_speed, duration=30.0,
                   s_start=TRACK.marker("P1")).log
    model = build_ident_model("both")
    inputs = np.vstack([log[c] for c in model.inputs])
    z0 = np.array([log["theta_near"][0], 0.0, log["gamma_d"][0], log["delta_sw"][0], 0.0])
    traj = model.simulate(z0, inputs, load_driver("paper:S3").to_vector(), VEH.to_vector(),
                          0.01)
    settled = slice(300, None)
    for name, row in (("gamma_d", 2), ("delta_sw", 3)):
        assert fit_metrics(log[name][settled], traj[row, settled])["fit_percent"] > 99.5


# --------------------------------------------------------------------------- estimator


def test_recovers_known_parameters_from_varying_speed_log(varying_result):
    result = varying_result
    assert result.solver["success"]
    assert_recovered(result, load_driver("paper:S2"))
    assert result.identifiability.groups == []
    assert not result.identifiability.rank_deficient
    truth = load_driver("paper:S2")
    for name in NAMES:
        est = result.params[name]
        assert est.std is not None and est.std > 0
        # The reported uncertainty is consistent with the actual error (4 sigma).
        assert abs(est.value - getattr(truth, name)) <= 4 * est.std + (0.002 if name == "tau_p"
                                                                        else 0), name
    for segment in ("identification", "validation"):
        for output in ("gamma_d", "delta_sw"):
            assert result.fit[segment][output]["fit_percent"] > 85


@pytest.mark.slow
def test_constant_speed_flags_kp_kc_kr_and_fixing_kr_recovers_the_rest(constant_log):
    truth = load_driver("paper:S4")
    free = identify(constant_log, VEH)
    assert free.identifiability.rank_deficient
    assert free.identifiability.rank == len(free.identifiability.names) - 1
    assert [sorted(g) for g in free.identifiability.groups] == [["Kc", "Kp", "Kr"]]
    assert any("Kp, Kc, Kr" in w and "speed variation" in w for w in free.warnings)
    for name in ("Kp", "Kc", "Kr"):
        assert free.params[name].std is None and free.params[name].ci95 is None
    # The group is inseparable, but what the data do fix, k·Kp with k = Kr·v + Kt, is right.
    v = 60 / 3.6
    k_hat = free.params["Kr"].value * v + free.params["Kt"].value
    assert k_hat * free.params["Kp"].value == pytest.approx((truth.Kr * v + truth.Kt) * truth.Kp,
                                                            rel=0.05)

    fixed = identify(constant_log, VEH, fix={"Kr": truth.Kr})
    assert fixed.identifiability.groups == []
    assert fixed.params["Kr"].fixed and fixed.params["Kr"].value == truth.Kr
    assert_recovered(fixed, truth, skip=("Kr",))


@pytest.mark.slow
def test_joint_identification_of_two_logs(varying_log):
    truth = load_driver("paper:S2")
    steady = simulate(TRACK, VEH, truth, 50 / 3.6, duration=30.0, s_start=TRACK.marker("P2"),
                      motor_noise=0.5, measurement_noise=0.005, seed=13).log
    result = identify([varying_log, steady], VEH, ident_range=[(0.0, 40.0), (0.0, 20.0)],
                      files=["varying.csv", "steady.csv"])
    assert_recovered(result, truth)
    data = result.to_dict()["data"]
    assert data["files"] == ["varying.csv", "steady.csv"]
    assert data["ranges_per_file"][1]["identification_range"] == [0.0, 20.0]
    assert {s.log_index for s in result.segments} == {0, 1}


def test_torque_only_outputs(varying_log):
    result = identify(varying_log, VEH, outputs="torque", ident_range=(0.0, 40.0))
    assert result.outputs == ("gamma_d",)
    assert set(result.fit["identification"]) == {"gamma_d"}
    assert_recovered(result, load_driver("paper:S2"))
    with pytest.raises(ValueError, match="outputs"):
        identify(varying_log, VEH, outputs="angle")


def test_resolve_range_with_markers(varying_log):
    t0, t1 = resolve_range("P1:20", varying_log, TRACK)
    assert t0 == pytest.approx(0.0, abs=0.011) and t1 == 20.0
    assert resolve_range("12.5:30", varying_log) == (12.5, 30.0)  # numbers are times
    with pytest.raises(LogError, match="neither a time"):
        resolve_range("P1:30", varying_log)
    with pytest.raises(LogError, match="never reaches marker P3"):
        resolve_range("P1:P3", varying_log, TRACK)
    with pytest.raises(LogError, match="A:B"):
        resolve_range("P1", varying_log, TRACK)


# --------------------------------------------------------------------------- statistics


def test_fit_metrics_hand_computed():
    y = np.array([1.0, 2.0, 3.0, 4.0])
    y_hat = np.array([1.0, 2.0, 3.0, 5.0])
    metrics = fit_metrics(y, y_hat)
    # ‖y − ŷ‖ = 1, ‖y − ȳ‖ = √5; SSE = 1, SST = 5; var(e) = 0.25 − 0.0625, var(y) = 1.25.
    assert metrics["fit_percent"] == pytest.approx(100 * (1 - 1 / np.sqrt(5)), abs=1e-12)
    assert metrics["r2"] == pytest.approx(0.8, abs=1e-12)
    assert metrics["vaf"] == pytest.approx(85.0, abs=1e-12)
    assert fit_metrics(y, y)["fit_percent"] == 100.0


def test_correlation_and_band():
    rng = np.random.default_rng(0)
    x = rng.normal(size=4000)
    lags, auto = correlation(x, max_lag=20)
    assert lags[0] == 0 and auto[0] == pytest.approx(1.0)
    assert np.mean(np.abs(auto[1:]) < confidence_band(x.size)) > 0.85
    lagged = np.concatenate([np.zeros(3), x[:-3]])  # u_k = x_{k−3}: x correlates with u at −3
    lags, cross = correlation(x, lagged, max_lag=5)
    assert lags[np.argmax(cross)] == -3 and cross.max() == pytest.approx(1.0, abs=0.01)
    assert confidence_band(100) == pytest.approx(0.196, abs=1e-3)


def test_score_covariance_matches_ar1_long_run_variance():
    """Mean of an AR(1) series: Var(Σ r_k) = n·σ²/(1 − φ)² (innovation variance σ²)."""
    rng = np.random.default_rng(3)
    n, phi = 40000, 0.8
    e = rng.normal(size=n)
    r = np.empty(n)
    r[0] = e[0] / np.sqrt(1 - phi**2)
    for k in range(1, n):
        r[k] = phi * r[k - 1] + e[k]
    g = np.ones((n, 1, 1))
    v = score_covariance([g], [r[:, None]])
    assert v[0, 0] / n == pytest.approx(1 / (1 - phi) ** 2, rel=0.15)
    white = score_covariance([g], [e[:, None]])
    assert white[0, 0] == pytest.approx(information([g])[0, 0], rel=0.05)


def test_chi2_survival_matches_scipy():
    from scipy.stats import chi2

    from mpc_share.identification._statistics import chi2_sf

    for dof in range(1, 8):
        for x in (0.0, 0.05, 1.0, 3.84, 11.3, 40.0):
            assert chi2_sf(x, dof) == pytest.approx(chi2.sf(x, dof), rel=1e-10, abs=1e-300)


def test_noncentral_chi2_survival_matches_scipy():
    from scipy.stats import ncx2

    from mpc_share.identification._statistics import ncx2_sf

    for dof in (2, 4, 8):
        for nc in (0.0, 0.5, 12.0, 48.0, 3000.0):
            for x in (0.05, 3.84, 28.4, 100.0, 3000.0):
                assert ncx2_sf(x, dof, nc) == pytest.approx(ncx2.sf(x, dof, nc), rel=1e-8,
                                                            abs=1e-12)
    with pytest.raises(ValueError, match="even"):
        ncx2_sf(1.0, 3, 1.0)


def test_wald_test_is_calibrated_and_skips_undetermined_directions():
    """Values drawn from their own covariance, white residuals (fixed-b factor ≈ 1): the
    test rejects at 5 % in 5 % of the draws; a direction of zero variance carries no
    degree of freedom."""
    from mpc_share.identification._statistics import fixed_b_critical, wald_test

    rng = np.random.default_rng(5)
    critical = fixed_b_critical([rng.normal(size=(20000, 2))])
    a = rng.normal(size=(3, 3))
    cov = a @ a.T + 0.1 * np.eye(3)
    draws = rng.multivariate_normal(np.zeros(3), cov, size=2000)
    tests = [wald_test(("a", "b", "c"), d, cov, critical) for d in draws]
    assert {t.dof for t in tests} == {3}
    assert np.mean([t.p_value < 0.05 for t in tests]) == pytest.approx(0.05, abs=0.015)
    value = np.array([0.3, -0.2, 0.1])
    exact = value @ np.linalg.solve(cov, value)
    one = wald_test(("a", "b", "c"), value, cov, critical)
    assert one.statistic == pytest.approx(exact, rel=0.02)  # fixed-b factor near 1
    singular = np.diag([1.0, 4.0, 0.0])
    flat = wald_test(("a", "b", "c"), np.array([1.0, 2.0, 5.0]), singular, critical)
    assert flat.dof == 2
    assert flat.statistic == pytest.approx(1.0 + 1.0, rel=0.02)


@pytest.mark.slow
def test_confidence_intervals_cover_the_truth_over_seeds():
    truth = load_driver("paper:default")
    hits = []
    for seed in range(12):
        log = simulate(TRACK, VEH, truth, varying_speed, duration=90.0,
                       s_start=TRACK.marker("P1"), motor_noise=1.0, measurement_noise=0.01,
                       seed=200 + seed).log
        result = identify(log, VEH)
        hits += [est.ci95[0] <= getattr(truth, n) <= est.ci95[1]
                 for n, est in result.params.items()]
    assert np.mean(hits) > 0.85


# --------------------------------------------------------------------------- JSON and CLI


def test_result_json_follows_spec_section_8(varying_result, tmp_path):
    data = json.loads(varying_result.to_json())
    assert set(data) == {"params", "fit", "identifiability", "solver", "data", "vehicle",
                         "warnings", "nuisance", "sensor_check", "excluded", "profiles",
                         "innovation"}
    assert set(data["innovation"]) == {"rms", "peak", "samples", "period"}
    assert 0 < data["innovation"]["rms"] <= data["innovation"]["peak"]
    assert all(set(w) == {"code", "message", "params"} for w in data["warnings"])
    assert list(data["params"]) == list(NAMES)
    for entry in data["params"].values():
        assert set(entry) == {"value", "std", "ci95", "fixed", "at_bound"}
        assert len(entry["ci95"]) == 2 and entry["ci95"][0] <= entry["value"] <= entry["ci95"][1]
    assert set(data["fit"]) == {"identification", "validation"}
    for segment in data["fit"].values():
        assert set(segment) == {"gamma_d", "delta_sw"}
        for metrics in segment.values():
            assert set(metrics) == {"fit_percent", "r2", "vaf"}
    ident = data["identifiability"]
    assert ident["rank_deficient"] is False and ident["unidentifiable"] == []
    assert ident["correlation"]["Kp"]["Kp"] == pytest.approx(1.0)
    assert set(data["solver"]) == {"status", "iterations", "wall_s", "method", "algorithm"}
    assert data["solver"]["algorithm"] == "lifted Gauss-Newton"
    assert data["solver"]["method"] == "oe"
    assert data["solver"]["status"] == "Solve_Succeeded"
    assert data["data"]["files"] == ["s2.csv"]
    assert data["data"]["rate_hz"] == pytest.approx(100.0)
    assert data["data"]["identification_range"] == [0.0, 40.0]
    assert data["data"]["validation_range"] == [40.0, 59.9]
    assert data["vehicle"] == "default"
    path = tmp_path / "s2.json"
    path.write_text(varying_result.to_json())
    assert load_driver(str(path)).to_vector() == pytest.approx(
        [data["params"][n]["value"] for n in NAMES])


@pytest.mark.slow
def test_cli_writes_json_and_plots(capsys, tmp_path, varying_log):
    log_path = tmp_path / "s2.csv"
    write_log(log_path, varying_log)
    out = tmp_path / "result.json"
    code, stdout, stderr = run(capsys, "identify", log_path, "--out", out, "--ident-range",
                               "P1:40", "--valid-range", "40:59.9", "--fix", "T_N=0.14")
    assert code == 0, stderr
    assert "Kp" in stdout and "NRMSE fit %" in stdout and "Solve_Succeeded" in stdout
    data = json.loads(out.read_text())
    assert data["params"]["T_N"] == {"value": 0.14, "std": 0.0, "ci95": [0.14, 0.14],
                                     "fixed": True, "at_bound": False}
    assert data["params"]["Kp"]["value"] == pytest.approx(3.21, rel=0.05)
    for name in ("result_fit.png", "result_residuals.png"):
        assert (tmp_path / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    code, stdout, _ = run(capsys, "identify", log_path, "--json", "--quiet", "--ident-range",
                          "0:40", "--outputs", "torque")
    assert code == 0 and set(json.loads(stdout)["fit"]["identification"]) == {"gamma_d"}


def _broken(log, kind):
    log = {k: np.array(v, copy=True) for k, v in log.items()}
    if kind == "missing":
        del log["gamma_s"]
    elif kind == "nan":
        log["theta_far"][500] = np.nan
    elif kind == "time":
        log["t"][700] = log["t"][690]
    elif kind == "degrees":
        log["delta_sw"] = np.degrees(log["delta_sw"])
    return log


@pytest.mark.parametrize("kind,args,match", [
    ("missing", [], "gamma_s"),
    ("nan", ["--fill", "none"], "theta_far"),
    ("time", [], "not strictly increasing"),
    ("degrees", [], "looks like degrees"),
    ("ok", ["--ident-range", "0:500"], "outside the log"),
    ("ok", ["--ident-range", "0:1"], "at least 2 s"),
    ("ok", ["--ident-range", "P1:P3"], "never reaches marker P3"),
    ("ok", ["--fix", "Kq=1"], "unknown driver parameter"),
    ("ok", ["--fix", "Kr"], "NAME=VALUE"),
    ("ok", ["--bounds", "Kp=5:1"], "LO must be below HI"),
    ("ok", ["--outputs", "angle"], "both or torque"),
    ("ok", ["--method", "ls"], "oe or pem"),
    ("ok", ["--init", "paper:S9"], "unknown driver"),
])
def test_cli_bad_input_exits_2_with_one_line_and_no_output(capsys, tmp_path, varying_log,
                                                            kind, args, match):
    log_path = tmp_path / "bad.csv"
    write_log(log_path, _broken(varying_log, kind))
    out = tmp_path / "result.json"
    code, stdout, stderr = run(capsys, "identify", log_path, "--out", out, *args)
    assert code == 2
    lines = stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and match in lines[0], stderr
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bad.csv"]


@pytest.mark.slow
def test_cli_splits_a_log_at_a_dropout_by_default(capsys, tmp_path, varying_log):
    """A camera dropout no longer refuses the log: the range is split into two segments
    around it, and the warning says so."""
    log = {k: v.copy() for k, v in varying_log.items()}
    log["theta_far"][1500:1530] = np.nan
    log_path = tmp_path / "dropout.csv"
    write_log(log_path, log)
    out = tmp_path / "result.json"
    code, _, stderr = run(capsys, "identify", log_path, "--out", out, "--ident-range", "0:40",
                          "--valid-range", "40:59.9")
    assert code == 0, stderr
    data = json.loads(out.read_text())
    assert any(w["code"] == "segments" for w in data["warnings"])
    truth = load_driver("paper:S2")
    for name in ("Kp", "Kc", "Kt"):
        assert data["params"][name]["value"] == pytest.approx(getattr(truth, name), rel=0.05)

