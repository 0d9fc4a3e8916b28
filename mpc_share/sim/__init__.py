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
from mpc_share.sim._native_loop import NativeStep
from mpc_share.sim._options import MAX_DURATION, MAX_SEED, SimulationOptions
from mpc_share.sim._simulate import (
    SIM_STATES,
    Assist,
    SimulationResult,
    simulate,
)
from mpc_share.sim._speed import (
    ROAD_ACCELERATION,
    ROAD_CRUISE_SPEED,
    ROAD_DECELERATION,
    ROAD_LATERAL_ACCELERATION,
    ROAD_PREVIEW,
    curve_speed_profile,
    default_speed,
    road_speed_profile,
    sinusoidal_profile,
    speed_text,
    time_profile,
)

__all__ = [
    "Distraction",
    "Gust",
    "HandsOff",
    "hands_off_mask",
    "Assist",
    "NativeStep",
    "SimulationResult",
    "simulate",
    "SimulationOptions",
    "MAX_SEED",
    "MAX_DURATION",
    "gust_force",
    "frozen_mask",
    "SIM_STATES",
    "curve_speed_profile",
    "road_speed_profile",
    "default_speed",
    "speed_text",
    "ROAD_CRUISE_SPEED",
    "ROAD_LATERAL_ACCELERATION",
    "ROAD_ACCELERATION",
    "ROAD_DECELERATION",
    "ROAD_PREVIEW",
    "time_profile",
    "sinusoidal_profile",
    "METRIC_NAMES",
    "closed_loop_metrics",
    "lane_half_margin",
]
