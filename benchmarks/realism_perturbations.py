"""Perturbations that real driving logs have and simulated ones lack.

Every ``perturb_*`` function takes a log (dict of str to 1-D numpy array, the simulator's
columns: ``t`` s, ``v`` m/s, ``theta_near``, ``theta_far``, ``delta_sw`` rad, ``gamma_s``,
``gamma_d``, ``gamma_a`` N·m, ...), a :class:`numpy.random.Generator` and keyword
parameters, and returns a new log; the input is never modified (columns that change are
new arrays, the others are shared). Functions that need no randomness still take ``rng``
so that all of them can be chained the same way.

:class:`ColumnFriction` is not a log perturbation but physics the identification model
lacks: a simulator hook (an object with the ``period``/``step`` interface of the
simulator's ``assist`` argument, whose torque acts on the steering column).

The module imports nothing from the package, so it stays valid while the package moves.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence

import numpy as np
from scipy.signal import lfilter

Log = dict[str, np.ndarray]

SENSOR_COLUMNS = ("theta_near", "theta_far", "delta_sw", "gamma_s", "gamma_d")
"""Measured channels that carry sensor noise (the simulator's noisy columns)."""

TORQUE_COLUMNS = ("gamma_d", "gamma_s", "gamma_a")
"""Torque channels, N·m."""


def _rms(values: np.ndarray) -> float:
    finite = values[np.isfinite(values)]
    return float(np.sqrt(np.mean(finite ** 2))) if finite.size else 0.0


def _step(log: Mapping[str, np.ndarray]) -> float:
    return float(np.median(np.diff(log["t"])))


# --------------------------------------------------------------------------- sensors


def perturb_white_noise(log: Mapping[str, np.ndarray], rng: np.random.Generator, *,
                        rel: float = 0.01, columns: Sequence[str] = SENSOR_COLUMNS) -> Log:
    """Add white Gaussian sensor noise.

    Parameters
    ----------
    log : mapping of str to numpy.ndarray
        The log.
    rng : numpy.random.Generator
        Source of the noise.
    rel : float
        Standard deviation as a fraction of each column's RMS (the simulator's
        ``measurement_noise`` convention), -.
    columns : sequence of str
        Columns to perturb.

    Returns
    -------
    dict of str to numpy.ndarray
        New log.
    """
    out = dict(log)
    for name in columns:
        out[name] = log[name] + rng.normal(0.0, rel * _rms(log[name]), log[name].shape)
    return out


def perturb_ar1_noise(log: Mapping[str, np.ndarray], rng: np.random.Generator, *,
                      phi: float = 0.9, rel: float = 0.015,
                      columns: Sequence[str] = SENSOR_COLUMNS) -> Log:
    """Add stationary AR(1) (coloured) noise, e.g. slow sensor drift or vibration.

    ``e[k] = phi·e[k-1] + w[k]``, with ``w`` white and scaled so that ``e`` has a
    stationary standard deviation of ``rel`` times the column's RMS; ``e[0]`` is drawn
    from the stationary distribution so the noise has no start-up transient.

    Parameters
    ----------
    log : mapping of str to numpy.ndarray
        The log.
    rng : numpy.random.Generator
        Source of the noise.
    phi : float
        Autoregressive coefficient per sample, ``0 <= phi < 1``, -.
    rel : float
        Stationary standard deviation as a fraction of each column's RMS, -.
    columns : sequence of str
        Columns to perturb.

    Returns
    -------
    dict of str to numpy.ndarray
        New log.
    """
    if not 0.0 <= phi < 1.0:
        raise ValueError(f"phi must be in [0, 1), got {phi}")
    out = dict(log)
    for name in columns:
        sd = rel * _rms(log[name])
        w = rng.normal(0.0, sd * math.sqrt(1.0 - phi ** 2), log[name].size)
        w[0] = rng.normal(0.0, sd)
        out[name] = log[name] + lfilter([1.0], [1.0, -phi], w)
    return out


def perturb_offset(log: Mapping[str, np.ndarray], rng: np.random.Generator, *,
                   column: str, offset: float) -> Log:
    """Add a constant offset (sensor zero error, mounting misalignment).

    Parameters
    ----------
    log : mapping of str to numpy.ndarray
        The log.
    rng : numpy.random.Generator
        Unused (draw a random offset with :func:`draw_offset`).
    column : str
        Column to offset.
    offset : float
        Offset in the column's unit (rad or N·m).

    Returns
    -------
    dict of str to numpy.ndarray
        New log.
    """
    out = dict(log)
    out[column] = log[column] + offset
    return out


def draw_offset(rng: np.random.Generator, offset: float, spread: float) -> float:
    """``±offset·U(1 − spread, 1 + spread)`` with a random sign (unit of ``offset``)."""
    sign = 1.0 if rng.random() < 0.5 else -1.0
    return sign * offset * float(rng.uniform(1.0 - spread, 1.0 + spread))


def perturb_delay(log: Mapping[str, np.ndarray], rng: np.random.Generator, *,
                  column: str = "gamma_d", delay: float = 0.03) -> Log:
    """Log one channel late (e.g. a torque sensor on a slower bus), by whole samples.

    Parameters
    ----------
    log : mapping of str to numpy.ndarray
        The log, uniformly sampled.
    rng : numpy.random.Generator
        Unused.
    column : str
        Delayed column.
    delay : float
        Delay, s; rounded to the nearest whole number of samples (halves up), so at
        100 Hz 35 ms becomes 40 ms. The first samples repeat the first value.

    Returns
    -------
    dict of str to numpy.ndarray
        New log.
    """
    shift = applied_delay_samples(log, delay)
    out = dict(log)
    if shift > 0:
        values = log[column]
        out[column] = np.concatenate((np.full(shift, values[0]), values[:-shift]))
    return out


def applied_delay_samples(log: Mapping[str, np.ndarray], delay: float) -> int:
    """Whole samples :func:`perturb_delay` shifts by for ``delay`` (s)."""
    return int(math.floor(delay / _step(log) + 0.5 + 1e-9))


def perturb_quantise(log: Mapping[str, np.ndarray], rng: np.random.Generator, *,
                     steps: Mapping[str, float] | None = None) -> Log:
    """Round channels to their sensor resolution.

    Parameters
    ----------
    log : mapping of str to numpy.ndarray
        The log.
    rng : numpy.random.Generator
        Unused.
    steps : mapping of str to float, optional
        Resolution per column in its unit; default ``delta_sw`` 0.1 deg (in rad) and the
        torques 0.01 N·m.

    Returns
    -------
    dict of str to numpy.ndarray
        New log.
    """
    if steps is None:
        steps = {"delta_sw": math.radians(0.1), **{c: 0.01 for c in TORQUE_COLUMNS}}
    out = dict(log)
    for name, q in steps.items():
        if name in log:
            out[name] = np.round(log[name] / q) * q
    return out


def perturb_decimate(log: Mapping[str, np.ndarray], rng: np.random.Generator, *,
                     rate: float = 50.0) -> Log:
    """Keep every n-th sample: a logger running at ``rate`` without anti-alias filter.

    Parameters
    ----------
    log : mapping of str to numpy.ndarray
        The log, uniformly sampled at a whole multiple of ``rate``.
    rng : numpy.random.Generator
        Unused.
    rate : float
        New sampling rate, Hz.

    Returns
    -------
    dict of str to numpy.ndarray
        New log.
    """
    factor = int(round(1.0 / (_step(log) * rate)))
    if factor < 1 or abs(factor * _step(log) * rate - 1.0) > 1e-6:
        raise ValueError(f"rate {rate} Hz is not the log's rate divided by a whole number")
    return {name: values[::factor].copy() for name, values in log.items()}


def perturb_dropouts(log: Mapping[str, np.ndarray], rng: np.random.Generator, *,
                     count: tuple[int, int] = (2, 5), duration: tuple[float, float] = (0.1, 0.5),
                     window: tuple[float, float] | None = None,
                     columns: Sequence[str] = ("theta_near", "theta_far")) -> Log:
    """Blank channels with NaN for short periods (camera lost the lane markings).

    Parameters
    ----------
    log : mapping of str to numpy.ndarray
        The log.
    rng : numpy.random.Generator
        Draws the number, start and length of the dropouts.
    count : (int, int)
        Inclusive range of the number of dropouts.
    duration : (float, float)
        Range of each dropout's length, s.
    window : (float, float), optional
        Time span the dropouts start in, s (default: the whole log, except 1 s at each
        end so that they stay interior).
    columns : sequence of str
        Columns blanked together.

    Returns
    -------
    dict of str to numpy.ndarray
        New log.
    """
    t = log["t"]
    lo, hi = window if window is not None else (t[0] + 1.0, t[-1] - 1.0 - duration[1])
    out = dict(log)
    for name in columns:
        out[name] = log[name].copy()
    for _ in range(int(rng.integers(count[0], count[1] + 1))):
        start = float(rng.uniform(lo, hi))
        length = float(rng.uniform(*duration))
        rows = (t >= start) & (t < start + length)
        for name in columns:
            out[name][rows] = np.nan
    return out


# --------------------------------------------------------------------------- driver


def perturb_friction(log: Mapping[str, np.ndarray], rng: np.random.Generator, *,
                     friction: float = 0.3, eps: float = 0.015) -> Log:
    """Column friction that the driver overcomes exactly: extra logged driver torque.

    The driver's logged torque becomes ``gamma_d + friction·tanh(delta_dot/eps)``: a
    driver who spends exactly the torque the friction takes, so the column (and the
    vehicle) move as in the friction-free simulation. ``delta_dot`` comes from
    ``delta_sw`` by central differences, so apply this to a noise-free log (sensor noise
    on ``delta_sw`` differentiated at 100 Hz is far larger than ``eps``).

    Parameters
    ----------
    log : mapping of str to numpy.ndarray
        The log, noise-free.
    rng : numpy.random.Generator
        Unused.
    friction : float
        Coulomb friction torque, N·m.
    eps : float
        Velocity of the smooth sign change, rad/s.

    Returns
    -------
    dict of str to numpy.ndarray
        New log.
    """
    delta_dot = np.gradient(log["delta_sw"], log["t"])
    out = dict(log)
    out["gamma_d"] = log["gamma_d"] + friction * np.tanh(delta_dot / eps)
    return out


def perturb_hands_off(log: Mapping[str, np.ndarray], rng: np.random.Generator, *,
                      t0: float, duration: float = 5.0, assist_logged: bool = False,
                      noise_sd: float = 0.0) -> Log:
    """The driver's hands leave the wheel while an assist holds it.

    The assist applies exactly the torque the driver was applying, so the vehicle's
    motion is the simulated one and the column's torque balance still holds; only who
    applied the torque changes. The logged driver torque is ~0 for ``duration``, and the
    assist's torque is either in ``gamma_a`` (``assist_logged``) or not logged at all
    (an assist whose torque the log does not carry).

    Truly free hands-off (driver torque cancelled on the column through the simulator's
    ``assist`` hook) was tried: on ``meander``'s bends the car leaves the lane by about
    20 m within 5 s, and the driver model, still steering, then re-grasps with over
    100 N·m. No real log looks like that, so hands-off is modelled with the holding assist.

    Apply this before sensor noise (or give ``noise_sd``) so that the zeroed torque
    carries the torque sensor's noise.

    Parameters
    ----------
    log : mapping of str to numpy.ndarray
        The log.
    rng : numpy.random.Generator
        Source of ``noise_sd``.
    t0 : float
        Start of the hands-off period, s.
    duration : float
        Its length, s.
    assist_logged : bool
        Add the assist's torque to ``gamma_a``.
    noise_sd : float
        White noise on the zeroed ``gamma_d``, N·m.

    Returns
    -------
    dict of str to numpy.ndarray
        New log.
    """
    rows = (log["t"] >= t0) & (log["t"] < t0 + duration)
    out = dict(log)
    if assist_logged:
        gamma_a = log.get("gamma_a", np.zeros(log["t"].size)).copy()
        gamma_a[rows] += log["gamma_d"][rows]
        out["gamma_a"] = gamma_a
    gamma_d = log["gamma_d"].copy()
    gamma_d[rows] = rng.normal(0.0, noise_sd, int(rows.sum())) if noise_sd > 0 else 0.0
    out["gamma_d"] = gamma_d
    return out


# --------------------------------------------------------------------------- simulator hooks


class ColumnFriction:
    """Coulomb friction in the steering column, as a simulator ``assist`` hook.

    The simulator calls :meth:`step` every ``period`` and holds the returned torque on
    the column until the next call. A torque ``−F·tanh(delta_dot/eps)`` evaluated at the
    start of the period would chatter: the column's time constant ``Is/Bs`` (about 9 ms)
    is shorter than the 10 ms hold. The torque is therefore chosen implicitly: the
    friction ``f`` that satisfies ``f = −F·tanh(delta_dot_end/eps)`` where
    ``delta_dot_end`` is the column velocity at the end of the period under the current
    driver and aligning torques plus ``f`` (first-order column response). That is
    backward-Euler Coulomb friction: the wheel sticks while the net torque stays below
    ``F`` and slides against ``F`` otherwise.

    The driver model does not know about the friction: it compensates only through what
    it sees (visual angles) and feels (``Kt`` on the wheel angle). Set the logged
    ``gamma_a`` to zero afterwards: friction is not a measured torque.

    Parameters
    ----------
    friction : float
        Coulomb torque ``F``, N·m.
    eps : float
        Velocity of the smooth sign change, rad/s.
    inertia : float
        Column inertia ``Is``, kg·m².
    damping : float
        Column damping ``Bs``, N·m·s/rad.
    period : float
        Hook period, s (the log period, so the friction is updated every sample).
    """

    def __init__(self, friction: float, eps: float, inertia: float, damping: float,
                 period: float = 0.01):
        self.friction, self.eps, self.damping, self.period = friction, eps, damping, period
        self._decay = math.exp(-period * damping / inertia)

    def step(self, t: float, measurement: Mapping[str, float]) -> float:
        """Friction torque for the next period, N·m."""
        net = measurement["gamma_d"] - measurement["gamma_s"]
        start = measurement["delta_dot"]

        def excess(f: float) -> float:
            end = start * self._decay + (net + f) / self.damping * (1.0 - self._decay)
            return f + self.friction * math.tanh(end / self.eps)

        # excess() is increasing in f and changes sign on [−F, F]: bisection.
        lo, hi = -self.friction, self.friction
        for _ in range(30):
            mid = 0.5 * (lo + hi)
            if excess(mid) > 0.0:
                hi = mid
            else:
                lo = mid
        return 0.5 * (lo + hi)
