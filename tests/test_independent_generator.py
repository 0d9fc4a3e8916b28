"""The independent log generator of benchmarks/ against truths it does not compute itself.

Closed forms (tangent angle on a circle, the closed loop's steady state on an arc solved
from the equations of docs/model.md), the exactness of the transport delay, the camera's
hold, the anti-alias filter's gain, the defects, the scoring rule of the
misspecification suite, and (slow) the package's simulator on the same road and driver.
"""

from __future__ import annotations

import dataclasses
import json
import math
import subprocess
import sys

import numpy as np
import pytest
from scipy.optimize import fsolve

from mpc_share.params import load_driver, load_vehicle  # noqa: E402
from tests._bench import BENCH, gen, score_run

R = 150.0  # m: radius of the test arc
HALF_LANE = 1.75  # m


def arc_road(radius: float = R, arc: float = 900.0) -> gen.Road:
    """A straight, a clothoid into a left arc, the arc."""
    return gen.Road(((60.0, 0.0, 0.0), (30.0, 0.0, 1 / radius), (arc, 1 / radius, 1 / radius)))


def quiet(**kw) -> gen.GeneratorConfig:
    """No noise, no filter, camera at the log rate, constant 60 km/h."""
    base = dict(speed_kmh=(60.0, 0.0, 40.0), torque_noise=0.0, motor_noise=0.0,
                sensor_noise=0.0, antialias_hz=0.0)
    base.update(kw)
    return gen.GeneratorConfig(**base)


def test_tangent_angle_on_a_circle():
    road = arc_road()
    offsets = np.array([-0.8, -0.3, 0.0, 0.4, 0.9])
    got = road.tangent_angle(np.full(offsets.shape, 500.0), offsets)
    # seen from r = R − y, the tangent to the inside edge (radius R − w/2): arccos(ratio)
    want = np.arccos((R - HALF_LANE) / (R - offsets))
    np.testing.assert_allclose(got, want, atol=2e-6)
    # on the straight before the bend (more than the look-ahead away): exactly 0
    straight = gen.Road(((300.0, 0.0, 0.0), (30.0, 0.0, 1 / R), (200.0, 1 / R, 1 / R)))
    assert straight.tangent_angle(np.array([100.0]), np.array([0.3]))[0] == 0.0


def test_centre_line_of_an_arc_is_a_circle():
    road = gen.Road(((400.0, 1 / R, 1 / R),))
    tab = road.centre_table()
    # a left arc from the origin heading east: centre at (0, R)
    np.testing.assert_allclose(np.hypot(tab["x"], tab["y"] - R), R, atol=1e-7)
    np.testing.assert_allclose(tab["heading"][-1], 400.0 / R, rtol=1e-12)


def steady_state_from_equations(driver: dict, v: float, radius: float,
                                near_scale: float = 1.0) -> dict:
    """The closed loop at rest on a left arc, from docs/model.md with exact kinematics
    (the driver's near point at ``near_scale`` times the model's distance)."""
    veh = load_vehicle().as_dict()
    cf, cr = veh["mu"] * veh["cf0"], veh["mu"] * veh["cr0"]
    M, J, lf, lr, Rs, ls = veh["M"], veh["J"], veh["lf"], veh["lr"], veh["Rs"], veh["l_s"]
    tsb = 2 * veh["Km"] * cf * veh["eta_t"] / Rs
    k = driver["Kr"] * v + driver["Kt"]

    def equations(u):
        beta, delta, y = u
        r = v / (radius - y)  # yaw rate = road's turn rate at the vehicle's radius
        psi = -beta  # no lateral drift: the velocity is along the road
        e1 = (-2 * (cf + cr) / (M * v) * beta + (-1 + 2 * (lr * cr - lf * cf) / (M * v * v)) * r
              + 2 * cf / (M * v * Rs) * delta)
        gamma_s = tsb * (delta / Rs - beta - lf * r / v)
        theta_near = 2 * psi + y / (ls * near_scale)
        theta_far = math.acos((radius - HALF_LANE) / (radius - y))
        w = driver["Kp"] * theta_far - driver["Kc"] / v * theta_near
        # driver torque balances the column (gamma_d = gamma_s) and the NM lag is at rest
        e2 = k * w - driver["Kt"] * delta - 2 * gamma_s
        e3 = (2 * (lr * cr - lf * cf) / J * beta - 2 * (lr * lr * cr + lf * lf * cf) / (J * v) * r
              + 2 * cf * lf / (J * Rs) * delta)
        return [e1, e2, e3]

    beta, delta, y = fsolve(equations, [0.0, 0.2, 0.3], xtol=1e-12)
    r = v / (radius - y)
    return {"delta_sw": delta, "y_cg": y, "psi_l": -beta,
            "gamma_d": tsb * (delta / Rs - beta - lf * r / v)}


@pytest.mark.slow
def test_steady_state_on_an_arc_matches_the_equations():
    config = quiet(driver="paper:S1", duration=32.0, road=arc_road())
    traj = gen.integrate(config)
    want = steady_state_from_equations(gen.driver_values(config), 60 / 3.6, R)
    for name, value in want.items():
        got = traj.signals[name][-1]
        assert got == pytest.approx(value, rel=1e-3), name


@pytest.mark.slow
def test_a_driver_with_a_farther_near_point_settles_where_the_equations_say():
    config = quiet(driver="paper:S1", duration=32.0, road=arc_road(), near_scale=2.0)
    traj = gen.integrate(config)
    want = steady_state_from_equations(gen.driver_values(config), 60 / 3.6, R, 2.0)
    nominal = steady_state_from_equations(gen.driver_values(config), 60 / 3.6, R)
    assert abs(want["y_cg"] - nominal["y_cg"]) > 0.01  # the near point matters here
    for name, value in want.items():
        assert traj.signals[name][-1] == pytest.approx(value, rel=1e-3), name
    # The log keeps the model's near angle, at l_s.
    l_s = load_vehicle().as_dict()["l_s"]
    sig = traj.signals
    assert sig["theta_near"][-1] == pytest.approx(2 * sig["psi_l"][-1] + sig["y_cg"][-1] / l_s)


def neuromuscular_balance(config: gen.GeneratorConfig):
    """Integrate ``config``; return the time, the visual command ``w`` recomputed from the
    trajectory, the torque balance's left side ``T_N·gamma_d' + gamma_d + Kt·delta +
    gamma_s`` and the command's gain ``k = Kr·v + Kt`` (the side equals ``k·w`` delayed)."""
    traj = gen.integrate(config)
    d = gen.driver_values(config)
    sig, t = traj.signals, traj.t
    v = sig["v"]
    a = d["T_L"] / d["T_I"]
    w = d["Kp"] * sig["theta_far"] - d["Kc"] / v * (a * sig["theta_near"] + (1 - a) * sig["x1"])
    gd = sig["gamma_d"]
    lhs = d["T_N"] * np.gradient(gd, t) + gd + d["Kt"] * sig["delta_sw"] + sig["gamma_s"]
    return t, w, lhs, d["Kr"] * v + d["Kt"]


def test_transport_delay_is_exact():
    """The torque obeys T_N·gamma_d' + gamma_d = k·w(t − tau_p) − Kt·delta − gamma_s with
    the command w recomputed from the trajectory, shifted by exactly tau_p."""
    tau = 0.06
    t, w, lhs, k = neuromuscular_balance(quiet(
        driver="paper:default", overrides={"tau_p": tau}, duration=9.0,
        road=arc_road(arc=300.0)))
    inside = slice(2000, len(t) - 10)  # after 2 s (the bend starts at 3.6 s)

    def mismatch(shift):
        delayed = np.interp(t - shift, t, w, left=w[0])
        res = lhs - k * delayed
        return float(np.sqrt(np.mean(res[inside] ** 2)) / np.sqrt(np.mean(lhs[inside] ** 2)))

    exact = mismatch(tau)
    assert exact < 2e-4
    assert mismatch(tau - 0.005) > 20 * exact
    assert mismatch(tau + 0.005) > 20 * exact


@pytest.mark.parametrize("tau", [0.0, 0.06])
def test_the_far_part_of_the_command_comes_later_by_far_delay(tau):
    """With far_delay the torque obeys the balance with the far-angle part of the
    command ``Kp·theta_far`` read far_delay before the rest."""
    late = 0.1
    config = quiet(driver="paper:default", overrides={"tau_p": tau}, duration=9.0,
                   road=arc_road(arc=300.0), far_delay=late)
    t, w, lhs, k = neuromuscular_balance(config)
    far = gen.driver_values(config)["Kp"] * gen.integrate(config).signals["theta_far"]
    inside = slice(2000, len(t) - 10)

    def shifted(x, by):
        return np.interp(t - by, t, x, left=x[0])

    want = k * (shifted(w, tau) + shifted(far, tau + late) - shifted(far, tau))
    one_delay = k * shifted(w, tau)
    scale = np.sqrt(np.mean(lhs[inside] ** 2))
    err = float(np.sqrt(np.mean((lhs - want)[inside] ** 2)) / scale)
    assert err < 2e-3
    assert float(np.sqrt(np.mean((lhs - one_delay)[inside] ** 2)) / scale) > 10 * err


def synthetic(duration: float = 2.0) -> gen.Trajectory:
    t = np.arange(int(round(duration / gen.FINE_DT)) + 1) * gen.FINE_DT
    wave = 0.05 * np.sin(2 * np.pi * 0.7 * t) + 0.01 * t
    sig = {name: wave.copy() for name in ("v", "theta_near", "theta_far", "delta_sw",
                                          "gamma_s", "gamma_d", "y_cg", "psi_l", "rho", "s",
                                          "x", "y", "heading", "beta", "r")}
    sig["v"] = np.full_like(t, 15.0)
    return gen.Trajectory(t, sig)


def test_camera_holds_frames_at_its_rate_with_its_latency():
    traj = synthetic()
    config = quiet(duration=2.0, camera_rate=25.0, camera_latency=0.02)
    log = gen.sample(traj, config)
    x = log["theta_near"]
    runs = np.diff(np.flatnonzero(np.diff(x) != 0))
    assert set(runs.tolist()) == {4}  # 100 Hz log, 25 Hz camera: 4 equal samples per frame
    t = log["t"]
    exposure = np.maximum(np.floor((t - 0.02) * 25 + 1e-9), 0) / 25
    np.testing.assert_allclose(x, np.interp(exposure, traj.t, traj.signals["theta_near"]),
                               atol=1e-15)
    # the other channels are sampled, not held
    assert np.all(np.diff(log["delta_sw"]) != 0)


def test_antialias_filter_gain_at_cutoff():
    t = np.arange(0, 3.0, gen.FINE_DT)
    x = np.sin(2 * np.pi * 25.0 * t)
    y = gen.antialias(x, 25.0)[1000:]
    assert np.max(np.abs(y)) == pytest.approx(1 / math.sqrt(2), rel=0.01)


def test_defects():
    rng = np.random.default_rng(0)
    log = gen.sample(synthetic(), quiet(duration=2.0))
    flipped = gen.apply_defect(log, "flip:gamma_d", rng)
    np.testing.assert_array_equal(flipped["gamma_d"], -log["gamma_d"])
    clipped = gen.apply_defect(log, "clip:gamma_d:0.5", rng)["gamma_d"]
    assert np.max(np.abs(clipped)) == pytest.approx(0.5 * np.max(np.abs(log["gamma_d"])))
    spiked = gen.apply_defect(log, "spikes:theta_near:4", rng)["theta_near"]
    changed = np.flatnonzero(spiked != log["theta_near"])
    assert 4 <= changed.size <= 12
    assert np.all(np.abs(spiked - log["theta_near"])[changed] >= 6 * np.std(log["theta_near"]))
    scaled = gen.apply_defect(log, "scale:gamma_d+delta_sw:0.8", rng)
    np.testing.assert_allclose(scaled["delta_sw"], 0.8 * log["delta_sw"])
    np.testing.assert_allclose(scaled["gamma_d"], 0.8 * log["gamma_d"])
    deg = gen.apply_defect(log, "units:theta_near+theta_far:deg", rng)
    np.testing.assert_allclose(deg["theta_far"], np.degrees(log["theta_far"]))
    assert log["gamma_d"] is not flipped["gamma_d"]  # the input is never modified
    long = gen.sample(synthetic(20.0), quiet(duration=20.0))
    rms = np.sqrt(np.mean(long["theta_far"] ** 2))
    noisy = gen.apply_defect(long, "noise:theta_far:0.05", rng)["theta_far"] - long["theta_far"]
    assert np.std(noisy) == pytest.approx(0.05 * rms, rel=0.05)
    heavy = gen.apply_defect(long, "tnoise:theta_far:0.05", rng)["theta_far"] - long["theta_far"]
    # Student t(2): median |x| = 0.8165 of its scale, and tails far beyond a Gaussian's.
    assert np.median(np.abs(heavy)) == pytest.approx(0.8165 * 0.05 * rms, rel=0.1)
    dt = long["t"][1] - long["t"][0]
    zeros = gen.apply_defect(long, "zeros:theta_far+gamma_d:3", np.random.default_rng(4))
    gone = zeros["gamma_d"] != long["gamma_d"]
    # The same stretches on both channels, 3 of 0.3–1 s (overlaps make fewer, shorter).
    np.testing.assert_array_equal(gone, zeros["theta_far"] != long["theta_far"])
    assert np.all(zeros["gamma_d"][gone] == 0.0)
    assert 0.3 / dt - 1 <= gone.sum() <= 3 * 1.0 / dt
    stale = gen.apply_defect(long, "stale:gamma_d:3", np.random.default_rng(4))["gamma_d"]
    held = np.flatnonzero(stale != long["gamma_d"])
    assert held.size > 0 and np.all(stale[held] == stale[held - 1])  # each repeats the last
    assert np.max(np.abs(heavy)) > 8 * 0.05 * rms
    for bad in ("wobble:gamma_d", "clip:gamma_d", "flip:torque", "clip:gamma_d:-1",
                "scale:gamma_d:0", "late:gamma_d:0", "lowpass:gamma_d:-3", "quantize:v:x"):
        with pytest.raises(gen.GeneratorError):
            gen.check_defect(bad)


def test_sensor_defects():
    """The sensors unlike the model's: each against what it must do to a known signal."""
    rng = np.random.default_rng(0)
    t = np.arange(0.0, 20.0, 0.01)
    log = {"t": t, "gamma_d": np.sin(2 * np.pi * 0.5 * t) + 0.2, "delta_sw": 0.1 * t,
           "theta_far": np.sin(2 * np.pi * 0.2 * t)}
    late = gen.apply_defect(log, "late:gamma_d:0.06", rng)["gamma_d"]
    np.testing.assert_allclose(late[6:], log["gamma_d"][:-6], atol=1e-12)  # 6 samples late
    np.testing.assert_array_equal(late[:6], log["gamma_d"][0])
    # A first-order filter at 0.5 Hz: gain 1/√2 and a lag of 45° on a 0.5 Hz sine.
    filtered = gen.apply_defect(log, "lowpass:gamma_d:0.5", rng)["gamma_d"][1000:] - 0.2
    assert np.max(np.abs(filtered)) == pytest.approx(1 / math.sqrt(2), rel=0.02)
    lag = t[1000 + int(np.argmax(filtered[:200]))] - t[1000 + int(np.argmax(
        log["gamma_d"][1000:1200]))]
    assert lag == pytest.approx(0.25, abs=0.02)  # 45° of a 2 s period
    steps = gen.apply_defect(log, "quantize:delta_sw:0.05", rng)["delta_sw"]
    np.testing.assert_allclose(steps / 0.05, np.round(steps / 0.05), atol=1e-9)
    assert np.max(np.abs(steps - log["delta_sw"])) <= 0.025 + 1e-12
    recal = gen.apply_defect(log, "recal:gamma_d:1.3", rng)["gamma_d"]
    np.testing.assert_array_equal(recal[:1000], log["gamma_d"][:1000])
    np.testing.assert_allclose(recal[1000:], 1.3 * log["gamma_d"][1000:])
    rms = np.sqrt(np.mean(log["theta_far"] ** 2))
    drift = gen.apply_defect(log, "ramp:theta_far:0.5", rng)["theta_far"] - log["theta_far"]
    assert drift[0] == 0.0 and drift[-1] == pytest.approx(0.5 * rms)
    np.testing.assert_allclose(np.diff(drift, 2), 0.0, atol=1e-12)  # linear
    # Play of 0.4 on a sine of amplitude 1: the reading stays within 0.2 of the signal,
    # follows it 0.2 behind while it moves, and stands still for the 0.4 the signal turns
    # back through at each peak.
    sine = log["theta_far"]
    played = gen.apply_defect(log, "backlash:theta_far:0.4", rng)["theta_far"]
    assert np.max(np.abs(played - sine)) == pytest.approx(0.2, abs=1e-9)
    assert np.max(played) == pytest.approx(0.8, abs=1e-3)
    peak = int(np.argmax(sine[:500]))  # at 1.25 s
    after = peak + np.flatnonzero(sine[peak:] < 0.6)[0]  # the sine 0.4 below its peak
    assert np.ptp(played[peak:after]) < 1e-3 and not np.ptp(played[after:after + 20]) < 1e-3


def test_cli_refuses_bad_input_with_one_line(tmp_path):
    out = tmp_path / "x.csv"
    proc = subprocess.run([sys.executable, str(BENCH / "independent_generator.py"), str(out),
                           "--defect", "wobble:gamma_d", "--duration", "1"],
                          capture_output=True, text=True)
    assert proc.returncode == 2
    assert proc.stderr.strip().count("\n") == 0 and "wobble" in proc.stderr
    assert not out.exists()


def test_cli_sets_every_configuration_number(tmp_path):
    """Each option reaches the drive's configuration (the truth file records it)."""
    defaults = gen.GeneratorConfig()
    values = {name: getattr(defaults, name) + 0.5 for name in gen.CLI_FIELDS}
    parser_args = [f"--{name.replace('_', '-')}={value:g}" for name, value in values.items()]
    captured = {}
    original = gen.generate

    def recording(config, defect=None, road=None, trajectory=None):
        captured["config"] = config
        raise ValueError("stop before integrating")  # the CLI turns it into exit 2

    gen.generate = recording
    try:
        assert gen.main([str(tmp_path / "x.csv"), *parser_args]) == 2
    finally:
        gen.generate = original
    assert {name: getattr(captured["config"], name) for name in gen.CLI_FIELDS} == values
    numbers = {f.name for f in dataclasses.fields(gen.GeneratorConfig)
               if f.type in (float, "float")} - {"duration"}
    assert numbers <= set(gen.CLI_FIELDS)  # no number left without its option


def test_score_run():
    ref = {"Kp": 3.0, "T_N": 0.1, "tau_p": 0.04}

    def result(**params):
        return {"params": {k: {"value": v, "ci95": ci, "fixed": False}
                           for k, (v, ci) in params.items()}, "warnings": []}

    res = result(Kp=(3.9, [3.8, 4.0]), T_N=(0.13, [0.05, 0.2]), tau_p=(0.02, [0.018, 0.022]))
    s = score_run(res, 0, 10.0, ref)
    # Kp 30 % off, interval excludes: confident wrong; T_N 30 % off but covered; tau_p
    # 20 ms off (> 15 ms) and excluded: confident wrong
    assert s["confident_wrong"] == ["Kp", "tau_p"] and not s["ok"]
    assert s["covered"] == 1 and s["interval_count"] == 3
    res["warnings"] = [{"code": "x", "message": "", "params": ["Kp", "tau_p"]}]
    assert score_run(res, 0, 10.0, ref)["ok"]
    assert score_run(None, 2, 5.0, ref, "refuse")["ok"]
    assert not score_run(None, 2, 31.0, ref, "refuse")["ok"]  # too slow
    assert not score_run(None, None, 60.0, ref)["ok"]  # timeout


@pytest.mark.slow
def test_integrators_agree():
    config = quiet(driver="paper:default", duration=8.0, road=arc_road(arc=300.0),
                   torque_noise=0.5)
    a = gen.integrate(config, method="DOP853").signals["delta_sw"]
    b = gen.integrate(config, method="LSODA").signals["delta_sw"]
    assert np.max(np.abs(a - b)) < 1e-5 * np.max(np.abs(a))


@pytest.mark.slow
@pytest.mark.parametrize("driver", ["paper:S1", "paper:default"])
def test_matches_the_package_simulator(tmp_path, driver):
    """The only use of the package's simulator: the same road, driver and speed, no noise."""
    from mpc_share.road import load_track
    from mpc_share.sim import simulate

    road = gen.Road(((100.0, 0.0, 0.0), (40.0, 0.0, 1 / 120), (180.0, 1 / 120, 1 / 120),
                     (40.0, 1 / 120, 0.0), (250.0, 0.0, 0.0)))
    (tmp_path / "road.toml").write_text(road.to_track_toml())
    config = quiet(driver=driver, duration=24.0, road=road)
    ours, truth = gen.generate(config)
    json.dumps(truth)  # the truth is JSON-ready
    ref = simulate(load_track(tmp_path / "road.toml"), load_vehicle(), load_driver(driver),
                   60 / 3.6, duration=24.0).log
    n = min(len(ref["t"]), len(ours["t"]))
    for name in ("delta_sw", "gamma_d", "theta_near", "theta_far", "y_cg"):
        a, b = ours[name][:n], ref[name][:n]
        rms = np.sqrt(np.mean(b ** 2))
        assert np.sqrt(np.mean(a ** 2)) == pytest.approx(rms, rel=0.03), name
        # sample by sample too: the two differ by their delay model and integrator only
        assert np.sqrt(np.mean((a - b) ** 2)) < 0.03 * rms, name


def test_torque_limit_bounds_the_driver_torque():
    free = gen.integrate(quiet(driver="paper:default", duration=12.0, road=arc_road()))
    peak = float(np.max(np.abs(free.signals["gamma_d"])))
    limit = 0.8 * peak
    held = gen.integrate(quiet(driver="paper:default", duration=12.0, road=arc_road(),
                               torque_limit=limit))
    assert float(np.max(np.abs(held.signals["gamma_d"]))) <= limit * (1 + 1e-6)


def test_intermittent_driver_holds_the_command_between_updates():
    """The torque obeys the neuromuscular equation with the command held at the last
    update at least tau_p back (updates every 1/rate s)."""
    tau, rate = 0.06, 5.0
    t, w, lhs, k = neuromuscular_balance(quiet(
        driver="paper:default", overrides={"tau_p": tau}, duration=9.0,
        road=arc_road(arc=300.0), intermittent=rate))
    seen = np.floor((t - tau) * rate + 1e-9) / rate
    held = k * np.interp(seen, t, w, left=w[0])
    # Away from the updates (the torque's slope jumps there: its numerical derivative is
    # off on the two samples around each).
    phase = ((t - tau) * rate) % 1.0
    away = (t > 2.0) & (phase > 0.02) & (phase < 0.98)
    res = (lhs - held)[away]
    assert float(np.sqrt(np.mean(res ** 2)) / np.sqrt(np.mean(lhs[away] ** 2))) < 1e-3
    # Not the continuous command.
    smooth = k * np.interp(t - tau, t, w, left=w[0])
    assert float(np.sqrt(np.mean((lhs - smooth)[away] ** 2))) > 10 * float(
        np.sqrt(np.mean(res ** 2)))


@pytest.mark.parametrize("field", ["column_friction", "crosswind", "deadzone",
                                   "intermittent", "torque_limit"])
def test_new_variants_refuse_negative_values(field):
    with pytest.raises(gen.GeneratorError, match=field):
        gen.GeneratorConfig(**{field: -1.0}).check()
