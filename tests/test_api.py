"""The curated top-level API: names, lazy loading, short reprs of the result objects."""

import subprocess
import sys

import pytest

import mpc_share

EXPECTED = {"simulate", "identify", "SharedControlMPC", "MPCSettings", "export_c",
            "load_driver", "load_vehicle", "load_track", "read_log", "write_log", "prepare_log",
            "DriverParams", "VehicleParams", "Track", "SimulationResult", "IdentResult",
            "analyze", "IdentifyOptions", "SimulationOptions", "__version__"}


def test_all_lists_the_table_and_the_main_names():
    assert set(mpc_share.__all__) == set(mpc_share._EXPORTS) | {"__version__"}
    assert EXPECTED <= set(mpc_share.__all__)
    assert len(mpc_share.__all__) == len(set(mpc_share.__all__))


def test_every_name_resolves_to_its_subpackage_object():
    from mpc_share.codegen import export_solver
    from mpc_share.identification import IdentifyOptions, identify
    from mpc_share.prepare import prepare_log
    from mpc_share.sim import SimulationOptions, SimulationResult

    for name in mpc_share.__all__:
        assert getattr(mpc_share, name) is not None
    assert mpc_share.export_c is export_solver
    assert mpc_share.identify is identify
    assert mpc_share.prepare_log is prepare_log
    assert mpc_share.SimulationResult is SimulationResult
    assert mpc_share.IdentifyOptions is IdentifyOptions
    assert mpc_share.SimulationOptions is SimulationOptions


def test_unknown_name_is_an_attribute_error():
    with pytest.raises(AttributeError, match="no attribute 'simulat'"):
        mpc_share.simulat  # noqa: B018


def test_import_is_light():
    # CasADi, OSQP and matplotlib load only when a name that needs them is used.
    code = ("import sys, mpc_share; mpc_share.load_driver('paper:S1'); "
            "print(sorted(m for m in ('casadi', 'osqp', 'matplotlib') if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True).stdout.strip()
    assert out == "[]"


def test_the_mpc_package_loads_its_modules_on_first_use():
    import mpc_share.mpc as mpc

    assert set(mpc.__all__) == set(mpc._EXPORTS)
    assert len(mpc.__all__) == len(set(mpc.__all__))
    code = ("import sys, mpc_share.mpc as m; before = 'mpc_share.mpc._controller' in "
            "sys.modules; m.MPCSettings; print(before, 'mpc_share.mpc._controller' in "
            "sys.modules, 'mpc_share.mpc._settings' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True).stdout.split()
    assert out == ["False", "False", "True"]
    from mpc_share.mpc._controller import SharedControlMPC

    for name in mpc.__all__:
        assert getattr(mpc, name) is not None
    assert mpc.SharedControlMPC is SharedControlMPC
    with pytest.raises(AttributeError, match="'mpc_share.mpc' has no attribute 'MPC'"):
        mpc.MPC  # noqa: B018


def test_the_identification_package_loads_its_modules_on_first_use():
    import mpc_share.identification as ident

    assert set(ident.__all__) == set(ident._EXPORTS)
    assert len(ident.__all__) == len(set(ident.__all__))
    # Drawing a result's figures needs neither the estimator nor CasADi.
    code = ("import sys, mpc_share.identification._report; "
            "print(sorted(m for m in ('casadi', 'mpc_share.identification._identify') "
            "if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True).stdout.strip()
    assert out == "[]"
    from mpc_share.identification._identify import identify

    for name in ident.__all__:
        assert getattr(ident, name) is not None
    assert ident.identify is identify
    with pytest.raises(AttributeError, match="has no attribute 'identity'"):
        ident.identity  # noqa: B018


def test_version_is_a_release_string():
    parts = mpc_share.__version__.split(".")
    assert len(parts) >= 2 and parts[0].isdigit(), mpc_share.__version__


@pytest.fixture(scope="module")
def short_run():
    track = mpc_share.load_track("meander")
    vehicle = mpc_share.load_vehicle()
    driver = mpc_share.load_driver("paper:S1")
    profile = ([0.0, 10.0, 20.0, 30.0], [12.5, 22.0, 12.5, 22.0])
    return vehicle, mpc_share.simulate(track, vehicle, driver, profile, duration=30.0,
                                       motor_noise=0.5, seed=2)


def test_simulation_result_repr_is_one_line(short_run):
    _, run = short_run
    text = repr(run)
    assert "\n" not in text and len(text) < 200, text
    assert text.startswith("SimulationResult(3000 samples, 30.0 s")
    assert f"max_abs_y={run.metrics['max_abs_y']:.4g}" in text


def test_ident_result_repr_is_two_short_lines(short_run):
    vehicle, run = short_run
    result = mpc_share.identify(run.log, vehicle, ident_range=(2.0, 20.0),
                                valid_range=(20.0, 29.0))
    text = repr(result)
    lines = text.splitlines()
    assert len(lines) == 2 and all(len(line) < 200 for line in lines), text
    assert lines[0].startswith(f"IdentResult({result.solver['status']}, Kp=")
    assert f"T_N={result.params['T_N'].value:.4g}" in lines[0]
    fit = result.fit["validation"]["gamma_d"]["fit_percent"]
    assert f"validation: gamma_d {fit:.1f} %" in lines[1]
