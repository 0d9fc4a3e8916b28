"""The options of a closed-loop run: one validated object for :func:`simulate`, the sweep
and ``mpc-share simulate``."""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, fields
from typing import Any

import numpy as np

from mpc_share._options import option
from mpc_share.sim._events import Distraction, Gust, HandsOff

__all__ = ["MAX_SEED", "SimulationOptions", "MAX_DURATION", "MAX_GUST_FORCE", "FAR_POINTS"]

# numpy's generators take seeds within 0–2³²−1 (as an unsigned 32-bit integer).
MAX_SEED = 2**32 - 1

# Plausibility limits of a simulation's inputs (a value beyond is a typo or a unit error).
MAX_DURATION = 3600.0  # s of simulated time
MAX_GUST_FORCE = 20_000.0  # N: a storm gust on a car is a few kN
FAR_POINTS = ("tangent", "linear")


def _within(name: str, value: Any, lo: float, hi: float, unit: str,
            open_low: bool = False, label: str | None = None) -> float:
    """``value`` as a float inside its range, else a ValueError naming the option."""
    try:
        if isinstance(value, (str, bytes)):  # float("5") would pass: a number is asked for
            raise TypeError
        number = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{label or option(name)} must be a number, got {value!r}") from None
    ok = (lo < number <= hi) if open_low else (lo <= number <= hi)  # False for NaN
    if not ok:
        low = f"> {lo:g}" if open_low else f">= {lo:g}"
        high = f" and at most {hi:g}" if math.isfinite(hi) else ""
        raise ValueError(f"{label or option(name)} must be {low}{high} {unit}, "
                         f"got {number:g}".replace("  ", " "))
    return number


@dataclass(frozen=True)
class SimulationOptions:
    """How a closed-loop run is simulated, besides the road, the vehicle, the driver, the
    speed and the assist.

    One object for :func:`~mpc_share.sim.simulate`, the sweep and ``mpc-share
    simulate``; values are checked when the object is made (``ValueError`` naming the
    option), sequences stored as tuples and a mapping of noise stds as
    ``(column, std)`` pairs.

    Attributes
    ----------
    duration : float or None
        Default ``None`` (until ``s_end`` is reached). Maximum simulated time, s, at most
        :data:`MAX_DURATION`.
    s_start : float
        Default 0. Start arc length, m.
    s_end : float or None
        Default ``None`` (the whole track, minus 1 m). End arc length, m.
    dt : float
        Default 1e-3. Integration step (RK4), s, within 1e-5–0.01.
    log_dt : float
        Default 0.01. Log sample time, s, a whole multiple of ``dt`` (at most 1 s).
    far_point : {"tangent", "linear"}
        Default ``"tangent"``: the geometric tangent-point far angle; ``"linear"``:
        ``D_far·rho``.
    far_filter : float
        Default 0 (none). Time constant of a first-order low-pass on the far angle, s.
    distractions, gusts, hands_off : tuple of Distraction, Gust, HandsOff
        Default none. The run's events (:mod:`mpc_share.sim`).
    motor_noise : float
        Default 0. Std of a white torque noise (held over ``log_dt``) the driver adds, N·m;
        0 takes a human variant's own ``motor_noise``, which its ``motor_noise_tau``
        colours (:class:`~mpc_share.params.HumanVariant`).
    measurement_noise : float or tuple of (str, float)
        Default 0. Sensor noise added to the logged measurements: one relative scale
        (fraction of each signal's RMS) or absolute stds per column (a mapping is
        accepted).
    seed : int or None
        Default ``None``. Random seed of both noises (an integer >= 0).
    initial_offset : float
        Default 0. Initial lateral offset of the centre of gravity, m (left +).
    compiled : bool
        Default ``True``: run the natively compiled step; ``False``: CasADi's interpreter.
    """

    duration: float | None = None
    s_start: float = 0.0
    s_end: float | None = None
    dt: float = 1e-3
    log_dt: float = 0.01
    far_point: str = "tangent"
    far_filter: float = 0.0
    distractions: tuple[Distraction, ...] = ()
    gusts: tuple[Gust, ...] = ()
    hands_off: tuple[HandsOff, ...] = ()
    motor_noise: float = 0.0
    measurement_noise: float | tuple[tuple[str, float], ...] = 0.0
    seed: int | None = None
    initial_offset: float = 0.0
    compiled: bool = True

    def __post_init__(self) -> None:
        def put(name: str, value: Any) -> None:
            object.__setattr__(self, name, value)

        if self.duration is not None:
            put("duration", _within("duration", self.duration, 0.0, MAX_DURATION, "s",
                                    open_low=True))
        put("dt", _within("dt", self.dt, 1e-5, 0.01, "s"))  # finer: hours of CPU per second
        put("log_dt", _within("log_dt", self.log_dt, 0.0, 1.0, "s", open_low=True))
        n_sub = int(round(self.log_dt / self.dt))
        if n_sub < 1 or abs(n_sub * self.dt - self.log_dt) > 1e-9:
            raise ValueError(f"{option('log_dt')} ({self.log_dt:g}) must be a whole multiple "
                             f"of {option('dt')} ({self.dt:g})")
        put("s_start", _within("s_start", self.s_start, 0.0, math.inf, "m"))
        if self.s_end is not None:
            put("s_end", _within("s_end", self.s_end, self.s_start, math.inf, "m",
                                 open_low=True))
        if self.far_point not in FAR_POINTS:
            raise ValueError(f"{option('far_point')} must be tangent or linear, "
                             f"got {self.far_point!r}")
        put("far_filter", _within("far_filter", self.far_filter, 0.0, 10.0, "s"))
        put("motor_noise", _within("motor_noise", self.motor_noise, 0.0, 100.0, "N·m"))
        put("initial_offset", float(self.initial_offset))
        _within("initial_offset", abs(self.initial_offset), 0.0, 10.0, "m (in magnitude)")
        for name, kind in (("distractions", Distraction), ("gusts", Gust),
                           ("hands_off", HandsOff)):
            events = tuple(getattr(self, name))
            for event in events:
                if not isinstance(event, kind):
                    raise ValueError(f"{option(name)} must hold {kind.__name__} events, "
                                     f"got {event!r}")
                label = type(event).__name__.lower()
                _within(name, event.t0, 0.0, MAX_DURATION, "s", label=f"{label} start")
                _within(name, event.duration, 0.0, MAX_DURATION, "s", open_low=True,
                        label=f"{label} duration")
                if isinstance(event, Gust):
                    _within(name, abs(event.force), 0.0, MAX_GUST_FORCE, "N (in magnitude)",
                            label="gust force")
            put(name, events)
        put("measurement_noise", self._checked_noise(self.measurement_noise))
        if self.seed is not None:
            if isinstance(self.seed, bool) or not isinstance(self.seed, int | np.integer) \
                    or not 0 <= self.seed <= MAX_SEED:
                raise ValueError(f"{option('seed')} must be an integer within 0–{MAX_SEED}, "
                                 f"got {self.seed!r}")
            put("seed", int(self.seed))
        if not isinstance(self.compiled, bool | np.bool_):
            raise ValueError(f"{option('compiled')} must be True or False, "
                             f"got {self.compiled!r}")
        put("compiled", bool(self.compiled))

    @staticmethod
    def _checked_noise(value: Any) -> float | tuple[tuple[str, float], ...]:
        if isinstance(value, Mapping) or (not isinstance(value, str | int | float)
                                          and not np.isscalar(value)):
            pairs = list(value.items()) if isinstance(value, Mapping) else list(value)
            stds = []
            for pair in pairs:
                try:
                    column, std = pair
                except (TypeError, ValueError):
                    raise ValueError(f"{option('measurement_noise')}: each entry is a column "
                                     f"and a std, got {pair!r}") from None
                stds.append((str(column), _within("measurement_noise", std, 0.0, math.inf, "",
                                                  label=f"{option('measurement_noise')} "
                                                  f"of {column}")))
            return tuple(stds)
        return _within("measurement_noise", value, 0.0, math.inf, "(fraction of the RMS)")

    def replace(self, **changes: Any) -> SimulationOptions:
        """A copy with ``changes`` (checked again); an unknown name is a ``TypeError``."""
        names = [f.name for f in fields(self)]
        unknown = sorted(set(changes) - set(names))
        if unknown:
            raise TypeError(f"unknown simulation option(s): {', '.join(unknown)} "
                            f"(expected {', '.join(names)})")
        return SimulationOptions(**{**{n: getattr(self, n) for n in names}, **changes})
