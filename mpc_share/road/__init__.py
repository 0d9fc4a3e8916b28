"""Tracks: segments (straight, arc, clothoid), centre line, projection, tangent point,
reading track TOML files, tracks from a curvature profile and surveyed centre lines."""

from __future__ import annotations

from mpc_share.road._centre_line import (
    MEASURED_STRAIGHT,
    CentreLine,
    load_centre_line,
    track_from_curvature,
)
from mpc_share.road._track import (
    FAR_SEARCH,
    Segment,
    Track,
    TrackError,
    load_track,
    tangent_angle_on_circle,
)

__all__ = [
    "TrackError",
    "Segment",
    "Track",
    "load_track",
    "tangent_angle_on_circle",
    "CentreLine",
    "load_centre_line",
    "track_from_curvature",
    "FAR_SEARCH",
    "MEASURED_STRAIGHT",
]
