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
            "--map", help="TOML column mapping (docs/column-mappings.md)")]
        = None,
        json_output: Annotated[bool, typer.Option("--json", help="print JSON")] = False,
    ) -> None:
        """Columns, rate, duration, ranges, gaps, and whether the log is usable."""
        from mpc_share.logs._io import describe_log, format_description, read_log

        table = read_log(log, mapping=map_file, validate=False)
        description = describe_log(table)
        description["file"] = str(log)
        if json_output:
            print_json(description)
        else:
            print(f"{log}")
            print(format_description(description))
