"""Shared-control MPC: settings, QP formulation, driver-state estimator, the controller
(:class:`SharedControlMPC`, QP solver lifecycle and fallback; solvers DAQP and OSQP), the
assist modes, and the adaptive authority (:class:`AdaptiveSharedControlMPC`,
:class:`EngagementDetector`, :class:`OnlineIdentifier`)."""

from __future__ import annotations

from mpc_share._lazy import exports_of, lazy_dir, lazy_getattr

# Not ``typing``: importing the package loads none of its modules (the controller, the QP
# formulation, the solvers); each name loads its module when it is first used.
TYPE_CHECKING = False

# Module -> its public names. One table, so that the lazy loader and ``__all__`` (tests
# check them against each other) cannot disagree.
_NAMES: dict[str, tuple[str, ...]] = {
    "mpc_share._modes": ("ADAPTIVE", "ASSIST_MODES", "DISTURBANCE", "MPC_MODES", "NO_ASSIST",
        "PARTNER"),
    "mpc_share.mpc._adaptive": ("AdaptiveSharedControlMPC", "build_adaptive_formulation"),
    "mpc_share.mpc._assist": ("AUTO_C_MIN_STEPS", "MPC_BACKENDS", "build_assist",
        "default_mpc_backend", "set_default_mpc_backend", "step_provenance"),
    "mpc_share.mpc._calibration": ("calibration_from_log", "innovation_calibration",
        "replay_innovation"),
    "mpc_share.mpc._controller": ("BACKENDS", "FALLBACK", "MAX_SAMPLE_GAP",
        "MEASUREMENT_LIMITS", "NO_QP", "PREVIEW_LIMITS", "QP_ERROR", "SOLVED",
        "CBackendUnavailable", "SharedControlMPC", "StepResult", "TrackPreview",
        "needs_new_model", "osqp_settings"),
    "mpc_share.mpc._engagement": ("EngagementDetector", "EngagementSettings"),
    "mpc_share.mpc._innovation": ("InnovationCalibration", "controller_model",
        "load_calibration"),
    "mpc_share.mpc._estimator": ("MEASUREMENTS", "DriverStateEstimator", "foh_lowpass"),
    "mpc_share.mpc._formulation": ("OSQP_INFTY", "QPFormulation", "build_formulation"),
    "mpc_share.mpc._online": ("OnlineIdentifier",),
    "mpc_share.mpc._prediction": ("PREDICTION_VIEWS", "expm_taylor", "prediction_models",
        "taylor_squarings"),
    "mpc_share.mpc._settings": ("FAR_PREVIEWS", "FORECASTS", "HORIZON_RANGE", "QP_SOLVERS",
        "STRUCTURES", "AdaptiveSettings", "DAQPOptions", "Limits", "MPCSettings", "OSQPOptions",
        "QPOptions", "Weights"),
    "mpc_share.mpc._solvers": ("DAQP_SOFT", "DAQP_STATUS", "QP_STATUS", "daqp_layout"),
}
_EXPORTS = exports_of(_NAMES)

if TYPE_CHECKING:  # static view of the lazy names, for type checkers and the API docs
    from mpc_share._modes import (
        ADAPTIVE,
        ASSIST_MODES,
        DISTURBANCE,
        MPC_MODES,
        NO_ASSIST,
        PARTNER,
    )
    from mpc_share.mpc._adaptive import AdaptiveSharedControlMPC, build_adaptive_formulation
    from mpc_share.mpc._assist import (
        AUTO_C_MIN_STEPS,
        MPC_BACKENDS,
        build_assist,
        default_mpc_backend,
        set_default_mpc_backend,
        step_provenance,
    )
    from mpc_share.mpc._calibration import (
        calibration_from_log,
        innovation_calibration,
        replay_innovation,
    )
    from mpc_share.mpc._controller import (
        BACKENDS,
        FALLBACK,
        MAX_SAMPLE_GAP,
        MEASUREMENT_LIMITS,
        NO_QP,
        PREVIEW_LIMITS,
        QP_ERROR,
        SOLVED,
        CBackendUnavailable,
        SharedControlMPC,
        StepResult,
        TrackPreview,
        needs_new_model,
        osqp_settings,
    )
    from mpc_share.mpc._engagement import (
        EngagementDetector,
        EngagementSettings,
    )
    from mpc_share.mpc._estimator import (
        MEASUREMENTS,
        DriverStateEstimator,
        foh_lowpass,
    )
    from mpc_share.mpc._formulation import (
        OSQP_INFTY,
        QPFormulation,
        build_formulation,
    )
    from mpc_share.mpc._innovation import (
        InnovationCalibration,
        controller_model,
        load_calibration,
    )
    from mpc_share.mpc._online import OnlineIdentifier
    from mpc_share.mpc._prediction import (
        PREDICTION_VIEWS,
        expm_taylor,
        prediction_models,
        taylor_squarings,
    )
    from mpc_share.mpc._settings import (
        FAR_PREVIEWS,
        FORECASTS,
        HORIZON_RANGE,
        QP_SOLVERS,
        STRUCTURES,
        AdaptiveSettings,
        DAQPOptions,
        Limits,
        MPCSettings,
        OSQPOptions,
        QPOptions,
        Weights,
    )
    from mpc_share.mpc._solvers import DAQP_SOFT, DAQP_STATUS, QP_STATUS, daqp_layout

__all__ = [
    "DAQP_SOFT", "DAQP_STATUS", "QP_STATUS", "daqp_layout", "HORIZON_RANGE", "MAX_SAMPLE_GAP",
    "MEASUREMENT_LIMITS", "PREVIEW_LIMITS", "QP_ERROR", "SOLVED",
    "MPCSettings",
    "Weights",
    "Limits",
    "QPOptions",
    "AdaptiveSettings",
    "OSQPOptions",
    "DAQPOptions",
    "QP_SOLVERS",
    "FAR_PREVIEWS",
    "FORECASTS",
    "STRUCTURES",
    "OSQP_INFTY",
    "PREDICTION_VIEWS",
    "QPFormulation",
    "build_formulation",
    "expm_taylor",
    "prediction_models",
    "taylor_squarings",
    "MEASUREMENTS",
    "DriverStateEstimator",
    "foh_lowpass",
    "BACKENDS",
    "CBackendUnavailable",
    "MPC_BACKENDS",
    "step_provenance",
    "default_mpc_backend",
    "set_default_mpc_backend",
    "FALLBACK",
    "NO_QP",
    "SharedControlMPC",
    "StepResult",
    "TrackPreview",
    "needs_new_model",
    "osqp_settings",
    "ASSIST_MODES",
    "MPC_MODES",
    "PARTNER",
    "DISTURBANCE",
    "NO_ASSIST",
    "AUTO_C_MIN_STEPS",
    "build_assist",
    "ADAPTIVE",
    "AdaptiveSharedControlMPC",
    "build_adaptive_formulation",
    "EngagementDetector",
    "EngagementSettings",
    "InnovationCalibration",
    "calibration_from_log",
    "controller_model",
    "innovation_calibration",
    "load_calibration",
    "replay_innovation",
    "OnlineIdentifier",
]

__getattr__ = lazy_getattr(__name__, _EXPORTS)

__dir__ = lazy_dir(globals(), __all__)
