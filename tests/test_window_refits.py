"""The window refits of the adequacy check, warm-started from the whole-log fit and solved
concurrently in forked processes, give the estimates of the plain way: each window solved
one after another from the data-initialised start. Each window weighs by its share of the
information: a window of weaker steering holds less."""

import math
from dataclasses import replace

import numpy as np
import pytest

import mpc_share._forked as forked
import mpc_share.identification._identify as identify_module
import mpc_share.identification._shooting as shooting
from mpc_share.identification import identify
from mpc_share.identification._adequacy import (
    N_WINDOWS,
    _information_shares,
    _spread,
    _t_quantile_975,
    _window_plan,
    window_check,
)
from mpc_share.identification._shooting import Segment
from mpc_share.params import DriverParams


@pytest.fixture(scope="module")
def captured(varying_log):
    """The arguments identify() gives the window check on 50 s of identification data."""
    seen = {}
    original = identify_module.window_check

    def spy(*args):
        seen["args"] = args
        return original(*args)

    identify_module.window_check = spy
    try:
        identify(varying_log, ident_range=(0.0, 50.0), valid_range=(50.0, 59.9))
    finally:
        identify_module.window_check = original
    return seen["args"]


def test_concurrent_warm_refits_match_sequential_cold_ones(captured, monkeypatch):
    problem, estimate, free, estimates, bounds, deadline, nodes, _ = captured
    assert nodes is not None
    # Threads other tests left behind would make the refits go one after another.
    monkeypatch.setattr(forked.threading, "active_count", lambda: 1)
    calls = []
    original = shooting.run_forked
    monkeypatch.setattr(shooting, "run_forked", lambda tasks: calls.append(len(tasks))
                        or original(tasks))
    fast, _ = window_check(problem, estimate, free, estimates, bounds, None, nodes)
    if shooting.solver_threads() > 1 and forked.can_fork():
        # The windows and their information shares went to the processes' queue.
        assert calls == [N_WINDOWS + 1]
    monkeypatch.setattr(shooting, "can_fork", lambda: False)
    plain, _ = window_check(problem, estimate, free, estimates, bounds, None, None)
    assert fast.windows == plain.windows
    for name in DriverParams.names():
        got, want = np.array(fast.estimates[name]), np.array(plain.estimates[name])
        assert got.size == N_WINDOWS
        if name == "tau_p":
            np.testing.assert_allclose(got, want, atol=1e-4)
        else:
            np.testing.assert_allclose(got, want, rtol=1e-3)
        assert not np.allclose(got, estimate[DriverParams.names().index(name)], rtol=1e-9)
    assert fast.widened == plain.widened


def _segment(kind: str, t0: float, seconds: float, warm_up: int = 0) -> Segment:
    n = int(round(seconds * 100)) + warm_up
    t = t0 + 0.01 * np.arange(-warm_up, n - warm_up)
    return Segment(kind, 0, t, np.zeros((4, n)), np.zeros((2, n)), np.zeros(n),
                   scored_from=warm_up)


def _sizes(plan) -> list[int]:
    return [sum(p.t.size for p in part) for part in plan.parts]


def test_window_plan_adds_windows_of_the_validation_data():
    # 60 s + 60 s (its 5 s warm-up not counted): three windows of 20 s of each, tested as
    # the identification windows and as all six.
    long_ident = [_segment("identification", 0.0, 60.0)]
    plan = _window_plan(long_ident, [_segment("validation", 60.0, 60.0, 500)], 0.01)
    assert _sizes(plan) == [2000] * 6 and plan.shares == pytest.approx([1 / 3] * 6)
    assert plan.groups == [[0, 1, 2], [0, 1, 2, 3, 4, 5]]
    assert plan.parts[3][0].t[0] == pytest.approx(60.0) and plan.parts[3][0].scored_from == 0
    # 60 s + 25 s: one more window, of all 25 s.
    plan = _window_plan(long_ident, [_segment("validation", 60.0, 25.0)], 0.01)
    assert _sizes(plan) == [2000] * 3 + [2500] and plan.groups[1] == [0, 1, 2, 3]
    assert plan.shares[3] == pytest.approx(2500 / 6000)
    # A validation range inside the identification range would count its samples twice:
    # the identification windows alone.
    plan = _window_plan(long_ident, [_segment("validation", 30.0, 20.0)], 0.01)
    assert _sizes(plan) == [2000] * 3 and plan.groups == [[0, 1, 2]]


def test_window_plan_pools_the_validation_data_of_a_short_log():
    # 20 s + 20 s (its 3 s warm-up not counted): two windows of 20 s, each as large as
    # the identification data.
    short = [_segment("identification", 0.0, 20.0)]
    plan = _window_plan(short, [_segment("validation", 20.0, 20.0, 300)], 0.01)
    assert _sizes(plan) == [2000, 2000] and plan.shares == pytest.approx([1.0, 1.0])
    assert plan.parts[1][0].t[0] == pytest.approx(20.0) and plan.parts[1][0].scored_from == 0
    assert plan.groups == [[0, 1]]
    # 30 s + 30 s: three windows of 20 s, two thirds of the identification data each.
    plan = _window_plan([_segment("identification", 0.0, 30.0)],
                        [_segment("validation", 30.0, 30.0)], 0.01)
    assert _sizes(plan) == [2000] * 3 and plan.shares == pytest.approx([2 / 3] * 3)
    # 10 s + 10 s: nothing to compare.
    assert _window_plan([_segment("identification", 0.0, 10.0)],
                        [_segment("validation", 10.0, 10.0)], 0.01) is None
    assert _window_plan(short, [], 0.01) is None


def test_spread_is_the_weighted_chi2_of_the_windows():
    # Equal shares: the ratio is the windows' standard deviation over σ/√q.
    values, shares = np.array([1.0, 2.0, 4.0]), np.full(3, 1 / 3)
    ratio, p, std, reach = _spread(values, shares, 0.25)
    assert ratio == pytest.approx(np.std(values, ddof=1) * math.sqrt(1 / 3) / 0.25)
    assert p == pytest.approx(math.exp(-ratio ** 2))  # χ²(2): exp(−x/2), x = 2·ratio²
    assert std == pytest.approx(ratio * 0.25) and reach == pytest.approx(4.302652730 * std)
    # A window with twice the data counts twice: unequal shares weight the mean and the
    # squares; windows that agree within σ/√q are not widened.
    ratio, _, std, reach = _spread(np.array([0.0, 3.0]), np.array([2 / 3, 1 / 3]), 1.0)
    assert ratio == pytest.approx(math.sqrt(2 / 3 * 1.0 + 1 / 3 * 4.0))
    assert std == 0.0 and reach == 0.0
    assert _t_quantile_975(2) == pytest.approx(4.302652730) and \
        _t_quantile_975(12) == pytest.approx(2.178812830)


def test_a_window_of_weaker_steering_holds_a_smaller_share(captured):
    """The same windows with the visual angles of the first at a fifth: its share of the
    information on the gains falls to about a twenty-fifth (a gain's sensitivity is its
    input), the others keep their proportions; on the drive as it is, the shares are
    near the sample shares."""
    problem, estimate, *_ = captured
    plan = _window_plan(problem.segments, (), problem.dt)
    names = ["Kp", "Kc", "T_N"]
    even = _information_shares(problem, estimate, plan, names)
    assert even.shape == (N_WINDOWS, 3)
    assert np.sum(even, axis=0) == pytest.approx([sum(plan.shares)] * 3)
    assert np.all((even > 0.5 * np.array(plan.shares)[:, None])
                  & (even < 2.0 * np.array(plan.shares)[:, None]))
    rows = [problem.model.inputs.index(c) for c in ("theta_near", "theta_far")]
    weak = []
    for piece in plan.parts[0]:
        inputs = piece.inputs.copy()
        inputs[rows] *= 0.2
        weak.append(replace(piece, inputs=inputs))
    weaker = _information_shares(problem, estimate, replace(plan, parts=[weak] + plan.parts[1:]),
                                 names)
    kp = names.index("Kp")
    relative = (weaker[0, kp] / weaker[1, kp]) / (even[0, kp] / even[1, kp])
    assert 0.02 < relative < 0.08
    assert weaker[2] / weaker[1] == pytest.approx(even[2] / even[1], rel=1e-9)


def test_a_short_log_is_cross_checked_on_its_validation_data(varying_log):
    # 20 s to identify and 20 s to validate: too short for windows of the identification
    # data alone, two windows over both.
    result = identify(varying_log, ident_range=(0.0, 20.0), valid_range=(20.0, 40.0))
    windows = result.data["adequacy"]["windows"]
    assert windows is not None
    (a0, a1), (b0, b1) = windows["windows_s"]
    assert a0 == pytest.approx(0.0, abs=0.02) and a1 == pytest.approx(20.0, abs=0.02)
    assert b0 == pytest.approx(20.0, abs=0.02) and b1 == pytest.approx(40.0, abs=0.02)
    assert all(len(v) == 2 for v in windows["estimates"].values())
    # Where they were widened the intervals hold both windows' estimates.
    for name in windows["widened"]:
        low, high = result.params[name].ci95
        assert all(low <= v <= high for v in windows["estimates"][name]), name
