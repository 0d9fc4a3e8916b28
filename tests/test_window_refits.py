"""The window refits of the adequacy check, warm-started from the whole-log fit and solved
concurrently in forked processes, give the estimates of the plain way: each window solved
one after another from the data-initialised start."""

import numpy as np
import pytest

import mpc_share._forked as forked
import mpc_share.identification._identify as identify_module
import mpc_share.identification._shooting as shooting
from mpc_share.identification import identify
from mpc_share.identification._adequacy import N_WINDOWS, window_check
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
    problem, estimate, free, estimates, bounds, deadline, nodes = captured
    assert nodes is not None
    # Threads other tests left behind would make the refits go one after another.
    monkeypatch.setattr(forked.threading, "active_count", lambda: 1)
    calls = []
    original = shooting.run_forked
    monkeypatch.setattr(shooting, "run_forked", lambda tasks: calls.append(len(tasks))
                        or original(tasks))
    fast, _ = window_check(problem, estimate, free, estimates, bounds, None, nodes)
    if shooting.solver_threads() > 1 and forked.can_fork():
        assert calls == [N_WINDOWS]  # the windows went to forked processes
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
