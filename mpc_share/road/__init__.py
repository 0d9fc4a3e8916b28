"""Tracks: segments (straight, arc, clothoid), centre line, projection, tangent point,
and reading track TOML files."""

from __future__ import annotations

from mpc_share.road._track import (
    LANE_WIDTH_RANGE,
    Segment,
    Track,
    TrackError,
    load_track,
    tangent_angle_on_circle,
)

__all__ = [
    "LANE_WIDTH_RANGE",
    "TrackError",
    "Segment",
    "Track",
    "load_track",
    "tangent_angle_on_circle",
]
