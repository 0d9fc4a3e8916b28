"""Grey-box identification of driver parameters from logs: the identification model,
multiple shooting (lifted Gauss–Newton, IPOPT where it does not converge), the sensor
check, nuisance terms, uncertainty and identifiability, fits, the result object, the
text report and plots, and batch identification of many logs."""

from __future__ import annotations

from mpc_share._lazy import exports_of, lazy_dir, lazy_getattr

# Not ``typing``: importing the package loads none of its modules; each name loads its
# module when it is first used (a process that only draws a result's figures, say,
# loads neither the estimator nor CasADi).
TYPE_CHECKING = False

# Module -> its public names. One table, so that the lazy loader and ``__all__`` cannot
# disagree.
_NAMES: dict[str, tuple[str, ...]] = {
    "mpc_share.identification._batch": ("LOG_SUFFIXES", "SUMMARY_NAME", "BatchInterrupted",
        "BatchOptions", "find_logs", "identify_batch", "identify_file", "result_path",),
    "mpc_share.identification._camera": ("CameraCheck", "check_camera_timing",
        "compensate_camera",),
    "mpc_share.identification._excitation": ("FAR_RMS_MIN", "TORQUE_SNR_MIN", "Excitation",
        "excitation", "excitation_problem",),
    "mpc_share.identification._fit": ("confidence_band", "correlation", "fit_metrics",
        "fit_percent", "r_squared", "vaf",),
    "mpc_share.identification._identify": ("DEFAULT_BOUNDS", "NUISANCE_BOUNDS", "identify",),
    "mpc_share.identification._model": ("MODEL_PARAMS", "NUISANCE", "THREADS_VARIABLE",
        "IdentModel", "build_ident_model", "set_solver_threads", "solver_threads",),
    "mpc_share.identification._options": ("OUTPUT_MODES", "IdentifyOptions",),
    "mpc_share.identification._profile": ("Profile", "profile_parameter",),
    "mpc_share.identification._report": ("format_report", "render_plots",),
    "mpc_share.identification._result": ("IdentResult", "IdentWarning", "ParamEstimate",
        "SegmentFit",),
    "mpc_share.identification._segments": ("resolve_range",),
    "mpc_share.identification._sensor": ("MIN_CHECK_S", "SensorCheck", "check_torque_sensor",
        "compensate_torque_sensor", "sensor_rows",),
    "mpc_share.identification._speed_unit": ("speed_unit_problem",),
    "mpc_share.identification._statistics": ("RANK_TOLERANCE", "UNIDENTIFIABLE_REL_STD",
        "Identifiability", "analyse_identifiability", "effective_fraction",
        "gauss_newton_variance", "information", "lag_window_width", "score_covariance",),
}
_EXPORTS = exports_of(_NAMES)

if TYPE_CHECKING:  # static view of the lazy names, for type checkers and the API docs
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

# Literal, for linters; a test checks it against _NAMES.
__all__ = ["LOG_SUFFIXES", "SUMMARY_NAME", "BatchInterrupted", "BatchOptions", "find_logs",
    "identify_batch", "identify_file", "result_path", "CameraCheck", "check_camera_timing",
    "compensate_camera", "FAR_RMS_MIN", "TORQUE_SNR_MIN", "Excitation", "excitation",
    "excitation_problem", "confidence_band", "correlation", "fit_metrics", "fit_percent",
    "r_squared", "vaf", "DEFAULT_BOUNDS", "NUISANCE_BOUNDS", "identify", "MODEL_PARAMS",
    "NUISANCE", "THREADS_VARIABLE", "IdentModel", "build_ident_model", "set_solver_threads",
    "solver_threads", "OUTPUT_MODES", "IdentifyOptions", "Profile", "profile_parameter",
    "format_report", "render_plots", "IdentResult", "IdentWarning", "ParamEstimate", "SegmentFit",
    "resolve_range", "MIN_CHECK_S", "SensorCheck", "check_torque_sensor",
    "compensate_torque_sensor", "sensor_rows", "speed_unit_problem", "RANK_TOLERANCE",
    "UNIDENTIFIABLE_REL_STD", "Identifiability", "analyse_identifiability", "effective_fraction",
    "gauss_newton_variance", "information", "lag_window_width", "score_covariance"]

__getattr__ = lazy_getattr(__name__, _EXPORTS)

__dir__ = lazy_dir(globals(), __all__)
