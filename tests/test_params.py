"""Parameter sets: built-ins, validation, TOML/JSON round trips."""

import json

import numpy as np
import pytest

from mpc_share.params import DriverParams, ParameterError, VehicleParams, load_driver, load_vehicle


def test_paper_table_1_sets():
    s4 = load_driver("paper:S4")
    assert (s4.Kp, s4.Kc, s4.T_I, s4.T_L, s4.tau_p, s4.Kr, s4.Kt, s4.T_N) == (
        3.25, 10.71, 1.18, 3.86, 0.0, 1.05, 11.32, 0.14)
    assert load_driver("paper:default") == DriverParams()
    assert load_vehicle("default") == VehicleParams()


def test_vector_round_trip():
    d = load_driver("paper:S2")
    assert DriverParams.from_vector(d.to_vector(), name="S2") == d
    assert DriverParams.names() == ["Kp", "Kc", "T_I", "T_L", "tau_p", "Kr", "Kt", "T_N"]


@pytest.mark.parametrize("changes,match", [
    ({"T_N": -0.1}, "T_N must be > 0"),
    ({"T_I": 0.0}, "T_I must be > 0"),
    ({"tau_p": -0.01}, "tau_p must be >= 0"),
    ({"Kp": float("nan")}, "Kp must be finite"),
])
def test_bad_values_raise(changes, match):
    with pytest.raises(ParameterError, match=match):
        DriverParams().replace(**changes)


def test_unknown_and_missing_names(tmp_path):
    with pytest.raises(ParameterError, match="unknown driver parameter.*Kz"):
        DriverParams().replace(Kz=1.0)
    bad = tmp_path / "d.toml"
    bad.write_text("Kp = 3.0\nKc = 12.0\n")
    with pytest.raises(ParameterError, match="missing driver parameter.*T_I"):
        load_driver(bad)
    bad.write_text('Kp = 3.0\nKc = "x"\nT_I=1\nT_L=1\ntau_p=0\nKr=1\nKt=1\nT_N=0.1\n')
    with pytest.raises(ParameterError, match="Kc must be a number"):
        load_driver(bad)
    with pytest.raises(ParameterError, match="unknown driver 'paper:S7'"):
        load_driver("paper:S7")
    with pytest.raises(ParameterError, match="unknown vehicle"):
        load_vehicle("truck")
    with pytest.raises(ParameterError, match="M must be > 0"):
        VehicleParams(M=-1.0)


def test_toml_and_identification_json(tmp_path):
    d = load_driver("paper:S3")
    path = tmp_path / "s3.toml"
    d.to_toml(path)
    assert load_driver(path).to_vector() == pytest.approx(d.to_vector())
    result = {"params": {n: {"value": v, "std": 0.1} for n, v in zip(d.names(), d.to_vector(),
                                                                      strict=True)}}
    path = tmp_path / "result.json"
    path.write_text(json.dumps(result))
    np.testing.assert_allclose(load_driver(path).to_vector(), d.to_vector())
    path.write_text("{}")
    with pytest.raises(ParameterError, match="no 'params'"):
        load_driver(path)


def test_vehicle_derived_quantities():
    v = load_vehicle()
    assert v.cf == pytest.approx(52000.0)
    assert v.T_sb == pytest.approx(2 * 0.13 * 52000 * 0.185 / 16)


def test_driver_parameter_table_drives_validation_and_identification():
    from mpc_share.identification import DEFAULT_BOUNDS
    from mpc_share.identification._model import MODEL_PARAMS, PARAM_SCALE
    from mpc_share.params import DRIVER_PARAMETERS, DRIVER_UNITS

    assert list(DRIVER_PARAMETERS) == DriverParams.names()
    assert DRIVER_UNITS["Kr"] == "N·s/rad" and DRIVER_UNITS["Kp"] == "-"
    assert DEFAULT_BOUNDS["T_I"] == (0.05, 5.0)
    scales = MODEL_PARAMS.unpack(PARAM_SCALE)
    assert [scales[n] for n in DriverParams.names()] == [1.0, 10.0, 1.0, 1.0, 0.1, 1.0, 10.0, 0.1]
    for name, spec in DRIVER_PARAMETERS.items():
        low, high = spec.bounds
        for set_name in ("default", "S1", "S2", "S3", "S4", "S5"):
            assert low <= getattr(load_driver(f"paper:{set_name}"), name) <= high
        # The sign in the table is what a parameter set must satisfy.
        with pytest.raises(ParameterError, match=name):
            DriverParams().replace(**{name: -1.0})
        if spec.sign == "positive":
            with pytest.raises(ParameterError, match=name):
                DriverParams().replace(**{name: 0.0})
        else:
            assert getattr(DriverParams().replace(**{name: 0.0}), name) == 0.0


def test_the_parameter_table_is_the_one_in_the_docs_and_in_validation():
    import re
    from pathlib import Path

    from mpc_share.params import DRIVER_PARAMETERS

    assert all(name == spec.name for name, spec in DRIVER_PARAMETERS.items())
    assert DriverParams.PLAUSIBLE == {n: s.plausible for n, s in DRIVER_PARAMETERS.items()}
    for spec in DRIVER_PARAMETERS.values():
        # Search bounds inside the plausible range, a description to show.
        assert spec.plausible[0] <= spec.bounds[0] < spec.bounds[1] <= spec.plausible[1]
        assert spec.description and spec.sign in ("positive", "nonnegative")
        with pytest.raises(ParameterError, match="plausible range"):
            DriverParams().replace(**{spec.name: spec.plausible[1] * 1.01 + 1e-3})
    page = (Path(__file__).resolve().parent.parent / "docs" / "model.md").read_text()
    rows = {m[0]: m[1:] for m in re.findall(
        r"^\| `(\w+)` \| (\S+) \| ([^|]+) \| ([0-9.e]+) – ([0-9.e]+) \| "
        r"([0-9.e]+) – ([0-9.e]+) \|$", page, flags=re.M)}
    assert list(rows) == list(DRIVER_PARAMETERS)
    for name, (unit, text, lo, hi, p_lo, p_hi) in rows.items():
        spec = DRIVER_PARAMETERS[name]
        assert (unit, text.strip()) == (spec.unit, spec.description), name
        assert (float(lo), float(hi)) == spec.bounds and (float(p_lo), float(p_hi)) == \
            spec.plausible, name


def _result(tmp_path, status: str):
    d = load_driver("paper:S3")
    path = tmp_path / f"{status}.result.json"
    path.write_text(json.dumps({
        "params": {n: {"value": v} for n, v in zip(d.names(), d.to_vector(), strict=True)},
        "solver": {"status": status}}))
    return path, d


@pytest.mark.parametrize("status", ["Diverging_Iterates", "Maximum_Iterations_Exceeded",
                                    "Restoration_Failed"])
def test_no_controller_is_built_on_a_fit_that_did_not_converge(tmp_path, status):
    path, d = _result(tmp_path, status)
    # The human may still be simulated and analysed with the estimates ...
    np.testing.assert_allclose(load_driver(path).to_vector(), d.to_vector())
    # ... but a controller's model from them is refused, naming the file and the status.
    with pytest.raises(ParameterError, match=f"{path.name}.*did not converge.*{status}"):
        load_driver(path, controller=True)


@pytest.mark.parametrize("status", ["Solve_Succeeded", "Solved_To_Acceptable_Level"])
def test_a_converged_fit_makes_a_controller(tmp_path, status):
    path, d = _result(tmp_path, status)
    np.testing.assert_allclose(load_driver(path, controller=True).to_vector(), d.to_vector())


def test_the_command_line_refuses_an_unconverged_controller_model(tmp_path, capsys):
    from tests._cli import run_cli

    path, _ = _result(tmp_path, "Diverging_Iterates")
    out = tmp_path / "run.csv"
    for args in (["simulate", "--track", "meander", "--duration", "2", "--assist", "mpc-partner",
                  "--controller-driver", path, "--out", out],
                 ["simulate", "--track", "meander", "--duration", "2", "--assist", "mpc-partner",
                  "--driver", path, "--out", out]):
        code, stdout, err = run_cli(capsys, *args)
        assert code == 2 and "did not converge" in err and "Traceback" not in err
        assert len(err.strip().splitlines()) == 1 and not out.exists()
    # Without an assist the estimates drive the simulated human: allowed.
    code, _, err = run_cli(capsys, "simulate", "--track", "meander", "--duration", "2",
                           "--driver", path, "--out", out)
    assert code == 0 and out.exists(), err


@pytest.mark.parametrize("command", [
    ["compare", "--driver", "{r}", "--scenarios", "nominal", "--tracks", "meander"],
    ["analyze", "--robust", "--assist", "mpc-partner", "--driver", "{r}"],
    ["export", "--driver", "{r}", "--out-dir", "{tmp}/exported"],
    ["bench", "--driver", "{r}", "--steps", "20"],
    ["sweep", "{tmp}/plan.toml", "--out", "{tmp}/swept"],
])
def test_every_command_that_builds_a_controller_refuses_an_unconverged_model(
        tmp_path, capsys, command):
    from tests._cli import run_cli

    path, _ = _result(tmp_path, "Maximum_Iterations_Exceeded")
    (tmp_path / "plan.toml").write_text(
        f'drivers = ["{path.name}"]\nmodes = ["mpc-partner"]\ntracks = ["meander"]\n')
    code, _, err = run_cli(capsys, *[a.format(r=path, tmp=tmp_path) for a in command])
    assert code == 2 and "did not converge" in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "exported").exists() and not (tmp_path / "swept").exists()
