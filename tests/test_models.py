"""Driver, vehicle and DVR models against docs/model.md and an independent python-control build."""

import control
import numpy as np
import pytest

from mpc_share.dynamics import DVR_STATES, discretize, linearize, steady_state
from mpc_share.params import load_driver, load_vehicle

REFERENCE_POLES = np.array([-112.5090, -50.0544, -11.5371 - 5.9972j, -11.5371 + 5.9972j,
                       -2.2926 - 2.4946j, -2.2926 + 2.4946j, -0.9963 - 2.5273j,
                       -0.9963 + 2.5273j, -0.3593])


def _sorted(p):
    p = np.asarray(p)
    return p[np.lexsort((p.imag, p.real))]


def test_eigenvalues_match_spec():
    model = linearize(load_vehicle(), load_driver("paper:default"), 18.0)
    np.testing.assert_allclose(_sorted(model.poles()), _sorted(REFERENCE_POLES), atol=1e-4)


def test_steady_state_in_bend_matches_spec():
    model = linearize(load_vehicle(), load_driver("paper:default"), 18.0)
    x, out = steady_state(model, 1 / 200)
    state = dict(zip(DVR_STATES, x, strict=True))
    assert state["delta"] == pytest.approx(0.2371, abs=1e-4)
    assert state["gamma_d"] == pytest.approx(2.0434, abs=1e-4)
    assert out[3] == pytest.approx(2.0434, abs=1e-4)  # gamma_s
    assert out[0] == pytest.approx(0.1047, abs=1e-4)  # y_cg
    assert state["psi_L"] == pytest.approx(0.00389, abs=1e-5)


def _independent_dvr(veh, drv, v):
    """The DVR loop assembled by python-control from docs/model.md's equations, afresh."""
    cf, cr = veh.mu * veh.cf0, veh.mu * veh.cr0
    M, J, lf, lr, Rs, ls = veh.M, veh.J, veh.lf, veh.lr, veh.Rs, veh.l_s
    Tsb = 2 * veh.Km * cf * veh.eta_t / Rs
    # vehicle: states beta r psi y delta ddelta; inputs torque (gamma_d), rho
    A = np.array([
        [-2 * (cf + cr) / (M * v), -1 + 2 * (lr * cr - lf * cf) / (M * v**2), 0, 0,
         2 * cf / (M * v * Rs), 0],
        [2 * (lr * cr - lf * cf) / J, -2 * (lr**2 * cr + lf**2 * cf) / (J * v), 0, 0,
         2 * cf * lf / (J * Rs), 0],
        [0, 1, 0, 0, 0, 0],
        [v, ls, v, 0, 0, 0],
        [0, 0, 0, 0, 0, 1],
        [Tsb / veh.Is, Tsb * lf / (v * veh.Is), 0, 0, -Tsb / (Rs * veh.Is), -veh.Bs / veh.Is],
    ])
    B = np.array([[0, 0], [0, 0], [0, -v], [0, -ls * v], [0, 0], [1 / veh.Is, 0]])
    # outputs: theta_near, delta, gamma_s, theta_far (= D_far * rho)
    C = np.array([[0, 0, 1, 1 / ls, 0, 0], [0, 0, 0, 0, 1, 0],
                  [-Tsb, -Tsb * lf / v, 0, 0, Tsb / Rs, 0], [0, 0, 0, 0, 0, 0]])
    D = np.array([[0, 0], [0, 0], [0, 0], [0, veh.D_far]])
    vehicle = control.ss(A, B, C, D, inputs=["gamma_d", "rho"],
                         outputs=["theta_near", "delta", "gamma_s", "theta_far"], name="veh")
    s = control.tf("s")
    comp = control.tf2ss((drv.Kc / v) * (drv.T_L * s + 1) / (drv.T_I * s + 1),
                         inputs="theta_near", outputs="c", name="comp")
    pade = control.tf2ss((1 - drv.tau_p * s / 2) / (1 + drv.tau_p * s / 2),
                         inputs="w", outputs="delta_ref", name="pade")
    nms = control.tf2ss(1 / (drv.T_N * s + 1), inputs="alpha", outputs="gamma_d", name="nms")
    k = drv.Kr * v + drv.Kt
    w_sum = control.summing_junction(["anticip", "-c"], "w", name="w_sum")
    anticip = control.tf2ss(control.tf(drv.Kp, 1), inputs="theta_far", outputs="anticip",
                            name="kp")
    internal = control.tf2ss(control.tf(k, 1), inputs="delta_ref", outputs="kdr", name="k")
    reflex = control.tf2ss(control.tf(drv.Kt, 1), inputs="delta", outputs="ktd", name="kt")
    a_sum = control.summing_junction(["kdr", "-ktd", "-gamma_s"], "alpha", name="a_sum")
    return control.interconnect(
        [vehicle, comp, anticip, w_sum, pade, internal, reflex, a_sum, nms],
        inputs=["rho"], outputs=["delta", "gamma_d"])


@pytest.mark.parametrize("name,v", [("default", 18.0), ("S1", 12.0), ("S4", 25.0),
                                    ("default", 33.0)])
def test_against_python_control_interconnection(name, v):
    veh, drv = load_vehicle(), load_driver(f"paper:{name}")
    model = linearize(veh, drv, v)
    reference = _independent_dvr(veh, drv if drv.tau_p > 0 else drv.replace(tau_p=1e-3), v)
    ours = _sorted(model.poles())
    theirs = _sorted(reference.poles())
    np.testing.assert_allclose(ours, theirs, rtol=1e-6, atol=1e-6)
    # DC gain from curvature to steering-wheel angle and driver torque
    ours_dc = control.ss(model.A, model.B[:, [1]], np.eye(9)[[4, 8]], np.zeros((2, 1))).dcgain()
    np.testing.assert_allclose(np.ravel(ours_dc), np.ravel(reference.dcgain()), rtol=1e-8)


def test_discretisation_matches_python_control_zoh():
    model = linearize(load_vehicle(), load_driver("paper:S2"), 20.0)
    Ad, Bd = discretize(model.A, model.B, 0.04)
    ref = control.c2d(control.ss(model.A, model.B, np.eye(9), np.zeros((9, 3))), 0.04, "zoh")
    np.testing.assert_allclose(Ad, ref.A, atol=1e-10)
    np.testing.assert_allclose(Bd, ref.B, atol=1e-10)


def test_zero_processing_delay_is_finite_and_stable():
    drv = load_driver("paper:S1")
    assert drv.tau_p == 0.0
    model = linearize(load_vehicle(), drv, 16.7)
    assert np.all(np.isfinite(model.A))
    poles = model.poles()
    assert np.all(poles.real < 0)
    # the floored Padé pole sits at -2/1 ms, far outside the driver's bandwidth
    assert np.min(poles.real) == pytest.approx(-2000.0, rel=1e-3)
    # and the slow dynamics are those of a pure identity delay (tau -> 0 limit)
    slow = _sorted(poles[np.abs(poles) < 500])
    slow_tiny = _sorted([p for p in linearize(load_vehicle(), drv.replace(tau_p=1e-4), 16.7)
                         .poles() if abs(p) < 500])
    np.testing.assert_allclose(slow, slow_tiny, rtol=2e-3, atol=2e-3)


def test_speed_is_an_input_not_a_constant():
    veh, drv = load_vehicle(), load_driver()
    p18 = linearize(veh, drv, 18.0).poles()
    p30 = linearize(veh, drv, 30.0).poles()
    assert not np.allclose(p18, p30)
    with pytest.raises(ValueError, match="speed"):
        linearize(veh, drv, 0.0)


# --------------------------------------------------------------------------- named signals
def test_signal_layout_packs_and_unpacks_numbers_and_symbols():
    import casadi as ca

    from mpc_share.dynamics import SignalLayout

    layout = SignalLayout(("a", "b", "c"))
    assert layout.pack(layout.unpack(np.array([1.0, 2.0, 3.0]))).tolist() == [1.0, 2.0, 3.0]
    rows = layout.unpack(np.zeros((3, 4)))
    rows["b"][1:3] = 5.0  # rows are views into the array
    assert layout.select(np.arange(3.0), ("c", "a")).tolist() == [2.0, 0.0]
    x = layout.sym("x")
    picked = ca.Function("f", [x], [layout.select(x, ("c", "a"))])
    assert np.array(picked([1.0, 2.0, 3.0])).ravel().tolist() == [3.0, 1.0]
    assert layout.pack({"a": 1.0}, default=0.0).tolist() == [1.0, 0.0, 0.0]
    with pytest.raises(KeyError, match="b, c"):
        layout.pack({"a": 1.0})
    with pytest.raises(ValueError, match="distinct"):
        SignalLayout(("a", "a"))
    with pytest.raises(ValueError, match="2 entries for 3"):
        layout.unpack(ca.SX.sym("y", 2))
    assert isinstance(layout + ("d",), SignalLayout) and layout.slot("c") == 2


def test_inverse_relations_round_trip():
    from mpc_share.dynamics import (
        cg_offset,
        near_point_offset,
        self_aligning_torque,
        sideslip_from_aligning_torque,
    )

    pv = load_vehicle().as_dict()
    beta, r, delta, v = 0.012, -0.08, 0.3, 17.0
    gamma_s = self_aligning_torque(beta, r, delta, pv, v)
    assert sideslip_from_aligning_torque(gamma_s, r, delta, pv, v) == pytest.approx(beta,
                                                                                    abs=1e-15)
    assert near_point_offset(cg_offset(0.02, 0.4, 5.0), 0.02, 5.0) == pytest.approx(0.4)


def test_world_and_road_frame_views_agree_on_a_straight():
    """On a straight road (rho = 0, road heading 0) the lateral speed of the CoG is
    d/dt (y_L − l_s·psi_L) in the road-frame view and v·sin(psi + beta) in the world-frame
    view: they agree to the third order in the angles."""
    from mpc_share.dynamics import DVR, WORLD_STATES, ModelView, SignalLayout

    veh, drv, v = load_vehicle(), load_driver("paper:S1"), 20.0
    world = ModelView("world", WORLD_STATES,
                      SignalLayout(("theta_near", "theta_far", "v", "gamma_a")))
    rng = np.random.default_rng(4)
    for angle in (1e-2, 1e-3):
        road = dict(zip(DVR_STATES, rng.normal(size=len(DVR_STATES)) * angle, strict=True))
        x_road = DVR_STATES.pack(road)
        u_road = DVR.inputs.pack({"gamma_a": 0.3, "rho": 0.0, "f_w": 0.0})
        xdot_road, out = (np.array(a).ravel() for a in DVR.function()(
            x_road, u_road, veh.to_vector(), drv.to_vector(), v))
        road_dot, signal = DVR_STATES.unpack(xdot_road), DVR.outputs.unpack(out)
        pose = {"X": 0.0, "Y": signal["y_cg"], "psi": road["psi_L"]}
        x_world = WORLD_STATES.pack({**road, **pose})
        u_world = world.inputs.pack({"theta_near": signal["theta_near"], "theta_far": 0.0,
                                     "v": v, "gamma_a": 0.3})
        xdot_world = WORLD_STATES.unpack(np.array(world.function()(
            x_world, u_world, veh.to_vector(), drv.to_vector())[0]).ravel())
        lateral_road = road_dot["y_L"] - veh.l_s * road_dot["psi_L"]
        assert xdot_world["Y"] == pytest.approx(lateral_road, abs=v * (3 * angle) ** 3)
        # The shared parts (chassis, column, driver) are the same equations in both views.
        for name in ("beta", "r", "delta_dot", "x1", "x2", "gamma_d"):
            assert xdot_world[name] == pytest.approx(road_dot[name], rel=1e-12, abs=1e-15)


def test_a_view_without_equations_for_its_states_is_refused():
    from mpc_share.dynamics import DRIVER_INPUTS, DRIVER_STATES, ModelView, SignalLayout

    with pytest.raises(ValueError, match="needs the signal 'r'"):
        ModelView("odd", SignalLayout(("beta",)), SignalLayout(("delta", "f_w"))).function()
    with pytest.raises(ValueError, match="no equation for state.*speed"):
        ModelView("odd", DRIVER_STATES + ("speed",), DRIVER_INPUTS).function()
