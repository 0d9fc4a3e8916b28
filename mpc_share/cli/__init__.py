"""``mpc-share`` command line (docs/cli.md).

Each command lives in ``mpc_share/cli/_<command>.py`` as a thin function that parses
options, calls the library and prints. This module wires them together and maps failures
to the exit codes of docs/cli.md: 0 success, 2 bad input or usage (one line, no traceback),
1 internal error.
"""

from __future__ import annotations

import importlib
import os
import sys

import typer

try:  # Typer >= 0.24 vendors its own copy of click
    from typer._click.exceptions import NoArgsIsHelpError, UsageError
except ImportError:  # pragma: no cover - older Typer on top of click
    from click.exceptions import UsageError

    NoArgsIsHelpError = ()  # type: ignore[assignment,misc]
try:
    from click.exceptions import Abort as ClickAbort
    from click.exceptions import Exit as ClickExit
except ImportError:  # pragma: no cover - click not installed at all
    ClickAbort = ClickExit = ()  # type: ignore[assignment,misc]

__all__ = ["app", "main"]

app = typer.Typer(
    name="mpc-share",
    add_completion=False,
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    help="Shared steering control: driver model, identification, shared-control MPC, C export.",
)

# One module per command, each with ``register(app)``; imported lazily in main() so that
# ``--help`` stays fast (heavy imports live inside the command functions).
COMMAND_MODULES = ("simulate", "identify", "analyze", "compare", "bench", "export", "inspect",
                   "demo")


def _register_commands() -> None:
    for name in COMMAND_MODULES:
        try:
            module = importlib.import_module(f"mpc_share.cli._{name}")
        except ModuleNotFoundError as exc:
            if exc.name == f"mpc_share.cli._{name}":
                continue  # command not part of this build
            raise
        module.register(app)


def _bad_input_types() -> tuple[type[BaseException], ...]:
    from mpc_share.logs._io import LogError
    from mpc_share.params import ParameterError
    from mpc_share.road._track import TrackError

    return (LogError, ParameterError, TrackError, ValueError, FileNotFoundError,
            IsADirectoryError, PermissionError)


def main(argv: list[str] | None = None) -> int:
    """Run the CLI; returns (and exits with) the exit code of docs/cli.md."""
    _register_commands()
    args = sys.argv[1:] if argv is None else argv
    try:
        code = app(args=args, prog_name="mpc-share", standalone_mode=False)
    except NoArgsIsHelpError:
        code = 0  # the help text has been printed
    except UsageError as exc:
        print(f"error: {' '.join(exc.format_message().split())}", file=sys.stderr)
        code = 2
    except (typer.Exit, ClickExit) as exc:
        code = exc.exit_code
    except (typer.Abort, ClickAbort):
        print("error: aborted", file=sys.stderr)
        code = 1
    except _bad_input_types() as exc:
        message = " ".join(str(exc).split()) or type(exc).__name__
        print(f"error: {message}", file=sys.stderr)
        code = 2
    except Exception as exc:  # noqa: BLE001 - the last line of defence: exit code 1
        if os.environ.get("MPC_SHARE_DEBUG"):
            raise
        print(f"internal error: {type(exc).__name__}: {exc} (set MPC_SHARE_DEBUG=1 for a "
              "traceback)", file=sys.stderr)
        code = 1
    code = 0 if code is None else int(code)
    if argv is None:
        sys.exit(code)
    return code


if __name__ == "__main__":
    main()
