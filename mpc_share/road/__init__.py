"""Tracks: segments (straight, arc, clothoid), centre line, projection, tangent point,
and reading track TOML files and OpenDRIVE roads, tracks from a curvature profile and
surveyed centre lines."""

from __future__ import annotations

from mpc_share.road._centre_line import (
    MEASURED_STRAIGHT,
    CentreLine,
    load_centre_line,
    track_from_curvature,
)
from mpc_share.road._opendrive import load_opendrive, opendrive_spec, split_opendrive_spec
from mpc_share.road._track import (
    FAR_SEARCH,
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
    "load_opendrive",
    "opendrive_spec",
    "split_opendrive_spec",
    "tangent_angle_on_circle",
    "CentreLine",
    "load_centre_line",
    "track_from_curvature",
    "FAR_SEARCH",
    "MEASURED_STRAIGHT",
]
