"""``mpc-share inspect LOG``: what a log holds and whether identification can use it."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from mpc_share.cli._common import print_json


def register(app: typer.Typer) -> None:
    """Add the ``inspect`` command to ``app``."""

    @app.command("inspect")
    def inspect_command(
        log: Annotated[Path, typer.Argument(help="driving log (.csv, .parquet, .mf4, .mat)")],
        map_file: Annotated[Path | None, typer.Option(
            "--map", help="TOML column mapping (SPEC §7 name → column, scale/unit, sign)")]
        = None,
        vehicle: Annotated[str, typer.Option(
            help="vehicle whose column (Is, Bs) the sensor check assumes: default|FILE.toml")]
        = "default",
        json_output: Annotated[bool, typer.Option("--json", help="print JSON")] = False,
    ) -> None:
        """Columns, rate, duration, ranges, gaps, the torque sensor check, and whether the
        log is usable."""
        from mpc_share.logs._io import describe_log, format_description, read_log
        from mpc_share.params import load_vehicle

        veh = load_vehicle(vehicle)
        table = read_log(log, mapping=map_file, validate=False)
        description = describe_log(table)
        description["file"] = str(log)
        check = _sensor_check(table, veh)
        description["sensor_check"] = None if check is None else check.to_dict()
        if json_output:
            print_json(description)
        else:
            print(f"{log}")
            print(format_description(description))
            if check is not None:
                print("sensor check (column model of the vehicle "
                      f"{veh.name!r}: Is·δ'' + Bs·δ' + Γs − Γa against the logged Γd):")
                print("  " + check.describe().replace("\n", "\n  "))


def _sensor_check(table: dict, vehicle):
    """The torque-channel check over the longest finite stretch, or None without one."""
    import numpy as np

    from mpc_share.identification._sensor import (
        MIN_CHECK_S,
        check_torque_sensor,
        sensor_rows,
    )

    if "t" not in table or np.asarray(table["t"]).size < 3:
        return None
    rows = sensor_rows(table)
    t = np.asarray(table["t"], dtype=float)
    if rows.size < 3 or not np.all(np.diff(t[rows]) > 0):
        return None
    if t[rows[-1]] - t[rows[0]] < MIN_CHECK_S:
        return None
    return check_torque_sensor(table, vehicle, rows=rows)
