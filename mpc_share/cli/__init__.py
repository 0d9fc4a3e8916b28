"""``mpc-share`` command line (docs/cli.md).

Each command lives in ``mpc_share/cli/_<command>.py`` as a thin function that parses
options, calls the library and prints. This module wires them together and maps failures
to the exit codes of docs/cli.md: 0 success, 2 bad input or usage (one line, no traceback),
1 internal error, and 130 after Ctrl-C (one line, ``error: interrupted``).
"""

from __future__ import annotations

import atexit
import importlib
import os
import signal
import sys
import threading
import warnings

import typer

try:  # Typer >= 0.24 vendors its own copy of click
    from typer._click.exceptions import NoArgsIsHelpError, UsageError
except ImportError:  # pragma: no cover - older Typer on top of click
    from click.exceptions import UsageError

    NoArgsIsHelpError = ()  # type: ignore[assignment,misc]
# The exit and abort exceptions a command can raise: Typer's own, and click's when a
# click is installed beside it (an older Typer raises those). As flat tuples of classes:
# ``except`` refuses a nested empty tuple, which would turn every error into a TypeError.
EXIT_TYPES: tuple[type[BaseException], ...] = (typer.Exit,)
ABORT_TYPES: tuple[type[BaseException], ...] = (typer.Abort,)
try:
    from click.exceptions import Abort as _ClickAbort
    from click.exceptions import Exit as _ClickExit
except ImportError:  # Typer >= 0.24 without a separate click (the core install)
    pass
else:
    EXIT_TYPES += (_ClickExit,)
    ABORT_TYPES += (_ClickAbort,)

__all__ = ["app", "main", "interrupted", "check_interrupted", "report_interrupt",
           "INTERRUPT_EXIT"]

# How the library's messages name an option when they come through the command line.
CLI_SPELLING = {
    "rate": "--rate HZ",
    "fill": "--fill {mode}",
    "max_gap": "--max-gap SECONDS",
    "fix": "--fix {name}={value}",
    "bounds": "--bounds {name}=LO:HI",
    "out": "--out",
    "out_dir": "--out-dir",
    "dask": "--dask",
    "ident_range": "--ident-range",
    "valid_range": "--valid-range",
    "road_id": "--road-id ID",
    "lane": "--lane ID",
    "outputs": "--outputs",
    "method": "--method",
    "solver": "--solver",
    "nuisance": "--nuisance",
    "profile": "--profile",
    "exclude": "--exclude",
    "init": "--init",
    "track": "--track",
    "mapping": "--map",
    "sensor_check": "--sensor-check/--no-sensor-check",
    "auto_exclude": "--auto-exclude/--no-auto-exclude",
    "data_checks": "--data-checks/--no-data-checks",
    "robust": "--robust/--no-robust",
    "adequacy": "--adequacy/--no-adequacy",
    "time_limit": "--time-limit S",
    "duration": "--duration",
    "dt": "--dt",
    "far_point": "--far-point",
    "far_filter": "--far-filter",
    "motor_noise": "--motor-noise",
    "measurement_noise": "--measurement-noise",
    "seed": "--seed",
    "f_min": "--f-min",
    "f_max": "--f-max",
    "points": "--points",
}

# Exit code after Ctrl-C (128 + SIGINT, what shells report).
INTERRUPT_EXIT = 130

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
        "not usable for identification, 130 interrupted (Ctrl-C)."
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
COMMAND_MODULES = ("simulate", "identify", "analyze", "compare", "sweep", "bench", "export",
                   "inspect", "prepare", "demo")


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
    from mpc_share.logs import LogError
    from mpc_share.params import ParameterError
    from mpc_share.road import TrackError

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
    # CPython (3.11) remembers a KeyboardInterrupt that left any exec() of a string (a
    # dataclass being created while an import runs, say) and, under ``python -m``, then
    # ends the process by SIGINT instead of with this code. Every exec() of a string
    # clears that flag first: an empty one makes the exit code ours again.
    exec("")  # noqa: S102 - a constant, empty program
    return INTERRUPT_EXIT


def _silence_stdout() -> None:
    """Point stdout at /dev/null, so that the interpreter's last flush at exit does not
    print a second ``BrokenPipeError`` (what Python's documentation advises for SIGPIPE)."""
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        os.close(devnull)
    except (OSError, ValueError):  # no real stdout (a test's capture): nothing to flush
        pass


def main(argv: list[str] | None = None) -> int:
    """Run the CLI; returns (and exits with) the exit code.

    0 success, 1 internal error or failed I/O, 2 bad input or usage, 130 interrupted by
    Ctrl-C; every failure prints one line on stderr.
    """
    _Interrupt.seen, _Interrupt.detail = False, ""
    from mpc_share import _options

    previous = None
    if threading.current_thread() is threading.main_thread():
        previous = signal.getsignal(signal.SIGINT)
        signal.signal(signal.SIGINT, _on_sigint)
    try:
        with _options.spelled_as(CLI_SPELLING):  # library messages name the flags
            code = _run(sys.argv[1:] if argv is None else argv)
    except KeyboardInterrupt as exc:  # during the error handling itself
        code = _interrupt_code(exc)
    finally:
        if previous is not None:
            signal.signal(signal.SIGINT, previous)
    if argv is None:
        _exit(code)
    return code


def _exit(code: int) -> None:
    """End the process with ``code``: the exit handlers run and the standard streams are
    flushed, then the process leaves without the interpreter's teardown — freeing every
    object of a large identification one by one costs more than a tenth of a second, for
    nothing. With another non-daemon thread still running, the normal exit (which waits
    for it)."""
    main_thread = threading.main_thread()
    if any(t.is_alive() and not t.daemon and t is not main_thread
           for t in threading.enumerate()):
        sys.exit(code)
    atexit._run_exitfuncs()  # what the interpreter would run at exit, in the same order
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (OSError, ValueError):  # a closed pipe: nothing left to say
            _silence_stdout()
    os._exit(code)


def _run(args: list[str]) -> int:
    from mpc_share.cli import _common

    _common.COMMAND_LINE[:] = ["mpc-share", *args]
    _common.set_verbosity()  # each command sets its own level; start from the normal one
    try:
        _register_commands()
        with warnings.catch_warnings():  # -q silences warnings for this command only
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
    except EXIT_TYPES as exc:
        if exc.exit_code == INTERRUPT_EXIT or _Interrupt.seen:  # Typer's KeyboardInterrupt
            return _interrupt_code(exc.__cause__)
        code = exc.exit_code
    except SystemExit as exc:  # Typer's completion options exit through sys.exit
        code = exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 1)
    except ABORT_TYPES:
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
    except MemoryError:  # numpy and the readers raise it without a message
        if _Interrupt.seen:
            return _interrupt_code(None)
        print("error: out of memory: the input is too large for the memory this process "
              "may use", file=sys.stderr)
        code = 1
    except BrokenPipeError:  # the reader went away (``| head``): nothing left to tell it
        _silence_stdout()
        code = 1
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
