"""The compiled closed-loop step of the simulator: one native library for every track.

The track enters as data (:mod:`mpc_share.sim._geometry`): the centre line and the
tangent-point table are read from a moving window passed by pointer, so the generated C
holds no geometry and the compile cache is keyed by the integration settings and the
source code only. A new track costs no compilation.
"""

from __future__ import annotations

import hashlib
import sys
from functools import lru_cache

import casadi as ca
import numpy as np

from mpc_share._compiled import NATIVE_FLAGS, compiled_cached, cpu_fingerprint, source_digest
from mpc_share.dynamics import (
    WORLD_STATES,
    ModelView,
    SignalLayout,
    linear_far_angle,
    near_angle,
    near_point_offset,
    self_aligning_torque,
    unpack,
)
from mpc_share.params import DriverParams, VehicleParams
from mpc_share.sim._geometry import (
    CENTRE_COLUMNS,
    CENTRE_ROWS,
    FAR_OFFSETS,
    FAR_ROWS,
    GEO,
)

__all__ = ["SIM_STATES", "STEP_INPUTS", "STEP_SIGNALS", "BLOCK", "SimFunctions",
           "sim_functions"]

# World-frame simulation state: the model's world-frame states, then ``s``, the
# projection of the CoG on the centre line, and ``theta_far_f``, the low-passed far angle;
# both are updated algebraically each step.
SIM_STATES = WORLD_STATES + ("s", "theta_far_f")
# Per-log-sample exogenous inputs of the compiled step.
STEP_INPUTS = SignalLayout(("v", "f_w", "gamma_a", "motor_noise", "freeze",
                            "theta_near_frozen", "theta_far_frozen", "hands_off"))
# Signals the step reports at the start of each log sample.
STEP_SIGNALS = SignalLayout(("theta_near", "theta_far", "gamma_s", "y_cg", "psi_l", "rho", "s"))
# The model integrated between two perceptions: the visual angles are held inputs.
SIM_MODEL = ModelView("sim_rhs", WORLD_STATES, SignalLayout(
    ("theta_near", "theta_far", "v", "f_w", "gamma_a", "motor_noise")))
# Log samples per call of the block function: fewer calls from Python per simulated
# second (each costs a few microseconds) without running past a chunk's end.
BLOCK = 20
# The geometry inputs every function takes after its own: (geo, centre, far).
GEOMETRY_INPUTS = ("geo", "centre", "far")


def _wrap(angle):
    return ca.atan2(ca.sin(angle), ca.cos(angle))


class SimFunctions:
    """The simulator's functions for one integration setting.

    Attributes
    ----------
    perceive : casadi.Function
        ``(z, v, p_v, far_tc, geo, centre, far) -> signals``: what the sensors read in
        world state ``z`` at speed ``v`` (m/s).
    step : casadi.Function
        ``(z, u, p_v, p_d, far_tc, geo, centre, far) -> (z_next, signals)``: one log
        sample (``n_sub`` RK4 steps), ``signals`` at its start.
    block : casadi.Function
        The same over :data:`BLOCK` samples: ``(z, U, …) -> (Z, S)``, one column per sample,
        ``Z`` the state at the end of each sample.
    """

    def __init__(self, perceive: ca.Function, step: ca.Function, block: ca.Function):
        self.perceive, self.step, self.block = perceive, step, block


def _build(dt: float, n_sub: int, far_point: str) -> SimFunctions:
    """The symbolic (uncompiled) functions of :class:`SimFunctions`."""
    centre_at = ca.interpolant("centre_line", "linear", [np.arange(CENTRE_ROWS, dtype=float)],
                               len(CENTRE_COLUMNS), {"lookup_mode": ["exact"]})
    far_at = ca.interpolant("tangent_far", "linear",
                            [np.arange(FAR_OFFSETS, dtype=float),
                             np.arange(FAR_ROWS, dtype=float)], 1,
                            {"lookup_mode": ["exact", "exact"]})

    p_v = ca.MX.sym("p_v", len(VehicleParams.names()))
    p_d = ca.MX.sym("p_d", len(DriverParams.names()))
    far_tc = ca.MX.sym("far_tc")
    geo = GEO.sym("geo", ca.MX)
    centre = ca.MX.sym("centre", CENTRE_ROWS * len(CENTRE_COLUMNS))
    far = ca.MX.sym("far", FAR_ROWS * FAR_OFFSETS)
    geometry = (geo, centre, far)
    g = GEO.unpack(geo)
    pv = unpack(p_v)

    def centre_line(s):
        # x, y, heading, curvature at arc length s (m), interpolated in the window.
        values = centre_at((s - g["s0_centre"]) / g["ds_centre"], centre)
        return values[0], values[1], values[2], values[3]

    # Continuous dynamics with the visual inputs held over one integration step.
    f = SIM_MODEL.function()
    xs, ins, pvs, pds = f.sx_in()

    def slope(x):
        return f(x, ins, pvs, pds)[0]

    k1 = slope(xs)
    k2 = slope(xs + dt / 2 * k1)
    k3 = slope(xs + dt / 2 * k2)
    k4 = slope(xs + dt * k3)
    rk4 = ca.Function("sim_rk4", [xs, ins, pvs, pds],
                      [xs + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)])

    # Perception of one world state: projection of the CoG and the visual angles.
    zs = SIM_STATES.sym("z", ca.MX)
    vs_ = ca.MX.sym("v")
    here = SIM_STATES.unpack(zs)
    s_prev = here["s"]
    cx, cy, hc, kc = centre_line(s_prev)
    ex, ey = here["X"] - cx, here["Y"] - cy
    along = ex * ca.cos(hc) + ey * ca.sin(hc)
    lateral = -ex * ca.sin(hc) + ey * ca.cos(hc)
    # One Newton step from the previous projection: the CoG moves a few cm per step.
    s_new = ca.fmin(ca.fmax(s_prev + along / (1 - kc * lateral), 0), g["length"])
    cx, cy, hc, rho = centre_line(s_new)
    y_cg = -(here["X"] - cx) * ca.sin(hc) + (here["Y"] - cy) * ca.cos(hc)
    psi_l = _wrap(here["psi"] - hc)
    theta_near = near_angle(psi_l, near_point_offset(y_cg, psi_l, pv["l_s"]), pv["l_s"])
    if far_point == "linear":
        theta_far_raw = linear_far_angle(rho, pv)
    else:
        theta_far_raw = far_at(ca.vertcat((y_cg - g["offset0"]) / g["d_offset"],
                                          (s_new - g["s0_far"]) / g["ds_far"]), far)
    # Optional first-order low-pass of the far angle (far_tc in s, 0 = none).
    blend = ca.if_else(far_tc > 0, 1 - ca.exp(-dt / ca.fmax(far_tc, 1e-9)), 1.0)
    theta_far = here["theta_far_f"] + blend * (theta_far_raw - here["theta_far_f"])
    gamma_s = self_aligning_torque(here["beta"], here["r"], here["delta"], pv, vs_)
    signals_out = STEP_SIGNALS.pack({"theta_near": theta_near, "theta_far": theta_far,
                                     "gamma_s": gamma_s, "y_cg": y_cg, "psi_l": psi_l,
                                     "rho": rho, "s": s_new})
    perceive = ca.Function("sim_perceive", [zs, vs_, p_v, far_tc, *geometry], [signals_out],
                           ["z", "v", "p_v", "far_tc", *GEOMETRY_INPUTS], ["signals"])

    z = SIM_STATES.sym("z", ca.MX)
    u = STEP_INPUTS.sym("u", ca.MX)
    step_in = STEP_INPUTS.unpack(u)
    state = z
    signals = None
    frozen = step_in["freeze"] > 0.5
    for i in range(n_sub):
        sig_i = perceive(state, step_in["v"], p_v, far_tc, *geometry)
        if i == 0:
            signals = sig_i
        seen = STEP_SIGNALS.unpack(sig_i)
        held = {"theta_near": ca.if_else(frozen, step_in["theta_near_frozen"],
                                         seen["theta_near"]),
                "theta_far": ca.if_else(frozen, step_in["theta_far_frozen"], seen["theta_far"])}
        x_next = rk4(SIM_STATES.select(state, WORLD_STATES),
                     SIM_MODEL.inputs.pack(step_in | held), p_v, p_d)
        world = WORLD_STATES.unpack(x_next)
        # Hands off: the driver torque is held at zero (no reflex, no stiffness on the
        # column); the visual filters x1, x2 run on.
        world["gamma_d"] = ca.if_else(step_in["hands_off"] > 0.5, 0, world["gamma_d"])
        state = SIM_STATES.pack(world | {"s": seen["s"], "theta_far_f": seen["theta_far"]})
    names_in = ["z", "u", "p_v", "p_d", "far_tc", *GEOMETRY_INPUTS]
    step = ca.Function("sim_step", [z, u, p_v, p_d, far_tc, *geometry], [state, signals],
                       names_in, ["z_next", "signals"])

    # BLOCK samples unrolled: every call reads the same geometry pointers (a mapaccum
    # would copy the broadcast geometry once per sample).
    U = ca.MX.sym("U", len(STEP_INPUTS), BLOCK)
    state, states, sigs = z, [], []
    for k in range(BLOCK):
        state, sig = step(state, U[:, k], p_v, p_d, far_tc, *geometry)
        states.append(state)
        sigs.append(sig)
    block = ca.Function("sim_block", [z, U, p_v, p_d, far_tc, *geometry],
                        [ca.horzcat(*states), ca.horzcat(*sigs)],
                        ["z", "U", "p_v", "p_d", "far_tc", *GEOMETRY_INPUTS], ["Z", "S"])
    return SimFunctions(perceive, step, block)


@lru_cache(maxsize=8)
def sim_functions(dt: float, n_sub: int, far_point: str, compiled: bool = True) -> SimFunctions:
    """The simulator's functions for ``dt`` (s), ``n_sub`` steps per log sample and a
    far-point model; natively compiled and cached on disk by these settings and the source
    code (not by track), or CasADi's interpreted graphs with ``compiled=False``."""
    if not compiled:
        return _build(dt, n_sub, far_point)
    import mpc_share.sim._geometry as geometry_module
    from mpc_share.dynamics import MODEL_MODULES

    settings = hashlib.sha256(repr((dt, n_sub, far_point, NATIVE_FLAGS)).encode()
                              ).hexdigest()[:12]
    key = settings + cpu_fingerprint() + source_digest(
        sys.modules[__name__], *MODEL_MODULES, geometry_module)[:12]
    built: list[SimFunctions] = []

    def make(name: str):
        def build() -> ca.Function:
            if not built:
                built.append(_build(dt, n_sub, far_point))
            return getattr(built[0], name)
        return build

    return SimFunctions(*(compiled_cached(f"sim_{name}", key, make(name), NATIVE_FLAGS)
                          for name in ("perceive", "step", "block")))
