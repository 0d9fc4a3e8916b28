"""Symbolic dynamics (CasADi): the driver model, the vehicle with its steering column,
the coupled driver–vehicle–road (DVR) model defined once on named signals
(:class:`SignalLayout`, :class:`ModelView`), and its linear analysis.

Everything here builds CasADi graphs once and returns :class:`casadi.Function` objects or
numpy arrays; no symbolic object leaves the function that built it.
"""

from __future__ import annotations

import sys as _sys

from mpc_share.dynamics._analysis import (
    BODE_RANGE_HZ,
    analyze,
    check_bode,
    open_loop_at_driver_torque,
    unstable_speed,
)
from mpc_share.dynamics._driver import (
    DRIVER_INPUTS,
    DRIVER_LINEAR_OUTPUTS,
    DRIVER_STATES,
    TAU_P_FLOOR,
    build_driver,
    driver_derivatives,
    driver_rhs,
    effective_tau_p,
    linearize_driver,
    pade_time_constant,
    visual_command,
)
from mpc_share.dynamics._dvr import (
    LinearDVR,
    build_dvr,
    discretize,
    dvr_rhs,
    linearize,
    steady_state,
)
from mpc_share.dynamics._model import (
    DRIVER,
    DVR,
    DVR_INPUTS,
    DVR_OUTPUTS,
    DVR_STATES,
    VEHICLE,
    WORLD_STATES,
    ModelView,
    derivatives,
)
from mpc_share.dynamics._signals import SignalLayout
from mpc_share.dynamics._vehicle import (
    VEHICLE_INPUTS,
    VEHICLE_STATES,
    aligning_gain,
    build_vehicle,
    cg_offset,
    chassis_rhs,
    column_rhs,
    linear_far_angle,
    near_angle,
    near_point_offset,
    road_frame_rhs,
    self_aligning_torque,
    sideslip_from_aligning_torque,
    unpack,
    vehicle_rhs,
    world_frame_rhs,
)

__all__ = [
    "MODEL_MODULES",
    "SignalLayout",
    "ModelView",
    "derivatives",
    "VEHICLE",
    "DRIVER",
    "DVR",
    "WORLD_STATES",
    "DVR_OUTPUTS",
    "pade_time_constant",
    "driver_derivatives",
    "aligning_gain",
    "sideslip_from_aligning_torque",
    "road_frame_rhs",
    "world_frame_rhs",
    "cg_offset",
    "near_point_offset",
    "near_angle",
    "linear_far_angle",
    "DRIVER_STATES",
    "DRIVER_INPUTS",
    "DRIVER_LINEAR_OUTPUTS",
    "TAU_P_FLOOR",
    "effective_tau_p",
    "visual_command",
    "driver_rhs",
    "build_driver",
    "linearize_driver",
    "VEHICLE_STATES",
    "VEHICLE_INPUTS",
    "unpack",
    "self_aligning_torque",
    "chassis_rhs",
    "column_rhs",
    "vehicle_rhs",
    "build_vehicle",
    "DVR_STATES",
    "DVR_INPUTS",
    "dvr_rhs",
    "build_dvr",
    "LinearDVR",
    "linearize",
    "discretize",
    "steady_state",
    "analyze",
    "check_bode",
    "BODE_RANGE_HZ",
    "open_loop_at_driver_torque",
    "unstable_speed",
]

# The modules whose source defines the symbolic model, for a compile cache to key on (a
# change to any of them must rebuild what was compiled from them).
MODEL_MODULES = tuple(_sys.modules[f"mpc_share.dynamics.{name}"]
                      for name in ("_driver", "_vehicle", "_model", "_signals"))
