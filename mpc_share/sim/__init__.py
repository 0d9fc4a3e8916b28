"""Closed-loop simulation: the driver model steering the vehicle along a track, events
(distraction, hands-off, gust), speed profiles, and the closed-loop metrics."""

from __future__ import annotations

from mpc_share.sim._events import (
    Distraction,
    Gust,
    HandsOff,
    frozen_mask,
    gust_force,
    hands_off_mask,
)
from mpc_share.sim._metrics import (
    METRIC_NAMES,
    closed_loop_metrics,
    lane_half_margin,
)
from mpc_share.sim._options import SimulationOptions
from mpc_share.sim._simulate import (
    MAX_DURATION,
    SIM_STATES,
    Assist,
    SimulationResult,
    simulate,
)
from mpc_share.sim._speed import (
    curve_speed_profile,
    sinusoidal_profile,
    time_profile,
)

__all__ = ["MAX_DURATION",
    "Distraction",
    "Gust",
    "HandsOff",
    "hands_off_mask",
    "Assist",
    "SimulationResult",
    "simulate",
    "SimulationOptions",
    "gust_force",
    "frozen_mask",
    "SIM_STATES",
    "curve_speed_profile",
    "time_profile",
    "sinusoidal_profile",
    "METRIC_NAMES",
    "closed_loop_metrics",
    "lane_half_margin",
]
