"""Option parsing shared by the commands: speeds, output paths, one-line errors."""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path
from typing import Annotated, Any, NoReturn

import typer

__all__ = ["fail", "resolve_speed", "check_output", "print_json", "finite_json", "status",
           "Progress",
           "DriverOption", "VehicleOption", "TrackOption", "SpeedOption", "SpeedKmhOption",
           "JsonOption"]

# Options shared by several commands (docs/cli.md, "Common options").
DriverOption = Annotated[str, typer.Option(
    help="paper:default|paper:S1..S5|FILE.toml|FILE.json (an identify result)")]
VehicleOption = Annotated[str, typer.Option(help="default|FILE.toml")]
TrackOption = Annotated[str, typer.Option(help="meander|highway|distraction|FILE.toml")]
SpeedOption = Annotated[float | None, typer.Option(help="speed, m/s")]
SpeedKmhOption = Annotated[float | None, typer.Option(help="speed, km/h")]
JsonOption = Annotated[bool, typer.Option("--json", help="machine output (JSON) on stdout")]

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
    if not value > 0.5 or value > 80:
        fail(f"speed {value:g} m/s is outside 0.5–80 m/s")
    return float(value)


def check_output(path: Path | None, suffixes: tuple[str, ...] = LOG_SUFFIXES) -> None:
    """Refuse an output path with a wrong extension or a missing folder, before any work."""
    if path is None:
        return
    if path.suffix.lower() not in suffixes:
        fail(f"--out {path}: extension must be one of {', '.join(suffixes)}")
    if not path.parent.exists() and str(path.parent) not in ("", "."):
        fail(f"--out {path}: folder {path.parent} does not exist")
    if path.is_dir():
        fail(f"--out {path} is a folder")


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
    """Human progress/status line on stderr (stdout stays machine-readable)."""
    if not quiet:
        print(message, file=sys.stderr)


class Progress:
    """A single updating progress line on stderr (only when stderr is a terminal)."""

    def __init__(self, label: str, quiet: bool = False) -> None:
        self.label = label
        self.enabled = not quiet and sys.stderr.isatty()
        self._last = -1

    def __call__(self, fraction: float) -> None:
        if not self.enabled:
            return
        percent = int(100 * min(max(fraction, 0.0), 1.0))
        if percent != self._last:
            self._last = percent
            bar = "#" * (percent // 4)
            print(f"\r{self.label} [{bar:<25}] {percent:3d}%", end="", file=sys.stderr,
                  flush=True)

    def done(self) -> None:
        if self.enabled:
            print(file=sys.stderr)
