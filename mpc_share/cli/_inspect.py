"""``mpc-share inspect LOG``: what a log holds and whether identification can use it.

Exit codes: 0 the log is usable for identification, 3 it is readable but not usable
(the reasons are printed), 2 it cannot be read at all (bad input).
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from mpc_share.cli._common import QuietOption, VerboseOption, print_json, set_verbosity

__all__ = ["register", "EXIT_NOT_USABLE"]

# Distinct from 1 (internal error) and 2 (bad input) so that a script can gate on it.
EXIT_NOT_USABLE = 3


def register(app: typer.Typer) -> None:
    """Add the ``inspect`` command to ``app``."""

    @app.command("inspect")
    def inspect_command(
        log: Annotated[Path, typer.Argument(help="driving log (.csv, .parquet, .mf4, .mat)")],
        map_file: Annotated[Path | None, typer.Option(
            "--map", help="TOML column mapping (docs/column-mappings.md)")]
        = None,
        vehicle: Annotated[str, typer.Option(
            help="vehicle whose column (Is, Bs) the sensor check assumes: default|FILE.toml")]
        = "default",
        json_output: Annotated[bool, typer.Option("--json", help="print JSON")] = False,
        quiet: QuietOption = False,
        verbose: VerboseOption = False,
    ) -> None:
        """Columns, rate, duration, ranges, gaps, the torque sensor check, the camera
        timing check (with a ``rho`` column), and whether the log is usable.

        Exits with code 3 when the log is readable but not usable for identification.
        """
        from mpc_share.logs import describe_log, format_description, read_log
        from mpc_share.params import load_vehicle

        set_verbosity(quiet, verbose)
        veh = load_vehicle(vehicle)
        # Read as identify reads it: with the vehicle, gamma_s comes from beta and r.
        table = read_log(log, mapping=map_file, validate=False, vehicle=veh)
        description = describe_log(table)
        description["file"] = str(log)
        _add_speed_unit_check(description, table, veh)
        # On a log that cannot be used the check's figures mean nothing (degrees read as
        # radians give lags and offsets of thousands of per cent).
        check = _sensor_check(table, veh) if description["usable_for_identification"] else None
        description["sensor_check"] = None if check is None else check.to_dict()
        camera = _camera_check(table, veh) if description["usable_for_identification"] \
            else None
        description["camera_check"] = None if camera is None else camera.to_dict()
        if json_output:
            print_json(description)
        elif not quiet:
            print(f"{log}")
            print(format_description(description))
            if check is not None:
                print("sensor check (column model of the vehicle "
                      f"{veh.name!r}: Is·δ'' + Bs·δ' + Γs − Γa against the logged Γd):")
                print("  " + check.describe().replace("\n", "\n  "))
            if camera is not None:
                print("camera check (single-track model of the vehicle "
                      f"{veh.name!r} and the logged curvature against theta_near):")
                print("  " + camera.describe())

        if not description["usable_for_identification"]:
            raise typer.Exit(EXIT_NOT_USABLE)


def _add_speed_unit_check(description: dict, table: dict, vehicle) -> None:
    """Mark the log unusable when its speed reads as km/h against the aligning torque."""
    from mpc_share.identification import speed_unit_problem

    if not all(name in table for name in ("t", "v", "delta_sw", "gamma_s")):
        return
    problem = speed_unit_problem(table, vehicle)
    if problem and problem not in description["reasons"]:
        description["reasons"].append(problem)
        description["usable_for_identification"] = False


def _camera_check(table: dict, vehicle):
    """The camera timing check, or None (no ``rho`` column, too short, not uniform)."""
    import numpy as np

    from mpc_share.identification import check_camera_timing

    t = np.asarray(table.get("t", ()), dtype=float)
    if t.size < 3 or not np.all(np.diff(t) > 0):
        return None
    step = np.diff(t)
    if np.max(np.abs(step - np.median(step))) > 0.01 * np.median(step):
        return None  # identify resamples such a log first (--rate)
    return check_camera_timing(table, vehicle)


def _sensor_check(table: dict, vehicle):
    """The torque-channel check over the longest finite stretch, or None without one."""
    import numpy as np

    from mpc_share.identification import MIN_CHECK_S, check_torque_sensor, sensor_rows

    if "t" not in table or np.asarray(table["t"]).size < 3:
        return None
    rows = sensor_rows(table)
    t = np.asarray(table["t"], dtype=float)
    if rows.size < 3 or not np.all(np.diff(t[rows]) > 0):
        return None
    if t[rows[-1]] - t[rows[0]] < MIN_CHECK_S:
        return None
    from mpc_share.logs import check_data, repair_data

    # On the channels as identification sees them: a spike is no torque lag.
    if np.all(np.diff(t) > 0):
        table = repair_data(table, [f for f in check_data(table) if not f.fatal])
    return check_torque_sensor(table, vehicle, rows=rows)
