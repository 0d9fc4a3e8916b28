"""The compiled closed-loop step of the simulator: one native library for every track.

The track enters as data (:mod:`mpc_share.sim._geometry`): the centre line and the
tangent-point table are read from a moving window passed by pointer, so the generated C
holds no geometry and the compile cache is keyed by the integration settings and the
source code only. A new track costs no compilation.

The human variants (:class:`mpc_share.params.HumanVariant`) are data of the same graph,
the vector :data:`HUMAN_PARAMS`: a second neuromuscular lag (on when ``T_N2 > 0``), the
preview far point (weight 0 = the tangent point) and the exact reaction delay (weight 0 =
the Padé state of the driver model). The exact delay reads the visual command from a
delay line of :data:`DELAY_SLOTS` values, one per integration step, carried between calls
as an input and an output of its own (not a state of the log), and interpolated linearly
at ``reaction_delay / dt`` steps back. The parameters of a variant cost no compilation.

Shifting that line at every integration step and looking at the preview point cost the
step more than the rest of the driver model, so the graph is built in two forms
(``variants``): with the preview far point and the delay line, for a human that uses
either, and without them — the line passed through untouched, the far angle the
tangent-point one — for every other driver. With the weights at 0 both give the same
numbers; each form is compiled once, the second only when a run needs it.
"""

from __future__ import annotations

import hashlib
import sys
from functools import lru_cache
from pathlib import Path

import casadi as ca
import numpy as np

from mpc_share._compiled import (
    NATIVE_FLAGS,
    cached_library,
    compiled_cached,
    cpu_fingerprint,
    source_digest,
)
from mpc_share.dynamics import (
    WORLD_STATES,
    ModelView,
    SignalLayout,
    linear_far_angle,
    near_angle,
    near_point_offset,
    self_aligning_torque,
    unpack,
    visual_command,
)
from mpc_share.params import DriverParams, VehicleParams
from mpc_share.sim._geometry import (
    CENTRE_COLUMNS,
    CENTRE_ROWS,
    FAR_OFFSETS,
    FAR_ROWS,
    GEO,
)

__all__ = ["SIM_STATES", "STEP_INPUTS", "STEP_SIGNALS", "HUMAN_PARAMS", "DELAY_SLOTS",
           "BLOCK", "SHORT_BLOCK", "SimFunctions", "sim_functions"]

# World-frame simulation state: the model's world-frame states, then ``s``, the
# projection of the CoG on the centre line, and ``theta_far_f``, the low-passed far angle
# (both updated algebraically each step), and ``gamma_n`` (N·m), the output of the first
# neuromuscular lag when the human has a second one.
SIM_STATES = WORLD_STATES + ("s", "theta_far_f", "gamma_n")
# The human variant as data of the compiled step: T_N2 (s, 0 = first-order
# neuromuscular lag), the weight (0 or 1) and time (s) of the preview far point, the
# weight (0 or 1) of the exact reaction delay and that delay (s).
HUMAN_PARAMS = SignalLayout(("T_N2", "preview_weight", "preview_time", "delay_weight",
                             "reaction_delay"))
# Length of the delay line of the exact reaction delay, in integration steps: the
# longest delay is (DELAY_SLOTS − 1)·dt (0.319 s at 1 ms).
DELAY_SLOTS = 320
# Per-log-sample exogenous inputs of the compiled step.
STEP_INPUTS = SignalLayout(("v", "f_w", "gamma_a", "motor_noise", "freeze",
                            "theta_near_frozen", "theta_far_frozen", "hands_off"))
# Signals the step reports at the start of each log sample.
# ``theta_far`` is the tangent-point angle (what the log records), ``theta_far_human``
# the far angle the simulated human steers by (the same unless a preview far point).
STEP_SIGNALS = SignalLayout(("theta_near", "theta_far", "gamma_s", "y_cg", "psi_l", "rho", "s",
                             "theta_far_human"))
# The model integrated between two perceptions: the visual angles are held inputs.
SIM_MODEL = ModelView("sim_rhs", WORLD_STATES, SignalLayout(
    ("theta_near", "theta_far", "v", "f_w", "gamma_a", "motor_noise")),
    SignalLayout(("delta_ref",)))
# Log samples per call of the block function: fewer calls from Python per simulated
# second (each costs a few microseconds) without running past a chunk's end.
BLOCK = 20
# Log samples per call of the short block: one control period of an assist (40 ms at the
# default 10 ms log), the chunk an assisted run integrates between two controller steps.
SHORT_BLOCK = 4
# The geometry inputs every function takes after its own: (geo, centre, far).
GEOMETRY_INPUTS = ("geo", "centre", "far")


def _wrap(angle):
    return ca.atan2(ca.sin(angle), ca.cos(angle))


class SimFunctions:
    """The simulator's functions for one integration setting.

    Attributes
    ----------
    perceive : casadi.Function
        ``(z, v, p_v, p_h, far_tc, geo, centre, far) -> signals``: what the sensors read
        in world state ``z`` at speed ``v`` (m/s); ``p_h`` in :data:`HUMAN_PARAMS`.
    step : casadi.Function
        ``(z, line, u, p_v, p_d, p_h, far_tc, geo, centre, far) -> (z_next, line_next,
        signals)``: one log sample (``n_sub`` RK4 steps), ``signals`` at its start;
        ``line`` the delay line (:data:`DELAY_SLOTS` visual commands, rad, newest first).
    block : casadi.Function
        The same over :data:`BLOCK` samples: ``(z, line, U, …) -> (Z, line_end, S)``, one
        column per sample, ``Z`` the state at the end of each sample.
    short_block : casadi.Function
        The same over :data:`SHORT_BLOCK` samples.
    libraries : dict of str to Path, or None
        The compiled library of each function, by attribute name (``None`` when they
        run interpreted): native code may call them directly.
    """

    def __init__(self, perceive: ca.Function, step: ca.Function, block: ca.Function,
                 short_block: ca.Function, libraries: dict[str, Path] | None = None):
        self.perceive, self.step, self.block = perceive, step, block
        self.short_block = short_block
        self.libraries = libraries


def _build(dt: float, n_sub: int, far_point: str, variants: bool) -> SimFunctions:
    """The symbolic (uncompiled) functions of :class:`SimFunctions`; without
    ``variants`` the preview far point and the exact delay are left out (module
    docstring)."""
    centre_at = ca.interpolant("centre_line", "linear", [np.arange(CENTRE_ROWS, dtype=float)],
                               len(CENTRE_COLUMNS), {"lookup_mode": ["exact"]})
    far_at = ca.interpolant("tangent_far", "linear",
                            [np.arange(FAR_OFFSETS, dtype=float),
                             np.arange(FAR_ROWS, dtype=float)], 1,
                            {"lookup_mode": ["exact", "exact"]})
    delayed_at = ca.interpolant("delay_line", "linear", [np.arange(DELAY_SLOTS, dtype=float)],
                                1, {"lookup_mode": ["exact"]})

    p_v = ca.MX.sym("p_v", len(VehicleParams.names()))
    p_d = ca.MX.sym("p_d", len(DriverParams.names()))
    p_h = HUMAN_PARAMS.sym("p_h", ca.MX)
    far_tc = ca.MX.sym("far_tc")
    geo = GEO.sym("geo", ca.MX)
    centre = ca.MX.sym("centre", CENTRE_ROWS * len(CENTRE_COLUMNS))
    far = ca.MX.sym("far", FAR_ROWS * FAR_OFFSETS)
    geometry = (geo, centre, far)
    g = GEO.unpack(geo)
    pv = unpack(p_v)
    human = HUMAN_PARAMS.unpack(p_h)

    def centre_line(s):
        # x, y, heading, curvature at arc length s (m), interpolated in the window.
        values = centre_at((s - g["s0_centre"]) / g["ds_centre"], centre)
        return values[0], values[1], values[2], values[3]

    rk4 = _human_rk4(dt)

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
    # The preview far point: the bearing of the centre-line point preview_time ahead,
    # seen from the CoG and measured from the road's heading (as the tangent angle is).
    theta_far_human = theta_far
    if variants:
        px, py, _, _ = centre_line(ca.fmin(s_new + vs_ * human["preview_time"],
                                           g["length"]))
        preview = _wrap(ca.atan2(py - here["Y"], px - here["X"]) - hc)
        theta_far_human = theta_far + human["preview_weight"] * (preview - theta_far)
    gamma_s = self_aligning_torque(here["beta"], here["r"], here["delta"], pv, vs_)
    signals_out = STEP_SIGNALS.pack({"theta_near": theta_near, "theta_far": theta_far,
                                     "gamma_s": gamma_s, "y_cg": y_cg, "psi_l": psi_l,
                                     "rho": rho, "s": s_new,
                                     "theta_far_human": theta_far_human})
    perceive = ca.Function("sim_perceive", [zs, vs_, p_v, p_h, far_tc, *geometry],
                           [signals_out],
                           ["z", "v", "p_v", "p_h", "far_tc", *GEOMETRY_INPUTS], ["signals"])

    z = SIM_STATES.sym("z", ca.MX)
    line_sym = ca.MX.sym("line", DELAY_SLOTS)
    line = line_sym
    u = STEP_INPUTS.sym("u", ca.MX)
    step_in = STEP_INPUTS.unpack(u)
    state = z
    signals = None
    frozen = step_in["freeze"] > 0.5
    pd = unpack(p_d, DriverParams)
    lag = ca.fmin(ca.fmax(human["reaction_delay"] / dt, 0), DELAY_SLOTS - 1)
    for i in range(n_sub):
        sig_i = perceive(state, step_in["v"], p_v, p_h, far_tc, *geometry)
        if i == 0:
            signals = sig_i
        seen = STEP_SIGNALS.unpack(sig_i)
        here = SIM_STATES.unpack(state)
        held = {"theta_near": ca.if_else(frozen, step_in["theta_near_frozen"],
                                         seen["theta_near"]),
                "theta_far": ca.if_else(frozen, step_in["theta_far_frozen"],
                                        seen["theta_far_human"])}
        delayed = 0.0
        if variants:
            # The delay line: the visual command of this step in front, the oldest dropped.
            line = ca.vertcat(visual_command(here["x1"], held["theta_near"],
                                             held["theta_far"], pd, step_in["v"]),
                              line[:DELAY_SLOTS - 1])
            delayed = delayed_at(lag, line)
        world, gamma_n = rk4(SIM_STATES.select(state, WORLD_STATES), here["gamma_n"],
                             SIM_MODEL.inputs.pack(step_in | held), p_v, p_d, p_h,
                             delayed)
        world = WORLD_STATES.unpack(world)
        # Hands off: the driver torque is held at zero (no reflex, no stiffness on the
        # column); the visual filters x1, x2 run on.
        released = step_in["hands_off"] > 0.5
        world["gamma_d"] = ca.if_else(released, 0, world["gamma_d"])
        state = SIM_STATES.pack(world | {"s": seen["s"], "theta_far_f": seen["theta_far"],
                                         "gamma_n": ca.if_else(released, 0, gamma_n)})
    names_in = ["z", "line", "u", "p_v", "p_d", "p_h", "far_tc", *GEOMETRY_INPUTS]
    step = ca.Function("sim_step", [z, line_sym, u, p_v, p_d, p_h, far_tc, *geometry],
                       [state, line, signals], names_in, ["z_next", "line_next", "signals"])

    def block(name: str, samples: int) -> ca.Function:
        # The samples unrolled: every call reads the same geometry pointers (a mapaccum
        # would copy the broadcast geometry once per sample).
        U = ca.MX.sym("U", len(STEP_INPUTS), samples)
        line_in = ca.MX.sym("line", DELAY_SLOTS)
        state, line, states, sigs = z, line_in, [], []
        for k in range(samples):
            state, line, sig = step(state, line, U[:, k], p_v, p_d, p_h, far_tc, *geometry)
            states.append(state)
            sigs.append(sig)
        return ca.Function(name, [z, line_in, U, p_v, p_d, p_h, far_tc, *geometry],
                           [ca.horzcat(*states), line, ca.horzcat(*sigs)],
                           ["z", "line", "U", "p_v", "p_d", "p_h", "far_tc", *GEOMETRY_INPUTS],
                           ["Z", "line_end", "S"])

    return SimFunctions(perceive, step, block("sim_block", BLOCK),
                        block("sim_short_block", SHORT_BLOCK))


def _human_rk4(dt: float) -> ca.Function:
    """One RK4 step of the world-frame model with the human variant's blocks.

    ``(x, gamma_n, u, p_v, p_d, p_h, w_delayed) -> (x_next, gamma_n_next)``: the driver
    model's torque equation ``T_N·gamma_d' = −gamma_d + C`` gives the command ``C``
    (N·m); with the exact delay the Padé output in ``C`` is replaced by the delayed visual
    command ``w_delayed`` (rad), and with ``T_N2 > 0`` ``C`` drives the first lag
    ``gamma_n`` whose output drives ``gamma_d`` through the second.
    """
    f = SIM_MODEL.function()
    xs, ins, pvs, pds = f.sx_in()
    gamma_n = ca.SX.sym("gamma_n")
    phs = HUMAN_PARAMS.sym("p_h")
    w_delayed = ca.SX.sym("w_delayed")
    human = HUMAN_PARAMS.unpack(phs)
    pd = unpack(pds, DriverParams)
    speed = SIM_MODEL.inputs.unpack(ins)["v"]
    slot = WORLD_STATES.slot("gamma_d")

    def slope(x, g_n):
        xdot, delta_ref = f(x, ins, pvs, pds)
        command = pd["T_N"] * xdot[slot] + x[slot] + human["delay_weight"] * (
            pd["Kr"] * speed + pd["Kt"]) * (w_delayed - delta_ref)
        second = human["T_N2"] > 0
        gamma_d_dot = ca.if_else(second, (g_n - x[slot]) / ca.fmax(human["T_N2"], 1e-6),
                                 (command - x[slot]) / pd["T_N"])
        xdot = ca.vertcat(xdot[:slot], gamma_d_dot, xdot[slot + 1:])
        return xdot, (command - g_n) / pd["T_N"]

    k1, l1 = slope(xs, gamma_n)
    k2, l2 = slope(xs + dt / 2 * k1, gamma_n + dt / 2 * l1)
    k3, l3 = slope(xs + dt / 2 * k2, gamma_n + dt / 2 * l2)
    k4, l4 = slope(xs + dt * k3, gamma_n + dt * l3)
    return ca.Function("sim_rk4", [xs, gamma_n, ins, pvs, pds, phs, w_delayed],
                       [xs + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4),
                        gamma_n + dt / 6 * (l1 + 2 * l2 + 2 * l3 + l4)])


@lru_cache(maxsize=8)
def sim_functions(dt: float, n_sub: int, far_point: str, compiled: bool = True,
                  variants: bool = True) -> SimFunctions:
    """The simulator's functions for ``dt`` (s), ``n_sub`` steps per log sample and a
    far-point model; natively compiled and cached on disk by these settings and the source
    code (not by track), or CasADi's interpreted graphs with ``compiled=False``.
    ``variants=False``: the form without the preview far point and the exact delay, for a
    human that uses neither (module docstring)."""
    if not compiled:
        return _build(dt, n_sub, far_point, variants)
    import mpc_share.sim._geometry as geometry_module
    from mpc_share.dynamics import MODEL_MODULES

    settings = hashlib.sha256(repr((dt, n_sub, far_point, variants, NATIVE_FLAGS)).encode()
                              ).hexdigest()[:12]
    key = settings + cpu_fingerprint() + source_digest(
        sys.modules[__name__], *MODEL_MODULES, geometry_module)[:12]
    built: list[SimFunctions] = []

    def make(name: str):
        def build() -> ca.Function:
            if not built:
                built.append(_build(dt, n_sub, far_point, variants))
            return getattr(built[0], name)
        return build

    names = ("perceive", "step", "block", "short_block")
    functions = [compiled_cached(f"sim_{name}", key, make(name), NATIVE_FLAGS)
                 for name in names]
    native = all(f.class_name() == "External" for f in functions)
    return SimFunctions(*functions, libraries={
        name: cached_library(f"sim_{name}", key) for name in names} if native else None)
