"""Shared-control MPC (SPEC §9): formulation, estimator, controller and evaluation.

The entry point for the command line is :func:`build_assist`; the pieces are

- :mod:`~mpc_share.mpc.settings`: :class:`MPCSettings` (weights, limits, solver options);
- :mod:`~mpc_share.mpc.formulation`: the QP with a fixed sparsity pattern and the CasADi
  Functions that fill it (what a C export generates);
- :mod:`~mpc_share.mpc.estimator`: measurements → DVR state (driver filters);
- :mod:`~mpc_share.mpc.controller`: :class:`SharedControlMPC`, the OSQP lifecycle and the
  fallback;
- :mod:`~mpc_share.mpc.evaluation`: closed-loop scenarios and their comparison.
"""

from __future__ import annotations

from mpc_share.mpc.controller import SharedControlMPC
from mpc_share.mpc.settings import MPCSettings
from mpc_share.params import DriverParams, VehicleParams
from mpc_share.road import Track

__all__ = ["ASSIST_MODES", "MPCSettings", "SharedControlMPC", "build_assist"]

# Assist modes of the command line and the MPC mode each one runs.
ASSIST_MODES = {"none": None, "mpc-disturbance": "disturbance", "mpc-partner": "partner"}


def build_assist(mode: str, *, track: Track, vehicle: VehicleParams, driver: DriverParams,
                 settings: MPCSettings | None = None) -> SharedControlMPC | None:
    """The assist controller of an ``--assist`` mode, or ``None`` for ``none``.

    Parameters
    ----------
    mode : ``none``, ``mpc-disturbance`` or ``mpc-partner``.
    track : previewed road.   vehicle, driver : the controller's model (the driver may
        differ from the simulated one).   settings : MPC settings (defaults if ``None``).
    """
    if mode not in ASSIST_MODES:
        raise ValueError(f"assist mode must be one of {', '.join(ASSIST_MODES)}, got {mode!r}")
    mpc_mode = ASSIST_MODES[mode]
    if mpc_mode is None:
        return None
    return SharedControlMPC(mpc_mode, track=track, vehicle=vehicle, driver=driver,
                            settings=settings)
