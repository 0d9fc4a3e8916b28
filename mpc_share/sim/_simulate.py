"""Closed-loop simulator: the driver model steers the vehicle along a track by itself.

The vehicle pose is integrated in world coordinates, so the visual angles come from the
real geometry: the pose is projected onto the track every integration step (near angle,
docs/model.md) and the tangent-point far angle is read from a table of the exact geometric
angle over (arc length, lateral offset). Dynamics run at ``dt`` (default 1 ms, RK4); the
log and the assist hook run at ``log_dt`` (default 10 ms) and ``assist.period``.

The whole integration step is one CasADi Function compiled to native code once for every
track (:mod:`mpc_share.sim._step`): the track's tables reach it as data, through pointers
into a window that moves along with the vehicle (:mod:`mpc_share.sim._geometry`). Python
only loops over log samples in chunks, calling the native code on fixed buffers that a
chunk's few rows are copied into and out of. An assist whose step is native code too
(``Assist``'s ``native_step``) runs its regular control periods in a native loop
(:mod:`mpc_share.sim._native_loop`), with the same results to the last bit.
"""

from __future__ import annotations

import itertools
import math
import operator
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from mpc_share.params import DriverParams, HumanVariant, VehicleParams
from mpc_share.road import Track
from mpc_share.sim._events import (
    Distraction,
    Gust,
    HandsOff,
    frozen_mask,
    gust_force,
    hands_off_mask,
)
from mpc_share.sim._geometry import TrackData, track_data
from mpc_share.sim._metrics import closed_loop_metrics
from mpc_share.sim._native_loop import (
    CHECK_FAILED,
    FROM_T,
    FROM_V,
    NATIVE_ERROR,
    NativeLoop,
    native_loop_library,
)
from mpc_share.sim._options import MAX_DURATION, MAX_GUST_FORCE, SimulationOptions
from mpc_share.sim._step import (
    BLOCK,
    DELAY_SLOTS,
    HUMAN_PARAMS,
    SHORT_BLOCK,
    SIM_STATES,
    STEP_INPUTS,
    STEP_SIGNALS,
    SimFunctions,
    sim_functions,
)

__all__ = [
    "Distraction",
    "Gust",
    "HandsOff",
    "Assist",
    "SimulationResult",
    "simulate",
    "SimulationOptions",
    "coloured_noise",
    "human_vector",
    "SIM_STATES",
    "MAX_DURATION",
    "SPEED_RANGE",
    "MAX_GUST_FORCE",
    "DIVERGENCE_LIMIT",
]

SPEED_RANGE = (0.5, 100.0)  # m/s: beyond is a typo or a unit error
# A state beyond this magnitude (m, rad, N·m, …; the world position stays within the
# 100 km a track may have) means the closed loop diverged, even before overflowing.
DIVERGENCE_LIMIT = 1e6
# Lateral offset from the centre line beyond which the vehicle has left the road (m),
# several lane widths. Past it the road-frame signals (near and far angles, the
# projection on the centre line) no longer describe what a driver sees, so the run ends
# as a lost loop rather than go on with meaningless perception.
OFF_ROAD_M = 20.0
# Log rows handed to ``on_rows`` at a time (20 s at 100 Hz): large enough for a writer's
# batches, small enough to overlap the writing with the run.
STREAM_ROWS = 2000


class Assist(Protocol):
    """What the simulator needs from an assistance controller.

    ``period`` is the control period (s). ``step`` receives the measurements of one
    control instant (a dict of floats: ``t, v, theta_near, theta_far, delta, delta_dot,
    gamma_s, r`` (yaw rate), ``gamma_d, s, y_cg, psi_l, rho``) and returns the assist
    torque ``gamma_a`` (N·m), optionally with a dict of floats to log (e.g. the QP status).

    An assist may also have ``native_step() -> NativeStep | None``: its step as a native
    function, which the simulator then calls from native code (the results are those of
    ``step``).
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


def _check_arguments(track: Any, vehicle: Any, driver: Any, speed: Any, options: Any,
                     assist: Any) -> None:
    """A TypeError naming the argument of :func:`simulate` that has the wrong type (instead
    of an ``AttributeError`` deep inside the run), and a ValueError for a speed profile
    whose times do not increase."""
    for name, value, kind, hint in (
            ("track", track, Track, "mpc_share.load_track(...)"),
            ("vehicle", vehicle, VehicleParams, "mpc_share.load_vehicle(...)"),
            ("driver", driver, (DriverParams, HumanVariant),
             "mpc_share.load_driver(...) or mpc_share.params.load_human(...)")):
        if not isinstance(value, kind):
            names = " or ".join(k.__name__ for k in (kind if isinstance(kind, tuple) else (kind,)))
            raise TypeError(f"simulate: {name} must be a {names} ({hint}), "
                            f"got {type(value).__name__}")
    if options is not None and not isinstance(options, SimulationOptions):
        raise TypeError(f"simulate: options must be a SimulationOptions, "
                        f"got {type(options).__name__}")
    if assist is not None and not (callable(getattr(assist, "step", None))
                                   and hasattr(assist, "period")):
        raise TypeError(f"simulate: assist must have a period and a step(t, measurement) "
                        f"method, got {type(assist).__name__}")
    if isinstance(speed, (str, bytes, bool)):
        raise TypeError(f"simulate: speed must be a number (m/s), a (t, v) profile or a "
                        f"callable, got {speed!r}")
    if isinstance(speed, tuple):
        try:
            t_prof, v_prof = (np.asarray(a, dtype=float) for a in speed)
        except (TypeError, ValueError):
            raise ValueError("simulate: a speed profile is a pair (t, v) of number "
                             "sequences") from None
        if t_prof.ndim != 1 or t_prof.shape != v_prof.shape or t_prof.size < 1:
            raise ValueError(f"simulate: the speed profile's t and v must be two sequences "
                             f"of one length, got {t_prof.shape} and {v_prof.shape}")
        if not np.all(np.isfinite(t_prof)) or np.any(np.diff(t_prof) <= 0):
            raise ValueError("simulate: the speed profile's times must be finite and "
                             "strictly increasing")


def _speed_at(speed: float | Callable[[np.ndarray], np.ndarray] | tuple, t: np.ndarray):
    if callable(speed):
        v = np.asarray(speed(t), dtype=float)
    elif isinstance(speed, tuple):
        t_prof, v_prof = (np.asarray(a, dtype=float) for a in speed)
        v = np.interp(t, t_prof, v_prof)
    else:
        v = np.full(t.shape, float(speed))
    lo, hi = SPEED_RANGE
    if not np.all((v >= lo) & (v <= hi)):  # also False for NaN
        raise ValueError(f"speed must stay within {lo:g}–{hi:g} m/s throughout the run")
    return v


def simulate(
    track: Track,
    vehicle: VehicleParams,
    driver: DriverParams | HumanVariant,
    speed: float | tuple[Sequence[float], Sequence[float]] | Callable = 60 / 3.6,
    *,
    options: SimulationOptions | None = None,
    assist: Assist | None = None,
    progress: Callable[[float], None] | None = None,
    on_rows: Callable[[dict[str, np.ndarray]], None] | None = None,
    **changes: Any,
) -> SimulationResult:
    """Simulate the driver model steering the vehicle along ``track``.

    Parameters
    ----------
    track : Track
        The road.
    vehicle : VehicleParams
        Vehicle and steering-column parameters.
    driver : DriverParams or HumanVariant
        Driver parameters, or a human variant that steers unlike the driver model
        (:func:`mpc_share.params.load_human`).
    speed : float, (t, v) or callable
        Constant speed (m/s), a ``(t, v)`` profile (s, m/s) or a callable ``v(t)``.
    options : SimulationOptions, optional
        How the run is simulated (default ``SimulationOptions()``): duration, start and
        end, steps, far point, events, noises and their seed, initial offset.
    assist : Assist, optional
        Controller called every ``assist.period`` s; supplies ``gamma_a``.
    progress : callable, optional
        Callback receiving the fraction of the run done.
    on_rows : callable, optional
        Called with each run of finished log rows (a dict of columns, those of the
        returned log, in order) while the simulation goes on, so that a writer can save
        them meanwhile (:class:`mpc_share.logs.LogStream`). Needs ``measurement_noise``
        0: that noise is drawn once the run is over.
    **changes
        Fields of :class:`SimulationOptions` replacing those of ``options``, e.g.
        ``simulate(track, vehicle, driver, 20.0, duration=30.0, seed=1)``; an unknown
        name is a ``TypeError``.

    Returns
    -------
    SimulationResult
        The log (docs/log-format.md, one row per ``log_dt``) and the metrics
        (docs/metrics.md).

    Raises
    ------
    ValueError
        An option out of its range (the message names it), ``s_end`` beyond the track.
    TypeError
        An unknown keyword, or an argument of the wrong type (the message names it).
    """
    _check_arguments(track, vehicle, driver, speed, options, assist)
    options = options if options is not None else SimulationOptions()
    if changes:
        options = options.replace(**changes)
    duration, s_start, dt, log_dt = (options.duration, options.s_start, options.dt,
                                     options.log_dt)
    far_point, far_filter, motor_noise = options.far_point, options.far_filter, \
        options.motor_noise
    distractions, gusts, hands_off = options.distractions, options.gusts, options.hands_off
    measurement_noise = (dict(options.measurement_noise)
                         if isinstance(options.measurement_noise, tuple)
                         else options.measurement_noise)
    initial_offset = options.initial_offset
    n_sub = int(round(log_dt / dt))
    s_end = track.length - 1.0 if options.s_end is None else options.s_end
    if not 0 <= s_start < s_end <= track.length:
        raise ValueError(f"need 0 <= s_start < s_end <= {track.length:.1f} m (track length)")
    if on_rows is not None and (isinstance(measurement_noise, dict) or measurement_noise > 0):
        raise ValueError("on_rows needs measurement_noise 0: that noise is drawn at the end")
    human = driver if isinstance(driver, HumanVariant) else HumanVariant(driver)
    if human.reaction_delay is not None and human.reaction_delay > (DELAY_SLOTS - 1) * dt:
        raise ValueError(f"human.reaction_delay {human.reaction_delay:g} s is longer than "
                         f"the simulator's delay line, {(DELAY_SLOTS - 1) * dt:g} s at dt = "
                         f"{dt:g} s")
    if motor_noise == 0:
        motor_noise = human.motor_noise
    rng = np.random.default_rng(options.seed)
    functions = sim_functions(float(dt), n_sub, far_point, options.compiled,
                              variants=human.far_point == "preview"
                              or human.reaction_delay is not None)
    data = track_data(track)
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
    noise = (coloured_noise(rng, motor_noise, human.motor_noise_tau, log_dt, n_total)
             if motor_noise > 0 else np.zeros(n_total))
    if human.far_point == "preview" and human.preview_time * float(np.max(v)) > 150.0:
        raise ValueError("human.preview_time looks beyond 150 m at this speed: the "
                         "simulator's track window reaches about 200 m ahead")
    # One row per sample (C order): a run of rows is the column-major matrix the native
    # code reads and writes in place.
    inputs = np.zeros((n_total, len(STEP_INPUTS)))
    released = hands_off_mask(hands_off, t)
    for name, values in (("v", v), ("f_w", f_w), ("freeze", freeze), ("motor_noise", noise),
                         ("hands_off", released)):
        inputs[:, STEP_INPUTS.slot(name)] = values
    slot_gamma_a = STEP_INPUTS.slot("gamma_a")
    slot_near_frozen = STEP_INPUTS.slot("theta_near_frozen")
    slot_far_frozen = STEP_INPUTS.slot("theta_far_frozen")

    x0, y0, h0, _ = (float(a[0]) for a in track.evaluate([s_start]))
    # Z[k]: the state at the start of sample k; S[k]: the signals read then.
    Z = np.empty((n_total + 1, len(SIM_STATES)))
    S = np.empty((n_total, len(STEP_SIGNALS)))
    Z[0] = SIM_STATES.pack({"X": x0 - initial_offset * math.sin(h0),
                            "Y": y0 + initial_offset * math.cos(h0), "psi": h0,
                            "s": s_start}, default=0.0)
    runner = _Runner(functions, data, vehicle.to_vector(), human.driver.to_vector(),
                     human_vector(human), far_filter)
    slot_s = SIM_STATES.slot("s")
    travelled = np.concatenate([[0.0], np.cumsum(v * log_dt)])

    # Chunk boundaries: every assist period, and at the start of each distraction (to
    # read the values that are frozen). Without assist, chunks of 1 s for progress.
    period = int(round(assist.period / log_dt)) if assist is not None else int(round(1 / log_dt))
    period = max(period, 1)
    cuts = set(range(0, n_total, period))
    cuts.update(int(np.argmax(t >= e.t0)) for e in distractions if e.t0 < t_max)
    cuts = sorted(c for c in cuts if c < n_total) + [n_total]

    assist_log: dict[str, np.ndarray] = {}
    # (first sample, end sample, names, values) of the log extras of each control step not
    # yet in assist_log (copied: an assist may hand the same dict back every step).
    assist_steps: list[tuple[int, int, tuple, tuple]] = []
    frozen = {"theta_near": 0.0, "theta_far": 0.0}
    end_index = n_total

    def rows(sl: slice) -> dict[str, np.ndarray]:
        _store_extras(assist_log, assist_steps, n_total)
        assist_steps.clear()
        log = _make_log(t[sl], v[sl], f_w[sl], inputs[sl, slot_gamma_a],
                        np.ascontiguousarray(Z[sl].T), np.ascontiguousarray(S[sl].T))
        if hands_off:
            log["hands_off"] = released[sl].copy()
        for key, values in assist_log.items():
            log[key] = values[sl]
        return log

    emitted = 0  # log rows handed to on_rows so far
    progress_next = 0.0  # simulated time of the next progress report, s
    native = _native_loop(assist, runner, cuts, period, freeze,
                          {"Z": Z, "S": S, "inputs": inputs, "t": t, "travelled": travelled},
                          s_end)
    slot_v = STEP_INPUTS.slot("v")
    s_now = float(Z[0, slot_s])

    def finish(a: int, b_cut: int) -> bool:
        """After the chunk ``a…b_cut``: the divergence check, progress; whether the run
        reached ``s_end`` (then ``end_index`` is set)."""
        nonlocal progress_next, end_index, s_now
        z = Z[b_cut]
        if not _within(z.tolist(), -DIVERGENCE_LIMIT, DIVERGENCE_LIMIT):  # NaN, infinities
            raise FloatingPointError(
                f"the simulation diverged at t = {t[b_cut - 1]:.2f} s: the driver and vehicle "
                "parameters make the closed loop unstable, or too stiff for the "
                f"integration step dt = {dt:g} s")
        s_now = float(z[slot_s])
        if progress is not None and t[b_cut - 1] >= progress_next:
            # Once per simulated second: the assist's chunks are far shorter.
            progress_next = t[b_cut - 1] + 1.0
            progress(min(1.0, max(t[b_cut - 1] / t_max, (s_now - s_start) / (s_end - s_start))))
        if s_now >= s_end:
            reached = np.flatnonzero(Z[a:b_cut, slot_s] >= s_end)
            end_index = a + (int(reached.min()) if reached.size else b_cut - a)
            return True
        return False

    wall0 = time.perf_counter()
    i, b_cut = 0, 0
    while i < len(cuts) - 1:
        a, b_cut = cuts[i], cuts[i + 1]
        if on_rows is not None and a - emitted >= STREAM_ROWS:
            on_rows(rows(slice(emitted, a)))  # rows before a are final
            emitted = a
        if native is not None and native.regular[i]:
            # A run of regular control periods in native code, ending where Python has
            # something to do (the next stream of rows, the next progress report).
            n = native.periods_from(i)
            if on_rows is not None:
                n = min(n, -(-(emitted + STREAM_ROWS - a) // period))
            if progress is not None:
                due = int(np.searchsorted(t, progress_next))
                n = min(n, max(1, -(-(due + 1 - a) // period)))
            ran, why = native.run(a, n)
            if why == NATIVE_ERROR:
                raise RuntimeError("a compiled simulator function reported an error")
            if ran:
                b_cut = a + ran * period
                outs = native.outs[:ran]
                native.step.commit(outs, inputs[a:b_cut:period, slot_v])
                names, values = native.step.extras(outs)
                assist_steps.append((a, b_cut, names, values, period))
                i += ran
                last = b_cut - period
                if why == CHECK_FAILED:
                    runner.check(S, last, b_cut)  # raises as the Python loop would
                if finish(last, b_cut):
                    break
                continue
        z, t_a, v_a = Z[a], float(t[a]), float(v[a])
        s_here = float(z[slot_s])
        s_last = runner.s_last if runner.holds(s_here) else runner.move_window(s_here)
        # What the sensors read at the start of the chunk (the log row of sample a gets
        # the same signals).
        signals = runner.perceive(z, v_a)
        if freeze[a] > 0.5 and (a == 0 or freeze[a - 1] < 0.5):
            # Start of a distraction: freeze what the driver saw at this instant (held in
            # the inputs until the next one).
            frozen = {"theta_near": signals[_SIGNAL_NEAR],
                      "theta_far": signals[_SIGNAL_FAR_HUMAN]}
            inputs[a:, slot_near_frozen] = frozen["theta_near"]
            inputs[a:, slot_far_frozen] = frozen["theta_far"]
        if assist is not None:
            out = assist.step(t_a, _measurement(t_a, v_a, z, signals))
            gamma_a, extra = (out if isinstance(out, tuple) else (out, {}))
            inputs[a:b_cut, slot_gamma_a] = float(gamma_a)
            assist_steps.append((a, b_cut, tuple(extra), tuple(extra.values())))
        k, s_k = a, s_here
        while k < b_cut:
            if k > a:  # the window ran out before the cut (a fast or long chunk): move on
                s_k = float(Z[k, slot_s])
                s_last = runner.move_window(s_k)
            b = _chunk_end(k, b_cut, travelled, s_k, s_last, data.length)
            runner.run(Z, S, inputs, k, b)
            k = b
        i += 1
        if finish(a, b_cut):
            break
    wall = time.perf_counter() - wall0
    if progress is not None:  # where the run ended, whatever the last report said
        progress(min(1.0, max(t[b_cut - 1] / t_max, (s_now - s_start) / (s_end - s_start))))
    sl = slice(0, max(end_index, 2))
    if on_rows is not None and sl.stop > emitted:
        on_rows(rows(slice(emitted, sl.stop)))
    log = rows(sl)
    _add_measurement_noise(log, measurement_noise, rng)
    metrics = closed_loop_metrics(log, track.lane_width, vehicle.width)
    info = {"wall_s": wall, "sim_s": float(log["t"][-1]), "steps": int(sl.stop * n_sub),
            "dt": dt, "log_dt": log_dt, "far_point": far_point, "human": human.to_mapping(),
            "completed": bool(log["s"][-1] >= s_end - v[sl][-1] * log_dt * 2)}
    return SimulationResult(log, metrics, info)


def human_vector(human: HumanVariant) -> np.ndarray:
    """The variant as the compiled step's human parameters (``HUMAN_PARAMS`` order)."""
    exact = human.reaction_delay is not None
    return np.asarray(HUMAN_PARAMS.pack({
        "T_N2": human.T_N2, "preview_weight": float(human.far_point == "preview"),
        "preview_time": human.preview_time, "delay_weight": float(exact),
        "reaction_delay": human.reaction_delay if exact else 0.0}), dtype=float).ravel()


def coloured_noise(rng: np.random.Generator, std: float, tau: float, dt: float,
                   n: int) -> np.ndarray:
    """``n`` samples of motor noise of standard deviation ``std`` (N·m).

    White (independent samples) for ``tau = 0``; otherwise white noise through a
    first-order low-pass of time constant ``tau`` (s), sampled exactly every ``dt`` (s):
    the stationary AR(1) process ``e[k] = a·e[k−1] + sqrt(1 − a²)·std·w[k]``,
    ``a = exp(−dt/tau)``, started in its stationary distribution.
    """
    white = rng.normal(0.0, std, n)
    if tau <= 0 or n == 0:
        return white
    from scipy.signal import lfilter

    a = math.exp(-dt / tau)
    drive = white * math.sqrt(1 - a * a)
    drive[0] = white[0]  # the first sample already stationary
    return lfilter([1.0], [1.0, -a], drive)


class _Runner:
    """Calls the native functions through fixed buffers: numpy memory the native code reads
    and writes in place, the rows of a chunk copied in and out (pointing a buffer at other
    memory costs more than copying the few rows of a chunk)."""

    # The integration functions and the samples each integrates per call.
    integration_calls = (("step", 1), ("short_block", SHORT_BLOCK), ("block", BLOCK))
    n_signals = len(STEP_SIGNALS)

    def __init__(self, functions: SimFunctions, data: TrackData, p_v: np.ndarray,
                 p_d: np.ndarray, p_h: np.ndarray, far_tc: float):
        self.data = data
        self.functions = functions
        self._keep = [np.ascontiguousarray(p_v, dtype=float),
                      np.ascontiguousarray(p_d, dtype=float),
                      np.ascontiguousarray(p_h, dtype=float), np.array([float(far_tc)])]
        self.parameters = tuple(self._keep)  # p_v, p_d, p_h, far_tc
        self.window_version = 0  # counts the moves of the window
        self._z = np.zeros(len(SIM_STATES))  # the state a call starts from
        self._v = np.zeros(1)
        self._signals = np.zeros(len(STEP_SIGNALS))
        self._s_placed, self._s_keep = math.inf, -math.inf  # no window yet
        # The delay line in and out of each call (the native code must not read and write
        # one array): the output is copied back after the call.
        self._line = np.zeros(DELAY_SLOTS)
        self._line_out = np.zeros(DELAY_SLOTS)
        self.buffers = {}
        for name in ("perceive", "step", "block", "short_block"):
            self.buffers[name] = getattr(functions, name).buffer()
        p_v_, p_d_, p_h_, far_tc_ = (memoryview(a) for a in self._keep)
        perceive, self._perceive = self.buffers["perceive"]
        for i, arg in ((0, memoryview(self._z)), (1, memoryview(self._v)), (2, p_v_),
                       (3, p_h_), (4, far_tc_)):
            perceive.set_arg(i, arg)
        perceive.set_res(0, memoryview(self._signals))
        # Each integration function with its samples per call and its input and output
        # rows (sample by sample, as in Z, inputs and S).
        calls = []
        for name, samples in self.integration_calls:
            buffer, evaluate = self.buffers[name]
            rows = (np.zeros((samples, len(STEP_INPUTS))), np.zeros((samples, len(SIM_STATES))),
                    np.zeros((samples, len(STEP_SIGNALS))))
            for i, arg in ((0, self._z), (1, self._line), (2, rows[0]), (3, p_v_), (4, p_d_),
                           (5, p_h_), (6, far_tc_)):
                buffer.set_arg(i, memoryview(arg))
            for i, res in ((0, rows[1]), (1, self._line_out), (2, rows[2])):
                buffer.set_res(i, memoryview(res))
            calls.append((samples, *rows, evaluate))
        # The call for n samples still to run (n up to BLOCK): the longest that fits.
        self._call_for = [None] + [[c for c in calls if c[0] <= n][-1]
                                   for n in range(1, BLOCK + 1)]

    def holds(self, s: float) -> bool:
        """Whether the current window may serve a chunk from ``s`` (m) as it is.

        Moving the window costs more than a short chunk's integration (the assist's
        chunks are one control period long), so it stays while the vehicle is in the
        first quarter of the stretch it covers ahead of where it was placed (or it covers
        the rest of the track); the chunks still end before its end (:func:`_chunk_end`).
        """
        return self._s_placed <= s <= self._s_keep

    @property
    def s_last(self) -> float:
        """The largest arc length the current window covers, m."""
        return self._s_last

    def move_window(self, s: float) -> float:
        """Point the geometry inputs at the window around ``s`` (m); returns its end, m."""
        geo, centre, far, s_last = self.data.window(s)
        self._window = (geo, centre, far)  # the buffers point into these arrays
        views = [memoryview(a) for a in self._window]
        for name, first in (("perceive", 5), ("step", 7), ("block", 7), ("short_block", 7)):
            for i, view in enumerate(views):
                self.buffers[name][0].set_arg(first + i, view)
        self._s_first = float(geo[1])
        self._s_last = s_last
        self._s_placed = s
        self._s_keep = s + 0.25 * (s_last - s)
        self.window_version += 1
        return s_last

    @property
    def window(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The geometry inputs ``(geo, centre, far)`` of the current window."""
        return self._window

    @property
    def window_span(self) -> tuple[float, float, float, float]:
        """Where the window was placed and may still serve a chunk from (:meth:`holds`),
        and the first and last arc lengths it covers, m."""
        return self._s_placed, self._s_keep, self._s_first, self._s_last

    @property
    def line(self) -> np.ndarray:
        """The delay line a call reads (the exact reaction delay's visual commands)."""
        return self._line

    @property
    def line_out(self) -> np.ndarray:
        """The delay line a call writes (copied into :attr:`line` after it)."""
        return self._line_out

    def perceive(self, z: np.ndarray, v: float) -> list[float]:
        """The :data:`STEP_SIGNALS` (in that order) the sensors read in world state ``z``
        at speed ``v``."""
        self._z[:] = z
        self._v[0] = v
        self._perceive()
        return self._signals.tolist()

    def run(self, Z: np.ndarray, S: np.ndarray, inputs: np.ndarray, a: int, b: int) -> None:
        """Samples ``a`` to ``b − 1``: ``Z[a + 1 : b + 1]`` and ``S[a:b]`` from ``Z[a]``."""
        k = a
        while k < b:
            samples, u_rows, z_rows, s_rows, evaluate = self._call_for[min(b - k, BLOCK)]
            self._z[:] = Z[k]
            u_rows[:] = inputs[k:k + samples]
            evaluate()
            Z[k + 1:k + 1 + samples] = z_rows
            S[k:k + samples] = s_rows
            self._line[:] = self._line_out
            k += samples
        self.check(S, a, b)

    def check(self, S: np.ndarray, a: int, b: int) -> None:
        """Raise ``FloatingPointError`` when the signals ``S[a:b]`` leave the road geometry
        around the vehicle (a NaN is left to the divergence check)."""
        reached = S[a:b, _SIGNAL_S].tolist()
        if not (_within(reached, self._s_first, self._s_last)
                and _within(S[a:b, _SIGNAL_Y].tolist(), -OFF_ROAD_M, OFF_ROAD_M)):
            if all(map(math.isfinite, reached)):  # a NaN is reported as a divergence
                # Thrown far off the road or turned round: the loop has lost the lane as
                # a diverging one does, and the road geometry around the vehicle ends.
                raise FloatingPointError(
                    "the vehicle left the road geometry around it (thrown off the road or "
                    "turned round): the closed loop lost the lane")


def _within(values: list[float], lo: float, hi: float) -> bool:
    """Whether every value lies in ``lo…hi`` (``lo`` finite); ``False`` if one is NaN.

    Plain floats: for the few values of a chunk this is cheaper than numpy. ``min`` and
    ``max`` may pass over a NaN, their sum never does.
    """
    return not values or (lo <= min(values) and max(values) <= hi
                          and not math.isnan(sum(values)))


def _chunk_end(a: int, b: int, travelled: np.ndarray, s: float, s_last: float,
               length: float) -> int:
    """The end of a chunk from sample ``a`` that keeps the vehicle inside its window.

    ``travelled`` is the distance driven at the log speeds (m, cumulative); the arc length
    can grow faster than the speed inside a bend (by 1/(1 − curvature·offset)), so only
    half of the window ahead is used.
    """
    if not math.isfinite(s_last):
        return b
    allowed = travelled[a] + 0.5 * (s_last - s)
    if travelled[b] <= allowed:  # what the search below would find, without it
        return b
    end = int(np.searchsorted(travelled, allowed, side="right")) - 1
    return max(a + 1, min(b, end))


_SIGNAL_S = STEP_SIGNALS.slot("s")
_SIGNAL_Y = STEP_SIGNALS.slot("y_cg")
_SIGNAL_NEAR = STEP_SIGNALS.slot("theta_near")
_SIGNAL_FAR_HUMAN = STEP_SIGNALS.slot("theta_far_human")
# The assist's measurements after t and v, in this order, and where each is read in the
# state row followed by the perceived signals (the rest: the signals).
_MEASURED = ("theta_near", "theta_far", "delta", "delta_dot", "gamma_s", "r", "gamma_d", "s",
             "y_cg", "psi_l", "rho")
_FROM_STATE = ("delta", "delta_dot", "r", "gamma_d")
_MEASURED_AT = tuple(
    SIM_STATES.slot(name) if name in _FROM_STATE else len(SIM_STATES) + STEP_SIGNALS.slot(name)
    for name in _MEASURED)
_PICK_MEASURED = operator.itemgetter(*_MEASURED_AT)
_MEASUREMENT_NAMES = ("t", "v", *_MEASURED)
# Where the native loop reads each measurement (the same values as _measurement).
_MEASUREMENT_SOURCE = {"t": FROM_T, "v": FROM_V, **dict(zip(_MEASURED, _MEASURED_AT,
                                                            strict=True))}
# The most control periods one call of the native loop runs (the size of its output rows).
NATIVE_PERIODS = 256


def _native_loop(assist: Assist | None, runner: _Runner, cuts: list[int], period: int,
                 freeze: np.ndarray, arrays: dict[str, np.ndarray],
                 s_end: float) -> NativeLoop | None:
    """The native loop of an assisted run (:mod:`mpc_share.sim._native_loop`), or ``None``
    when the assist offers no native step, the simulator's functions run interpreted or
    nothing can be compiled."""
    offer = getattr(assist, "native_step", None)
    if offer is None or runner.functions.libraries is None:
        return None
    step = offer()
    if step is None or not set(step.sample_names) <= set(_MEASUREMENT_SOURCE):
        return None
    library = native_loop_library()
    if library is None:
        return None
    starts = np.asarray(cuts[:-1])
    begins_distraction = (freeze[starts] > 0.5) & (
        (starts == 0) | (freeze[np.maximum(starts - 1, 0)] < 0.5))
    regular = (np.diff(cuts) == period) & ~begins_distraction
    slots = {"nz": len(SIM_STATES), "ns": len(STEP_SIGNALS), "ni": len(STEP_INPUTS),
             "slot_s": SIM_STATES.slot("s"), "slot_v": STEP_INPUTS.slot("v"),
             "slot_gamma_a": STEP_INPUTS.slot("gamma_a"), "signal_s": _SIGNAL_S,
             "signal_y": _SIGNAL_Y, "period": period}
    limits = {"s_end": s_end, "off_road": OFF_ROAD_M, "divergence": DIVERGENCE_LIMIT}
    return NativeLoop(library, runner, step, arrays, slots, limits,
                      [_MEASUREMENT_SOURCE[name] for name in step.sample_names], regular,
                      NATIVE_PERIODS)


def _measurement(t: float, v: float, z: np.ndarray, signals: list[float]) -> dict[str, float]:
    """The assist's measurements at time ``t`` (s) and speed ``v`` (m/s): states ``z``
    plus the perceived ``signals`` (:data:`STEP_SIGNALS` order)."""
    return dict(zip(_MEASUREMENT_NAMES, (t, v, *_PICK_MEASURED(z.tolist() + signals)),
                    strict=True))


def _store_extras(assist_log: dict[str, np.ndarray], steps: list[tuple], n_total: int) -> None:
    """Write the log extras of consecutive control steps into the columns of
    ``assist_log``, one per name (NaN where a step had none), created in the order the
    names first appear.

    Each entry of ``steps`` is ``(first sample, end sample, names, values)`` of one
    control step, or ``(first, end, names, rows, period)`` of a run of steps of the
    native loop (one row of values per step, ``period`` samples each). A run of entries
    with the same names goes in as one array per name.
    """
    for names, group in itertools.groupby(steps, key=operator.itemgetter(2)):
        if not names:
            continue
        group = list(group)
        pieces, lengths = [], []  # rows of values, and the samples of each row
        for single, entries in itertools.groupby(group, key=lambda entry: len(entry) == 4):
            entries = list(entries)
            if single:
                pieces.append(np.array([entry[3] for entry in entries], dtype=float))
                lengths.append(np.array([entry[1] - entry[0] for entry in entries]))
                continue
            for entry in entries:
                pieces.append(np.asarray(entry[3], dtype=float))
                lengths.append(np.full(len(entry[3]), entry[4]))
        values = np.concatenate(pieces)
        repeats = np.concatenate(lengths)
        first, end = group[0][0], group[-1][1]
        for j, name in enumerate(names):
            if name not in assist_log:
                assist_log[name] = np.full(n_total, np.nan)
            assist_log[name][first:end] = np.repeat(values[:, j], repeats)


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
