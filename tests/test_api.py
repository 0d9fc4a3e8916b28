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


# Each lazy package: a name that, used, loads its module; one of its heavy modules that
# importing a light one leaves unloaded; the light module; a misspelt name.
LAZY = {
    "mpc_share.mpc": ("MPCSettings", "mpc_share.mpc._settings",
                      "mpc_share.mpc._controller", "mpc_share.mpc._settings", "MPC"),
    # Drawing a result's figures needs neither the estimator nor CasADi.
    "mpc_share.identification": ("identify", "mpc_share.identification._identify",
                                 "mpc_share.identification._identify",
                                 "mpc_share.identification._report", "identity"),
}


@pytest.mark.parametrize("package", list(LAZY))
def test_a_lazy_package_loads_its_modules_on_first_use(package):
    import importlib

    name, module, heavy, light, misspelt = LAZY[package]
    lazy = importlib.import_module(package)
    assert set(lazy.__all__) == set(lazy._EXPORTS)
    assert len(lazy.__all__) == len(set(lazy.__all__))
    code = (f"import sys, {package} as p; before = {module!r} in sys.modules; "
            f"import {light}; light = {heavy!r} in sys.modules or 'casadi' in sys.modules; "
            f"p.{name}; print(before, light, {module!r} in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True).stdout.split()
    assert out == ["False", "False", "True"]
    for exported in lazy.__all__:
        assert getattr(lazy, exported) is not None
    assert getattr(lazy, name) is getattr(importlib.import_module(module), name)
    with pytest.raises(AttributeError, match=f"'{package}' has no attribute '{misspelt}'"):
        getattr(lazy, misspelt)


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
