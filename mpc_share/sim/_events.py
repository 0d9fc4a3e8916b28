"""Events of a closed-loop run: distractions (visual inputs frozen), hands-off periods
(no driver torque, the neuromuscular stiffness released) and wind gusts.

Each event is a small frozen dataclass with its start ``t0`` and ``duration`` (s); the
simulator turns a sequence of them into per-sample input rows with :func:`gust_force`,
:func:`frozen_mask` and :func:`hands_off_mask`. The command line parses them from text
(:mod:`mpc_share.cli._events`).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

__all__ = ["Distraction", "HandsOff", "Gust", "gust_force", "frozen_mask", "hands_off_mask"]


@dataclass(frozen=True)
class _Event:
    t0: float
    duration: float

    def active(self, t: np.ndarray) -> np.ndarray:
        """Where the event is on at the times ``t`` (s): ``t0 <= t < t0 + duration``."""
        return (t >= self.t0) & (t < self.t0 + self.duration)


@dataclass(frozen=True)
class Distraction(_Event):
    """Visual inputs frozen at their values at ``t0`` for ``duration`` seconds."""


@dataclass(frozen=True)
class HandsOff(_Event):
    """The driver lets go of the wheel for ``duration`` seconds from ``t0``: the driver
    torque is zero (the stretch reflex and the neuromuscular stiffness no longer act on
    the column), while the driver keeps looking (the visual filters run on), so that the
    torque builds up again from zero through the neuromuscular lag when the hands return."""


@dataclass(frozen=True)
class Gust(_Event):
    """Lateral wind force ``force`` (N, > 0 pushes left) from ``t0`` for ``duration`` s."""

    force: float


def gust_force(gusts: Sequence[Gust], t: np.ndarray) -> np.ndarray:
    """Total lateral wind force of ``gusts`` at the times ``t`` (s), N.

    Examples
    --------
    >>> gust_force([Gust(1.0, 1.0, 300.0), Gust(1.5, 1.0, -100.0)], np.arange(4) * 0.5)
    array([  0.,   0., 300., 200.])
    """
    force = np.zeros(np.shape(t))
    for gust in gusts:
        force[gust.active(t)] += gust.force
    return force


def frozen_mask(distractions: Sequence[Distraction], t: np.ndarray) -> np.ndarray:
    """1.0 where some distraction freezes the visual inputs at the times ``t`` (s), else 0.0."""
    frozen = np.zeros(np.shape(t))
    for event in distractions:
        frozen[event.active(t)] = 1.0
    return frozen


def hands_off_mask(hands_off: Sequence[HandsOff], t: np.ndarray) -> np.ndarray:
    """1.0 where some hands-off event is on at the times ``t`` (s), else 0.0.

    Examples
    --------
    >>> hands_off_mask([HandsOff(0.5, 1.0)], np.arange(4) * 0.5)
    array([0., 1., 1., 0.])
    """
    released = np.zeros(np.shape(t))
    for event in hands_off:
        released[event.active(t)] = 1.0
    return released
