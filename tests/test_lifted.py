"""The lifted Gauss–Newton solver against IPOPT on the same multiple-shooting NLP, and
the compiled pieces under it against plain evaluations.

IPOPT is the independent truth: from the start identify() gives a solve, both must reach
the same optimum (parameters, node states, objective), on one segment and on several
(dropouts), with both outputs and the torque alone, with parameters fixed. The lifted
path must also be the one that ran: a fast path that always fell back would pass the
first check and defeat its purpose.
"""

import numpy as np
import pytest

import mpc_share.identification._recursions as recursions
import mpc_share.identification._shooting as shooting
from mpc_share.identification import identify
from mpc_share.identification._model import SampleMap, build_ident_model, mapped, model_params
from mpc_share.identification._shooting import ALGORITHMS, MultipleShooting, solver_set
from mpc_share.params import DriverParams, load_vehicle

NAMES = DriverParams.names()


def _with_dropouts(log: dict) -> dict:
    """``log`` with three short dropouts of the torque: four segments."""
    out = {k: np.array(v, dtype=float) for k, v in log.items()}
    for start in (1200, 2500, 3900):
        out["gamma_d"][start:start + 15] = np.nan
    return out


CASES = {
    "one segment": ({}, False),
    "dropouts": ({}, True),
    "torque only": ({"outputs": "torque"}, False),
    "parameters fixed": ({"fix": {"T_N": 0.12, "Kr": 1.0}}, False),
}


@pytest.fixture(scope="module", params=list(CASES))
def main_solve(request, varying_log):
    """The main fit's problem and the arguments identify() solved it with."""
    options, dropouts = CASES[request.param]
    log = _with_dropouts(varying_log) if dropouts else varying_log
    seen = []
    original = MultipleShooting.solve

    def spy(self, *args, **kwargs):
        seen.append((self, args, kwargs))
        return original(self, *args, **kwargs)

    MultipleShooting.solve = spy
    try:
        identify(log, ident_range=(0.0, 50.0), valid_range=(50.0, 59.9), adequacy=False,
                 robust=False, **options)
    finally:
        MultipleShooting.solve = original
    problem, args, kwargs = seen[0]
    return request.param, problem, args, kwargs


def test_lifted_reaches_ipopts_optimum(main_solve):
    case, problem, args, kwargs = main_solve
    if case == "dropouts":
        assert len(problem.segments) >= 4
    with solver_set("ipopt"):
        want, want_nodes, want_info = problem.solve(*args, **kwargs)
    with solver_set("auto"):
        got, got_nodes, got_info = problem.solve(*args, **kwargs)
    assert want_info["success"] and got_info["success"]
    assert want_info["algorithm"] == ALGORITHMS["ipopt"]
    assert got_info["algorithm"] == ALGORITHMS["lifted"], "the lifted path fell back"
    free = [i for i in problem.free if i < len(NAMES)]
    tau = NAMES.index("tau_p")
    for i in free:
        if i == tau:
            assert abs(got[i] - want[i]) < 1e-6, NAMES[i]
        else:
            assert got[i] == pytest.approx(want[i], rel=1e-5), NAMES[i]
    assert got_info["objective"] == pytest.approx(want_info["objective"], rel=1e-7)
    scale = np.abs(want_nodes).max(axis=1, keepdims=True)
    assert np.max(np.abs(got_nodes - want_nodes) / scale) < 1e-5


def test_a_solve_that_cannot_converge_falls_back_to_ipopt(main_solve):
    _, problem, args, kwargs = main_solve
    driver0, lower, upper, progress, _, *rest = args
    with solver_set("auto"):
        # One iteration is not enough for the lifted method: IPOPT gets the solve.
        _, _, info = problem.solve(driver0, lower, upper, progress, 1, *rest, **kwargs)
    assert info["algorithm"] == ALGORITHMS["ipopt"]
    assert not info["success"]


def test_a_stalled_gauss_newton_search_is_rescued_by_quasi_newton(main_solve, monkeypatch):
    """Within the main fit (stall_rescue) a Gauss–Newton search that stalls (here: made to
    report its iteration limit) is searched again from the same start with the
    quasi-Newton Hessian, whose optimum is the Gauss–Newton one (the same NLP); a search
    that does not stall, or stalls outside the main fit, is not."""
    _, problem, args, kwargs = main_solve
    # Limited-memory quasi-Newton needs more iterations than Gauss–Newton near an optimum.
    args = (*args[:4], 400, *args[5:])
    kwargs = {k: v for k, v in kwargs.items() if k != "rescue"}
    original = MultipleShooting._ipopt_solve
    calls, stall = [], [False]

    def spy(self, *a, quasi_newton=False, **k):
        calls.append(quasi_newton)
        x, info = original(self, *a, quasi_newton=quasi_newton, **k)
        if stall[0] and not quasi_newton:
            info = {**info, "status": "Maximum_Iterations_Exceeded", "success": False}
        return x, info

    monkeypatch.setattr(MultipleShooting, "_ipopt_solve", spy)
    with solver_set("ipopt"):
        want, want_nodes, want_info = problem.solve(*args, **kwargs)
        assert calls == [False]
        stall[0] = True
        problem.solve(*args, **kwargs)  # outside the main fit: no second search
        assert calls == [False, False]
        with shooting.stall_rescue():
            problem.solve(*args, **kwargs, rescue=False)  # the offsets' round: none either
            assert calls == [False, False, False]
            got, got_nodes, got_info = problem.solve(*args, **kwargs)
    assert calls == [False, False, False, False, True]
    assert want_info["success"] and got_info["success"], got_info
    assert want_info["algorithm"] == ALGORITHMS["ipopt"]
    assert got_info["algorithm"] == ALGORITHMS["quasi_newton"]
    tau = NAMES.index("tau_p")
    for i in [i for i in problem.free if i < len(NAMES)]:
        assert abs(got[i] - want[i]) < (1e-4 if i == tau else 1e-3 * abs(want[i])), NAMES[i]
    # The quasi-Newton search stops a little short of the Gauss–Newton one's tightness.
    assert got_info["objective"] == pytest.approx(want_info["objective"], rel=1e-4)


def test_identify_gives_the_same_driver_with_either_solver(varying_log):
    kwargs = {"ident_range": (0.0, 40.0), "valid_range": (40.0, 59.9)}
    fast = identify(varying_log, **kwargs)
    slow = identify(varying_log, solver="ipopt", **kwargs)
    assert fast.solver["algorithm"] == ALGORITHMS["lifted"]
    assert slow.solver["algorithm"] == ALGORITHMS["ipopt"]
    for name in NAMES:
        a, b = fast.params[name], slow.params[name]
        assert a.value == pytest.approx(b.value, rel=1e-4, abs=1e-6), name
        if b.std is not None:
            assert a.std == pytest.approx(b.std, rel=1e-3), name
    assert [w.code for w in fast.warnings] == [w.code for w in slow.warnings]


def test_an_unknown_solver_is_refused():
    with pytest.raises(ValueError, match="solver must be auto or ipopt"):
        identify({}, solver="newton")


def test_the_kernel_and_numpy_recursions_agree(monkeypatch):
    rng = np.random.default_rng(3)
    n, nx, n_params = 400, 5, 14
    a_t = 0.3 * rng.standard_normal((n - 1, nx, nx))
    b_t = rng.standard_normal((n - 1, n_params, nx))
    free = np.array([0, 2, 5, 7, 13])
    z_scale, p_scale = rng.uniform(0.5, 2.0, nx), rng.uniform(0.5, 2.0, free.size)
    gap = rng.standard_normal((n - 1, nx))
    gradient = rng.standard_normal((n, nx))
    compiled = recursions.forward(a_t, b_t, free, z_scale, p_scale, gap)
    lam = recursions.backward(compiled[1], gradient)
    monkeypatch.setattr(recursions, "_kernel", [None])  # no compiler: the numpy loops
    plain = recursions.forward(a_t, b_t, free, z_scale, p_scale, gap)
    np.testing.assert_allclose(compiled[0], plain[0], rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(compiled[1], plain[1], rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(lam, recursions.backward(plain[1], gradient), rtol=1e-12,
                               atol=1e-12)
    # The definition: M[k+1] = As[k] M[k] + [0, B~_k, g_k] with the scaled Jacobians.
    k = 17
    a_s = a_t[k].T * z_scale[None, :] / z_scale[:, None]
    b_s = b_t[k].T[:, free] * p_scale[None, :] / z_scale[:, None]
    want = a_s @ plain[0][k] + np.hstack([np.zeros((nx, nx)), b_s, gap[k][:, None]])
    np.testing.assert_allclose(plain[0][k + 1], want, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(lam[k - 1], gradient[k] + a_s.T @ lam[k], rtol=1e-12)


@pytest.fixture(scope="module")
def trajectory(varying_log):
    model = build_ident_model("both")
    inputs = np.vstack([np.asarray(varying_log[c], dtype=float) for c in model.inputs])
    driver = model_params(DriverParams().to_vector())
    vehicle = load_vehicle().to_vector()
    z0 = np.zeros(model.nx)
    z0[model.states.index("x1")] = inputs[model.inputs.index("theta_near"), 0]
    return model, inputs, driver, vehicle, z0


@pytest.mark.parametrize("n", [1, 2, 250, 251, 999, 4001])
def test_chunked_simulation_matches_step_by_step(trajectory, n):
    model, inputs, driver, vehicle, z0 = trajectory
    got = model.simulate(z0, inputs[:, :n], driver, vehicle, 0.01)
    want = np.empty((model.nx, n))
    want[:, 0] = z0
    for k in range(n - 1):
        want[:, k + 1] = np.array(model.step(want[:, k], inputs[:, k], inputs[:, k + 1],
                                             driver, vehicle, 0.01)).ravel()
    np.testing.assert_allclose(got, want, rtol=1e-13, atol=1e-13)


@pytest.mark.parametrize("n", [1, 499, 500, 501, 1700])
def test_a_chunked_map_matches_one_map_of_every_sample(trajectory, n):
    model, inputs, driver, vehicle, z0 = trajectory
    states = model.simulate(z0, inputs[:, :n + 1], driver, vehicle, 0.01)
    here, u0, u1 = states[:, :n], inputs[:, :n], inputs[:, 1:n + 1]
    got = SampleMap(model.step_jacobian)(n, here, u0, u1, driver, vehicle, np.array([0.01]))
    want = mapped(model.step_jacobian, n)(here, u0, u1, driver, vehicle, 0.01)
    for g, w in zip(got, want, strict=True):
        np.testing.assert_array_equal(g, np.array(w).ravel(order="F"))


def test_the_solver_choice_is_restored_after_the_block():
    assert shooting._solver == "auto"
    with solver_set("ipopt"):
        assert shooting._solver == "ipopt"
    assert shooting._solver == "auto"
    with pytest.raises(ValueError, match="solver must be one of"):
        with solver_set("bfgs"):
            pass
