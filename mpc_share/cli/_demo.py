"""``mpc-share demo``: the main job end to end on built-in data."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from mpc_share.cli._common import print_json, status


def register(app: typer.Typer) -> None:
    """Add the ``demo`` command to ``app``."""

    @app.command("demo")
    def demo_command(
        out: Annotated[Path, typer.Option(help="folder for logs, results and figures")]
        = Path("demo_out"),
        seed: Annotated[int, typer.Option(help="noise seed of the 'human' log")] = 7,
        no_export: Annotated[bool, typer.Option("--no-export",
                                                help="skip the C export step")] = False,
        json_output: Annotated[bool, typer.Option("--json", help="print the summary JSON")]
        = False,
    ) -> None:
        """Simulate a driver, identify it, let it drive, assist it through a distraction,
        export the C solver."""
        from mpc_share.experiments._demo import format_summary, run_demo

        if out.exists() and not out.is_dir():
            raise ValueError(f"--out {out} exists and is not a folder")
        summary = run_demo(out, seed=seed, export=not no_export,
                           status=lambda m: status(m, quiet=json_output))
        if json_output:
            print_json(summary)
        else:
            print(format_summary(summary))
