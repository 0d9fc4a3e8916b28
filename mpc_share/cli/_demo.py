"""``mpc-share demo``: the main job end to end on built-in data."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from mpc_share.cli._common import (
    QuietOption,
    VerboseOption,
    check_seed,
    check_writable,
    fail,
    print_json,
    set_verbosity,
    status,
)


def register(app: typer.Typer) -> None:
    """Add the ``demo`` command to ``app``."""

    @app.command("demo")
    def demo_command(
        out_dir: Annotated[Path, typer.Option(
            "--out-dir", "--out", "-o", help="folder for logs, results and figures")]
        = Path("demo_out"),
        seed: Annotated[int, typer.Option(help="noise seed of the 'human' log")] = 7,
        no_export: Annotated[bool, typer.Option("--no-export",
                                                help="skip the C export step")] = False,
        json_output: Annotated[bool, typer.Option("--json", help="print the summary JSON")]
        = False,
        quiet: QuietOption = False,
        verbose: VerboseOption = False,
    ) -> None:
        """Simulate a driver, identify it, let it drive, assist it through a distraction,
        export the C solver (progress of each step, with elapsed seconds, on stderr)."""
        from mpc_share.experiments import format_summary, run_demo

        set_verbosity(quiet, verbose)
        check_seed(seed)
        if out_dir.exists() and not out_dir.is_dir():
            fail(f"--out-dir {out_dir} exists and is not a folder")
        check_writable(out_dir, "--out-dir", folder=True)
        summary = run_demo(out_dir, seed=seed, export=not no_export,
                           status=lambda m: status(m, quiet=json_output))
        if json_output:
            print_json(summary)
        elif not quiet:
            print(format_summary(summary))
