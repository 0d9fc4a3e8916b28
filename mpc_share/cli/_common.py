"""Option parsing shared by the commands: speeds, output paths, verbosity, one-line errors.

Conventions every command follows (the CLI page of the docs states them for users):

- ``-o/--out FILE`` names a single output file; ``--out-dir DIR`` names a folder the
  command fills (``--out`` is still accepted there, it was the old spelling);
- ``--plot FILE.png`` draws one figure, ``--plots DIR`` a folder of figures;
- ``-q/--quiet``: nothing on stdout or stderr but errors and the machine output asked for
  with ``--json``; ``-v/--verbose``: progress also when stderr is not a terminal, and
  details (timings, solver output);
- ``--json`` prints one JSON object on stdout; human status lines go to stderr.
"""

from __future__ import annotations

import json
import math
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Annotated, Any, NoReturn

import typer

__all__ = ["fail", "resolve_speed", "check_seed", "check_assist_max", "check_output",
           "check_plot_file", "check_plot_dir",
           "print_json", "finite_json", "status", "detail", "Progress", "set_verbosity",
           "verbosity",
           "DriverOption", "VehicleOption", "TrackOption", "RoadIdOption",
           "LaneOption", "SpeedOption", "SpeedKmhOption",
           "JsonOption", "QuietOption", "VerboseOption", "PlotFileOption", "PlotDirOption"]

# The speeds a command accepts, m/s (both bounds included).
SPEED_RANGE_MPS = (0.5, 80.0)

# Options shared by several commands (docs/cli.md, "Common options").
DriverOption = Annotated[str, typer.Option(
    help="paper:default|paper:S1..S5|FILE.toml|FILE.json (an identify result)")]
VehicleOption = Annotated[str, typer.Option(help="default|FILE.toml")]
TrackOption = Annotated[str, typer.Option(
    help="meander|highway|distraction|FILE.toml|ROAD.xodr (OpenDRIVE)")]
RoadIdOption = Annotated[str | None, typer.Option(
    "--road-id", help="OpenDRIVE track: the road's id (default: the file's first road)")]
LaneOption = Annotated[int | None, typer.Option(
    "--lane", help="OpenDRIVE track: lane id, < 0 right of the reference line (default: "
                   "the first driving lane on the right)")]
SpeedOption = Annotated[float | None, typer.Option(help="speed, m/s")]
SpeedKmhOption = Annotated[float | None, typer.Option(help="speed, km/h")]
MPCBackendOption = Annotated[str, typer.Option(
    help="where the MPC step runs: auto (the generated C step, compiled once and cached, "
         "where a C compiler exists and the mode has one; else Python) | c | python")]
JsonOption = Annotated[bool, typer.Option("--json", help="machine output (JSON) on stdout")]
QuietOption = Annotated[bool, typer.Option(
    "--quiet", "-q", help="print nothing but errors (and the --json output if asked)")]
VerboseOption = Annotated[bool, typer.Option(
    "--verbose", "-v", help="progress even when not on a terminal, and details")]
PlotFileOption = Annotated[Path | None, typer.Option(
    "--plot", help="write the figure to this PNG file")]
PlotDirOption = Annotated[Path | None, typer.Option(
    "--plots", help="folder for the PNG figures (created if missing)")]

# Output level of the running command: -1 quiet, 0 normal, 1 verbose. Set once per command
# by set_verbosity(); module state because status lines come from deep inside the library
# through callbacks that do not know the command's flags.
_LEVEL = 0
# The command line main() is running (recorded in result files' provenance).
COMMAND_LINE: list[str] = []

LOG_SUFFIXES = (".csv", ".parquet")


def fail(message: str) -> NoReturn:
    """Print ``error: message`` on one line to stderr and exit with code 2."""
    print(f"error: {' '.join(message.split())}", file=sys.stderr)
    raise typer.Exit(2)


def resolve_speed(speed: float | None, speed_kmh: float | None, default: float) -> float:
    """Speed in m/s from ``--speed`` (m/s) or ``--speed-kmh``; both given is an error."""
    if speed is not None and speed_kmh is not None:
        fail("give --speed (m/s) or --speed-kmh, not both")
    value = speed if speed is not None else (speed_kmh / 3.6 if speed_kmh is not None
                                             else default)
    lo, hi = SPEED_RANGE_MPS
    if not lo <= value <= hi:  # False for NaN too
        given = "--speed" if speed is not None else "--speed-kmh"
        fail(f"{given}: {value:g} m/s must be within {lo:g}–{hi:g} m/s")
    return float(value)


def check_seed(seed: int | None, name: str = "--seed") -> None:
    """Exit 2 unless ``seed`` is ``None`` or an integer within 0–2³²−1 (numpy's range);
    called before any work, so that a bad seed leaves nothing behind."""
    from mpc_share.sim import MAX_SEED  # the simulation options' own rule

    if seed is not None and not 0 <= seed <= MAX_SEED:
        fail(f"{name} must be an integer within 0–{MAX_SEED}, got {seed}")


def check_assist_max(value: float | None) -> None:
    """Exit 2 unless ``--assist-max`` is ``None`` or within :data:`ASSIST_MAX_RANGE_NM`
    (the limit a sweep plan's ``assist_max`` has too)."""
    from mpc_share._modes import ASSIST_MAX_RANGE_NM

    lo, hi = ASSIST_MAX_RANGE_NM
    if value is not None and not lo <= value <= hi:  # False for NaN too
        fail(f"--assist-max must be within {lo:g}–{hi:g} N·m, got {value:g}")


def set_verbosity(quiet: bool = False, verbose: bool = False) -> None:
    """Set the output level of the running command (``-q`` wins over ``-v``).

    Quiet also silences Python warnings (the command's own warnings are printed through
    :func:`status`, which is silent then); otherwise a warning prints as one line
    ``warning: message`` on stderr instead of Python's two-line source excerpt.
    """
    import warnings

    global _LEVEL
    _LEVEL = -1 if quiet else (1 if verbose else 0)
    if quiet:
        warnings.simplefilter("ignore")
    else:
        warnings.showwarning = _one_line_warning


def _one_line_warning(message, category, filename, lineno, file=None, line=None) -> None:
    print(f"warning: {' '.join(str(message).split())}", file=sys.stderr)


def verbosity() -> int:
    """-1 quiet, 0 normal, 1 verbose."""
    return _LEVEL


def writable(folder: Path) -> bool:
    """Whether a file can be created in ``folder`` (tried: permission bits do not say it
    for root, a read-only mount or a full quota)."""
    import tempfile

    try:
        with tempfile.TemporaryFile(dir=folder):
            return True
    except OSError:
        return False


def check_writable(path: Path | None, option: str, folder: bool = False) -> None:
    """Exit 2 unless a file can be made where ``path`` goes (its folder, or for a folder
    output the nearest existing ancestor), before any work: a read-only place would
    otherwise fail only once the result is ready."""
    if path is None:
        return
    place = path if folder else path.parent
    while not place.exists() and place != place.parent:
        place = place.parent
    if not place.is_dir():  # a file where a folder of the path should be
        fail(f"{option} {path}: {place} is not a folder")
    if not writable(place):
        fail(f"{option} {path}: cannot write in {place}")


def check_output(path: Path | None, suffixes: tuple[str, ...] = LOG_SUFFIXES,
                 option: str = "--out") -> None:
    """Refuse an output path with a wrong extension or a missing folder, before any work."""
    if path is None:
        return
    if path.suffix.lower() not in suffixes:
        fail(f"{option} {path}: extension must be one of {', '.join(suffixes)}")
    if not path.parent.exists() and str(path.parent) not in ("", "."):
        fail(f"{option} {path}: folder {path.parent} does not exist")
    if path.is_dir():
        fail(f"{option} {path} is a folder")
    check_writable(path, option)


def check_plot_file(path: Path | None) -> None:
    """``--plot FILE``: a ``.png`` in an existing folder."""
    check_output(path, (".png",), "--plot")


def check_plot_dir(path: Path | None, option: str = "--plots") -> None:
    """``--plots DIR``: a folder, or a path that can become one."""
    if path is not None and path.exists() and not path.is_dir():
        fail(f"{option} {path} exists and is not a folder")
    check_writable(path, option, folder=True)


def finite_json(data: Any) -> Any:
    """``data`` with every non-finite number replaced by ``None`` (JSON ``null``).

    JSON has no ``NaN`` or ``Infinity``; numpy scalars and arrays become Python numbers
    and lists.
    """
    if isinstance(data, dict):
        return {str(k): finite_json(v) for k, v in data.items()}
    if isinstance(data, (list, tuple)):
        return [finite_json(v) for v in data]
    if hasattr(data, "tolist") and not isinstance(data, (str, bytes)):  # numpy
        return finite_json(data.tolist())
    if isinstance(data, bool) or data is None or isinstance(data, (str, int)):
        return data
    if isinstance(data, float):
        return data if math.isfinite(data) else None
    try:
        value = float(data)
    except (TypeError, ValueError):
        return str(data)
    return value if math.isfinite(value) else None


def print_json(data: Any) -> None:
    """Machine output on stdout (one JSON object, non-finite numbers as ``null``)."""
    print(json.dumps(finite_json(data), indent=2, allow_nan=False))


def status(message: str, quiet: bool = False) -> None:
    """Human progress/status line on stderr (stdout stays machine-readable); silent with
    ``quiet`` or under ``-q``."""
    if not quiet and _LEVEL >= 0:
        print(message, file=sys.stderr, flush=True)


def use_mpc_backend(backend: str) -> None:
    """Make ``--mpc-backend`` the backend of every controller this command builds (a bad
    name fails with exit code 2)."""
    from mpc_share.mpc import MPC_BACKENDS, set_default_mpc_backend

    if backend not in MPC_BACKENDS:
        fail(f"--mpc-backend must be one of {', '.join(MPC_BACKENDS)}, got {backend!r}")
    if backend == "c":
        import os

        from mpc_share._compiled import c_compiler

        if c_compiler() is None or os.environ.get("MPC_SHARE_NO_COMPILE"):
            fail("--mpc-backend c needs a C compiler (none found, or MPC_SHARE_NO_COMPILE "
                 "is set); use auto or python")
    set_default_mpc_backend(backend)


def mpc_step_note(backend: str, modes: Sequence[str]) -> str | None:
    """The line saying where the controller steps of assist ``modes`` run under
    ``--mpc-backend backend`` (``None`` when no mode has a controller)."""
    import os

    from mpc_share._compiled import c_compiler
    from mpc_share._modes import ADAPTIVE, ASSIST_MODES

    kinds = {ASSIST_MODES[m] for m in modes if ASSIST_MODES.get(m) is not None}
    if not kinds:
        return None
    if backend == "python":
        return "controller step: Python (--mpc-backend python)"
    if kinds == {ADAPTIVE}:
        return "controller step: Python (the mpc-adaptive mode has no C step)"
    if c_compiler() is None or os.environ.get("MPC_SHARE_NO_COMPILE"):
        return "controller step: Python (no C compiler found for the generated C step)"
    return "controller step: generated C (cached)" + (
        "; mpc-adaptive: Python (no C step)" if ADAPTIVE in kinds else "")


def detail(message: str) -> None:
    """A line on stderr shown only under ``-v``."""
    if _LEVEL > 0:
        print(message, file=sys.stderr, flush=True)


class Progress:
    """One updating progress line on stderr when it is a terminal; under ``-v`` on a pipe,
    a line every 10 %."""

    def __init__(self, label: str, quiet: bool = False) -> None:
        self.label = label
        visible = not quiet and _LEVEL >= 0
        self.live = visible and sys.stderr.isatty()
        self.lines = visible and not self.live and _LEVEL > 0
        self._last = -1

    def __call__(self, fraction: float) -> None:
        percent = int(100 * min(max(fraction, 0.0), 1.0))
        if percent == self._last:
            return
        if self.live:
            bar = "#" * (percent // 4)
            print(f"\r{self.label} [{bar:<25}] {percent:3d}%", end="", file=sys.stderr,
                  flush=True)
        elif self.lines and percent // 10 != self._last // 10:
            print(f"{self.label}: {percent:3d}%", file=sys.stderr, flush=True)
        self._last = percent

    def done(self) -> None:
        if self.live:
            print(file=sys.stderr)
