"""Identification checks that do not depend on the defect: robust fitting, the time
budget, model adequacy (residual–input correlation, windows)."""

import numpy as np
import pytest
from scipy.signal import lfilter

from mpc_share.identification import _shooting as shooting_module
from mpc_share.identification import identify
from mpc_share.logs import LogError
from mpc_share.params import load_driver, load_vehicle

pytestmark = pytest.mark.slow

VEH = load_vehicle()
TRUTH = load_driver("paper:S2")
RANGES = {"ident_range": (0.0, 40.0), "valid_range": (40.0, 59.9)}


def test_clean_log_passes_the_adequacy_checks(clean_result):
    codes = {w.code for w in clean_result.warnings}
    assert not codes & {"residual_input_correlation", "window_spread", "poor_fit",
                        "validation_gap", "outliers", "spikes", "clipped", "held_samples",
                        "missing_dynamics", "bound_pull"}
    adequacy = clean_result.data["adequacy"]
    assert len(adequacy["input_correlation"]) == 4  # 2 outputs x 2 visual angles
    assert min(c["p_value"] for c in adequacy["input_correlation"]) > 0.01 / 4
    # 40 s of identification data: parts of 13 s separate too little, so the windows
    # split the identification and the validation data together, 20 s each.
    assert [round(b - a) for a, b in adequacy["windows"]["windows_s"]] == [20, 20, 20]
    assert clean_result.data["outliers"] == []


def test_tau_p_at_zero_is_a_note_not_a_warning(clean_result):
    # paper:S2 has no processing delay: tau_p at its bound is the right answer, and the
    # result says so without a warning.
    assert TRUTH.tau_p == 0.0 and clean_result.params["tau_p"].at_bound
    assert "tau_p_at_zero" not in {w.code for w in clean_result.warnings}
    (note,) = [n for n in clean_result.data["notes"] if n["code"] == "tau_p_at_zero"]
    assert note["params"] == ["tau_p"] and "one-sided" in note["message"]


def test_outliers_the_data_check_misses_are_left_out(varying_log, clean_result):
    log = {k: np.asarray(v, dtype=float).copy() for k, v in varying_log.items()}
    rows = np.array([800, 1500, 2300, 3100])  # inside the identification range
    log["gamma_d"][rows] += 10.0 * np.std(log["gamma_d"])
    # Without the data checks and the windows left out, only the robust fit stands
    # between the spikes and the estimates.
    result = identify(log, VEH, data_checks=False, auto_exclude=False, **RANGES)
    (listed,) = result.data["outliers"]
    assert listed["column"] == "gamma_d"
    times = np.asarray(log["t"])[rows]
    assert all(np.min(np.abs(np.array(listed["times_s"]) - t)) < 1e-6 for t in times)
    assert listed["samples"] <= 3 * rows.size  # each with at most a neighbour each side
    for name in ("Kp", "Kc", "Kt", "T_N"):
        assert result.params[name].value == pytest.approx(
            clean_result.params[name].value, rel=0.03), name
    assert result.params["T_N"].value == pytest.approx(TRUTH.T_N, rel=0.05)


def test_a_refit_without_outliers_that_fails_from_the_start_is_warm_started(
        varying_log, clean_result, monkeypatch):
    from dataclasses import replace

    from mpc_share.identification import _identify as identify_module

    log = {k: np.asarray(v, dtype=float).copy() for k, v in varying_log.items()}
    log["gamma_d"][[800, 1500, 2300, 3100]] += 10.0 * np.std(log["gamma_d"])
    real, calls = identify_module.fit_rounds, []

    def cold_refit_fails(*args, **kwargs):
        fit = real(*args, **kwargs)
        calls.append(kwargs.get("nodes0") is not None)
        if len(calls) == 2:  # the refit without the outliers, from the initial guess
            return replace(fit, solver={**fit.solver, "success": False})
        return fit

    monkeypatch.setattr(identify_module, "fit_rounds", cold_refit_fails)
    result = identify(log, VEH, data_checks=False, auto_exclude=False, **RANGES)
    # Main fit, the refit from the start, the refit again from the main fit's nodes.
    assert calls[:3] == [False, False, True]
    assert result.solver["success"] and result.data["outliers"]
    assert result.params["T_N"].value == pytest.approx(clean_result.params["T_N"].value,
                                                      rel=0.03)


def test_a_fit_past_its_budget_is_refused(varying_log, monkeypatch):
    # A solve gets MIN_SOLVE_S past the deadline to report a state; a fit converges in
    # about that time on a fast machine: lowered here so that the budget, not the speed
    # of the machine, decides.
    monkeypatch.setattr(shooting_module, "MIN_SOLVE_S", 0.01)
    with pytest.raises(LogError, match="did not converge within 0.02 CPU s"):
        identify(varying_log, VEH, time_limit=0.02, **RANGES)


def test_dynamics_unlike_the_model_are_noticed(varying_log):
    # A second lag of 60 ms on the driver's torque command, and the steering angle of the
    # column it would drive: the column balance still holds, the driver is not the model.
    log = {k: np.asarray(v, dtype=float) for k, v in varying_log.items()}
    a = np.exp(-0.01 / 0.06)
    lagged = lfilter([1 - a], [1, -a], log["gamma_d"] - log["gamma_d"][0]) + log["gamma_d"][0]
    result = identify({**log, "gamma_d": lagged}, VEH, sensor_check=False, **RANGES)
    warned = {w.code for w in result.warnings}
    assert warned & {"residual_input_correlation", "window_spread", "missing_dynamics"}, warned
    # The lag is taken into T_N: either a warning names it, or its interval holds the
    # driver's own lag.
    named = {p for w in result.warnings for p in w.params}
    low, high = result.params["T_N"].ci95
    assert "T_N" in named or low <= TRUTH.T_N <= high
    dynamics = result.data["adequacy"]["dynamics"]
    assert dynamics["p_value"] < 0.01 and dynamics["shift"]["T_N"] < 0.0


def test_missing_dynamics_are_not_found_in_a_clean_log(clean_result):
    # The model made the log: the score test of a time shift and a further lag of the
    # outputs sees nothing, and no interval is widened for them.
    dynamics = clean_result.data["adequacy"]["dynamics"]
    assert dynamics["dof"] == 4 and dynamics["p_value"] > 0.01
    assert "missing_dynamics" not in {w.code for w in clean_result.warnings}


def test_tau_p_on_its_bound_is_not_pulled_in_a_clean_log(clean_result):
    # paper:S2's true tau_p is the bound: what pulls it past 0 is noise.
    (check,) = [c for c in clean_result.data["adequacy"]["bounds"] if c["param"] == "tau_p"]
    assert check["side"] == "lower" and check["bound"] == 0.0
    assert check["p_value"] > 1e-3
    assert "bound_pull" not in {w.code for w in clean_result.warnings}


def test_visual_angles_logged_late_pull_tau_p_below_zero(varying_log):
    # A camera 80 ms late against the steering and the torque: the driver seems to react
    # before the angles change, which no tau_p >= 0 reproduces. The fit stops at 0 and the
    # parameters that take the rest (T_N first) are named with it.
    log = {k: np.asarray(v, dtype=float) for k, v in varying_log.items()}
    t = log["t"]
    late = {c: np.interp(t - 0.08, t, log[c]) for c in ("theta_near", "theta_far")}
    # Without the sensor checks: the camera check would find the latency and remove it.
    result = identify({**log, **late}, VEH, sensor_check=False, **RANGES)
    (warning,) = [w for w in result.warnings if w.code == "bound_pull"]
    assert warning.params[0] == "tau_p" and "T_N" in warning.params
    assert "latency" in warning.message
    (check,) = [c for c in result.data["adequacy"]["bounds"] if c["param"] == "tau_p"]
    assert check["p_value"] < 1e-6
    # One Gauss-Newton step without the bound points below 0 (a linear step, short of
    # the angles' 80 ms).
    assert check["beyond"] < 0.0


def test_a_fit_that_does_not_converge_names_every_parameter_and_exits_2(
        varying_log, tmp_path, capsys, monkeypatch):
    import mpc_share.identification as identification
    from mpc_share.cli import main
    from mpc_share.logs import write_log

    result = identify(varying_log, VEH, max_iter=2, adequacy=False, **RANGES)
    assert not result.solver["success"]
    (solver,) = [w for w in result.warnings if w.code == "solver"]
    free = [n for n, e in result.params.items() if not e.fixed]
    assert sorted(solver.params) == sorted(free) and len(free) == 8
    # Through the command: the same two-iteration fit ends with one line and exit 2.
    real = identification.identify
    monkeypatch.setattr(identification, "identify",
                        lambda *a, options, **k: real(*a, options=options.replace(
                            max_iter=2, adequacy=False), **k))
    path, out = tmp_path / "log.csv", tmp_path / "r.json"
    write_log(path, varying_log)
    assert main(["identify", str(path), "--out", str(out), "--ident-range", "0:40",
                 "--valid-range", "40:59.9"]) == 2
    errors = [line for line in capsys.readouterr().err.splitlines()
              if line.startswith("error:")]
    assert len(errors) == 1 and "did not converge" in errors[0] and "iterations" in errors[0]
    assert not out.exists()
