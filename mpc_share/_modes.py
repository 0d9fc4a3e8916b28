"""The names of the assist and MPC modes, defined once for the library and the CLI.

``partner`` predicts with the driver in the loop (the DVR model: the driver reacts to the
assist), ``disturbance`` with the vehicle alone (the driver torque is a previewed
disturbance). The simulator's assist modes are those two behind an ``mpc-`` prefix, plus
``none`` (no assist), and ``adaptive``: the partner prediction scheduled by an online
estimate of the driver's engagement (and, optionally, online-identified driver
parameters), a mode of the simulator and the library that the C export does not cover.

The names live at the top of the package, not in :mod:`mpc_share.mpc`, so that the
command line can name them in its help texts without importing CasADi or OSQP;
:mod:`mpc_share.mpc` re-exports them.
"""

from __future__ import annotations

__all__ = ["PARTNER", "DISTURBANCE", "ADAPTIVE", "NO_ASSIST", "MPC_MODES", "ASSIST_MODES",
           "ASSIST_MAX_RANGE_NM"]

PARTNER = "partner"
DISTURBANCE = "disturbance"
ADAPTIVE = "adaptive"
NO_ASSIST = "none"

MPC_MODES = (PARTNER, DISTURBANCE)
"""Modes of :class:`~mpc_share.mpc.SharedControlMPC` (and of the C export)."""

ASSIST_MODES = {NO_ASSIST: None,
                **{f"mpc-{mode}": mode for mode in (DISTURBANCE, PARTNER, ADAPTIVE)}}
"""Assist modes of a simulation and the MPC mode each one runs (``None``: no assist)."""

ASSIST_MAX_RANGE_NM = (0.01, 100.0)
"""The assist torque limit a user may set (N·m): ``simulate --assist-max`` and a sweep
plan's ``assist_max``. A steering actuator beyond 100 N·m at the wheel would overpower
any driver; below 0.01 N·m the assist does nothing measurable."""
