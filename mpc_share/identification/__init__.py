"""Grey-box identification of driver parameters from logs: the identification model,
multiple shooting with IPOPT, the sensor check, nuisance terms, uncertainty and
identifiability, fits, the result object, the text report and plots, and batch
identification of many logs."""

from __future__ import annotations

from mpc_share.identification._batch import (
    LOG_SUFFIXES,
    SUMMARY_NAME,
    BatchInterrupted,
    BatchOptions,
    find_logs,
    identify_batch,
    identify_file,
    result_path,
)
from mpc_share.identification._camera import CameraCheck, check_camera_timing, compensate_camera
from mpc_share.identification._excitation import (
    FAR_RMS_MIN,
    TORQUE_SNR_MIN,
    Excitation,
    excitation,
    excitation_problem,
)
from mpc_share.identification._fit import (
    confidence_band,
    correlation,
    fit_metrics,
    fit_percent,
    r_squared,
    vaf,
)
from mpc_share.identification._identify import (
    DEFAULT_BOUNDS,
    NUISANCE_BOUNDS,
    identify,
)
from mpc_share.identification._model import (
    MODEL_PARAMS,
    NUISANCE,
    THREADS_VARIABLE,
    IdentModel,
    build_ident_model,
    set_solver_threads,
    solver_threads,
)
from mpc_share.identification._options import OUTPUT_MODES, IdentifyOptions
from mpc_share.identification._profile import Profile, profile_parameter
from mpc_share.identification._report import (
    format_report,
    render_plots,
)
from mpc_share.identification._result import (
    IdentResult,
    IdentWarning,
    ParamEstimate,
    SegmentFit,
)
from mpc_share.identification._segments import resolve_range
from mpc_share.identification._sensor import (
    MIN_CHECK_S,
    SensorCheck,
    check_torque_sensor,
    compensate_torque_sensor,
    sensor_rows,
)
from mpc_share.identification._speed_unit import speed_unit_problem
from mpc_share.identification._statistics import (
    RANK_TOLERANCE,
    UNIDENTIFIABLE_REL_STD,
    Identifiability,
    analyse_identifiability,
    effective_fraction,
    gauss_newton_variance,
    information,
    lag_window_width,
    score_covariance,
)

__all__ = ["speed_unit_problem", "MIN_CHECK_S", "sensor_rows",
    "FAR_RMS_MIN", "TORQUE_SNR_MIN", "Excitation", "excitation", "excitation_problem",
    "fit_percent",
    "r_squared",
    "vaf",
    "fit_metrics",
    "correlation",
    "confidence_band",
    "UNIDENTIFIABLE_REL_STD",
    "RANK_TOLERANCE",
    "Identifiability",
    "lag_window_width",
    "information",
    "score_covariance",
    "gauss_newton_variance",
    "analyse_identifiability",
    "effective_fraction",
    "THREADS_VARIABLE",
    "MODEL_PARAMS",
    "NUISANCE",
    "IdentModel",
    "build_ident_model",
    "set_solver_threads",
    "solver_threads",
    "DEFAULT_BOUNDS",
    "NUISANCE_BOUNDS",
    "OUTPUT_MODES",
    "IdentWarning",
    "ParamEstimate",
    "SegmentFit",
    "IdentResult",
    "identify",
    "IdentifyOptions",
    "resolve_range",
    "Profile",
    "profile_parameter",
    "SensorCheck",
    "check_torque_sensor",
    "compensate_torque_sensor",
    "CameraCheck",
    "check_camera_timing",
    "compensate_camera",
    "format_report",
    "render_plots",
    "LOG_SUFFIXES",
    "BatchInterrupted",
    "BatchOptions",
    "find_logs",
    "identify_file",
    "identify_batch",
    "result_path",
    "SUMMARY_NAME",
]
