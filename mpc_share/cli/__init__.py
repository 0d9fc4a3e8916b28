"""``mpc-share`` command line (SPEC §11).

Each command lives in :mod:`mpc_share.commands` as a thin function that parses options,
calls the library and prints. This module wires them together and maps failures to the
exit codes: 0 success, 2 bad input or usage (one line, no traceback), 1 internal,
and 130 after Ctrl-C (one line, ``error: interrupted``).
"""

from __future__ import annotations

import importlib
import os
import signal
import sys
import threading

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

__all__ = ["app", "main", "interrupted", "check_interrupted", "report_interrupt",
           "INTERRUPT_EXIT"]

# Exit code after Ctrl-C (128 + SIGINT, what shells report).
INTERRUPT_EXIT = 130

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


_registered: list[str] = []


def _register_commands() -> None:
    # Once per process: main() may be called many times (tests, notebooks), and Typer
    # would otherwise rebuild an ever longer command list at every call.
    if _registered:
        return
    _registered.append("done")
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


class _Interrupt:
    """SIGINT seen during this command: remembered because native code (IPOPT, CasADi)
    may swallow the ``KeyboardInterrupt`` or turn it into another error."""

    seen = False
    detail = ""


def report_interrupt(detail: str) -> None:
    """Say what an interruption left behind (printed after ``error: interrupted:``)."""
    _Interrupt.seen = True
    _Interrupt.detail = detail


def _on_sigint(signum: int, frame: object) -> None:
    _Interrupt.seen = True
    raise KeyboardInterrupt


def interrupted() -> bool:
    """Whether Ctrl-C (SIGINT) was pressed during the running command."""
    return _Interrupt.seen


def check_interrupted() -> None:
    """Raise ``KeyboardInterrupt`` if Ctrl-C was pressed (call before committing output)."""
    if _Interrupt.seen:
        raise KeyboardInterrupt


def _interrupt_code(exc: BaseException | None) -> int:
    detail = " ".join((str(exc) if exc is not None else "").split()) or _Interrupt.detail
    print(f"error: interrupted{': ' + detail if detail else ''}", file=sys.stderr)
    return INTERRUPT_EXIT


def main(argv: list[str] | None = None) -> int:
    """Run the CLI; returns (and exits with) the exit code.

    0 success, 1 internal error or failed I/O, 2 bad input or usage, 130 interrupted by
    Ctrl-C; every failure prints one line on stderr.
    """
    _Interrupt.seen, _Interrupt.detail = False, ""
    previous = None
    if threading.current_thread() is threading.main_thread():
        previous = signal.getsignal(signal.SIGINT)
        signal.signal(signal.SIGINT, _on_sigint)
    try:
        code = _run(sys.argv[1:] if argv is None else argv)
    except KeyboardInterrupt as exc:  # during the error handling itself
        code = _interrupt_code(exc)
    finally:
        if previous is not None:
            signal.signal(signal.SIGINT, previous)
    if argv is None:
        sys.exit(code)
    return code


def _run(args: list[str]) -> int:
    try:
        _register_commands()
        code = app(args=args, prog_name="mpc-share", standalone_mode=False)
        if code == INTERRUPT_EXIT:  # Typer returns this code for a KeyboardInterrupt
            return _interrupt_code(None)
    except KeyboardInterrupt as exc:
        return _interrupt_code(exc)
    except NoArgsIsHelpError:
        code = 0  # the help text has been printed
    except UsageError as exc:
        print(f"error: {' '.join(exc.format_message().split())}", file=sys.stderr)
        code = 2
    except (typer.Exit, ClickExit) as exc:
        if exc.exit_code == INTERRUPT_EXIT or _Interrupt.seen:  # Typer's KeyboardInterrupt
            return _interrupt_code(exc.__cause__)
        code = exc.exit_code
    except (typer.Abort, ClickAbort):
        if _Interrupt.seen:
            return _interrupt_code(None)
        print("error: aborted", file=sys.stderr)
        code = 1
    except _bad_input_types() as exc:
        if _Interrupt.seen:
            return _interrupt_code(None)
        message = " ".join(str(exc).split()) or type(exc).__name__
        print(f"error: {message}", file=sys.stderr)
        code = 2
    except OSError as exc:  # a full disk, a vanished folder: not the user's input
        if _Interrupt.seen:
            return _interrupt_code(None)
        where = f" ({exc.filename})" if exc.filename else ""
        print(f"error: {' '.join(str(exc.strerror or exc).split())}{where}", file=sys.stderr)
        code = 1
    except Exception as exc:  # noqa: BLE001 - the last line of defence: exit code 1
        if _Interrupt.seen:  # e.g. SystemError from a KeyboardInterrupt inside native code
            return _interrupt_code(None)
        if os.environ.get("MPC_SHARE_DEBUG"):
            raise
        message = " ".join(f"{type(exc).__name__}: {exc}".split())
        print(f"internal error: {message} (set MPC_SHARE_DEBUG=1 for a traceback)",
              file=sys.stderr)
        code = 1
    if _Interrupt.seen:  # the command finished although Ctrl-C was pressed
        return _interrupt_code(None)
    return 0 if code is None else int(code)


if __name__ == "__main__":
    main()
