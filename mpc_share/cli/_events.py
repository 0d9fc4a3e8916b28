"""Command-line text of the simulation events: ``--distraction T0:DURATION``,
``--hands-off T0:DURATION`` and ``--gust T0:DURATION:FORCE``."""

from __future__ import annotations

import math

from mpc_share.sim import Distraction, Gust, HandsOff

__all__ = ["parse_distraction", "parse_hands_off", "parse_gust"]


def _parse_numbers(text: str, count: int, what: str, form: str) -> list[float]:
    parts = text.split(":")
    try:
        values = [float(p) for p in parts]
    except ValueError:
        values = []
    if len(values) != count or not all(math.isfinite(v) for v in values):
        raise ValueError(f"{what} {text!r} must be {form}")
    return values


def _window(text: str, flag: str) -> tuple[float, float]:
    """``T0:DURATION`` (s) of an event option, checked: ``T0 >= 0``, ``DURATION > 0``."""
    t0, duration = _parse_numbers(text, 2, flag, "T0:DURATION in seconds")
    if t0 < 0 or duration <= 0:
        raise ValueError(f"{flag} {text!r}: T0 must be >= 0 and DURATION > 0")
    return t0, duration


def parse_distraction(text: str) -> Distraction:
    """Parse ``T0:DURATION`` (s) into a :class:`~mpc_share.sim.Distraction`.

    Examples
    --------
    >>> parse_distraction("10:3")
    Distraction(t0=10.0, duration=3.0)
    """
    return Distraction(*_window(text, "--distraction"))


def parse_hands_off(text: str) -> HandsOff:
    """Parse ``T0:DURATION`` (s) into a :class:`~mpc_share.sim.HandsOff`.

    Examples
    --------
    >>> parse_hands_off("12:4")
    HandsOff(t0=12.0, duration=4.0)
    """
    return HandsOff(*_window(text, "--hands-off"))


def parse_gust(text: str) -> Gust:
    """Parse ``T0:DURATION:FORCE`` (s, s, N) into a :class:`~mpc_share.sim.Gust`.

    Examples
    --------
    >>> parse_gust("2:2:1500")
    Gust(t0=2.0, duration=2.0, force=1500.0)
    """
    t0, duration, force = _parse_numbers(text, 3, "--gust", "T0:DURATION:FORCE (s, s, N)")
    if t0 < 0 or duration <= 0:
        raise ValueError(f"--gust {text!r}: T0 must be >= 0 and DURATION > 0")
    return Gust(t0, duration, force)
