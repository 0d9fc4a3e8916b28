"""``mpc-share`` command line (SPEC §11).

Each command lives in :mod:`mpc_share.commands` as a thin function that parses options,
calls the library and prints. This module wires them together and maps failures to the
SPEC exit codes: 0 success, 2 bad input or usage (one line, no traceback), 1 internal.
"""

from __future__ import annotations

import importlib
import os
import sys
import warnings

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
    add_completion=True,  # --install-completion / --show-completion (bash, zsh, fish, pwsh)
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    # Inherited by every command's context: -h works everywhere.
    context_settings={"help_option_names": ["-h", "--help"]},
    help="Shared steering control: driver model, identification, shared-control MPC, C export.",
    epilog=(
        "Conventions: -o/--out FILE names one output file, --out-dir DIR a folder a command "
        "fills (export, demo, identify --per-log; --out DIR still works there); --plot "
        "FILE.png draws one figure, --plots DIR several; -q prints nothing but errors (and "
        "--json output), -v adds progress on pipes and details; --json prints one object "
        "on stdout. Exit codes: 0 success, 1 internal error, 2 bad input, 3 (inspect) log "
        "not usable for identification."
    ),
)


def _print_version(value: bool) -> None:
    if value:
        from mpc_share._provenance import tool_version

        print(f"mpc-share {tool_version()}")
        raise typer.Exit(0)


@app.callback()
def _root(
    version: bool = typer.Option(False, "--version", callback=_print_version, is_eager=True,
                                 help="print the version and exit"),
) -> None:
    """Shared steering control: driver model, identification, shared-control MPC, C export."""


def _hide_flag_types() -> None:
    """Show no value type after a flag in the help.

    Typer's rich help prints the type of every option in its own column, ``<bool>`` for
    flags that take no value (its plain formatter skips flags; the rich one does not).
    """
    try:
        from typer.core import TyperOption
    except ImportError:  # pragma: no cover - a Typer without this class
        return
    original = TyperOption.display_type_rich
    if getattr(original, "_hides_flags", False):
        return

    def display_type_rich(self, ctx):  # noqa: ANN001, ANN202 - Typer's own signature
        if getattr(self, "is_flag", False) and not getattr(self, "count", False):
            return None
        return original(self, ctx)

    display_type_rich._hides_flags = True  # type: ignore[attr-defined]
    TyperOption.display_type_rich = display_type_rich  # type: ignore[method-assign]


_hide_flag_types()

# One module per command, each with ``register(app)``; imported lazily in main() so that
# ``--help`` stays fast (heavy imports live inside the command functions).
COMMAND_MODULES = ("simulate", "identify", "analyze", "compare", "bench", "export", "inspect",
                   "demo")


def _register_commands() -> None:
    if app.registered_commands:  # main() may run many times in one process (tests)
        return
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
    """Run the CLI; returns (and exits with) the SPEC §11 exit code."""
    from mpc_share.cli import _common

    _register_commands()
    args = sys.argv[1:] if argv is None else argv
    _common.COMMAND_LINE[:] = ["mpc-share", *args]
    _common.set_verbosity()  # each command sets its own level; start from the normal one
    try:
        with warnings.catch_warnings():  # -q silences warnings for this command only
            code = app(args=args, prog_name="mpc-share", standalone_mode=False)
    except NoArgsIsHelpError:
        code = 0  # the help text has been printed
    except UsageError as exc:
        print(f"error: {' '.join(exc.format_message().split())}", file=sys.stderr)
        code = 2
    except (typer.Exit, ClickExit) as exc:
        code = exc.exit_code
    except SystemExit as exc:  # Typer's completion options exit through sys.exit
        code = exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 1)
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
