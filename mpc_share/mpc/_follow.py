"""The rate-limited follower the authority schedules of ``mpc-adaptive`` share."""

from __future__ import annotations

__all__ = ["follow"]


def follow(current: float, target: float, rise: float, fall: float, h: float) -> float:
    """``current`` moved towards ``target`` by at most ``rise·h`` up or ``fall·h`` down,
    then clipped to [0, 1].

    Parameters
    ----------
    current, target : float
        The scheduled value and the value it follows, -.
    rise, fall : float
        Largest rise and fall rates, 1/s.
    h : float
        Time since the last update, s.

    Examples
    --------
    >>> follow(1.0, 0.0, 0.2, 5.0, 0.04), follow(0.0, 1.0, 0.2, 5.0, 0.04)
    (0.8, 0.008)
    """
    step = min(max(target - current, -fall * h), rise * h)
    return min(1.0, max(0.0, current + step))
