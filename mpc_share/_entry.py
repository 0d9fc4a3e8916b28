"""The ``mpc-share`` console script: Ctrl-C handled from the first import on.

The command line imports Typer and, per command, numpy, CasADi and friends; a Ctrl-C in
those first few hundred milliseconds would otherwise end in a ``KeyboardInterrupt``
traceback. This module imports nothing heavy itself, so the handler is in place before
the imports start.
"""

from __future__ import annotations

import sys

__all__ = ["main"]

_INTERRUPT_EXIT = 130  # 128 + SIGINT, as mpc_share.cli.INTERRUPT_EXIT


def main() -> None:
    """Import the command line and run it; Ctrl-C during the import exits 130, one line."""
    try:
        from mpc_share.cli import main as cli_main
    except KeyboardInterrupt:
        print("error: interrupted", file=sys.stderr)
        sys.exit(_INTERRUPT_EXIT)
    cli_main()
