"""The native loop of an assisted run against the Python loop it replaces.

With the controller's generated C step, the simulator runs regular control periods in a
small C loop (sensors, controller step, integration); everything else stays in Python.
The truth is the Python loop on the very same controller (its ``native_step`` withheld):
the logs, the streamed rows, the progress reports and the controller's final state must
be equal to the last bit, with events that cut the periods (a distraction that starts
between two control instants), windows moved along a long road, a varying speed (the
C step re-discretises), a human variant with the exact delay line, and a run that loses
the road (the same error).
"""

import numpy as np
import pytest

from mpc_share._compiled import c_compiler
from mpc_share.mpc import MPCSettings, SharedControlMPC, build_assist
from mpc_share.params import HumanVariant, load_driver, load_vehicle
from mpc_share.road import load_track
from mpc_share.sim import Distraction, Gust, HandsOff, simulate
from mpc_share.sim import _native_loop as native_loop
from tests import _tiers as tiers

needs_cc = tiers.needs_cc(c_compiler() is None, "needs a C compiler")

VEHICLE = load_vehicle()


def _controller(track, *, native: bool, settings=None, mode="mpc-partner"):
    controller = build_assist(mode, track=track, vehicle=VEHICLE,
                              driver=load_driver("paper:S1"), settings=settings,
                              mpc_backend="c")
    if not native:
        controller.native_step = lambda: None  # the Python loop, the same C step
    return controller


def _run(track, human, speed, *, native, settings=None, **options):
    controller = _controller(track, native=native, settings=settings)
    reports, streamed = [], []
    result = simulate(track, VEHICLE, human, speed, assist=controller,
                      progress=reports.append, on_rows=streamed.append, **options)
    state = (controller.gamma_a, controller.last.qp_status, controller.last.qp_iter,
             controller.last.fallback, controller._v_model)
    return result, reports, streamed, state


def _assert_same(native, python):
    (result_n, reports_n, streamed_n, state_n), (result_p, reports_p, streamed_p, state_p) = \
        native, python
    log_n, log_p = result_n.log, result_p.log
    assert list(log_n) == list(log_p)
    for name in log_n:
        if name == "qp_solve_us":  # a clock reading
            assert np.all(log_n[name][np.isfinite(log_n[name])] >= 0)
            continue
        np.testing.assert_array_equal(log_n[name], log_p[name], err_msg=name)
    assert result_n.metrics == result_p.metrics
    assert reports_n == reports_p
    assert [len(rows["t"]) for rows in streamed_n] == [len(rows["t"]) for rows in streamed_p]
    assert state_n == state_p


@pytest.fixture
def count_native(monkeypatch):
    """Periods the native loop ran, per run."""
    ran = []
    original = native_loop.NativeLoop.run

    def run(self, a, n):
        done, why = original(self, a, n)
        ran.append(done)
        return done, why

    monkeypatch.setattr(native_loop.NativeLoop, "run", run)
    return ran


@needs_cc
def test_native_loop_equals_the_python_loop_with_events_and_a_varying_speed(count_native):
    track = load_track("meander")
    t = np.linspace(0.0, 120.0, 121)
    speed = (t, 16.0 + 3.0 * np.sin(t / 9.0))  # re-discretised along the way
    events = dict(duration=70.0, distractions=[Distraction(10.013, 2.0)],
                  gusts=[Gust(30.0, 2.0, 900.0)], hands_off=[HandsOff(45.0, 1.5)],
                  motor_noise=0.3, seed=3)
    native = _run(track, load_driver("paper:S1"), speed, native=True, **events)
    periods = native[0].info["sim_s"] / 0.04
    assert sum(count_native) > 0.95 * periods  # nearly all in native code
    count_native.clear()
    python = _run(track, load_driver("paper:S1"), speed, native=False, **events)
    assert sum(count_native) == 0
    _assert_same(native, python)
    # What was compared moved: the assist acted, the speed changed the model.
    assert np.max(np.abs(native[0].log["gamma_a"])) > 0.3
    assert len(native[2]) >= 3  # the rows streamed in several batches


@needs_cc
def test_native_loop_carries_the_delay_line_of_a_variant():
    track = load_track("meander")
    human = HumanVariant(load_driver("paper:S1"), 2, 0.06, reaction_delay=0.15)
    native = _run(track, human, 18.0, native=True, duration=30.0)
    python = _run(track, human, 18.0, native=False, duration=30.0)
    _assert_same(native, python)


@needs_cc
def test_native_loop_fails_as_the_python_loop_does():
    track = load_track("meander")
    errors = []
    for native in (True, False):
        with pytest.raises(FloatingPointError) as caught:
            _run(track, load_driver("paper:S1"), 20.0, native=native, duration=40.0,
                 gusts=[Gust(5.0, 30.0, 20000.0)], hands_off=[HandsOff(4.0, 40.0)])
        errors.append(str(caught.value))
    assert errors[0] == errors[1]


@needs_cc
@pytest.mark.parametrize("case", ["linear preview", "python step", "adaptive"])
def test_no_native_step_where_the_python_side_does_more(case):
    track = load_track("meander")
    if case == "linear preview":
        controller = _controller(track, native=True,
                                 settings=MPCSettings(far_preview="linear"))
    elif case == "python step":
        controller = SharedControlMPC("partner", track=track, vehicle=VEHICLE,
                                      driver=load_driver("paper:S1"), backend="python")
    else:
        controller = build_assist("mpc-adaptive", track=track, vehicle=VEHICLE,
                                  driver=load_driver("paper:S1"), mpc_backend="python")
    assert controller.native_step() is None
    assert _controller(track, native=True).native_step() is not None
