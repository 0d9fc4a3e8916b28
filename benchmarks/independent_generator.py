"""A second driving-log generator, written from the equations and independent of the package.

The driver of Mars et al. (HFES 2011), the linear single-track vehicle with its steering
column, and a road of clothoids and arcs, as written in ``docs/model.md``, coded here
again without any of the package's model, road or simulator code. What differs from the
package's simulator on purpose:

* **integration**: scipy's adaptive DOP853 (the solver behind ``solve_ivp``; LSODA on
  request), relative tolerance 1e-7, absolute 1e-9, steps of at most 5 ms, stepped one
  accepted step at a time;
* **delay**: the processing delay ``tau_p`` is an exact transport delay of the visual
  command ``w``: a history buffer of ``w`` every 0.25 ms, filled from each accepted
  step's dense output and linearly interpolated, with the steps capped below ``tau_p``
  so that every delayed value a stage needs is already stored; no Padé approximant;
* **kinematics**: the pose in road (Frenet) coordinates, exact in the angles:
  ``s' = v·cos(psi_L + beta)/(1 − rho·y)``, ``y' = v·sin(psi_L + beta)``,
  ``psi_L' = r − rho·s'``;
* **far angle**: its own tangent-point search (the extreme bearing of the inside lane
  edge within 60 m, refined by a parabola through the three best samples), tabulated over
  distance and lateral offset and interpolated (cubic in distance, linear in offset);
* **motor noise**: a coloured (Ornstein–Uhlenbeck) torque noise at the driver's command,
  *before* the neuromuscular lag, and/or one added to the driver torque after it;
* **sensors**: every channel through the same analog anti-alias filter (second-order
  Butterworth, simulated at 1 kHz), then sampled at the log rate; the visual angles come
  from a camera at its own frame rate, with a latency, held between frames; white sensor
  noise last.

Structural variants the identification model cannot represent are options of the same
generator (:class:`GeneratorConfig`): a second neuromuscular lag ``T_N2``, a far point at
a preview time instead of the tangent point, gains that drift linearly over the log, a
column whose damping or inertia differs from the vehicle file, cornering stiffnesses
scaled. Data defects are applied to the sampled log afterwards (:func:`apply_defect`).

Only :func:`mpc_share.logs.write_log` (the log file) and :mod:`mpc_share.params` (the
parameter values) come from the package.

    python benchmarks/independent_generator.py run.csv --driver paper:S1 --seed 3
    python benchmarks/independent_generator.py run.csv --nm2 0.05 --motor-noise 1.0 \\
        --motor-tau 0.3 --camera-rate 25 --defect spikes:theta_near:10

writes ``run.csv`` (docs/log-format.md) and ``run.truth.json`` (the generating
parameters, the variant and the defect with its magnitude).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
import zlib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path
from typing import Any

import numpy as np
from scipy.integrate import DOP853, LSODA
from scipy.interpolate import CubicSpline
from scipy.signal import butter, lfilter, sosfilt, sosfilt_zi

from mpc_share.logs import write_log
from mpc_share.params import load_driver, load_vehicle

DRIVER_NAMES = ("Kp", "Kc", "T_I", "T_L", "tau_p", "Kr", "Kt", "T_N")
FINE_DT = 1e-3  # s: the grid the sensors and the anti-alias filter run on
HIST_DT = 2.5e-4  # s: spacing of the delay's history buffer
ROAD_DS = 0.05  # m: spacing of the centre-line table
FAR_DS = 0.5  # m: spacing of the far-angle table along the road
FAR_DY = 0.1  # m: spacing of its lateral offsets
FAR_OFFSETS = np.round(np.arange(-1.6, 1.6001, FAR_DY), 10)  # m
LOOKAHEAD = 60.0  # m: how far the tangent point is searched
EDGE_DU = 0.5  # m: spacing of the inside-edge samples in that search (refined by a parabola)
MAX_STEP = 5e-3  # s: the integrator's largest step (resolves the noise inputs)
RTOL, ATOL = 1e-7, 1e-9
NOISE_DT = 0.01  # s: knots of the noises' splines
WIND_TAU = 1.5  # s: time constant of the crosswind gusts
HOLD_LAG = 0.01  # s: least delay of an intermittent driver's held command
FRICTION_RATE = 0.02  # rad/s: steering rate over which the column friction is smoothed
METHODS = {"DOP853": DOP853, "LSODA": LSODA}


class GeneratorError(ValueError):
    """A configuration the generator cannot run (or a drive that leaves the road)."""


# --------------------------------------------------------------------------- road


@dataclass(frozen=True)
class Road:
    """A road of segments laid end to end, starting at the origin heading east.

    Parameters
    ----------
    segments : sequence of (float, float, float)
        ``(length, curvature_start, curvature_end)`` per segment, m and 1/m (> 0 left);
        the curvature varies linearly along a segment (a clothoid; equal ends: an arc or
        a straight).
    lane_width : float
        Lane width, m; the centre line is the lane centre.
    """

    segments: tuple[tuple[float, float, float], ...]
    lane_width: float = 3.5
    _tables: dict = field(default_factory=dict, compare=False, repr=False)

    @property
    def length(self) -> float:
        """Total length, m."""
        return float(sum(seg[0] for seg in self.segments))

    def centre_table(self) -> dict[str, np.ndarray]:
        """Centre line every ``ROAD_DS`` m: ``s``, ``x``, ``y``, ``heading``, ``rho``."""
        if "centre" not in self._tables:
            n = int(round(self.length / ROAD_DS)) + 1
            s = np.arange(n) * ROAD_DS
            knots_s = np.concatenate([[0.0], np.cumsum([seg[0] for seg in self.segments])])
            rho = np.empty(n)
            heading = np.empty(n)
            h0 = 0.0
            for (length, k0, k1), a in zip(self.segments, knots_s[:-1], strict=True):
                inside = (s >= a - 1e-9) & (s <= a + length + 1e-9)
                u = s[inside] - a
                rho[inside] = k0 + (k1 - k0) * u / length
                # heading is the integral of a linear curvature: exact quadratic
                heading[inside] = h0 + k0 * u + 0.5 * (k1 - k0) * u ** 2 / length
                h0 += k0 * length + 0.5 * (k1 - k0) * length
            # positions by Simpson's rule, with the exact (quadratic) heading at midpoints
            h_mid = heading[:-1] + ROAD_DS / 2 * rho[:-1] + ROAD_DS / 8 * (rho[1:] - rho[:-1])
            dx = ROAD_DS / 6.0 * (np.cos(heading[:-1]) + 4 * np.cos(h_mid) + np.cos(heading[1:]))
            dy = ROAD_DS / 6.0 * (np.sin(heading[:-1]) + 4 * np.sin(h_mid) + np.sin(heading[1:]))
            x = np.concatenate([[0.0], np.cumsum(dx)])
            y = np.concatenate([[0.0], np.cumsum(dy)])
            self._tables["centre"] = {"s": s, "x": x, "y": y, "heading": heading, "rho": rho}
        return self._tables["centre"]

    def at(self, s: np.ndarray) -> dict[str, np.ndarray]:
        """Centre-line ``x``, ``y`` (m), ``heading`` (rad), ``rho`` (1/m) at ``s`` (m)."""
        tab = self.centre_table()
        s = np.clip(np.asarray(s, dtype=float), 0.0, self.length)
        return {key: np.interp(s, tab["s"], tab[key]) for key in ("x", "y", "heading", "rho")}

    def tangent_angle(self, s: np.ndarray, offset: np.ndarray) -> np.ndarray:
        """Far angle of the tangent point seen from ``offset`` m left of the centre at ``s``.

        Bearing of the inside lane edge's extreme point within ``LOOKAHEAD`` m, from the
        road's direction at ``s``; the road direction at the end of the window stands
        for the edge beyond it, so the angle is 0 on a straight, rad.
        """
        s = np.atleast_1d(np.asarray(s, dtype=float))
        offset = np.broadcast_to(np.asarray(offset, dtype=float), s.shape)
        out = np.empty(s.shape)
        u = np.arange(1, int(round(LOOKAHEAD / EDGE_DU)) + 1) * EDGE_DU
        half = 0.5 * self.lane_width
        for lo in range(0, s.size, 1000):
            sl = slice(lo, lo + 1000)
            here = self.at(s[sl])
            eye_x = here["x"] - offset[sl] * np.sin(here["heading"])
            eye_y = here["y"] + offset[sl] * np.cos(here["heading"])
            ahead = self.at(s[sl, None] + u[None, :])
            end_dir = ahead["heading"][:, -1] - here["heading"]
            ends = []
            for side in (+1.0, -1.0):  # left edge, right edge
                ex = ahead["x"] - side * half * np.sin(ahead["heading"])
                ey = ahead["y"] + side * half * np.cos(ahead["heading"])
                bearing = (np.arctan2(ey - eye_y[:, None], ex - eye_x[:, None])
                           - here["heading"][:, None])
                bearing = (bearing + np.pi) % (2 * np.pi) - np.pi
                pick = np.argmin(bearing, axis=1) if side > 0 else np.argmax(bearing, axis=1)
                pick = np.clip(pick, 1, u.size - 2)
                rows = np.arange(pick.size)
                b0, b1, b2 = (bearing[rows, pick - 1], bearing[rows, pick], bearing[rows, pick + 1])
                curv = b0 - 2 * b1 + b2
                safe = np.abs(curv) > 1e-15
                vertex = np.where(safe, b1 - (b2 - b0) ** 2 / (8 * np.where(safe, curv, 1.0)), b1)
                extreme = np.minimum(vertex, b1) if side > 0 else np.maximum(vertex, b1)
                ends.append(np.minimum(extreme, end_dir) if side > 0
                            else np.maximum(extreme, end_dir))
            left, right = ends
            out[sl] = np.where(left > 0, left, np.where(right < 0, right, 0.0))
        return out

    def far_table(self) -> np.ndarray:
        """Tangent-point far angle every ``FAR_DS`` m (rows) and ``FAR_OFFSETS`` (columns)."""
        if "far" not in self._tables:
            s = np.arange(int(self.length / FAR_DS) + 1) * FAR_DS
            table = np.zeros((s.size, FAR_OFFSETS.size))
            # with no curvature within the look-ahead the angle is 0: skip those rows
            tab = self.centre_table()
            bent = np.abs(tab["rho"]) > 0
            window = int(round(LOOKAHEAD / ROAD_DS))
            count = np.concatenate([[0], np.cumsum(bent)])
            first = (s / ROAD_DS).round().astype(int)
            last = np.minimum(first + window + 1, bent.size)
            rows = np.flatnonzero(count[last] - count[first] > 0)
            ss, oo = np.meshgrid(s[rows], FAR_OFFSETS, indexing="ij")
            table[rows] = self.tangent_angle(ss.ravel(), oo.ravel()).reshape(ss.shape)
            self._tables["far"] = table
        return self._tables["far"]

    def to_track_toml(self, name: str = "generated") -> str:
        """The road as a track file of the package's format (docs/tracks.md)."""
        lines = [f'name = "{name}"', f"lane_width = {self.lane_width!r}", ""]
        for length, k0, k1 in self.segments:
            lines.append("[[segment]]")
            if k0 == k1 == 0.0:
                lines += ['kind = "straight"', f"length = {length!r}"]
            elif k0 == k1:
                lines += ['kind = "arc"', f"length = {length!r}", f"radius = {1.0 / k0!r}"]
            else:
                lines += ['kind = "clothoid"', f"length = {length!r}",
                          f"curvature_start = {k0!r}", f"curvature_end = {k1!r}"]
            lines.append("")
        return "\n".join(lines)


def random_road(rng: np.random.Generator, length: float,
                radius: tuple[float, float] = (200.0, 450.0), lane_width: float = 3.5) -> Road:
    """Alternating left and right arcs joined by clothoids, after a 100 m straight.

    Parameters
    ----------
    rng : numpy.random.Generator
        Source of the radii and lengths.
    length : float
        Least total length, m.
    radius : (float, float)
        Range of the arcs' radii, m.
    lane_width : float
        m.
    """
    segs: list[tuple[float, float, float]] = [(100.0, 0.0, 0.0)]
    k_prev, total = 0.0, 100.0
    sign = 1.0 if rng.random() < 0.5 else -1.0
    while total < length + LOOKAHEAD + 50.0:
        k = sign / float(rng.uniform(*radius))
        clo = float(np.round(rng.uniform(30.0, 50.0) * 2) / 2)
        arc = float(np.round(rng.uniform(80.0, 180.0) * 2) / 2)
        segs += [(clo, k_prev, k), (arc, k, k)]
        total += clo + arc
        k_prev, sign = k, -sign
    segs += [(40.0, k_prev, 0.0), (LOOKAHEAD + 40.0, 0.0, 0.0)]
    return Road(tuple(segs), lane_width)


# --------------------------------------------------------------------------- configuration


@dataclass(frozen=True)
class GeneratorConfig:
    """Everything one generated drive depends on.

    Parameters
    ----------
    driver : str
        Driver parameter set, ``paper:S1`` … or a TOML file (read with
        :func:`mpc_share.params.load_driver`).
    overrides : mapping of str to float
        Driver parameters replaced after loading (docs/model.md units).
    seed : int
        Seed of the road, the speed profile's phase and every noise.
    duration : float
        Log length, s.
    speed_kmh : (float, float, float)
        Speed ``mean + amplitude·sin(2πt/period + phase)``: mean and amplitude (km/h),
        period (s); the phase is drawn from the seed.
    road_radius : (float, float)
        Range of the arcs' radii, m.
    road : Road, optional
        A road to drive instead of a random one.
    nm2 : float
        Time constant of a second neuromuscular lag after the first, s (0: none).
    preview : float
        > 0: the driver's far angle is the bearing of the centre-line point ``v·preview``
        metres ahead instead of the tangent point (the log still records the tangent
        point), s.
    drift : float
        Kp, Kc and Kt drift linearly from ``(1 − drift)`` to ``(1 + drift)`` times their
        value over the log, -.
    bs_scale, is_scale, cf_scale : float
        Column damping, column inertia and both cornering stiffnesses, as multiples of
        the vehicle file's values (the identification reads the file), -.
    motor_noise, motor_tau : float
        Std (N·m) and time constant (s) of the coloured noise at the driver's command,
        before the neuromuscular lag.
    torque_noise, torque_tau : float
        Std (N·m) and time constant (s) of a noise added to the driver torque after the
        neuromuscular lag.
    camera_rate, camera_latency : float
        Frame rate of the camera that measures the visual angles (Hz) and the time from
        a frame's exposure to its value in the log (s); held between frames.
    antialias_hz : float
        Cut-off of the second-order Butterworth anti-alias filter on every channel, Hz
        (0: none).
    sensor_noise : float
        White sensor noise, std as a fraction of each measured channel's RMS, -.
    log_rate : float
        Sampling rate of the log, Hz.
    column_friction : float
        Coulomb friction of the steering column (smoothed over 0.02 rad/s of steering
        rate), N·m; the vehicle file has none.
    crosswind : float
        Std of a lateral force on the vehicle (gusts: Ornstein–Uhlenbeck, 1.5 s), N.
    speed_gain : float
        Exponent ``k``: Kp and Kc scale as ``(v / v_mean)^k`` (the driver steers harder
        at speed), -.
    deadzone : float
        The driver ignores near angles below this magnitude (a dead band on the
        perceived near angle), rad.
    intermittent : float
        > 0: the driver updates the visual command at this rate and holds it between
        updates (intermittent control), Hz; the held value is that of the update at
        least ``max(tau_p, 10 ms)`` back.
    torque_limit : float
        > 0: the driver's torque command saturates smoothly (``L·tanh(u/L)``) at this
        magnitude, N·m.
    far_delay : float
        > 0: the anticipation (the far-angle part of the command) reaches the
        neuromuscular system this much later than the compensation, s (a driver whose
        two channels have different processing delays; the model has one, ``tau_p``).
    near_scale : float
        The driver's near point at this multiple of the logged one's distance ``l_s``:
        the near angle the driver acts on is ``2ψ + y/(near_scale·l_s)``, the log's
        ``2ψ + y/l_s``, -.
    """

    driver: str = "paper:S1"
    overrides: Mapping[str, float] = field(default_factory=dict)
    seed: int = 0
    duration: float = 120.0
    speed_kmh: tuple[float, float, float] = (65.0, 20.0, 40.0)
    road_radius: tuple[float, float] = (200.0, 450.0)
    road: Road | None = None
    nm2: float = 0.0
    preview: float = 0.0
    drift: float = 0.0
    bs_scale: float = 1.0
    is_scale: float = 1.0
    cf_scale: float = 1.0
    motor_noise: float = 0.0
    motor_tau: float = 0.3
    torque_noise: float = 0.5
    torque_tau: float = 0.01
    camera_rate: float = 100.0
    camera_latency: float = 0.0
    antialias_hz: float = 25.0
    sensor_noise: float = 0.005
    log_rate: float = 100.0
    column_friction: float = 0.0
    crosswind: float = 0.0
    speed_gain: float = 0.0
    deadzone: float = 0.0
    intermittent: float = 0.0
    torque_limit: float = 0.0
    near_scale: float = 1.0
    far_delay: float = 0.0

    def rng(self, key: str) -> np.random.Generator:
        """A generator for one purpose of this seed (the same draws whatever else runs)."""
        return np.random.default_rng([self.seed, zlib.crc32(key.encode())])

    def check(self) -> None:
        """Raise :class:`GeneratorError` on a value the generator cannot use."""
        positive = {"duration": self.duration, "log_rate": self.log_rate,
                    "camera_rate": self.camera_rate, "motor_tau": self.motor_tau,
                    "torque_tau": self.torque_tau, "bs_scale": self.bs_scale,
                    "is_scale": self.is_scale, "cf_scale": self.cf_scale,
                    "near_scale": self.near_scale}
        for name, value in positive.items():
            if not value > 0:
                raise GeneratorError(f"{name} must be > 0, got {value}")
        for name in ("nm2", "preview", "drift", "motor_noise", "torque_noise",
                     "camera_latency", "antialias_hz", "sensor_noise", "column_friction",
                     "crosswind", "deadzone", "intermittent", "torque_limit", "far_delay"):
            if getattr(self, name) < 0:
                raise GeneratorError(f"{name} must be >= 0, got {getattr(self, name)}")
        if self.drift >= 1:
            raise GeneratorError(f"drift must be < 1, got {self.drift}")
        if self.camera_rate > self.log_rate * 10 or self.log_rate > 1.0 / FINE_DT / 2:
            raise GeneratorError("camera_rate and log_rate must stay below 500 Hz")
        if self.antialias_hz >= 0.5 / FINE_DT:
            raise GeneratorError(f"antialias_hz must be below {0.5 / FINE_DT:g} Hz")
        if 0 < self.far_delay < 4 * HIST_DT:
            raise GeneratorError(f"far_delay must be 0 or at least {4 * HIST_DT * 1e3:g} ms")
        tau = driver_values(self)["tau_p"]
        if 0 < tau < 4 * HIST_DT:
            raise GeneratorError(f"tau_p must be 0 or at least {4 * HIST_DT * 1e3:g} ms, "
                                 f"got {tau * 1e3:g} ms")
        bad = set(self.overrides) - set(DRIVER_NAMES)
        if bad:
            raise GeneratorError(f"unknown driver parameter(s) {sorted(bad)}")

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready description (the road as its segments)."""
        out = {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}
        out["overrides"] = dict(self.overrides)
        out["road"] = None if self.road is None else [list(seg) for seg in self.road.segments]
        return out


def driver_values(config: GeneratorConfig) -> dict[str, float]:
    """The generating driver parameters (docs/model.md units)."""
    params = load_driver(config.driver).as_dict()
    values = {name: float(params[name]) for name in DRIVER_NAMES}
    values.update({k: float(v) for k, v in config.overrides.items()})
    return values


def road_for(config: GeneratorConfig) -> Road:
    """The road of a configuration: its own, or one drawn from the seed long enough.

    Drawn roads are kept per process (their far-angle table is the costly part), so the
    variants of one seed share one.
    """
    if config.road is not None:
        return config.road
    mean, amp, _ = config.speed_kmh
    length = (mean + abs(amp)) / 3.6 * config.duration
    return _drawn_road(config.seed, length, tuple(config.road_radius))


@lru_cache(maxsize=8)
def _drawn_road(seed: int, length: float, radius: tuple[float, float]) -> Road:
    rng = np.random.default_rng([seed, zlib.crc32(b"road")])
    return random_road(rng, length, radius)


def speed_function(config: GeneratorConfig):
    """``v(t)``, m/s, for a float or an array ``t`` (s)."""
    mean, amp, period = config.speed_kmh
    phase = float(config.rng("speed").uniform(0.0, 2 * np.pi)) if amp else 0.0
    omega = 2 * np.pi / period

    def v(t):
        if isinstance(t, float):
            return (mean + amp * math.sin(omega * t + phase)) / 3.6
        return (mean + amp * np.sin(omega * np.asarray(t) + phase)) / 3.6
    return v


def ou_noise(rng: np.random.Generator, n: int, std: float, tau: float, dt: float) -> np.ndarray:
    """``n`` samples ``dt`` apart of an Ornstein–Uhlenbeck noise (stationary std ``std``,
    time constant ``tau``), exactly discretised; zeros when ``std`` is 0."""
    if std <= 0:
        return np.zeros(n)
    phi = math.exp(-dt / tau)
    e = rng.normal(0.0, std * math.sqrt(1 - phi * phi), n)
    x = np.empty(n)
    x[0] = rng.normal(0.0, std)
    for i in range(1, n):
        x[i] = phi * x[i - 1] + e[i]
    return x


class _Smooth:
    """A cubic spline through samples ``dt`` apart, evaluated cheaply at one float.

    The noises enter the right-hand side through it: a smooth input keeps the adaptive
    integrator's steps long (a held input would restart it at every hold).
    """

    def __init__(self, samples: np.ndarray, dt: float):
        self.dt = dt
        self.spline = CubicSpline(np.arange(samples.size) * dt, samples)
        self.c = self.spline.c.T.tolist()
        self.last = samples.size - 2
        self.zero = not np.any(samples)

    def __call__(self, t: float) -> float:
        if self.zero:
            return 0.0
        i = min(int(t / self.dt), self.last)
        u = t - i * self.dt
        c0, c1, c2, c3 = self.c[i]
        return ((c0 * u + c1) * u + c2) * u + c3

    def many(self, t: np.ndarray) -> np.ndarray:
        """Values at an array of times."""
        return np.zeros_like(t) if self.zero else self.spline(t)


# --------------------------------------------------------------------------- simulation


class _Model:
    """The closed loop's right-hand side, with the delay's history buffer.

    The two noises are Ornstein–Uhlenbeck samples every ``NOISE_DT`` joined by a cubic
    spline.
    """

    def __init__(self, config: GeneratorConfig, road: Road):
        self.cfg = config
        self.road = road
        d = driver_values(config)
        self.d = d
        veh = load_vehicle().as_dict()
        self.M, self.J, self.lf, self.lr = veh["M"], veh["J"], veh["lf"], veh["lr"]
        self.cf = veh["mu"] * veh["cf0"] * config.cf_scale
        self.cr = veh["mu"] * veh["cr0"] * config.cf_scale
        self.Rs, self.l_s = veh["Rs"], veh["l_s"]
        self.Is = veh["Is"] * config.is_scale
        self.Bs = veh["Bs"] * config.bs_scale
        self.Tsb = 2 * veh["Km"] * self.cf * veh["eta_t"] / self.Rs
        self.v = speed_function(config)
        # The delay the history buffer serves: tau_p, or with intermittent updates at least
        # HOLD_LAG (an update is read from the stored history, never from a step still
        # being taken).
        self.tau = max(d["tau_p"], HOLD_LAG) if config.intermittent > 0 else d["tau_p"]
        n_knots = int(math.ceil(config.duration / NOISE_DT)) + 4
        self.motor = _Smooth(ou_noise(config.rng("motor noise"), n_knots, config.motor_noise,
                                      config.motor_tau, NOISE_DT), NOISE_DT)
        self.torque = _Smooth(ou_noise(config.rng("torque noise"), n_knots,
                                       config.torque_noise, config.torque_tau, NOISE_DT),
                              NOISE_DT)
        self.wind = _Smooth(ou_noise(config.rng("crosswind"), n_knots, config.crosswind,
                                     WIND_TAU, NOISE_DT), NOISE_DT)
        self.v_mean = config.speed_kmh[0] / 3.6
        self.late = 0  # delayed values asked for beyond the history (must stay 0)
        tab = road.centre_table()
        # plain lists: scalar indexing of a list is several times cheaper than of an array
        self.rho_tab, self.x_tab, self.y_tab, self.h_tab = (
            tab["rho"].tolist(), tab["x"].tolist(), tab["y"].tolist(), tab["heading"].tolist())
        self.far = road.far_table().tolist()
        self.n_far = len(self.far)
        self.n_road = len(self.rho_tab)
        self.length = road.length
        self.hist = np.zeros(int(config.duration / HIST_DT) + 10)
        self.hist_far = np.zeros_like(self.hist)  # the far-angle part of w alone
        self.hist_n = 0  # samples of w stored so far, from t = 0
        # The history is kept when a delayed value is ever read from it.
        self.stores = self.tau > 0 or config.far_delay > 0
        self.nm2 = config.nm2 > 0
        self.n_state = 10 if self.nm2 else 9
        self.a = d["T_L"] / d["T_I"]

    # -- inputs -------------------------------------------------------------
    def gains(self, t):
        """Kp, Kc, Kt at time t (drifting linearly when asked; Kp and Kc scaled with the
        speed when asked)."""
        d = self.d
        f = 1.0 + self.cfg.drift * (2.0 * t / self.cfg.duration - 1.0)
        g = f
        if self.cfg.speed_gain:
            g = f * (self.v(t) / self.v_mean) ** self.cfg.speed_gain
        return d["Kp"] * g, d["Kc"] * g, d["Kt"] * f

    def perceived_near(self, theta_near):
        """The near angle the driver acts on (a dead band when asked), rad."""
        band = self.cfg.deadzone
        if band <= 0:
            return theta_near
        if isinstance(theta_near, float):
            return math.copysign(max(abs(theta_near) - band, 0.0), theta_near)
        return np.sign(theta_near) * np.maximum(np.abs(theta_near) - band, 0.0)

    def driver_near(self, psi, y):
        """The near angle the driver acts on, from the heading error and the offset (a
        float or arrays), rad: the near point at ``near_scale`` times ``l_s``."""
        return self.perceived_near(2.0 * psi + y / (self.l_s * self.cfg.near_scale))

    def _road(self, s: float, tab: list) -> float:
        q = min(max(s, 0.0), self.length) / ROAD_DS
        i = min(int(q), self.n_road - 2)
        return tab[i] + (q - i) * (tab[i + 1] - tab[i])

    def far_angle(self, s: float, y: float) -> float:
        """Tangent-point far angle (table: Catmull–Rom in s, linear in the offset), rad."""
        q = min(max(s, 0.0), self.length) / FAR_DS
        i = min(max(int(q), 1), self.n_far - 3)
        f = q - i
        p = (y - FAR_OFFSETS[0]) / FAR_DY
        if p < 0 or p > FAR_OFFSETS.size - 1:
            raise GeneratorError(f"the vehicle left the lane ({y:+.2f} m from the centre)")
        j = min(int(p), FAR_OFFSETS.size - 2)
        g = p - j
        r0, r1, r2, r3 = self.far[i - 1], self.far[i], self.far[i + 1], self.far[i + 2]
        out = 0.0
        for jj, wgt in ((j, 1.0 - g), (j + 1, g)):
            p0, p1, p2, p3 = r0[jj], r1[jj], r2[jj], r3[jj]
            out += wgt * (p1 + 0.5 * f * (p2 - p0 + f * (2 * p0 - 5 * p1 + 4 * p2 - p3
                                                         + f * (3 * (p1 - p2) + p3 - p0))))
        return out

    def preview_angle(self, s: float, y: float, v: float) -> float:
        """Bearing of the centre-line point ``v·preview`` ahead, from the road direction."""
        h = self._road(s, self.h_tab)
        ex = self._road(s, self.x_tab) - y * math.sin(h)
        ey = self._road(s, self.y_tab) + y * math.cos(h)
        ahead = s + v * self.cfg.preview
        b = math.atan2(self._road(ahead, self.y_tab) - ey, self._road(ahead, self.x_tab) - ex) - h
        return (b + math.pi) % (2 * math.pi) - math.pi

    def driver_far(self, s: float, y: float, v: float) -> float:
        """The far angle the driver acts on, rad."""
        return self.preview_angle(s, y, v) if self.cfg.preview > 0 else self.far_angle(s, y)

    def command(self, t: float, z) -> float:
        """The visual command ``w`` (before the delay), rad."""
        return sum(self.command_parts(t, z))

    def command_parts(self, t: float, z) -> tuple[float, float]:
        """The far-angle (anticipation) and near-angle (compensation) parts of ``w``."""
        s, y, psi = z[0], z[1], z[2]
        v = self.v(t)
        kp, kc, _ = self.gains(t)
        theta_near = self.driver_near(psi, y)
        return kp * self.driver_far(s, y, v), -kc / v * (self.a * theta_near
                                                          + (1 - self.a) * z[7])

    def delayed(self, t: float, z) -> float:
        """``w(t − tau_p)`` from the history buffer (the current command when tau_p = 0),
        its far-angle part ``far_delay`` older still when that is set."""
        if self.tau <= 0:
            far, near = self.command_parts(t, z)
            value = far + near
        else:
            seen = t - self.tau
            if self.cfg.intermittent > 0:  # the last update, held
                seen = math.floor(seen * self.cfg.intermittent + 1e-9) / self.cfg.intermittent
            value = self._read(self.hist, seen)
            far = self._read(self.hist_far, t - self.tau) if self.cfg.far_delay > 0 else 0.0
        if self.cfg.far_delay > 0:
            value += self._read(self.hist_far, t - self.tau - self.cfg.far_delay) - far
        return value

    def _read(self, buffer: np.ndarray, seen: float) -> float:
        """The history ``buffer`` at time ``seen`` (linear between its points)."""
        q = seen / HIST_DT
        if q <= 0:
            return float(buffer[0])
        i = int(q)
        if i + 1 >= self.hist_n:
            # the step is capped below tau_p, so this is never reached; counted to prove it
            self.late += 1
            return float(buffer[self.hist_n - 1])
        f = q - i
        return float(buffer[i] + f * (buffer[i + 1] - buffer[i]))

    # -- dynamics -------------------------------------------------------------
    def rhs(self, t: float, zz):
        z = zz.tolist()
        s, y, psi, beta, r, delta, ddelta, x1 = z[:8]
        t = float(t)
        v = self.v(t)
        rho = self._road(s, self.rho_tab)
        cf, cr, M, J, lf, lr, Rs = self.cf, self.cr, self.M, self.J, self.lf, self.lr, self.Rs
        ds = v * math.cos(psi + beta) / (1.0 - rho * y)
        dy = v * math.sin(psi + beta)
        dpsi = r - rho * ds
        dbeta = (-2 * (cf + cr) / (M * v) * beta + (-1 + 2 * (lr * cr - lf * cf) / (M * v * v)) * r
                 + 2 * cf / (M * v * Rs) * delta + self.wind(t) / (M * v))
        dr = (2 * (lr * cr - lf * cf) / J * beta - 2 * (lr * lr * cr + lf * lf * cf) / (J * v) * r
              + 2 * cf * lf / (J * Rs) * delta)
        gamma_s = self.Tsb * (delta / Rs - beta - lf * r / v)
        gamma_d = (z[9] if self.nm2 else z[8]) + self.torque(t)
        friction = (self.cfg.column_friction * math.tanh(ddelta / FRICTION_RATE)
                    if self.cfg.column_friction else 0.0)
        dddelta = (gamma_d - gamma_s - self.Bs * ddelta - friction) / self.Is
        theta_near = self.driver_near(psi, y)
        dx1 = (theta_near - x1) / self.d["T_I"]
        _, _, kt = self.gains(t)
        cmd = ((self.d["Kr"] * v + kt) * self.delayed(t, z) - kt * delta - gamma_s
               + self.motor(t))
        if self.cfg.torque_limit > 0:
            cmd = self.cfg.torque_limit * math.tanh(cmd / self.cfg.torque_limit)
        dq = (cmd - z[8]) / self.d["T_N"]
        if self.nm2:
            return [ds, dy, dpsi, dbeta, dr, ddelta, dddelta, dx1, dq,
                    (z[8] - z[9]) / self.cfg.nm2]
        return [ds, dy, dpsi, dbeta, dr, ddelta, dddelta, dx1, dq]

    def store(self, sol, t0: float, t1: float) -> None:
        """Append ``w`` on the history grid over (t0, t1] from the chunk's dense output."""
        start = self.hist_n
        stop = int(math.floor(t1 / HIST_DT + 1e-9)) + 1
        if stop <= start:
            return
        times = np.arange(start, stop) * HIST_DT
        z = sol(np.clip(times, t0, t1))
        v = self.v(times)
        kp, kc, _ = self.gains(times)
        theta_near = self.driver_near(z[2], z[1])
        theta_far = np.array([self.driver_far(a, b, c) for a, b, c in
                              zip(z[0].tolist(), z[1].tolist(), v.tolist(), strict=True)])
        self.hist[start:stop] = kp * theta_far - kc / v * (self.a * theta_near
                                                           + (1 - self.a) * z[7])
        self.hist_far[start:stop] = kp * theta_far
        self.hist_n = stop


@dataclass
class Trajectory:
    """The true continuous-time signals on the fine grid (``FINE_DT``)."""

    t: np.ndarray
    signals: dict[str, np.ndarray]


def integrate(config: GeneratorConfig, road: Road | None = None, method: str = "DOP853"
              ) -> Trajectory:
    """Integrate the closed loop from rest in the lane centre; signals every ``FINE_DT``.

    ``method`` is ``"DOP853"`` or ``"LSODA"`` (scipy's solvers, stepped one by one so the
    delay's history is filled after every accepted step).

    Returns the pose (``s``, ``y_cg``, ``psi_l``), ``rho``, ``v``, the visual angles the
    *log* records (tangent point), ``delta_sw``, ``gamma_s``, ``gamma_d`` (including the
    torque noise), ``beta``, ``r``, the lead-lag state ``x1`` and the world pose ``x``,
    ``y``, ``heading``.
    """
    config.check()
    road = road_for(config) if road is None else road
    model = _Model(config, road)
    n_fine = int(round(config.duration / FINE_DT)) + 1
    t_fine = np.arange(n_fine) * FINE_DT
    states = np.empty((model.n_state, n_fine))
    z = np.zeros(model.n_state)
    # Steps shorter than tau_p (less one history spacing): every delayed value a stage
    # asks for lies in the part of the history already stored.
    max_step = MAX_STEP if model.tau <= 0 else min(MAX_STEP, model.tau - HIST_DT)
    # the command before t = 0 is that of the initial state (at rest on a straight)
    model.hist[0] = model.command(0.0, z)
    model.hist_far[0] = model.gains(0.0)[0] * model.driver_far(0.0, 0.0, model.v(0.0))
    model.hist_n = 1
    solver = METHODS[method](model.rhs, 0.0, z, config.duration, rtol=RTOL, atol=ATOL,
                             max_step=max_step)
    done = 0
    while solver.status == "running":
        t_old = solver.t
        message = solver.step()
        if solver.status == "failed":
            raise GeneratorError(f"integration failed at t = {t_old:.3f} s: {message}")
        dense = solver.dense_output()
        if model.stores:
            model.store(dense, t_old, solver.t)
        stop = n_fine if solver.status == "finished" else int(
            math.floor(solver.t / FINE_DT + 1e-9)) + 1
        if stop > done:
            states[:, done:stop] = dense(np.clip(t_fine[done:stop], t_old, solver.t))
            done = stop
    if model.late:
        raise GeneratorError(f"{model.late} delayed values were asked beyond the history")
    s, y, psi, beta, r, delta = states[:6]
    v = model.v(t_fine)
    gamma_d = (states[9] if model.nm2 else states[8]) + model.torque.many(t_fine)
    here = road.at(s)
    sig = {
        "s": s, "y_cg": y, "psi_l": psi, "rho": here["rho"], "v": v,
        "theta_near": 2.0 * psi + y / model.l_s,
        "theta_far": np.array([model.far_angle(a, b)
                               for a, b in zip(s.tolist(), y.tolist(), strict=True)]),
        "delta_sw": delta,
        "gamma_s": model.Tsb * (delta / model.Rs - beta - model.lf * r / v),
        "gamma_d": gamma_d, "beta": beta, "r": r, "x1": states[7],
        "x": here["x"] - y * np.sin(here["heading"]),
        "y": here["y"] + y * np.cos(here["heading"]),
        "heading": here["heading"] + psi,
    }
    return Trajectory(t_fine, sig)


# --------------------------------------------------------------------------- sensors

MEASURED = ("theta_near", "theta_far", "delta_sw", "gamma_s", "gamma_d")
"""Channels with sensor noise."""
CAMERA = ("theta_near", "theta_far")
"""Channels measured by the camera."""


def antialias(x: np.ndarray, cutoff: float) -> np.ndarray:
    """Second-order Butterworth low-pass at ``cutoff`` Hz on the fine grid, started at rest
    on the first value (0: the signal unchanged)."""
    if cutoff <= 0:
        return x
    sos = butter(2, cutoff, fs=1.0 / FINE_DT, output="sos")
    return sosfilt(sos, x, zi=sosfilt_zi(sos) * x[0])[0]


def camera_hold(t_fine: np.ndarray, x: np.ndarray, t_log: np.ndarray, rate: float,
                latency: float) -> np.ndarray:
    """What a camera at ``rate`` Hz, whose frame reaches the log ``latency`` s after its
    exposure and is held until the next, shows at ``t_log`` (before the first frame
    arrives: the first frame)."""
    frame = np.floor((t_log - latency) / (1.0 / rate) + 1e-9)
    t_exposure = np.maximum(frame, 0.0) / rate
    return np.interp(t_exposure, t_fine, x)


def sample(traj: Trajectory, config: GeneratorConfig) -> dict[str, np.ndarray]:
    """Sensors: anti-alias filter, camera (visual angles), sampling at ``log_rate``,
    white sensor noise. Returns a log with the columns of docs/log-format.md."""
    step = 1.0 / config.log_rate
    t_log = np.arange(int(math.floor(config.duration / step + 1e-9)) + 1) * step
    rng = config.rng("sensor noise")
    log: dict[str, np.ndarray] = {"t": t_log}
    for name in ("v", *MEASURED, "y_cg", "psi_l", "rho", "s", "x", "y", "heading", "beta", "r"):
        filtered = antialias(traj.signals[name], config.antialias_hz) if name in (
            "v", *MEASURED) else traj.signals[name]
        if name in CAMERA:
            log[name] = camera_hold(traj.t, filtered, t_log, config.camera_rate,
                                    config.camera_latency)
        else:
            log[name] = np.interp(t_log, traj.t, filtered)
    for name in MEASURED:
        rms = float(np.sqrt(np.mean(log[name] ** 2)))
        log[name] = log[name] + rng.normal(0.0, config.sensor_noise * rms, t_log.size)
    log["gamma_a"] = np.zeros_like(t_log)
    log["f_w"] = np.zeros_like(t_log)
    return log


# --------------------------------------------------------------------------- defects

DEFECTS = ("spikes", "clip", "flip", "units", "hold", "noise", "tnoise", "scale", "zeros",
           "stale", "still", "late", "lowpass", "quantize", "recal", "ramp", "backlash")
_POSITIVE = tuple(kind for kind in DEFECTS if kind not in ("flip", "units", "still"))
"""Defects whose third field is a positive number."""


def check_defect(spec: str) -> None:
    """Raise :class:`GeneratorError` unless ``spec`` is a defect :func:`apply_defect` knows
    (checked before a drive is integrated)."""
    parts = spec.split(":")
    args = {kind: 2 if kind == "flip" else 3 for kind in DEFECTS}
    if parts[0] not in args:
        raise GeneratorError(f"unknown defect {parts[0]!r}; one of {', '.join(DEFECTS)}")
    if len(parts) != args[parts[0]]:
        raise GeneratorError(f"malformed defect {spec!r}: expected {args[parts[0]]} fields "
                             "separated by ':'")
    bad = [c for c in parts[1].split("+") if c not in (*MEASURED, "v")]
    if bad:
        raise GeneratorError(f"defect {spec!r}: unknown channel(s) {bad}")
    if parts[0] == "units" and parts[2] not in ("deg", "kmh"):
        raise GeneratorError(f"defect {spec!r}: units are deg or kmh")
    if parts[0] in _POSITIVE:
        try:
            value = float(parts[2])
        except ValueError:
            raise GeneratorError(f"defect {spec!r}: {parts[2]!r} is not a number") from None
        if not value > 0:
            raise GeneratorError(f"defect {spec!r}: {parts[2]!r} must be > 0")
    if parts[0] == "still":
        try:
            float(parts[2])
        except ValueError:
            raise GeneratorError(f"defect {spec!r}: {parts[2]!r} is not a number") from None


def _backlash(x: np.ndarray, width: float) -> np.ndarray:
    """``x`` read through play of ``width``: the reading moves only when ``x`` leaves the
    band of ``width`` around it (the play operator), starting centred on ``x[0]``."""
    out = np.empty_like(x)
    y, half = float(x[0]), 0.5 * width
    for i, value in enumerate(x):
        y = min(max(y, value - half), value + half)
        out[i] = y
    return out


def apply_defect(log: Mapping[str, np.ndarray], spec: str, rng: np.random.Generator
                 ) -> dict[str, np.ndarray]:
    """A copy of ``log`` with one data defect.

    Parameters
    ----------
    log : mapping of str to numpy.ndarray
        A sampled log.
    spec : str
        ``KIND:CHANNEL[:ARG]`` (``CHANNEL`` may be several joined by ``+``):
        ``spikes:CHANNEL:COUNT`` (isolated spikes of 1–3 samples, 6–10 times the
        channel's std, either sign), ``clip:CHANNEL:FRACTION`` (the channel saturates at
        ± FRACTION of its largest magnitude), ``flip:CHANNEL`` (sign reversed),
        ``units:CHANNEL:deg`` (radians written as degrees) or ``units:v:kmh``,
        ``hold:CHANNEL:RATE`` (the channel held between samples of a RATE Hz sensor),
        ``noise:CHANNEL:FRACTION`` (white Gaussian noise, std FRACTION of the channel's
        RMS), ``tnoise:CHANNEL:FRACTION`` (the same with Student's t of 2 degrees of
        freedom, heavy-tailed, FRACTION of the RMS its scale), ``scale:CHANNEL:FACTOR``
        (a sensor's gain error: the channel times FACTOR), ``zeros:CHANNEL:COUNT``
        (COUNT dropouts of 0.3–1 s that the logger wrote as zeros, on every listed channel
        at once), ``stale:CHANNEL:COUNT`` (the same, the last value repeated instead) or
        ``still:CHANNEL:VALUE`` (a field the logger did not record, written as the
        constant VALUE over the whole log). Sensors unlike the model's:
        ``late:CHANNEL:SECONDS`` (the channel logged that much later than the others),
        ``lowpass:CHANNEL:HZ`` (a first-order sensor filter with that cut-off),
        ``quantize:CHANNEL:STEP`` (rounded to multiples of STEP, the channel's units),
        ``recal:CHANNEL:FACTOR`` (the sensor's gain FACTOR from the middle of the log on:
        recalibrated, or another sensor), ``ramp:CHANNEL:FRACTION`` (an offset drifting
        linearly from 0 to FRACTION of the channel's RMS over the log) and
        ``backlash:CHANNEL:WIDTH`` (play of WIDTH, the channel's units, between the sensor
        and what it measures: the reading follows only once the signal has crossed the
        gap, and stays put while it turns back within it).
    rng : numpy.random.Generator
        Source of the spikes' times and signs.

    Raises
    ------
    GeneratorError
        On a malformed ``spec``.
    """
    check_defect(spec)
    parts = spec.split(":")
    kind = parts[0]
    out = {k: np.array(v, dtype=float, copy=True) for k, v in log.items()}
    if kind in ("zeros", "stale"):  # one set of dropout times for every listed channel
        n = out["t"].size
        starts = rng.choice(np.arange(n // 20, n - n // 20), size=int(parts[2]), replace=False)
        dt = float(out["t"][1] - out["t"][0])
        widths = rng.uniform(0.3, 1.0, starts.size) / dt
    try:
        for channel in parts[1].split("+"):
            x = out[channel]
            if kind == "spikes":
                count = int(parts[2])
                sd = float(np.std(x))
                starts = rng.choice(np.arange(x.size // 20, x.size - 5), size=count,
                                    replace=False)
                for i in starts:
                    width = int(rng.integers(1, 4))
                    x[i:i + width] += rng.choice([-1.0, 1.0]) * rng.uniform(6.0, 10.0) * sd
            elif kind == "clip":
                level = float(parts[2]) * float(np.max(np.abs(x)))
                np.clip(x, -level, level, out=x)
            elif kind in ("noise", "tnoise"):
                scale = float(parts[2]) * float(np.sqrt(np.mean(x ** 2)))
                draw = rng.standard_t(2, x.size) if kind == "tnoise" else rng.normal(size=x.size)
                x += scale * draw
            elif kind == "flip":
                x *= -1.0
            elif kind in ("zeros", "stale"):
                for i, width in zip(starts, widths, strict=True):
                    x[i:i + int(width)] = 0.0 if kind == "zeros" else x[i - 1]
            elif kind == "scale":
                x *= float(parts[2])
            elif kind == "still":
                x[:] = float(parts[2])
            elif kind == "units":
                x *= {"deg": 180.0 / math.pi, "kmh": 3.6}[parts[2]]
            elif kind == "late":
                t = out["t"]
                x[:] = np.interp(t - float(parts[2]), t, x)  # the first value held before
            elif kind == "lowpass":
                dt = float(out["t"][1] - out["t"][0])
                a = math.exp(-2.0 * math.pi * float(parts[2]) * dt)
                x[:] = x[0] + lfilter([1.0 - a], [1.0, -a], x - x[0])
            elif kind == "quantize":
                x[:] = np.round(x / float(parts[2])) * float(parts[2])
            elif kind == "recal":
                x[x.size // 2:] *= float(parts[2])
            elif kind == "backlash":
                x[:] = _backlash(x, float(parts[2]))
            elif kind == "ramp":
                rms = float(np.sqrt(np.mean(x ** 2)))
                x += float(parts[2]) * rms * np.linspace(0.0, 1.0, x.size)
            else:  # hold
                t = out["t"]
                out[channel] = np.interp(np.floor(t * float(parts[2]) + 1e-9) / float(parts[2]),
                                         t, x)
    except (IndexError, KeyError, ValueError) as err:
        raise GeneratorError(f"malformed defect {spec!r} ({err!r})") from None
    return out


# --------------------------------------------------------------------------- top level


SAMPLING_FIELDS = ("camera_rate", "camera_latency", "antialias_hz", "sensor_noise", "log_rate")
"""Configuration fields that act on the sensors only: drives that differ in them alone
share one trajectory (:func:`physics_key`)."""


def physics_key(config: GeneratorConfig) -> str:
    """A stable text key of everything the trajectory depends on."""
    d = config.to_dict()
    for name in SAMPLING_FIELDS:
        d.pop(name)
    return json.dumps(d, sort_keys=True)


def generate(config: GeneratorConfig, defect: str | None = None, road: Road | None = None,
             trajectory: Trajectory | None = None
             ) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    """One log and its truth.

    Parameters
    ----------
    config : GeneratorConfig
        The drive.
    defect : str, optional
        A data defect (:func:`apply_defect`).
    road : Road, optional
        The road to drive (default: the configuration's own or a random one).
    trajectory : Trajectory, optional
        The drive's trajectory if already integrated (by a configuration with the same
        :func:`physics_key`); only the sensors are then simulated.

    Returns
    -------
    log : dict of str to numpy.ndarray
        SI columns of docs/log-format.md (plus ``beta`` and ``r``).
    truth : dict
        ``driver`` (the generating parameters), ``config``, ``defect``, ``vehicle`` (the
        generating column and tyre values).
    """
    if defect:
        check_defect(defect)
    road = road_for(config) if road is None else road
    traj = integrate(config, road) if trajectory is None else trajectory
    log = sample(traj, config)
    if defect:
        log = apply_defect(log, defect, config.rng("defect " + defect))
    veh = load_vehicle().as_dict()
    truth = {
        "driver": driver_values(config),
        "driver_set": config.driver,
        "config": config.to_dict() | {"road": [list(seg) for seg in road.segments]},
        "defect": defect,
        "vehicle": {"Is": veh["Is"] * config.is_scale, "Bs": veh["Bs"] * config.bs_scale,
                    "cf0": veh["cf0"] * config.cf_scale, "cr0": veh["cr0"] * config.cf_scale},
        "generator": "benchmarks/independent_generator.py",
    }
    return log, truth


def _parse_overrides(items: Sequence[str]) -> dict[str, float]:
    out = {}
    for item in items:
        name, _, value = item.partition("=")
        try:
            out[name.strip()] = float(value)
        except ValueError:
            raise GeneratorError(f"--set {item!r}: expected NAME=VALUE") from None
    return out


# The configuration's numbers the command line sets, one option each.
CLI_FIELDS = ("nm2", "preview", "drift", "bs_scale", "is_scale", "cf_scale", "motor_noise",
              "motor_tau", "torque_noise", "torque_tau", "camera_rate", "camera_latency",
              "antialias_hz", "sensor_noise", "log_rate", "column_friction", "crosswind",
              "speed_gain", "deadzone", "intermittent", "torque_limit", "near_scale",
              "far_delay")


def main(argv: Sequence[str] | None = None) -> int:
    """Command line: write a log and its truth JSON."""
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("out", type=Path, help="log to write (.csv or .parquet)")
    ap.add_argument("--truth", type=Path, help="truth JSON (default: OUT with .truth.json)")
    ap.add_argument("--driver", default="paper:S1")
    ap.add_argument("--set", action="append", default=[], metavar="NAME=VALUE",
                    help="override a driver parameter (repeatable)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--duration", type=float, default=120.0, help="s")
    ap.add_argument("--straight", action="store_true", help="near-straight road (radii 2–4 km)")
    defaults = GeneratorConfig()
    for name in CLI_FIELDS:
        ap.add_argument("--" + name.replace("_", "-"), type=float, default=getattr(defaults, name))
    ap.add_argument("--defect", help="e.g. spikes:theta_near:10, clip:gamma_d:0.6, flip:gamma_d")
    args = ap.parse_args(argv)
    try:
        kw = {name: getattr(args, name) for name in CLI_FIELDS}
        if args.straight:
            kw["road_radius"] = (2000.0, 4000.0)
        config = GeneratorConfig(driver=args.driver, overrides=_parse_overrides(args.set),
                                 seed=args.seed, duration=args.duration, **kw)
        log, truth = generate(config, args.defect)
        truth_path = args.truth or args.out.with_suffix(".truth.json")
        write_log(args.out, log)
        truth_path.write_text(json.dumps(truth, indent=1))
    except (ValueError, OSError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    print(f"wrote {args.out} ({log['t'].size} samples) and {truth_path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
