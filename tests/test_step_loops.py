"""The condensed QP's Functions as MX loops (mpc_share.mpc._step_vectors, _step_matrices)
against the SX forms they replace, and the size of the C they generate."""

from __future__ import annotations

from pathlib import Path

import casadi as ca
import numpy as np
import pytest

from mpc_share.mpc import MPCSettings, build_adaptive_formulation
from mpc_share.mpc._formulation import OSQP_INFTY, build_formulation
from mpc_share.params import load_driver, load_vehicle

VEHICLE = load_vehicle()
S1, S4 = load_driver("paper:S1"), load_driver("paper:S4")
# Largest difference allowed, relative to the largest entry: the loops sum in another
# order than the SX graph (measured up to 1e-13 on the vectors, 6e-17 on the matrices).
RTOL = 1e-12

CASES = [
    ("partner", {}),
    ("partner", {"torque_moves": 0}),
    ("disturbance", {}),
    ("disturbance", {"forecast": "hold"}),
    ("disturbance", {"torque_moves": 7, "horizon": 20}),
]


def _random_step(rng: np.random.Generator, N: int) -> tuple:
    """``(x0, gamma_a_prev, rho, theta_far, y_max)``: a DVR state and road of plausible size."""
    x0 = rng.normal(size=9) * np.array([0.05, 0.1, 0.02, 0.05, 0.2, 1.0, 0.02, 0.5, 2.0])
    return (x0, rng.normal() * 2.0, rng.normal(size=N) * 2e-3, rng.normal(size=N) * 0.05,
            0.6 + rng.random())


def _assert_close(got: np.ndarray, ref: np.ndarray) -> None:
    finite = np.abs(ref) < OSQP_INFTY
    np.testing.assert_array_equal(np.abs(got) < OSQP_INFTY, finite)
    scale = np.abs(ref[finite]).max()
    np.testing.assert_allclose(got[finite], ref[finite], rtol=0, atol=RTOL * scale)


@pytest.mark.parametrize("mode,options", CASES)
def test_loops_equal_the_sx_form(mode, options):
    st = MPCSettings(**options)
    loops = build_formulation(mode, VEHICLE, S4, st)
    ref = build_formulation(mode, VEHICLE, S4, st, loops=False)
    assert isinstance(loops.qp_vectors, ca.Function) and loops.qp_vectors.is_a("MXFunction")
    assert ref.qp_vectors.is_a("SXFunction")
    np.testing.assert_array_equal(loops.P_pattern[1], ref.P_pattern[1])
    np.testing.assert_array_equal(loops.A_pattern[0], ref.A_pattern[0])
    rng = np.random.default_rng(3)
    for v in (st.v_min, 16.7, st.v_max):
        model = np.array(ref.model(v)).ravel()
        _assert_close(np.array(loops.model(v)).ravel(), model)
        for got, want in zip(loops.qp_matrices(model), ref.qp_matrices(model), strict=True):
            _assert_close(np.array(got).ravel(), np.array(want).ravel())
        for _ in range(3):
            step = _random_step(rng, st.horizon)
            for got, want in zip(loops.qp_vectors(*step, model), ref.qp_vectors(*step, model),
                                 strict=True):
                _assert_close(np.array(got).ravel(), np.array(want).ravel())


def test_adaptive_loops_equal_the_sx_form():
    """The engagement and the sharing factor in the model vector reach the loops."""
    loops = build_adaptive_formulation(VEHICLE, S1)
    ref = build_adaptive_formulation(VEHICLE, S1, loops=False)
    rng = np.random.default_rng(5)
    for engagement, share in ((1.0, 1.0), (0.3, 0.3), (0.0, 0.0), (1.0, 0.5)):
        model = np.array(ref.model(20.0, engagement, share, S4.to_vector())).ravel()
        for got, want in zip(loops.qp_matrices(model), ref.qp_matrices(model), strict=True):
            _assert_close(np.array(got).ravel(), np.array(want).ravel())
        step = _random_step(rng, loops.horizon)
        for got, want in zip(loops.qp_vectors(*step, model), ref.qp_vectors(*step, model),
                             strict=True):
            _assert_close(np.array(got).ravel(), np.array(want).ravel())


def test_every_step_data_entry_reaches_the_vectors():
    """A structural zero dropped in a loop would leave some input without effect."""
    f = build_formulation("disturbance", VEHICLE, S4, MPCSettings(torque_moves=0))
    jac = ca.Function("j", f.qp_vectors.mx_in(), [ca.jacobian(f.qp_vectors.mx_out(0),
                                                              ca.vertcat(*f.qp_vectors.mx_in()[:4]))])
    model = np.array(f.model(20.0)).ravel()
    step = _random_step(np.random.default_rng(1), f.horizon)
    J = np.array(jac(*step, model))
    ref = build_formulation("disturbance", VEHICLE, S4, MPCSettings(torque_moves=0), loops=False)
    jac_ref = ca.Function("j", ref.qp_vectors.sx_in(), [ca.jacobian(
        ref.qp_vectors.sx_out(0), ca.vertcat(*ref.qp_vectors.sx_in()[:4]))])
    J_ref = np.array(jac_ref(*step, model))
    np.testing.assert_allclose(J, J_ref, rtol=0, atol=RTOL * np.abs(J_ref).max())


def test_generated_c_is_a_fraction_of_the_sx_form(tmp_path: Path):
    """The per-step Function is short loops: its C is a small fraction of the SX form's."""
    loops = build_formulation("partner", VEHICLE, S1)
    ref = build_formulation("partner", VEHICLE, S1, loops=False)

    def lines(function: ca.Function) -> int:
        name = f"{function.name()}_{function.class_name()}.c"
        generator = ca.CodeGenerator(name, {"verbose": False})
        generator.add(function)
        generator.generate(str(tmp_path) + "/")
        return len((tmp_path / name).read_text().splitlines())

    for kind in ("qp_vectors", "qp_matrices", "model"):
        small, large = lines(getattr(loops, kind)), lines(getattr(ref, kind))
        assert small < 4000, (kind, small)
        assert small < large / 5, (kind, small, large)
