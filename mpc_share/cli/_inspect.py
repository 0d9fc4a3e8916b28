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
            "--map", help="TOML column mapping (SPEC §7 name → column, scale/unit, sign)")]
        = None,
        json_output: Annotated[bool, typer.Option("--json", help="print JSON")] = False,
        quiet: QuietOption = False,
        verbose: VerboseOption = False,
    ) -> None:
        """Columns, rate, duration, ranges, gaps, and whether the log is usable.

        Exits with code 3 when the log is readable but not usable for identification.
        """
        from mpc_share.logs import describe_log, format_description, read_log

        set_verbosity(quiet, verbose)
        table = read_log(log, mapping=map_file, validate=False)
        description = describe_log(table)
        description["file"] = str(log)
        if json_output:
            print_json(description)
        elif not quiet:
            print(f"{log}")
            print(format_description(description))
        if not description["usable_for_identification"]:
            raise typer.Exit(EXIT_NOT_USABLE)
