"""The assist modes of the command line and the controller each one builds."""

from __future__ import annotations

from mpc_share._modes import ADAPTIVE, ASSIST_MODES
from mpc_share.mpc._controller import SharedControlMPC
from mpc_share.mpc._innovation import InnovationCalibration
from mpc_share.mpc._settings import MPCSettings
from mpc_share.params import DriverParams, VehicleParams
from mpc_share.road import Track

__all__ = ["ASSIST_MODES", "AUTO_C_MIN_STEPS", "MPC_BACKENDS", "build_assist",
           "default_mpc_backend", "set_default_mpc_backend", "step_provenance"]

# The ``mpc_backend`` choices of build_assist and the CLI's --mpc-backend: "auto" is the C
# step where it can run (a compiler, a mode the C export covers) and pays for itself,
# else the Python step.
MPC_BACKENDS = ("auto", "c", "python")
AUTO_C_MIN_STEPS = 30_000
"""Control steps from which ``auto`` compiles a controller's C step that is not in the
cache yet: compiling takes seconds (docs/benchmarks.md), which the C step saves back only
over a long run; a C step already compiled is used whatever the run's length."""
# build_assist's backend when none is given: one explicit, process-wide setting (forked
# sweep workers inherit it), so that --mpc-backend reaches every controller of a command.
_default_backend = ["auto"]


def set_default_mpc_backend(backend: str) -> None:
    """Set the backend :func:`build_assist` uses when given none (initially ``auto``).

    Raises
    ------
    ValueError
        ``backend`` is not one of :data:`MPC_BACKENDS`.
    """
    if backend not in MPC_BACKENDS:
        raise ValueError(f"MPC backend must be one of {', '.join(MPC_BACKENDS)}, got "
                         f"{backend!r}")
    _default_backend[0] = backend


def default_mpc_backend() -> str:
    """The backend :func:`build_assist` uses when given none."""
    return _default_backend[0]


def build_assist(mode: str, *, track: Track, vehicle: VehicleParams, driver: DriverParams,
                 settings: MPCSettings | None = None, online_identification: bool = False,
                 mpc_backend: str | None = None,
                 control_steps: int | None = None,
                 calibration: InnovationCalibration | None = None
                 ) -> SharedControlMPC | None:
    """The assist controller of an ``--assist`` mode, or ``None`` for ``none``.

    Parameters
    ----------
    mode : ``none``, ``mpc-disturbance``, ``mpc-partner`` or ``mpc-adaptive``.
    track : previewed road.   vehicle, driver : the controller's model (the driver may
        differ from the simulated one).   settings : MPC settings (defaults if ``None``).
    online_identification : ``mpc-adaptive`` only: identify the driver parameters online
        (:class:`~mpc_share.mpc.OnlineIdentifier`), ``driver`` being the prior.
    mpc_backend : ``auto`` (C where it can run, else Python), ``c`` (the generated C
        step, see :class:`SharedControlMPC`; ``ValueError`` for ``mpc-adaptive``,
        :class:`CBackendUnavailable` without a compiler) or ``python``; ``None``:
        :func:`default_mpc_backend` (``auto`` unless :func:`set_default_mpc_backend`
        changed it). :func:`step_provenance` says which one a controller runs.
    control_steps : how many steps the controller is expected to run (``None``: unknown,
        a long run): ``auto`` compiles a C step that is not cached yet only from
        :data:`AUTO_C_MIN_STEPS` steps on, and uses a cached one always.
    calibration : ``mpc-adaptive`` only: the innovation level of ``driver`` on its
        identification log, for the engagement detector
        (:func:`~mpc_share.mpc.load_calibration` of the controller's driver file).
    """
    if mpc_backend is None:
        mpc_backend = default_mpc_backend()
    if mpc_backend not in MPC_BACKENDS:
        raise ValueError(f"MPC backend must be one of {', '.join(MPC_BACKENDS)}, got "
                         f"{mpc_backend!r}")
    if mode not in ASSIST_MODES:
        raise ValueError(f"assist mode must be one of {', '.join(ASSIST_MODES)}, got {mode!r}")
    mpc_mode = ASSIST_MODES[mode]
    if online_identification and mpc_mode != ADAPTIVE:
        raise ValueError(f"online identification needs the mpc-adaptive mode, not {mode!r}")
    if mpc_mode is None:
        return None
    if mpc_mode == ADAPTIVE:
        from mpc_share.mpc._adaptive import AdaptiveSharedControlMPC

        online = None
        if online_identification:
            from mpc_share.mpc._online import OnlineIdentifier

            online = OnlineIdentifier(vehicle, driver, period=(settings or MPCSettings()).dt)
        if mpc_backend == "c":
            raise ValueError("the C backend does not cover the mpc-adaptive mode (its step "
                             "is not exported); use --mpc-backend python or auto")
        return AdaptiveSharedControlMPC(track=track, vehicle=vehicle, driver=driver,
                                        settings=settings, online=online,
                                        calibration=calibration)
    if mpc_backend == "auto":
        controller = SharedControlMPC(mpc_mode, track=track, vehicle=vehicle, driver=driver,
                                      settings=settings)
        worth = control_steps is None or control_steps >= AUTO_C_MIN_STEPS
        if not controller.use_c_step(compile=worth) and not worth:
            controller.backend_note = ("the C step of this controller is not compiled yet and "
                                       "this run is too short to pay for compiling it; "
                                       "--mpc-backend c compiles it for later runs")
        return controller
    return SharedControlMPC(mpc_mode, track=track, vehicle=vehicle, driver=driver,
                            settings=settings, backend=mpc_backend)


def step_provenance(controller: SharedControlMPC | None) -> str | None:
    """One line on where ``controller``'s step runs (``None`` without a controller), as
    the CLI prints it and the result's metadata records it."""
    if controller is None:
        return None
    if controller.backend == "c":
        return "controller step: generated C (cached)"
    if controller.formulation.mode == ADAPTIVE:
        return "controller step: Python (the adaptive mode has no C step)"
    from mpc_share._compiled import c_compiler

    if c_compiler() is None:
        return "controller step: Python (no C compiler found for the generated C step)"
    note = getattr(controller, "backend_note", None)
    return f"controller step: Python ({note})" if note else "controller step: Python"
