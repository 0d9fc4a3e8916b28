"""The assist modes of the command line and the controller each one builds."""

from __future__ import annotations

from mpc_share._modes import ADAPTIVE, ASSIST_MODES
from mpc_share.mpc._controller import SharedControlMPC
from mpc_share.mpc._settings import MPCSettings
from mpc_share.params import DriverParams, VehicleParams
from mpc_share.road import Track

__all__ = ["ASSIST_MODES", "build_assist"]


def build_assist(mode: str, *, track: Track, vehicle: VehicleParams, driver: DriverParams,
                 settings: MPCSettings | None = None, online_identification: bool = False
                 ) -> SharedControlMPC | None:
    """The assist controller of an ``--assist`` mode, or ``None`` for ``none``.

    Parameters
    ----------
    mode : ``none``, ``mpc-disturbance``, ``mpc-partner`` or ``mpc-adaptive``.
    track : previewed road.   vehicle, driver : the controller's model (the driver may
        differ from the simulated one).   settings : MPC settings (defaults if ``None``).
    online_identification : ``mpc-adaptive`` only: identify the driver parameters online
        (:class:`~mpc_share.mpc.OnlineIdentifier`), ``driver`` being the prior.
    """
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
        return AdaptiveSharedControlMPC(track=track, vehicle=vehicle, driver=driver,
                                        settings=settings, online=online)
    return SharedControlMPC(mpc_mode, track=track, vehicle=vehicle, driver=driver,
                            settings=settings)
