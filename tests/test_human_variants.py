"""Simulated human variants: validation, loading, and each variant block against its
analytic behaviour."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.signal import welch

from mpc_share.params import (
    DriverParams,
    HumanVariant,
    ParameterError,
    load_driver,
    load_human,
    load_vehicle,
)
from mpc_share.road import Track
from mpc_share.sim import Distraction, simulate
from mpc_share.sim._geometry import track_data
from mpc_share.sim._simulate import coloured_noise, human_vector
from mpc_share.sim._step import (
    HUMAN_PARAMS,
    SIM_MODEL,
    SIM_STATES,
    STEP_SIGNALS,
    _human_rk4,
    sim_functions,
)


def _circle(radius: float = 100.0) -> Track:
    return Track.from_dict({"name": "circle", "segment": [
        {"kind": "arc", "length": 600.0, "radius": radius}]}, source="test")


def _write(tmp_path, human: str) -> str:
    path = tmp_path / "human.toml"
    body = "\n".join(f"{k} = {v}" for k, v in DriverParams().as_dict().items())
    path.write_text(f'name = "h"\n{body}\n\n[human]\n{human}\n')
    return str(path)


def test_a_human_table_is_read_by_load_human_and_ignored_by_load_driver(tmp_path):
    path = _write(tmp_path, 'neuromuscular_order = 2\nT_N2 = 0.08\nfar_point = "preview"\n'
                  "preview_time = 1.2\nreaction_delay = 0.1\nmotor_noise_tau = 0.4")
    assert load_driver(path) == DriverParams(name="h")
    human = load_human(path)
    assert (human.T_N2, human.preview_time, human.reaction_delay, human.motor_noise_tau) \
        == (0.08, 1.2, 0.1, 0.4)
    assert human.features() == ["nm2", "preview", "coloured-noise", "delay"]
    # The TOML round trip keeps the variant.
    human.to_toml(tmp_path / "again.toml")
    assert load_human(tmp_path / "again.toml") == human
    renamed = human.replace(driver=human.driver.replace(name="other"))
    assert renamed.name == "other+nm2+preview+coloured-noise+delay"
    assert load_human("paper:S1").features() == []


@pytest.mark.parametrize(("table", "names"), [
    ("T_N2 = 0.1", "T_N2"),
    ("neuromuscular_order = 3\nT_N2 = 0.1", "neuromuscular_order"),
    ('far_point = "preview"', "preview_time"),
    ('far_point = "aim"\npreview_time = 1.0', "far_point"),
    ("reaction_delay = -0.1", "reaction_delay"),
    ("motor_noise_tau = 'slow'", "motor_noise_tau"),
    ("lag = 0.1", "lag"),
])
def test_bad_human_tables_fail_in_one_line_naming_the_key(tmp_path, table, names):
    with pytest.raises(ParameterError) as info:
        load_human(_write(tmp_path, table))
    message = str(info.value)
    assert names in message and "\n" not in message and "human" in message


def test_variants_cost_no_compilation_beyond_the_two_forms():
    # The nominal human and a second lag share the form without the delay line; every
    # preview point and exact delay share the other: no parameter makes a new step.
    track, vehicle, driver = _circle(), load_vehicle(), load_driver("paper:S1")
    simulate(track, vehicle, driver, duration=0.5)
    simulate(track, vehicle, HumanVariant(driver, 2, 0.1, reaction_delay=0.1,
                                          far_point="preview", preview_time=1.0),
             duration=0.5)
    before = sim_functions.cache_info()
    simulate(track, vehicle, HumanVariant(driver, 2, 0.05), duration=0.5)
    simulate(track, vehicle, HumanVariant(driver, reaction_delay=0.2), duration=0.5)
    simulate(track, vehicle, driver, duration=0.5)
    after = sim_functions.cache_info()
    assert after.misses == before.misses and after.hits == before.hits + 3


def test_the_forms_agree_for_the_nominal_human(monkeypatch):
    # The form with the delay line and the preview point, at weights 0, steers as the
    # form without them: the same log to the last bit.
    import mpc_share.sim._simulate as simulate_module

    track, vehicle, driver = _circle(), load_vehicle(), load_driver("paper:S1")
    plain = simulate(track, vehicle, driver, duration=2.0, motor_noise=0.5, seed=3).log
    original, forms = simulate_module.sim_functions, []

    def full_form(*args, **kwargs):
        forms.append(kwargs.get("variants"))
        return original(*args, **{**kwargs, "variants": True})

    monkeypatch.setattr(simulate_module, "sim_functions", full_form)
    full = simulate(track, vehicle, driver, duration=2.0, motor_noise=0.5, seed=3).log
    assert forms == [False]  # the nominal human asked for the plain form
    for name in ("delta_sw", "gamma_d", "y_cg", "theta_far", "theta_near"):
        np.testing.assert_array_equal(plain[name], full[name])


def _torque_under_held_command(human: HumanVariant, t_end: float, dt: float = 1e-3):
    """gamma_d over time with the vehicle, the visual filters and the Padé state held so
    that the driver's command C = k·delta_ref is constant (N·m); the heaviest plausible
    column barely turns within one step."""
    rk4 = _human_rk4(dt)
    driver = human.driver
    v, theta_far = 20.0, 0.05
    w = driver.Kp * theta_far
    u = SIM_MODEL.inputs.pack({"theta_near": 0.0, "theta_far": theta_far, "v": v},
                              default=0.0)
    held = {name: 0.0 for name in SIM_STATES}
    held["x2"] = w  # delta_ref = 2·x2 − w = w
    gamma_d, gamma_n, out = 0.0, 0.0, []
    vehicle = load_vehicle().replace(Is=10.0).to_vector()
    from mpc_share.dynamics import WORLD_STATES

    for _ in range(int(round(t_end / dt))):
        x = WORLD_STATES.pack(held | {"gamma_d": gamma_d})
        x_next, g_next = rk4(x, gamma_n, u, vehicle, driver.to_vector(),
                             human_vector(human), w)
        gamma_d = float(np.array(x_next).ravel()[WORLD_STATES.slot("gamma_d")])
        gamma_n = float(g_next)
        out.append(gamma_d)
    return np.array(out), (driver.Kr * v + driver.Kt) * w


def test_second_neuromuscular_lag_is_a_second_order_step_response():
    driver = load_driver("paper:S1")
    t_n, t_n2 = driver.T_N, 0.05
    second, command = _torque_under_held_command(HumanVariant(driver, 2, t_n2), 3.0)
    first, _ = _torque_under_held_command(HumanVariant(driver), 3.0)
    t = np.arange(1, second.size + 1) * 1e-3
    analytic = command * (1 - (t_n * np.exp(-t / t_n) - t_n2 * np.exp(-t / t_n2))
                          / (t_n - t_n2))
    np.testing.assert_allclose(second, analytic, atol=1e-5 * abs(command))
    np.testing.assert_allclose(first, command * (1 - np.exp(-t / t_n)), atol=1e-5 * abs(command))
    # Same steady state, reached later.
    assert second[-1] == pytest.approx(command, rel=1e-6)
    assert np.max(np.abs(second - first)) > 0.1 * abs(command)


def test_second_lag_keeps_the_closed_loop_steady_state_on_a_circle():
    track, vehicle, driver = _circle(200.0), load_vehicle(), load_driver("paper:S3")
    end = {}
    for label, human in (("first", driver), ("second", HumanVariant(driver, 2, 0.06))):
        log = simulate(track, vehicle, human, 20.0, duration=25.0).log
        end[label] = {k: log[k][-1] for k in ("y_cg", "gamma_d", "delta_sw")}
    for key in end["first"]:
        assert end["second"][key] == pytest.approx(end["first"][key], rel=1e-3, abs=1e-5)


def test_preview_far_point_on_a_circle_is_the_chord_angle():
    radius, preview_time, v = 100.0, 1.5, 20.0
    track = _circle(radius)
    functions = sim_functions(1e-3, 10, "tangent", compiled=False)
    geo, centre, far, _ = track_data(track).window(100.0)
    x, y, heading, _ = (float(a[0]) for a in track.evaluate([100.0]))
    z = SIM_STATES.pack({"X": x, "Y": y, "psi": heading, "s": 100.0}, default=0.0)
    human = HumanVariant(DriverParams(), far_point="preview", preview_time=preview_time)
    signals = STEP_SIGNALS.unpack(np.array(functions.perceive(
        z, v, load_vehicle().to_vector(), human_vector(human), 0.0, geo, centre, far)).ravel())
    # The chord to the point an arc L ahead makes the angle L/(2R) with the tangent.
    assert signals["theta_far_human"] == pytest.approx(v * preview_time / (2 * radius),
                                                       rel=1e-4)
    # The tangent-point angle is still what the sensors (and the log) report.
    assert signals["theta_far"] == pytest.approx(
        track.tangent_far_angle([100.0], [0.0])[0], abs=2e-3)
    assert HUMAN_PARAMS.unpack(human_vector(HumanVariant(DriverParams())))[
        "preview_weight"] == 0.0


def test_preview_human_steers_by_it_and_logs_the_tangent_angle():
    track, vehicle, driver = _circle(), load_vehicle(), load_driver("paper:S1")
    nominal = simulate(track, vehicle, driver, 20.0, duration=3.0).log
    preview = simulate(track, vehicle, HumanVariant(driver, far_point="preview",
                                                    preview_time=1.0), 20.0, duration=3.0).log
    assert preview["theta_far"][0] == nominal["theta_far"][0]
    assert np.max(np.abs(preview["gamma_d"] - nominal["gamma_d"])) > 0.1


def test_coloured_noise_has_the_first_order_spectrum():
    dt, tau, std = 0.01, 0.3, 2.0
    rng = np.random.default_rng(4)
    samples = coloured_noise(rng, std, tau, dt, 2**18)
    assert np.std(samples) == pytest.approx(std, rel=0.03)
    f, psd = welch(samples, fs=1 / dt, nperseg=2048)
    a = math.exp(-dt / tau)
    # One-sided PSD of the AR(1) process of variance std².
    analytic = 2 * dt * std**2 * (1 - a**2) / (1 - 2 * a * np.cos(2 * np.pi * f * dt) + a**2)
    band = (f > 0.1) & (f < 20)
    # Welch's estimate of 256 segments: about 6 % scatter per frequency bin.
    np.testing.assert_allclose(psd[band] / analytic[band], 1.0, atol=0.3)
    assert np.mean(psd[band] / analytic[band]) == pytest.approx(1.0, abs=0.03)
    white = coloured_noise(np.random.default_rng(4), std, 0.0, dt, 2**18)
    _, psd_white = welch(white, fs=1 / dt, nperseg=2048)
    np.testing.assert_allclose(psd_white[band], 2 * dt * std**2, rtol=0.3)
    assert np.mean(psd_white[band]) == pytest.approx(2 * dt * std**2, rel=0.03)


def test_the_variants_motor_noise_is_what_the_simulation_adds():
    track, vehicle, driver = _circle(), load_vehicle(), load_driver("paper:S1")
    white = simulate(track, vehicle, driver, 20.0, duration=4.0, motor_noise=2.0, seed=5).log
    same = simulate(track, vehicle, HumanVariant(driver, motor_noise=2.0), 20.0, duration=4.0,
                    seed=5).log
    np.testing.assert_array_equal(white["gamma_d"], same["gamma_d"])
    slow = simulate(track, vehicle, HumanVariant(driver, motor_noise=2.0, motor_noise_tau=1.0),
                    20.0, duration=4.0, seed=5).log
    assert np.max(np.abs(slow["gamma_d"] - white["gamma_d"])) > 0.1


def test_exact_reaction_delay_delays_the_visual_command_exactly():
    """Eyes frozen from t = 0: the visual command w(t) is known in closed form, and the
    logged driver torque must solve the neuromuscular equation driven by w(t − d)."""
    track, vehicle = _circle(), load_vehicle()
    driver, v, delay = load_driver("paper:S2"), 20.0, 0.15
    human = HumanVariant(driver, reaction_delay=delay)
    log = simulate(track, vehicle, human, v, duration=2.0, initial_offset=0.5,
                   distractions=[Distraction(0.0, 5.0)]).log
    near, far = log["theta_near"][0], log["theta_far"][0]
    a = driver.T_L / driver.T_I

    def w(t):
        x1 = near * (1 - np.exp(-t / driver.T_I))
        return np.where(t >= 0, driver.Kp * far - driver.Kc / v * (a * near + (1 - a) * x1),
                        0.0)

    k = driver.Kr * v + driver.Kt
    t = log["t"]

    def replay(shift):
        def rhs(time, g):
            delta = np.interp(time, t, log["delta_sw"])
            gamma_s = np.interp(time, t, log["gamma_s"])
            return [(-g[0] + k * w(time - shift) - driver.Kt * delta - gamma_s) / driver.T_N]
        # Integrate piecewise across the command's jump at t = shift.
        first = solve_ivp(rhs, (0, shift), [0.0], t_eval=t[t <= shift], rtol=1e-10,
                          atol=1e-10, max_step=1e-3)
        second = solve_ivp(rhs, (shift, t[-1]), first.y[:, -1], t_eval=t[t > shift],
                           rtol=1e-10, atol=1e-10, max_step=1e-3)
        return np.concatenate([first.y[0], second.y[0]])

    scale = np.max(np.abs(log["gamma_d"]))
    error = np.max(np.abs(replay(delay) - log["gamma_d"]))
    assert error < 0.01 * scale
    # The check can tell the delay by 20 ms.
    assert np.max(np.abs(replay(delay + 0.02) - log["gamma_d"])) > 5 * error
    with pytest.raises(ValueError, match="reaction_delay"):
        simulate(track, vehicle, human.replace(reaction_delay=0.5), v, duration=1.0)


def test_a_sweep_plan_draws_humans_from_variant_families(tmp_path):
    from mpc_share.sweep import PlanError, load_plan

    (tmp_path / "plan.toml").write_text(
        'drivers = ["paper:S1", "paper:S3"]\nmodes = ["none"]\n\n'
        '[[humans]]\nname = "slow-nms"\nn = 3\nseed = 7\nneuromuscular_order = 2\n'
        "T_N2 = [0.05, 0.15]\n\n"
        '[[humans]]\nname = "late"\nreaction_delay = 0.12\n')
    plan = load_plan(tmp_path / "plan.toml")
    runs = plan.runs()
    assert plan.factors["runs"] == len(runs) == 2 * (1 + 3 + 1)
    labels = [r.driver_label for r in runs]
    assert labels[:5] == ["paper:S1", "paper:S1+slow-nms-00", "paper:S1+slow-nms-01",
                          "paper:S1+slow-nms-02", "paper:S1+late-00"]
    drawn = [r.human.T_N2 for r in runs[1:4]]
    assert all(0.05 <= t <= 0.15 for t in drawn) and len(set(drawn)) == 3
    # The same draws for every driver and every load; the controller keeps the model.
    assert [r.human.T_N2 for r in runs[6:9]] == drawn
    assert [r.human.T_N2 for r in load_plan(tmp_path / "plan.toml").runs()[1:4]] == drawn
    assert runs[1].driver == load_driver("paper:S1") and runs[0].human is None
    assert len({r.run_id for r in runs}) == len(runs)
    (tmp_path / "bad.toml").write_text(
        'drivers = ["paper:S1"]\n[[humans]]\nname = "x"\nneuromuscular_order = 2\n')
    with pytest.raises(PlanError, match="T_N2"):
        load_plan(tmp_path / "bad.toml")


def test_a_scenario_with_a_noisy_human_repeats_exactly(tmp_path):
    """The human's motor noise is drawn from the scenario's seed: the same run twice gives
    the same log, another seed another draw (assist modes compare on one draw)."""
    from mpc_share.experiments import Scenario, run_scenario

    human = _write(tmp_path, "motor_noise = 1.0\nmotor_noise_tau = 0.5")
    scenario = Scenario("noisy", "meander", 60 / 3.6, human, "paper:default", duration=5.0)
    first, again = (run_scenario(scenario, "none").result.log["gamma_d"] for _ in range(2))
    np.testing.assert_array_equal(first, again)
    other = run_scenario(replace(scenario, seed=1), "none").result.log["gamma_d"]
    assert np.max(np.abs(other - first)) > 0.1
