"""The options objects of identification and simulation: checked when made, frozen,
rebuilt from their record, and the keywords of ``identify``/``simulate`` mapped onto them."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

from mpc_share import IdentifyOptions, SimulationOptions, load_driver, load_track, load_vehicle
from mpc_share.cli import main
from mpc_share.identification import BatchOptions, identify
from mpc_share.params import ParameterError
from mpc_share.sim import Distraction, Gust, simulate


def test_identify_options_normalise_what_they_are_given():
    options = IdentifyOptions(outputs=("gamma_d",), fix={"T_N": 0.12}, bounds={"Kp": (1, 6)},
                              init="paper:S2", ident_range=[(0, 40), (0, 20)],
                              exclude=[(3, 4), (1, 5, 6)], nuisance="delta_sw_offset, ",
                              profile="Kt,Kp", max_iter=np.int64(50))
    assert options.outputs == "torque"
    assert options.fix == (("T_N", 0.12),) and options.bounds == (("Kp", (1.0, 6.0)),)
    assert options.init == load_driver("paper:S2")
    assert options.ident_range == ((0.0, 40.0), (0.0, 20.0))
    assert options.exclude == ((3.0, 4.0), (1, 5.0, 6.0))
    assert options.nuisance == ("delta_sw_offset",) and options.profile == ("Kt", "Kp")
    assert options.max_iter == 50 and type(options.max_iter) is int
    assert IdentifyOptions(profile="none").profile == ()
    with pytest.raises(dataclasses.FrozenInstanceError):
        options.method = "pem"  # type: ignore[misc]


def test_identify_options_record_rebuilds_them():
    options = IdentifyOptions(fix={"Kr": 1.07}, bounds={"T_N": (0.05, 0.3)}, init="paper:S1",
                              ident_range="P1:P2", track="meander", exclude=[(0, 2.0, 3.5)],
                              auto_exclude=False, sensor_check=False, nuisance="none",
                              profile="auto", method="pem", rate=50.0, fill="interpolate",
                              max_gap=0.2)
    record = json.loads(json.dumps(dataclasses.asdict(options)))
    assert IdentifyOptions(**record) == options
    assert record["init"]["Kp"] == load_driver("paper:S1").Kp


@pytest.mark.parametrize("changes,error,match", [
    ({"method": "ls"}, ValueError, "method must be oe or pem"),
    ({"outputs": "angle"}, ValueError, "outputs must be both or torque"),
    ({"fix": {"Kq": 1.0}}, ParameterError, "unknown driver parameter to fix: Kq"),
    ({"fix": {"T_N": float("nan")}}, ParameterError, "must be a finite number"),
    ({"fix": {n: 1.0 for n in ("Kp", "Kc", "T_I", "T_L", "tau_p", "Kr", "Kt", "T_N")}},
     ParameterError, "every parameter is fixed"),
    ({"bounds": {"Kp": (5, 1)}}, ParameterError, "LO < HI"),
    ({"bounds": {"T_N": (0.0, 1.0)}}, ParameterError, "lower bound of T_N"),
    ({"nuisance": "offsets"}, ParameterError, "unknown nuisance term"),
    ({"profile": "Kq"}, ParameterError, "profile: unknown parameter"),
    ({"ident_range": "P1"}, ValueError, "ident_range 'P1' must be A:B"),
    ({"valid_range": (5.0, 1.0)}, ValueError, "valid_range 5:1 must be finite"),
    ({"exclude": [(-1, 2.0, 3.0)]}, ValueError, "log index must be an integer >= 0"),
    ({"sensor_check": "no"}, ValueError, "sensor_check must be True or False"),
    ({"max_iter": 0}, ValueError, "max_iter must be an integer within 1–100000"),
    ({"rate": 5.0}, ValueError, "rate=HZ must be within 10–1000 Hz"),
    ({"fill": "zeros"}, ValueError, "fill='zeros' is not one of"),
    ({"max_gap": -1.0}, ValueError, "max_gap=SECONDS must be a positive number"),
    ({"init": 3}, ParameterError, "init must be DriverParams"),
])
def test_identify_options_name_what_is_wrong(changes, error, match):
    with pytest.raises(error, match=match):
        IdentifyOptions(**changes)
    # identify() takes the same keywords and refuses them before touching the log.
    with pytest.raises(error, match=match):
        identify({"t": np.arange(3.0)}, **changes)


def test_unknown_keywords_are_type_errors():
    with pytest.raises(TypeError, match="unknown identification option.*sensorcheck"):
        identify({"t": np.arange(3.0)}, sensorcheck=False)
    with pytest.raises(TypeError, match="unknown simulation option.*durations"):
        simulate(load_track("meander"), load_vehicle(), load_driver("paper:S1"), 20.0,
                 durations=3.0)
    with pytest.raises(TypeError, match="must be IdentifyOptions"):
        BatchOptions(identify={"method": "oe"})  # type: ignore[arg-type]


def test_simulation_keywords_and_options_are_the_same_run():
    track, vehicle, driver = load_track("meander"), load_vehicle(), load_driver("paper:S1")
    events = {"distractions": [Distraction(1.0, 0.5)], "gusts": [Gust(2.0, 0.5, 800.0)]}
    by_keywords = simulate(track, vehicle, driver, 20.0, duration=4.0, motor_noise=0.4,
                           measurement_noise={"gamma_d": 0.05}, seed=3, **events)
    options = SimulationOptions(duration=4.0, motor_noise=0.4,
                                measurement_noise={"gamma_d": 0.05}, seed=3, **events)
    assert options.measurement_noise == (("gamma_d", 0.05),)
    assert isinstance(options.distractions, tuple)
    by_options = simulate(track, vehicle, driver, 20.0, options=options)
    for name, values in by_keywords.log.items():
        np.testing.assert_array_equal(by_options.log[name], values, err_msg=name)
    # A keyword given with options replaces that field only: another seed, another noise.
    reseeded = simulate(track, vehicle, driver, 20.0, options=options, seed=4)
    assert not np.array_equal(reseeded.log["gamma_d"], by_options.log["gamma_d"])
    np.testing.assert_array_equal(reseeded.log["t"], by_options.log["t"])
    assert options.replace(seed=4) == SimulationOptions(**{**dataclasses.asdict(options),
                                                           "seed": 4,
                                                           "distractions": events["distractions"],
                                                           "gusts": events["gusts"]})


@pytest.mark.parametrize("changes,match", [
    ({"duration": 0.0}, "duration must be > 0 and at most 3600 s"),
    ({"dt": 0.02}, "dt must be >= 1e-05 and at most 0.01 s"),
    ({"log_dt": 0.0015}, "log_dt \\(0.0015\\) must be a whole multiple of dt"),
    ({"far_point": "middle"}, "far_point must be tangent or linear"),
    ({"seed": -1}, "seed must be an integer within 0–4294967295"),
    ({"seed": 1.5}, "seed must be an integer within 0–4294967295"),
    ({"measurement_noise": -0.1}, "measurement_noise must be >= 0"),
    ({"measurement_noise": {"gamma_d": float("nan")}}, "measurement_noise of gamma_d"),
    ({"gusts": [Gust(1.0, 1.0, 1e5)]}, "gust force must be >= 0 and at most 20000"),
    ({"distractions": [Gust(1.0, 1.0, 10.0)]}, "distractions must hold Distraction"),
    ({"s_start": 10.0, "s_end": 5.0}, "s_end must be > 10"),
])
def test_simulation_options_name_what_is_wrong(changes, match):
    with pytest.raises(ValueError, match=match):
        SimulationOptions(**changes)


def test_simulate_cli_refuses_a_negative_seed_naming_it(capsys, tmp_path):
    out = tmp_path / "run.csv"
    code = main(["simulate", "--duration", "2", "--seed", "-1", "--motor-noise", "0.1",
                 "--out", str(out)])
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1
    assert "--seed must be an integer within 0–4294967295" in err
    assert list(tmp_path.iterdir()) == []


def test_identify_reads_a_path_with_the_options(tmp_path):
    from mpc_share.logs import LogError

    with pytest.raises(LogError, match="no such file"):
        identify(tmp_path / "missing.csv")
    path = tmp_path / "short.csv"
    path.write_text("t,v\n0,1\n0.01,1\n0.02,1\n")
    with pytest.raises(LogError, match="missing required column"):
        identify(path)
    # The options' mapping applies: a mapping file that does not exist is named.
    with pytest.raises(LogError, match="nowhere.toml"):
        identify(path, mapping=tmp_path / "nowhere.toml")

