"""``SharedControlMPC(backend="c")``: the generated C step called from Python.

Every control step of a closed-loop run (the Python controller assisting) is handed to a
C-backend controller too, faults included (dropouts, a NaN arc length, an implausible
speed, a clock jump, a long dropout that exhausts the plan); torques must agree within
the export's ``make check`` bound, statuses, iterations and fallbacks exactly. Each new
set of settings compiles a library (about half a minute), so the variants are ``slow``.
"""

import gc
import math

import numpy as np
import pytest

from mpc_share._compiled import c_compiler
from mpc_share.cli import main
from mpc_share.codegen import DOUBLE_TOLERANCE
from mpc_share.mpc import (
    FALLBACK,
    NO_QP,
    CBackendUnavailable,
    MPCSettings,
    SharedControlMPC,
    build_assist,
    set_default_mpc_backend,
    step_provenance,
)
from mpc_share.params import load_driver, load_vehicle
from mpc_share.road import load_track
from mpc_share.sim import simulate
from tests import _tiers as tiers

needs_cc = tiers.needs_cc(c_compiler() is None, "needs a C compiler")



@pytest.fixture(autouse=True)
def _default_backend():
    """The CLI sets the process-wide default backend: back to ``auto`` after each test."""
    yield
    set_default_mpc_backend("auto")


# Control step -> the fault injected into the measurement (and time) handed over.
FAULTS = {40: {"theta_near": math.nan}, 41: {"theta_near": math.nan},
          90: {"s": math.nan}, 130: {"v": 500.0}, 170: {"t_offset": 5.0},
          **{k: {"gamma_s": math.inf} for k in range(250, 310)}}


class _Tee:
    """The Python controller assists; the twins see the very same samples."""

    def __init__(self, python, twins):
        self.python, self.twins = python, twins
        self.period = python.period
        self.steps = 0
        self.rows = []  # per step: (python result, twin results)

    def step(self, t, measurement):
        fault = FAULTS.get(self.steps, {})
        m = {**measurement, **{k: v for k, v in fault.items() if k != "t_offset"}}
        t = t + fault.get("t_offset", 0.0)
        self.steps += 1
        ref = self.python.solve(t, m)
        self.rows.append((ref, [twin.solve(t, dict(m)) for twin in self.twins]))
        return ref.gamma_a


def _check(rows):
    ref = np.array([[r.gamma_a, r.qp_status, r.qp_iter, r.fallback] for r, _ in rows])
    for i in range(len(rows[0][1])):
        got = np.array([[c[i].gamma_a, c[i].qp_status, c[i].qp_iter, c[i].fallback]
                        for _, c in rows])
        assert np.max(np.abs(got[:, 0] - ref[:, 0])) <= DOUBLE_TOLERANCE
        np.testing.assert_array_equal(got[:, 1:], ref[:, 1:])
    return ref


def _setup(settings=None, mode="partner"):
    track, vehicle = load_track("meander"), load_vehicle()
    driver = load_driver("paper:S1")
    make = lambda backend: SharedControlMPC(mode, track=track, vehicle=vehicle,  # noqa: E731
                                            driver=driver, settings=settings, backend=backend)
    return track, vehicle, driver, make


def _run(settings=None, mode="partner", duration=14.0):
    track, vehicle, driver, make = _setup(settings, mode)
    tee = _Tee(make("python"), [make("c")])
    simulate(track, vehicle, driver, 20.0, duration=duration, assist=tee)
    return _check(tee.rows)


@needs_cc
def test_c_backend_matches_python_step_with_faults():
    ref = _run()
    # The faults were exercised: rejected samples, plan fallbacks, the plan exhausted.
    status, fallback = ref[:, 1], ref[:, 3]
    assert np.sum(status == NO_QP) >= 60
    assert np.sum(fallback == FALLBACK["plan"]) >= 40
    assert np.sum(fallback == FALLBACK["zero"]) >= 5
    assert np.sum(status == 1) > 200
    # The torque really moved (the assist was active, not identically zero).
    assert np.max(np.abs(ref[:, 0])) > 0.5


@needs_cc
def test_two_c_controllers_in_one_process_keep_their_own_state():
    track, vehicle, driver, make = _setup()
    first = make("c")
    tee = _Tee(make("python"), [first])
    simulate(track, vehicle, driver, 20.0, duration=3.0, assist=tee)
    # A second controller, interleaved with the first one on another run (speed 25 m/s):
    # each must still match its own Python twin step by step.
    second_py, second = make("python"), make("c")
    tee2 = _Tee(second_py, [second])
    tee.steps = tee2.steps = 1000  # beyond the faults
    tee.rows, tee2.rows = [], []

    class Both:
        def __init__(self, a, b):
            self.a, self.b, self.period = a, b, a.period

        def step(self, t, m):
            self.a.step(t, m)
            return self.b.step(t, {**m, "delta": m["delta"] + 0.01})

    simulate(track, vehicle, driver, 25.0, duration=3.0, assist=Both(tee, tee2))
    _check(tee.rows)
    _check(tee2.rows)
    # A controller dropped and another one made: the reused image starts afresh.
    del first, tee, second, tee2
    gc.collect()
    third = make("c")
    tee3 = _Tee(make("python"), [third])
    simulate(track, vehicle, driver, 20.0, duration=3.0, assist=tee3)
    _check(tee3.rows)
    third.reset()
    assert third.solve(0.0, {"v": 20.0}).qp_status == NO_QP  # missing values rejected


@needs_cc
@pytest.mark.slow
@pytest.mark.parametrize("mode, far_preview, solver", [("disturbance", "held", "daqp"),
                                                       ("partner", "linear", "daqp"),
                                                       ("partner", "tangent", "osqp")])
def test_c_backend_matches_python_in_other_modes_and_previews(mode, far_preview, solver):
    settings = MPCSettings(far_preview=far_preview, horizon=20)
    settings = settings.replace(qp=settings.qp.replace(solver=solver))
    _run(settings, mode=mode, duration=12.0)


def test_c_backend_refused_for_adaptive_and_without_compiler(monkeypatch):
    track, vehicle, driver = load_track("meander"), load_vehicle(), load_driver("paper:S1")
    with pytest.raises(ValueError, match="adaptive"):
        build_assist("mpc-adaptive", track=track, vehicle=vehicle, driver=driver,
                     mpc_backend="c")
    adaptive = build_assist("mpc-adaptive", track=track, vehicle=vehicle, driver=driver,
                            mpc_backend="auto")
    assert adaptive.backend == "python"
    assert "adaptive mode has no C step" in step_provenance(adaptive)
    with pytest.raises(ValueError, match="backend must be one of"):
        SharedControlMPC("partner", track=track, vehicle=vehicle, driver=driver,
                         backend="fortran")
    monkeypatch.setenv("MPC_SHARE_NO_COMPILE", "1")
    with pytest.raises(CBackendUnavailable):
        SharedControlMPC("partner", track=track, vehicle=vehicle, driver=driver, backend="c")
    auto = build_assist("mpc-partner", track=track, vehicle=vehicle, driver=driver,
                        mpc_backend="auto")
    assert auto.backend == "python"


@needs_cc
def test_cli_says_where_the_step_runs(capsys):
    assert main(["simulate", "--assist", "mpc-partner", "--duration", "2",
                 "--mpc-backend", "c"]) in (0, None)
    assert "controller step: generated C (cached)" in capsys.readouterr().err
    # Compiled now: auto takes it even for a run too short to pay for compiling it.
    assert main(["simulate", "--assist", "mpc-partner", "--duration", "2"]) in (0, None)
    assert "controller step: generated C (cached)" in capsys.readouterr().err
    assert main(["simulate", "--assist", "mpc-partner", "--duration", "2",
                 "--mpc-backend", "python"]) in (0, None)
    assert "controller step: Python" in capsys.readouterr().err
    assert main(["simulate", "--assist", "mpc-adaptive", "--mpc-backend", "c",
                 "--duration", "2"]) == 2
    assert "no C step" in capsys.readouterr().err


@needs_cc
def test_sweep_auto_keeps_python_for_one_run_per_driver(tmp_path, capsys):
    plan = tmp_path / "plan.toml"
    plan.write_text('drivers = ["paper:S1", "paper:S2"]\ntracks = ["meander"]\n'
                    'speeds_kmh = [60]\nmodes = ["mpc-partner"]\nduration = 2\n')
    assert main(["sweep", str(plan), "--out", str(tmp_path / "out"), "--no-plot"]) == 0
    err = capsys.readouterr().err
    assert "controller step: Python (auto: 1.0 run(s) per driver and mode" in err


@needs_cc
def test_auto_compiles_the_c_step_only_where_it_pays():
    """``auto`` compiles a controller's C step for a long run, takes a compiled one for any
    run, and keeps the Python step (saying why) for a short run of a new controller."""
    import uuid

    from mpc_share.mpc import AUTO_C_MIN_STEPS, build_assist, step_provenance

    # A driver no earlier run compiled: its Kp differs in the 9th digit on every run.
    kp = 3.32 + (uuid.uuid4().int % 10**6) * 1e-9
    setup = dict(track=load_track("meander"), vehicle=load_vehicle(),
                 driver=load_driver("paper:S1").replace(Kp=kp))
    short = build_assist("mpc-partner", **setup, control_steps=100)
    assert short.backend == "python"
    assert "not compiled yet" in step_provenance(short)
    long = build_assist("mpc-partner", **setup, control_steps=AUTO_C_MIN_STEPS)
    assert long.backend == "c" and step_provenance(long).endswith("generated C (cached)")
    again = build_assist("mpc-partner", **setup, control_steps=100)
    assert again.backend == "c"
