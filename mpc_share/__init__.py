"""mpc_share: shared steering control between a human driver and an automation.

Implements the cybernetic driver model of Mars, Saleh, Chevrel, Lafay & Claveau (HFES
2011) symbolically in CasADi, a closed-loop simulator, grey-box identification of a
driver's parameters from driving logs, a shared-control MPC and its C export.

The names below are the user's API; each stage also has its own subpackage
(``mpc_share.dynamics``, ``mpc_share.road``, ``mpc_share.sim``,
``mpc_share.logs``, ``mpc_share.prepare``, ``mpc_share.identification``, ``mpc_share.mpc``,
``mpc_share.codegen``, ``mpc_share.experiments``). The documentation lives in the
repository's ``docs/`` folder (``mkdocs build --strict`` renders it); the main job, from
these imports alone, is ``notebooks/00_main_job.ipynb``.

Names are imported on first use, so ``import mpc_share`` stays light (CasADi, OSQP and
matplotlib load only when a function that needs them is touched).

Examples
--------
>>> import mpc_share
>>> driver = mpc_share.load_driver("paper:S1")
>>> driver.Kp
3.32
>>> mpc_share.load_vehicle().Rs
16.0
"""

from __future__ import annotations

from mpc_share._lazy import lazy_dir, lazy_getattr

# Not ``from typing import ...``: the bare package imports nothing it does not need, so
# that the console script can take over Ctrl-C within the first milliseconds.
TYPE_CHECKING = False
if TYPE_CHECKING:
    from typing import Any

# Public name -> (module, attribute). One table so that the lazy loader, ``__all__`` and
# ``dir()`` cannot disagree.
_EXPORTS: dict[str, tuple[str, str]] = {
    # parameters and loaders
    "DriverParams": ("mpc_share.params", "DriverParams"),
    "VehicleParams": ("mpc_share.params", "VehicleParams"),
    "ParameterError": ("mpc_share.params", "ParameterError"),
    "load_driver": ("mpc_share.params", "load_driver"),
    "load_vehicle": ("mpc_share.params", "load_vehicle"),
    "Track": ("mpc_share.road", "Track"),
    "load_track": ("mpc_share.road", "load_track"),
    # logs
    "read_log": ("mpc_share.logs", "read_log"),
    "write_log": ("mpc_share.logs", "write_log"),
    "LogError": ("mpc_share.logs", "LogError"),
    "prepare_log": ("mpc_share.prepare", "prepare_log"),
    # the pipeline
    "analyze": ("mpc_share.dynamics", "analyze"),
    "simulate": ("mpc_share.sim", "simulate"),
    "SimulationOptions": ("mpc_share.sim", "SimulationOptions"),
    "SimulationResult": ("mpc_share.sim", "SimulationResult"),
    "identify": ("mpc_share.identification", "identify"),
    "IdentifyOptions": ("mpc_share.identification", "IdentifyOptions"),
    "IdentResult": ("mpc_share.identification", "IdentResult"),
    "MPCSettings": ("mpc_share.mpc", "MPCSettings"),
    "SharedControlMPC": ("mpc_share.mpc", "SharedControlMPC"),
    "export_c": ("mpc_share.codegen", "export_solver"),
    "ExportInfo": ("mpc_share.codegen", "ExportInfo"),
}

# Written out (not ``[*_EXPORTS]``) so that linters and the API docs read it statically;
# tests/test_api.py checks that it matches the table.
__all__ = [
    "DriverParams", "VehicleParams", "ParameterError", "load_driver", "load_vehicle",
    "Track", "load_track", "read_log", "write_log", "LogError", "prepare_log", "analyze",
    "simulate", "SimulationOptions", "SimulationResult", "identify", "IdentifyOptions",
    "IdentResult", "MPCSettings", "SharedControlMPC", "export_c", "ExportInfo", "__version__",
]

if TYPE_CHECKING:  # static view of the lazy names, for type checkers and the API docs
    from mpc_share.codegen import ExportInfo
    from mpc_share.codegen import export_solver as export_c
    from mpc_share.dynamics import analyze
    from mpc_share.identification import IdentifyOptions, IdentResult, identify
    from mpc_share.logs import LogError, read_log, write_log
    from mpc_share.mpc import MPCSettings, SharedControlMPC
    from mpc_share.params import (
        DriverParams,
        ParameterError,
        VehicleParams,
        load_driver,
        load_vehicle,
    )
    from mpc_share.prepare import prepare_log
    from mpc_share.road import Track, load_track
    from mpc_share.sim import SimulationOptions, SimulationResult, simulate


def _version() -> str:
    # importlib.metadata is a heavy import: read it when asked, so that the bare
    # package (and the console script's Ctrl-C handling) load in a few milliseconds.
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("mpc-share")
    except PackageNotFoundError:  # running from a source tree that was never installed
        return "0+unknown"


_exported = lazy_getattr(__name__, _EXPORTS)


def __getattr__(name: str) -> Any:
    if name == "__version__":
        globals()[name] = value = _version()
        return value
    return _exported(name)

__dir__ = lazy_dir(globals(), __all__)
