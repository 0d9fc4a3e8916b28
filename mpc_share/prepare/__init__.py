"""From what vehicles log to the log format: lane-camera polynomials or a map-matched
pose to the visual angles, and ``gamma_s`` from the vehicle model (docs/from-your-car.md).
"""

from __future__ import annotations

from mpc_share.prepare._lanes import LaneGeometry, lane_geometry, shift_polynomial
from mpc_share.prepare._pose import (
    MODEL_NOISE,
    PoseSmoothing,
    gyro_noise,
    smooth_pose,
)
from mpc_share.prepare._prepare import (
    SOURCES,
    PreparedLog,
    PrepareOptions,
    PrepareReport,
    prepare_log,
    road_angles,
)
from mpc_share.prepare._signals import estimate_lag, interpolate_updates, sideslip, updates

__all__ = [
    "MODEL_NOISE", "SOURCES", "LaneGeometry", "PoseSmoothing", "PrepareOptions", "PrepareReport",
    "PreparedLog", "estimate_lag", "gyro_noise", "interpolate_updates", "lane_geometry",
    "prepare_log", "road_angles", "shift_polynomial", "sideslip", "smooth_pose", "updates",
]
