"""Closed-loop simulator: the driver model steers the vehicle along a track by itself.

The vehicle pose is integrated in world coordinates, so the visual angles come from the
real geometry: the pose is projected onto the track every integration step (near angle,
docs/model.md) and the tangent-point far angle is read from a table of the exact geometric
angle over (arc length, lateral offset). Dynamics run at ``dt`` (default 1 ms, RK4); the
log and the assist hook run at ``log_dt`` (default 10 ms) and ``assist.period``.

The whole integration step is one CasADi Function built once per track and compiled to
native code (:mod:`mpc_share._compiled`); Python only loops over log samples in chunks.
"""

from __future__ import annotations

import hashlib
import math
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from functools import lru_cache
from typing import Any, Protocol

import casadi as ca
import numpy as np

from mpc_share._compiled import compiled_cached, source_digest
from mpc_share.dynamics._model import WORLD_STATES, ModelView
from mpc_share.dynamics._signals import SignalLayout
from mpc_share.dynamics._vehicle import (
    linear_far_angle,
    near_angle,
    near_point_offset,
    self_aligning_torque,
    unpack,
)
from mpc_share.params import DriverParams, VehicleParams
from mpc_share.road._track import Track
from mpc_share.sim._events import (
    Distraction,
    Gust,
    HandsOff,
    frozen_mask,
    gust_force,
    hands_off_mask,
)
from mpc_share.sim._metrics import closed_loop_metrics

__all__ = [
    "Distraction",
    "Gust",
    "HandsOff",
    "Assist",
    "SimulationResult",
    "simulate",
    "SIM_STATES",
    "MAX_DURATION",
    "SPEED_RANGE",
    "MAX_GUST_FORCE",
    "DIVERGENCE_LIMIT",
]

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

# Plausibility limits of a simulation's inputs (a value beyond is a typo or a unit error).
MAX_DURATION = 3600.0  # s of simulated time
SPEED_RANGE = (0.5, 100.0)  # m/s
MAX_GUST_FORCE = 20_000.0  # N: a storm gust on a car is a few kN
# A state beyond this magnitude (m, rad, N·m, …; the world position stays within the
# 100 km a track may have) means the closed loop diverged, even before overflowing.
DIVERGENCE_LIMIT = 1e6


class Assist(Protocol):
    """What the simulator needs from an assistance controller.

    ``period`` is the control period (s). ``step`` receives the measurements of one
    control instant (a dict of floats: ``t, v, theta_near, theta_far, delta, delta_dot,
    gamma_s, r`` (yaw rate), ``gamma_d, s, y_cg, psi_l, rho``) and returns the assist
    torque ``gamma_a`` (N·m), optionally with a dict of floats to log (e.g. the QP status).
    """

    period: float

    def step(self, t: float, measurement: dict[str, float]) -> float | tuple[float, dict]:
        ...


@dataclass
class SimulationResult:
    """A closed-loop run: the log (docs/log-format.md), the metrics and run information.

    Attributes
    ----------
    log : dict of str to numpy.ndarray
        One array per log column, SI units, one row per log sample.
    metrics : dict of str to float
        The closed-loop metrics of docs/metrics.md.
    info : dict
        Run information: ``wall_s``, ``sim_s`` (s), ``steps``, ``dt``, ``log_dt``,
        ``far_point``, ``completed`` (whether ``s_end`` was reached).
    """

    log: dict[str, np.ndarray]
    metrics: dict[str, float]
    info: dict[str, Any] = field(default_factory=dict)

    def __repr__(self) -> str:
        # One line: the dataclass repr would print every column of the log.
        t = self.log.get("t")
        span = f"{len(t)} samples, {t[-1] - t[0]:.1f} s" if t is not None and len(t) else "empty"
        shown = ("max_abs_y", "rms_y", "lane_exit_s", "sd_delta")
        metrics = ", ".join(f"{k}={self.metrics[k]:.4g}" for k in shown if k in self.metrics)
        return f"SimulationResult({span}; {metrics})"


def _wrap(angle):
    return ca.atan2(ca.sin(angle), ca.cos(angle))


def _build_step(track: Track, dt: float, n_sub: int, far_point: str):
    """One log sample of closed loop (``n_sub`` RK4 steps of ``dt``), compiled.

    Returns ``(step, perceive)``: ``step(z, u, p_v, p_d, far_tc) -> (z_next, signals)``
    (``z`` in :data:`SIM_STATES`, ``u`` in :data:`STEP_INPUTS`, ``signals`` in
    :data:`STEP_SIGNALS`, those at the start of the sample) and
    ``perceive(z, v, p_v, far_tc) -> (signals, s)`` for one state.
    """
    tab = track.table
    opts = {"lookup_mode": ["exact"]}
    grid = [tab["s"]]
    cx = ca.interpolant("centre_x", "linear", grid, tab["x"], opts)
    cy = ca.interpolant("centre_y", "linear", grid, tab["y"], opts)
    ch = ca.interpolant("centre_heading", "linear", grid, tab["heading"], opts)
    ck = ca.interpolant("centre_curvature", "linear", grid, tab["curvature"], opts)
    s_far, off_far, angle_far = track.far_angle_table()
    far_tab = ca.interpolant("tangent_far", "linear", [s_far, off_far],
                             angle_far.ravel(order="F"), {"lookup_mode": ["exact", "linear"]})
    length = track.length

    z = SIM_STATES.sym("z", ca.MX)
    u = STEP_INPUTS.sym("u", ca.MX)
    p_v = ca.MX.sym("p_v", len(VehicleParams.names()))
    p_d = ca.MX.sym("p_d", len(DriverParams.names()))
    far_tc = ca.MX.sym("far_tc")
    step_in = STEP_INPUTS.unpack(u)
    pv = unpack(p_v)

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
    ex, ey = here["X"] - cx(s_prev), here["Y"] - cy(s_prev)
    hc, kc = ch(s_prev), ck(s_prev)
    along = ex * ca.cos(hc) + ey * ca.sin(hc)
    lateral = -ex * ca.sin(hc) + ey * ca.cos(hc)
    # One Newton step from the previous projection: the CoG moves a few cm per step.
    s_new = ca.fmin(ca.fmax(s_prev + along / (1 - kc * lateral), 0), length)
    hc = ch(s_new)
    y_cg = -(here["X"] - cx(s_new)) * ca.sin(hc) + (here["Y"] - cy(s_new)) * ca.cos(hc)
    psi_l = _wrap(here["psi"] - hc)
    rho = ck(s_new)
    theta_near = near_angle(psi_l, near_point_offset(y_cg, psi_l, pv["l_s"]), pv["l_s"])
    if far_point == "linear":
        theta_far_raw = linear_far_angle(rho, pv)
    else:
        theta_far_raw = far_tab(ca.vertcat(s_new, y_cg))
    # Optional first-order low-pass of the far angle (far_tc in s, 0 = none).
    blend = ca.if_else(far_tc > 0, 1 - ca.exp(-dt / ca.fmax(far_tc, 1e-9)), 1.0)
    theta_far = here["theta_far_f"] + blend * (theta_far_raw - here["theta_far_f"])
    gamma_s = self_aligning_torque(here["beta"], here["r"], here["delta"], pv, vs_)
    perceive = ca.Function(
        "sim_perceive", [zs, vs_, p_v, far_tc],
        [STEP_SIGNALS.pack({"theta_near": theta_near, "theta_far": theta_far,
                            "gamma_s": gamma_s, "y_cg": y_cg, "psi_l": psi_l, "rho": rho,
                            "s": s_new}), s_new],
        ["z", "v", "p_v", "far_tc"], ["signals", "s"])

    state = z
    signals = None
    frozen = step_in["freeze"] > 0.5
    for i in range(n_sub):
        sig_i, s_i = perceive(state, step_in["v"], p_v, far_tc)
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
        state = SIM_STATES.pack(world | {"s": s_i, "theta_far_f": seen["theta_far"]})
    step = ca.Function("sim_step", [z, u, p_v, p_d, far_tc], [state, signals],
                       ["z", "u", "p_v", "p_d", "far_tc"], ["z_next", "signals"])
    return step, perceive


@lru_cache(maxsize=8)
def _compiled_step(track: Track, dt: float, n_sub: int, far_point: str):
    """:func:`_build_step`, compiled and cached on disk by track content and source code."""
    import mpc_share.dynamics._driver as driver_module
    import mpc_share.dynamics._model as model_module
    import mpc_share.dynamics._signals as signals_module
    import mpc_share.dynamics._vehicle as vehicle_module
    import mpc_share.road._track as road_module

    signature = repr((track.segments, track.lane_width, dt, n_sub, far_point))
    key = hashlib.sha256(signature.encode()).hexdigest()[:16] + source_digest(
        sys.modules[__name__], driver_module, vehicle_module, model_module, signals_module,
        road_module)[:8]
    built: dict[str, ca.Function] = {}

    def build(which: int):
        def make() -> ca.Function:
            if not built:
                built["step"], built["perceive"] = _build_step(track, dt, n_sub, far_point)
            return built["step" if which == 0 else "perceive"]
        return make

    return (compiled_cached("sim_step", key, build(0)),
            compiled_cached("sim_perceive", key, build(1)))


@lru_cache(maxsize=32)
def _chunk(step: ca.Function, n: int) -> ca.Function:
    """``n`` log samples in one call: ``(z0, U, p_v, p_d, far_tc) -> (Z, S)``, one column a
    sample (:data:`STEP_INPUTS`, :data:`SIM_STATES`, :data:`STEP_SIGNALS` rows)."""
    return step.mapaccum("sim_chunk", n, [0], [0])


def _speed_at(speed: float | Callable[[np.ndarray], np.ndarray] | tuple, t: np.ndarray):
    if callable(speed):
        v = np.asarray(speed(t), dtype=float)
    elif isinstance(speed, tuple):
        t_prof, v_prof = (np.asarray(a, dtype=float) for a in speed)
        v = np.interp(t, t_prof, v_prof)
    else:
        v = np.full(t.shape, float(speed))
    lo, hi = SPEED_RANGE
    if not np.all((v > lo) & (v <= hi)):  # also False for NaN
        raise ValueError(f"speed must stay within {lo:g}–{hi:g} m/s throughout the run")
    return v


def simulate(
    track: Track,
    vehicle: VehicleParams,
    driver: DriverParams,
    speed: float | tuple[Sequence[float], Sequence[float]] | Callable = 60 / 3.6,
    *,
    duration: float | None = None,
    s_start: float = 0.0,
    s_end: float | None = None,
    dt: float = 1e-3,
    log_dt: float = 0.01,
    far_point: str = "tangent",
    far_filter: float = 0.0,
    distractions: Sequence[Distraction] = (),
    gusts: Sequence[Gust] = (),
    hands_off: Sequence[HandsOff] = (),
    motor_noise: float = 0.0,
    measurement_noise: float | dict[str, float] = 0.0,
    seed: int | None = None,
    assist: Assist | None = None,
    initial_offset: float = 0.0,
    progress: Callable[[float], None] | None = None,
    compiled: bool = True,
) -> SimulationResult:
    """Simulate the driver model steering the vehicle along ``track``.

    Parameters
    ----------
    track : Track
        The road.
    vehicle : VehicleParams
        Vehicle and steering-column parameters.
    driver : DriverParams
        Driver parameters.
    speed : float, (t, v) or callable
        Constant speed (m/s), a ``(t, v)`` profile (s, m/s) or a callable ``v(t)``.
    duration : float, optional
        Maximum simulated time, s (default: until ``s_end`` is reached).
    s_start, s_end : float
        Start and end arc length, m (default: the whole track, minus 1 m).
    dt : float
        Integration step, s (RK4).
    log_dt : float
        Log sample time, s (a whole multiple of ``dt``).
    far_point : {"tangent", "linear"}
        Geometric tangent-point far angle (default) or ``D_far·rho``.
    far_filter : float
        Time constant of a first-order low-pass on the far angle, s (0 = none).
    distractions : sequence of Distraction
        Visual inputs frozen at their value at ``t0`` for ``duration``.
    gusts : sequence of Gust
        Lateral wind force events.
    hands_off : sequence of HandsOff
        Periods with the hands off the wheel: no driver torque, no neuromuscular
        stiffness (the log's ``hands_off`` column is 1 there).
    motor_noise : float
        Std of a white torque noise (held over ``log_dt``) the driver adds, N·m.
    measurement_noise : float or dict of str to float
        Std of sensor noise added to the logged measurements, as one relative scale
        (fraction of each signal's RMS) or a dict of absolute stds per column.
    seed : int, optional
        Random seed of both noises.
    assist : Assist, optional
        Controller called every ``assist.period`` s; supplies ``gamma_a``.
    initial_offset : float
        Initial lateral offset of the centre of gravity, m (left +).
    progress : callable, optional
        Callback receiving the fraction of the run done.
    compiled : bool
        Run the natively compiled step (default) or CasADi's interpreter.

    Returns
    -------
    SimulationResult
        The log (docs/log-format.md, one row per ``log_dt``) and the metrics
        (docs/metrics.md).
    """
    if far_point not in ("tangent", "linear"):
        raise ValueError(f"far_point must be 'tangent' or 'linear', got {far_point!r}")
    _check_inputs(duration, dt, log_dt, far_filter, (*distractions, *hands_off), gusts,
                  motor_noise, initial_offset)
    n_sub = int(round(log_dt / dt))
    if n_sub < 1 or abs(n_sub * dt - log_dt) > 1e-9:
        raise ValueError(f"log_dt ({log_dt}) must be a whole multiple of dt ({dt})")
    s_end = track.length - 1.0 if s_end is None else float(s_end)
    if not 0 <= s_start < s_end <= track.length:
        raise ValueError(f"need 0 <= s_start < s_end <= {track.length:.1f} m (track length)")
    rng = np.random.default_rng(seed)
    build = _compiled_step if compiled else _build_step
    step, perceive = build(track, float(dt), n_sub, far_point)
    # Horizon: enough samples to reach s_end at the slowest speed seen, capped by duration.
    t_guess = np.arange(0, 3600, log_dt)
    v_guess = _speed_at(speed, t_guess[: int(600 / log_dt)])
    t_max = duration if duration is not None else \
        min(3600.0, 1.5 * (s_end - s_start) / max(float(np.min(v_guess)), 0.5) + 10.0)
    n_total = int(math.ceil(t_max / log_dt))
    t = np.arange(n_total) * log_dt
    v = _speed_at(speed, t)
    f_w = gust_force(gusts, t)
    freeze = frozen_mask(distractions, t)
    noise = rng.normal(0.0, motor_noise, n_total) if motor_noise > 0 else np.zeros(n_total)
    released = hands_off_mask(hands_off, t)
    inputs = STEP_INPUTS.pack({"v": v, "f_w": f_w, "freeze": freeze, "motor_noise": noise,
                               "hands_off": released},
                              default=np.zeros(n_total))
    rows = STEP_INPUTS.unpack(inputs)  # views: writing a row writes into ``inputs``

    x0, y0, h0, _ = (float(a[0]) for a in track.evaluate([s_start]))
    z = SIM_STATES.pack({"X": x0 - initial_offset * math.sin(h0),
                         "Y": y0 + initial_offset * math.cos(h0), "psi": h0, "s": s_start},
                        default=0.0)
    p_v, p_d = vehicle.to_vector(), driver.to_vector()

    # Chunk boundaries: every assist period, and at the start of each distraction (to
    # read the values that are frozen). Without assist, chunks of 1 s for progress.
    period = int(round(assist.period / log_dt)) if assist is not None else int(round(1 / log_dt))
    period = max(period, 1)
    cuts = set(range(0, n_total, period))
    cuts.update(int(np.argmax(t >= e.t0)) for e in distractions if e.t0 < t_max)
    cuts = sorted(c for c in cuts if c < n_total) + [n_total]

    Z = np.empty((len(SIM_STATES), n_total))
    S = np.empty((len(STEP_SIGNALS), n_total))
    arc_length = SIM_STATES.unpack(Z)["s"]
    assist_log: dict[str, np.ndarray] = {}
    frozen = {"theta_near": 0.0, "theta_far": 0.0}
    # What the sensors read at the start of the next chunk (the same signals the log row
    # of that sample gets).
    signals = _perceived(perceive, z, v[0], p_v, far_filter)
    end_index = n_total
    wall0 = time.perf_counter()
    for a, b in zip(cuts[:-1], cuts[1:], strict=True):
        if freeze[a] > 0.5 and (a == 0 or freeze[a - 1] < 0.5):
            # Start of a distraction: freeze what the driver saw at this instant.
            frozen = {name: signals[name] for name in frozen}
        rows["theta_near_frozen"][a:b] = frozen["theta_near"]
        rows["theta_far_frozen"][a:b] = frozen["theta_far"]
        if assist is not None:
            out = assist.step(float(t[a]), _measurement(t[a], v[a], z, signals))
            gamma_a, extra = (out if isinstance(out, tuple) else (out, {}))
            rows["gamma_a"][a:b] = float(gamma_a)
            for key, value in extra.items():
                assist_log.setdefault(key, np.full(n_total, np.nan))[a:b] = value
        z_chunk, s_chunk = _chunk(step, b - a)(z, inputs[:, a:b], p_v, p_d, far_filter)
        z_chunk, s_chunk = np.array(z_chunk), np.array(s_chunk)
        # Signals at sample k come from the state at sample k: shift the states by one.
        Z[:, a] = z
        Z[:, a + 1:b] = z_chunk[:, :-1]
        S[:, a:b] = s_chunk
        z = z_chunk[:, -1]
        signals = _perceived(perceive, z, v[min(b, n_total - 1)], p_v, far_filter)
        if not np.all(np.abs(z) <= DIVERGENCE_LIMIT):  # also catches NaN and infinities
            raise FloatingPointError(
                f"the simulation diverged at t = {t[b - 1]:.2f} s: the driver and vehicle "
                "parameters make the closed loop unstable, or too stiff for the "
                f"integration step dt = {dt:g} s")
        s_now = SIM_STATES.unpack(z)["s"]
        if progress is not None:
            progress(min(1.0, max(t[b - 1] / t_max, (s_now - s_start) / (s_end - s_start))))
        if s_now >= s_end:
            reached = np.flatnonzero(arc_length[a:b] >= s_end)
            end_index = a + (int(reached.min()) if reached.size else b - a)
            break
    wall = time.perf_counter() - wall0
    sl = slice(0, max(end_index, 2))
    log = _make_log(t[sl], v[sl], f_w[sl], rows["gamma_a"][sl], Z[:, sl], S[:, sl])
    if hands_off:
        log["hands_off"] = released[sl].copy()
    for key, values in assist_log.items():
        log[key] = values[sl]
    _add_measurement_noise(log, measurement_noise, rng)
    metrics = closed_loop_metrics(log, track.lane_width, vehicle.width)
    info = {"wall_s": wall, "sim_s": float(log["t"][-1]), "steps": int(sl.stop * n_sub),
            "dt": dt, "log_dt": log_dt, "far_point": far_point,
            "completed": bool(log["s"][-1] >= s_end - v[sl][-1] * log_dt * 2)}
    return SimulationResult(log, metrics, info)


def _perceived(perceive: ca.Function, z: np.ndarray, v: float, p_v: np.ndarray,
               far_tc: float) -> dict[str, float]:
    """The :data:`STEP_SIGNALS` the sensors read in world state ``z`` at speed ``v``."""
    return {name: float(value) for name, value in
            STEP_SIGNALS.unpack(np.array(perceive(z, v, p_v, far_tc)[0]).ravel()).items()}


def _check_inputs(duration, dt, log_dt, far_filter, distractions, gusts, motor_noise,
                  initial_offset) -> None:
    """Ranges of :func:`simulate`'s scalar inputs and events (ValueError naming them)."""
    def within(name: str, value: float, lo: float, hi: float, unit: str,
               open_low: bool = False) -> None:
        ok = (lo < value <= hi) if open_low else (lo <= value <= hi)  # False for NaN
        if not ok:
            low = f"> {lo:g}" if open_low else f">= {lo:g}"
            raise ValueError(f"{name} must be {low} and <= {hi:g} {unit}, got {value:g}")

    if duration is not None:
        within("duration", float(duration), 0.0, MAX_DURATION, "s", open_low=True)
    within("dt", float(dt), 1e-5, 0.01, "s")  # finer steps: hours of CPU per second
    within("log_dt", float(log_dt), 0.0, 1.0, "s", open_low=True)
    within("far_filter", float(far_filter), 0.0, 10.0, "s")
    within("motor_noise", float(motor_noise), 0.0, 100.0, "N·m")
    within("initial_offset", abs(float(initial_offset)), 0.0, 10.0, "m (in magnitude)")
    for event in (*distractions, *gusts):
        kind = type(event).__name__.lower()
        within(f"{kind} start", float(event.t0), 0.0, MAX_DURATION, "s")
        within(f"{kind} duration", float(event.duration), 0.0, MAX_DURATION, "s",
               open_low=True)
    for gust in gusts:
        within("gust force", abs(float(gust.force)), 0.0, MAX_GUST_FORCE, "N (in magnitude)")


def _measurement(t, v, z, signals: dict[str, float]) -> dict[str, float]:
    """The assist's measurements at one instant: states plus the perceived signals."""
    state = SIM_STATES.unpack(z)
    return {
        "t": float(t), "v": float(v), "theta_near": signals["theta_near"],
        "theta_far": signals["theta_far"], "delta": float(state["delta"]),
        "delta_dot": float(state["delta_dot"]), "gamma_s": signals["gamma_s"],
        "r": float(state["r"]), "gamma_d": float(state["gamma_d"]), "s": signals["s"],
        "y_cg": signals["y_cg"], "psi_l": signals["psi_l"], "rho": signals["rho"],
    }


def _make_log(t, v, f_w, gamma_a, Z, S) -> dict[str, np.ndarray]:
    """The log columns (docs/log-format.md) from the state and signal rows of the run."""
    state, sig = SIM_STATES.unpack(Z), STEP_SIGNALS.unpack(S)
    return {
        "t": t, "v": v, "theta_near": sig["theta_near"], "theta_far": sig["theta_far"],
        "delta_sw": state["delta"].copy(), "gamma_s": sig["gamma_s"],
        "gamma_d": state["gamma_d"].copy(), "gamma_a": gamma_a.copy(), "y_cg": sig["y_cg"],
        "psi_l": sig["psi_l"], "rho": sig["rho"], "s": sig["s"], "x": state["X"].copy(),
        "y": state["Y"].copy(), "heading": state["psi"].copy(), "f_w": f_w.copy(),
    }


NOISY_COLUMNS = ("theta_near", "theta_far", "delta_sw", "gamma_s", "gamma_d")


def _add_measurement_noise(log, measurement_noise, rng) -> None:
    if isinstance(measurement_noise, dict):
        stds = dict(measurement_noise)
        unknown = sorted(set(stds) - set(log))
        if unknown:
            raise ValueError(f"measurement noise for unknown column(s): {', '.join(unknown)}")
    elif measurement_noise > 0:
        stds = {c: measurement_noise * float(np.sqrt(np.mean(log[c] ** 2)))
                for c in NOISY_COLUMNS}
    else:
        return
    for column, std in stds.items():
        if std > 0:
            log[column] = log[column] + rng.normal(0.0, std, log[column].shape)
