"""FMI 2.0 FMUs of the controller and of the driver model: valid for fmpy, and equal to
the Python computation they package (replayed through ``fmpy.simulate_fmu``)."""

from __future__ import annotations

import shutil

import numpy as np
import pytest

from mpc_share._compiled import c_compiler
from mpc_share.codegen import export_solver
from mpc_share.codegen._fmu import (
    DRIVER_FMU_INPUTS,
    controller_fmu,
    driver_fmu,
    driver_reference,
)
from mpc_share.codegen._reference import read_reference
from mpc_share.mpc import MEASUREMENTS, MPCSettings
from mpc_share.params import DRIVER_PARAMETERS, load_driver, load_vehicle
from mpc_share.road import load_track
from mpc_share.sim import simulate

fmpy = pytest.importorskip("fmpy")
from fmpy.validation import validate_fmu  # noqa: E402

pytestmark = [pytest.mark.needs_cc,
              pytest.mark.skipif(c_compiler() is None or shutil.which("make") is None,
                                 reason="needs a C compiler and make")]
SMALL = MPCSettings(horizon=10, torque_moves=5)
STEP = 0.01  # s, communication step of the driver FMU checks


@pytest.fixture(scope="module")
def controller(tmp_path_factory):
    """A small export (N = 10, 12 s of S4 on meander, camera dropouts) and its FMU."""
    folder = tmp_path_factory.mktemp("fmu")
    info = export_solver(folder / "solver", settings=SMALL, driver="paper:S4",
                         track_for_reference="meander", reference_duration=12.0,
                         reference_speed=60 / 3.6, reference_dropouts=(100, 101, 200),
                         reference_faults={}, reference_clock_jump=None)
    return info, controller_fmu(info.out_dir, folder / "controller.fmu")


def _controller_inputs(run) -> np.ndarray:
    horizon = run.rho.shape[1]
    names = [*MEASUREMENTS, *(f"rho_preview[{k}]" for k in range(horizon)),
             *(f"theta_far_preview[{k}]" for k in range(horizon))]
    table = np.zeros(run.steps, dtype=[("time", float), *((n, float) for n in names)])
    table["time"] = run.t - run.t[0]
    for i, name in enumerate(MEASUREMENTS):
        table[name] = run.measurements[:, i]
    for k in range(horizon):
        table[f"rho_preview[{k}]"] = run.rho[:, k]
        table[f"theta_far_preview[{k}]"] = run.theta_far[:, k]
    return table


def _simulate_controller(fmu_path, run, **start_values):
    return fmpy.simulate_fmu(str(fmu_path), start_time=0.0, stop_time=(run.steps - 1) * 0.04,
                             step_size=0.04, output_interval=0.04,
                             input=_controller_inputs(run),
                             output=["gamma_a", "qp_status", "fallback"],
                             start_values=start_values)


def test_controller_fmu_validates_and_declares_units(controller):
    _, fmu = controller
    assert validate_fmu(str(fmu.path)) == []
    description = fmpy.read_model_description(str(fmu.path))
    units = {v.name: v.unit for v in description.modelVariables}
    assert units["v"] == "m/s" and units["gamma_a"] == "N.m" and units["rho_preview[0]"] == "1/m"
    causality = {v.name: v.causality for v in description.modelVariables}
    assert causality["gamma_a"] == "output" and causality["lane_width"] == "parameter"
    assert description.coSimulation.modelIdentifier == fmu.model_identifier


def test_export_fmu_of_the_controller_as_set_up(tmp_path):
    """``SharedControlMPC.export_fmu``: the FMU has the controller's horizon, step and limit."""
    from mpc_share.mpc import Limits, SharedControlMPC

    settings = SMALL.replace(horizon=12, dt=0.05, limits=Limits(gamma_a_max=3.5))
    mpc = SharedControlMPC("partner", track=load_track("bend150"), vehicle=load_vehicle(),
                           driver=load_driver("paper:S3"), settings=settings)
    info = mpc.export_fmu(tmp_path / "c.fmu", reference_duration=1.0)
    assert validate_fmu(str(info.path)) == []
    description = fmpy.read_model_description(str(info.path))
    names = [v.name for v in description.modelVariables]
    assert sum(n.startswith("rho_preview[") for n in names) == 12
    assert float(description.defaultExperiment.stepSize) == info.step_size == 0.05
    limit = next(v for v in description.modelVariables if v.name == "gamma_a_limit")
    assert float(limit.start) == 3.5 and "N = 12" in description.description
    assert list(tmp_path.iterdir()) == [info.path]  # the C project was only a step


def test_controller_fmu_equals_the_python_controller(controller):
    info, fmu = controller
    run = info.reference  # the Python controller's torques on these inputs
    out = _simulate_controller(fmu.path, run)
    # The output read after the step at t_k is the torque computed from the inputs at t_k.
    assert len(out) == run.steps
    np.testing.assert_allclose(out["gamma_a"][1:], run.gamma_a[:-1], rtol=0, atol=1e-9)
    np.testing.assert_array_equal(out["qp_status"][1:], run.qp_status[:-1])
    np.testing.assert_array_equal(out["fallback"][1:], run.fallback[:-1])
    assert np.sum(run.qp_status == 0) == 3  # the dropouts were rejected as in Python


def test_controller_fmu_output_limit_keeps_the_rate_limit(controller):
    info, fmu = controller
    out = _simulate_controller(fmu.path, info.reference, gamma_a_limit=0.2)
    gamma = out["gamma_a"]
    assert np.max(np.abs(gamma)) <= 0.2 + 1e-12
    assert np.max(np.abs(np.diff(gamma))) <= SMALL.rate_step + 1e-12
    assert np.max(np.abs(info.reference.gamma_a)) > 0.2  # the limit was active


def test_the_reference_file_replays_the_same(controller):
    info, _ = controller
    again = read_reference(info.out_dir / "reference.bin")
    np.testing.assert_array_equal(again.gamma_a, info.reference.gamma_a)


@pytest.fixture(scope="module")
def driver_run():
    """S1 alone on the distraction arc (straight, then R = 120 m), 20 s, logged every STEP."""
    track = load_track("distraction")
    result = simulate(track, load_vehicle(), load_driver("paper:S1"), 60 / 3.6, duration=20.0,
                      log_dt=STEP)
    return result.log


def _driver_inputs(log) -> np.ndarray:
    names = {"delta": "delta_sw"}
    table = np.zeros(len(log["t"]), dtype=[("time", float), *((n, float)
                                                              for n in DRIVER_FMU_INPUTS)])
    table["time"] = log["t"] - log["t"][0]
    for name in DRIVER_FMU_INPUTS:
        table[name] = log[names.get(name, name)]
    return table


def test_driver_fmu_validates_and_reproduces_the_python_driver(tmp_path, driver_run):
    path = tmp_path / "driver.fmu"
    info = driver_fmu("paper:S1", path, step_size=STEP)
    assert validate_fmu(str(path)) == []
    assert info.names("input") == list(DRIVER_FMU_INPUTS)
    table = _driver_inputs(driver_run)
    out = fmpy.simulate_fmu(str(path), start_time=0.0, stop_time=table["time"][-1],
                            step_size=STEP, output_interval=STEP, input=table,
                            output=["gamma_d"])
    inputs = np.stack([table[name] for name in DRIVER_FMU_INPUTS], axis=1)
    expected = driver_reference("paper:S1", inputs, STEP)
    np.testing.assert_allclose(out["gamma_d"][1:], expected[:len(out) - 1], rtol=0, atol=1e-9)
    # Independent of the packaging: the open-loop driver on the logged inputs (held for
    # 10 ms) follows the closed-loop simulator's driver torque closely.
    logged = driver_run["gamma_d"][1:len(out)]
    assert np.sqrt(np.mean((out["gamma_d"][1:] - logged) ** 2)) < 0.05 * np.sqrt(
        np.mean(logged**2))


def test_driver_fmu_parameters_are_the_identified_values_described_by_the_table(tmp_path):
    path = tmp_path / "s4.fmu"
    driver_fmu("paper:S4", path)
    description = fmpy.read_model_description(str(path))
    parameters = {v.name: v for v in description.modelVariables if v.causality == "parameter"}
    s4 = load_driver("paper:S4")
    assert all(float(parameters[name].start) == getattr(s4, name) for name in s4.names())
    # The descriptions and units are those of the parameter table, for all eight.
    assert set(DRIVER_PARAMETERS) <= set(parameters) and len(DRIVER_PARAMETERS) == 8
    for name, spec in DRIVER_PARAMETERS.items():
        assert parameters[name].description == spec.description, name
        assert parameters[name].unit == (None if spec.unit == "-"
                                         else spec.unit.replace("·", ".")), name
    # Kr scales with the speed (the internal model), Kt acts on the angle (the reflex).
    assert "internal-model" in parameters["Kr"].description
    assert "stretch-reflex" in parameters["Kt"].description


def test_the_docs_fmpy_snippet_runs(tmp_path, monkeypatch, capsys):
    """The five fmpy lines of docs/c-export.md, on a driver FMU written as the page says."""
    import re
    from pathlib import Path

    page = (Path(__file__).resolve().parent.parent / "docs" / "c-export.md").read_text()
    snippet = re.search(r"```python\n(import numpy as np\nfrom fmpy.*?)```", page, re.S)
    assert snippet is not None and len(snippet.group(1).strip().splitlines()) == 5
    driver_fmu("paper:S1", tmp_path / "driver.fmu")
    monkeypatch.chdir(tmp_path)
    exec(compile(snippet.group(1), "c-export.md", "exec"), {})
    printed = capsys.readouterr().out
    gamma_d = float(re.findall(r"[-+0-9.e]+", printed)[-1])
    # Kp·theta_far drives a steady torque to the left; no steering and no road torque.
    assert 0.1 < gamma_d < 5.0


# ------------------------------------------------------------------ hostile callers

def _slave(path):
    """A low-level fmpy instance of the FMU at ``path``, and its value references."""
    from fmpy.fmi2 import FMU2Slave

    description = fmpy.read_model_description(str(path))
    unzipped = fmpy.extract(str(path))
    slave = FMU2Slave(guid=description.guid, unzipDirectory=unzipped,
                      modelIdentifier=description.coSimulation.modelIdentifier,
                      instanceName="hostile")
    slave.instantiate()
    refs = {v.name: v.valueReference for v in description.modelVariables}
    return slave, refs, description, unzipped


def _free(slave, unzipped):
    slave.freeInstance()
    shutil.rmtree(unzipped, ignore_errors=True)


def test_controller_fmu_recovers_after_one_absurd_communication_point(controller):
    from fmpy.fmi1 import FMICallException

    info, fmu = controller
    table = _controller_inputs(info.reference)
    names = table.dtype.names[1:]
    slave, refs, _, unzipped = _slave(fmu.path)
    try:
        slave.setupExperiment(startTime=0.0)
        slave.enterInitializationMode()
        slave.exitInitializationMode()
        statuses = []
        for k in range(60):
            slave.setReal([refs[n] for n in names], [float(table[n][k]) for n in names])
            t = float(table["time"][k])
            if k == 20:
                # A non-finite point is refused with fmi2Error, and changes nothing ...
                for bad in (np.inf, np.nan):
                    with pytest.raises(FMICallException) as refused:
                        slave.doStep(bad, 0.04)
                    assert refused.value.status == 3
                # ... a finite absurd one is the controller's to reject (its clock check).
                slave.doStep(t + 1e6, 0.04)
            else:
                slave.doStep(t, 0.04)
            statuses.append(slave.getInteger([refs["qp_status"], refs["fallback"]]))
        slave.terminate()
    finally:
        _free(slave, unzipped)
    qp_status, fallback = np.array(statuses).T
    assert np.all(info.reference.qp_status[:60] == 1)  # nothing else disturbs this stretch
    assert qp_status[20] == 0 and fallback[20] == 1  # the absurd sample, held on the plan
    solved = np.flatnonzero(qp_status[21:] == 1)
    assert solved.size and solved[0] < 10  # back to solved steps within 10 steps
    np.testing.assert_array_equal(qp_status[31:], 1)
    np.testing.assert_array_equal(fallback[31:], 0)


def test_controller_fmu_refuses_out_of_range_parameters(controller):
    from fmpy.fmi1 import FMICallException

    from mpc_share.road import LANE_WIDTH_RANGE

    _, fmu = controller
    slave, refs, description, unzipped = _slave(fmu.path)
    declared = {v.name: (float(v.min), float(v.max)) for v in description.modelVariables
                if v.causality == "parameter"}
    assert declared["lane_width"] == LANE_WIDTH_RANGE
    assert declared["gamma_a_limit"] == (0.0, SMALL.limits.gamma_a_max)
    try:
        slave.setupExperiment(startTime=0.0)
        slave.enterInitializationMode()
        for name, value in (("lane_width", np.nan), ("lane_width", 100.0),
                            ("lane_width", 0.5), ("gamma_a_limit", SMALL.limits.gamma_a_max * 2),
                            ("gamma_a_limit", -1.0)):
            before = slave.getReal([refs[name]])
            with pytest.raises(FMICallException) as refused:
                slave.setReal([refs[name]], [value])
            assert refused.value.status == 3
            assert slave.getReal([refs[name]]) == before
        slave.setReal([refs["lane_width"]], [3.0])  # inside the range: taken
        assert slave.getReal([refs["lane_width"]]) == [3.0]
        slave.exitInitializationMode()
        slave.terminate()
    finally:
        _free(slave, unzipped)


@pytest.fixture(scope="module")
def driver_s1(tmp_path_factory):
    path = tmp_path_factory.mktemp("driver") / "s1.fmu"
    return driver_fmu("paper:S1", path, step_size=STEP)


def test_driver_fmu_declares_the_parameter_ranges(driver_s1):
    from mpc_share.codegen._fmu import INTEGRATION_STEP_RANGE
    from mpc_share.params import DRIVER_PARAMETERS

    description = fmpy.read_model_description(str(driver_s1.path))
    declared = {v.name: (float(v.min), float(v.max)) for v in description.modelVariables
                if v.causality == "parameter"}
    for name, spec in DRIVER_PARAMETERS.items():
        assert declared[name] == spec.bounds  # S1 lies within the identification bounds
    assert declared["integration_step"] == INTEGRATION_STEP_RANGE


_DRIVE = {"theta_far": 0.02, "theta_near": 0.005, "v": 20.0}  # a steady left bend


@pytest.mark.parametrize(("name", "value"), [
    ("integration_step", np.inf), ("integration_step", 1e300),
    ("integration_step", 1e-300), ("integration_step", np.nan), ("integration_step", 0.0),
    ("Kp", -5.0), ("T_N", 0.0), ("Kc", np.nan), ("tau_p", 1e9)])
def test_driver_fmu_refuses_out_of_range_parameters(driver_s1, name, value):
    from fmpy.fmi1 import FMICallException

    slave, refs, description, unzipped = _slave(driver_s1.path)
    start = {v.name: float(v.start) for v in description.modelVariables}
    try:
        slave.setupExperiment(startTime=0.0)
        slave.enterInitializationMode()
        with pytest.raises(FMICallException) as refused:
            slave.setReal([refs[name]], [value])
        assert refused.value.status == 3  # fmi2Error
        assert slave.getReal([refs[name]]) == [start[name]]  # nothing was stored
        slave.exitInitializationMode()
        slave.setReal([refs[n] for n in _DRIVE], list(_DRIVE.values()))
        for k in range(10):
            slave.doStep(k * STEP, STEP)
        gamma_d = slave.getReal([refs["gamma_d"]])[0]
        slave.terminate()
    finally:
        _free(slave, unzipped)
    inputs = np.zeros((10, len(DRIVER_FMU_INPUTS)))
    for n, value_ in _DRIVE.items():
        inputs[:, DRIVER_FMU_INPUTS.index(n)] = value_
    # The FMU runs on as if the bad value had never been offered.
    assert gamma_d == pytest.approx(driver_reference("paper:S1", inputs, STEP)[-1], abs=1e-12)


def test_driver_fmu_refuses_a_bad_start_value_through_simulate_fmu(driver_s1):
    with pytest.raises(Exception, match="fmi2SetReal"):
        fmpy.simulate_fmu(str(driver_s1.path), stop_time=0.1, start_values={"Kp": -5.0})


def test_driver_fmu_bounds_the_work_of_a_huge_step(driver_s1):
    from fmpy.fmi1 import FMICallException
    from fmpy.fmi2 import fmi2LastSuccessfulTime

    from mpc_share.codegen._fmu import DEFAULT_INTEGRATION_STEP, MAX_SUBSTEPS

    slave, refs, _, unzipped = _slave(driver_s1.path)
    try:
        slave.setupExperiment(startTime=0.0)
        slave.enterInitializationMode()
        slave.exitInitializationMode()
        slave.setReal([refs[n] for n in _DRIVE], list(_DRIVE.values()))
        with pytest.raises(FMICallException) as partial:
            slave.doStep(0.0, 1e5)
        assert partial.value.status == 2  # fmi2Discard: ended early
        reached = slave.getRealStatus(fmi2LastSuccessfulTime)
        after_partial = slave.getReal([refs["gamma_d"]])[0]
        slave.doStep(reached, STEP)  # and it goes on from there
        gamma_d = slave.getReal([refs["gamma_d"]])[0]
        slave.terminate()
    finally:
        _free(slave, unzipped)
    assert reached == pytest.approx(MAX_SUBSTEPS * DEFAULT_INTEGRATION_STEP, rel=1e-12)
    # The partial step integrated those 100 s in 1 ms sub-steps (not one giant sub-step):
    # the Python driver over the same 100 s; the torque is steady by then.
    u = np.zeros(len(DRIVER_FMU_INPUTS))
    for n, value in _DRIVE.items():
        u[DRIVER_FMU_INPUTS.index(n)] = value
    steady = driver_reference("paper:S1", np.array([u] * 100), 1.0)[-1]
    assert after_partial == pytest.approx(steady, abs=1e-9)
    assert gamma_d == pytest.approx(steady, abs=1e-9)
