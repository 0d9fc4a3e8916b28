"""``mpc-share identify LOG...``: driver parameters from driving logs (docs/identification.md)."""

from __future__ import annotations

import contextlib
import json
import math
import os
import pickle
import sys
from collections.abc import Sequence
from pathlib import Path
from types import SimpleNamespace
from typing import TYPE_CHECKING, Annotated

import typer

from mpc_share._atomic import write_files
from mpc_share.cli._common import (
    COMMAND_LINE,
    QuietOption,
    VerboseOption,
    check_plot_dir,
    detail,
    fail,
    print_json,
    set_verbosity,
    status,
    verbosity,
    writable,
)

if TYPE_CHECKING:
    from mpc_share._forked import Prepared

__all__ = ["register", "parse_fix", "parse_bounds", "default_result_path"]

RESULT_SUFFIX = ".ident.json"


def default_result_path(log: Path) -> Path:
    """Where ``identify LOG`` writes its result without ``--out``: ``LOG.ident.json``
    next to the (first) log, e.g. ``runs/s1.csv`` → ``runs/s1.ident.json``."""
    return log.with_name(log.stem + RESULT_SUFFIX)


def parse_fix(items: list[str] | None) -> dict[str, float]:
    """``["T_N=0.12", ...]`` → ``{"T_N": 0.12}``; raises ValueError on a malformed item."""
    fixed: dict[str, float] = {}
    for item in items or []:
        name, sep, text = item.partition("=")
        try:
            value = float(text)
        except ValueError:
            value = math.nan
        if not sep or not name.strip() or not math.isfinite(value):
            raise ValueError(f"--fix {item!r} must be NAME=VALUE with a finite number")
        fixed[name.strip()] = value
    return fixed


def parse_bounds(items: list[str] | None) -> dict[str, tuple[float, float]]:
    """``["Kp=1:6", ...]`` → ``{"Kp": (1.0, 6.0)}``; raises ValueError on a malformed item."""
    bounds: dict[str, tuple[float, float]] = {}
    for item in items or []:
        name, sep, text = item.partition("=")
        parts = text.split(":")
        try:
            lo, hi = (float(p) for p in parts)
        except ValueError:
            lo = hi = math.nan
        if not sep or not name.strip() or not (math.isfinite(lo) and math.isfinite(hi)):
            raise ValueError(f"--bounds {item!r} must be NAME=LO:HI with finite numbers")
        if not lo < hi:
            raise ValueError(f"--bounds {item!r}: LO must be below HI")
        bounds[name.strip()] = (lo, hi)
    return bounds


def _plot_server() -> Prepared:
    """A forked child that imports matplotlib and draws a tiny figure now, on the core
    the command's own imports and the fit leave free, then draws the identification's
    figures when the command sends it the result (the half second matplotlib takes to
    start comes for free)."""
    from mpc_share._forked import Prepared

    def prepare() -> None:
        try:
            from mpc_share.plotting import warm_up

            warm_up()
            from mpc_share.identification import render_plots  # noqa: F401  # the plots
        except Exception:  # noqa: BLE001  # the real plots report any real problem
            pass

    def serve(request: bytes) -> bytes:
        from mpc_share.identification import render_plots

        fitted, indices = pickle.loads(request)  # the result's segments, outputs and fit
        return pickle.dumps({index: render_plots(fitted, index) for index in indices})

    return Prepared(prepare, serve)


class _SolverProgress:
    """Progress on stderr once the solver runs: a header, then (on a terminal) one
    updating line with the solver iteration, objective and largest continuity gap."""

    def __init__(self, quiet: bool, header: str) -> None:
        self.quiet, self.header = quiet, header
        self.live = not quiet and sys.stderr.isatty() and verbosity() >= 0
        self.shown = False

    def __call__(self, iteration: int, objective: float, infeasibility: float) -> None:
        if iteration == 0:
            status(self.header, self.quiet)
        if not self.live and not self.quiet:  # -v on a pipe: one line per iteration
            detail(f"solver iteration {iteration:3d}  objective {objective:.4e}  "
                   f"max gap {infeasibility:.1e}")
        if self.live:
            self.shown = True
            print(f"\rsolver iteration {iteration:3d}  objective {objective:.4e}  "
                  f"max gap {infeasibility:.1e}", end="", file=sys.stderr, flush=True)

    def done(self) -> None:
        if self.shown:
            print(file=sys.stderr)


def register(app: typer.Typer) -> None:
    """Add the ``identify`` command to ``app``."""

    @app.command("identify")
    def identify_command(
        logs: Annotated[list[Path], typer.Argument(
            help="driving logs of one driver (docs/log-format.md, .csv|.parquet|.mf4|.mat)")],
        out: Annotated[Path | None, typer.Option(
            "--out", "-o", help="result JSON to write (also a valid --driver input); "
            "default: LOG.ident.json next to the first log")] = None,
        out_dir: Annotated[Path | None, typer.Option(
            "--out-dir", help="with --per-log: folder of the results and summary.csv "
            "(--out DIR is accepted too)")] = None,
        vehicle: Annotated[str, typer.Option(help="default|FILE.toml (column Is, Bs)")]
        = "default",
        outputs: Annotated[str, typer.Option(
            help="both: fit gamma_d and delta_sw; torque: gamma_d only, delta_sw as input")]
        = "both",
        fix: Annotated[list[str] | None, typer.Option(
            help="NAME=VALUE: hold a parameter (docs/model.md units); repeatable")] = None,
        bounds: Annotated[list[str] | None, typer.Option(
            help="NAME=LO:HI: search bounds of a parameter; repeatable")] = None,
        init: Annotated[str, typer.Option(help="initial guess: paper:default|FILE")]
        = "paper:default",
        ident_range: Annotated[str | None, typer.Option(
            help="A:B identification range, seconds or track markers (default: first half)")]
        = None,
        valid_range: Annotated[str | None, typer.Option(
            help="B:C validation range, seconds or track markers (default: second half)")]
        = None,
        track: Annotated[str, typer.Option(help="track of the markers: meander|highway|FILE")]
        = "meander",
        rate: Annotated[float | None, typer.Option(help="resample the logs to this rate, Hz")]
        = None,
        column_map: Annotated[Path | None, typer.Option(
            "--map", help="column mapping TOML for logs with other names or units")] = None,
        plots: Annotated[Path | None, typer.Option(
            "--plots", help="folder for the fit and residual PNGs (default: next to --out "
            "when --out is given, else none)")] = None,
        json_output: Annotated[bool, typer.Option("--json", help="print the result JSON")]
        = False,
        quiet: QuietOption = False,
        verbose: VerboseOption = False,
        fill: Annotated[str, typer.Option(
            help="non-finite samples (dropouts): split (default: separate segments at "
            "them), interpolate (linear, gaps up to --max-gap) or none (refuse the log)")]
        = "split",
        max_gap: Annotated[float, typer.Option(
            help="longest gap --fill interpolate repairs, s")] = 0.1,
        exclude: Annotated[list[str] | None, typer.Option(
            help="A:B window (s of log time) left out of the fit; repeatable")] = None,
        sensor_check: Annotated[bool, typer.Option(
            help="check the torque channel (lag, offset, friction) and the camera's "
            "latency, and compensate")] = True,
        nuisance: Annotated[str, typer.Option(
            help="offsets estimated with the driver: auto (those the data determine), "
            "none, or a comma-separated list of nuisance terms")] = "auto",
        auto_exclude: Annotated[bool, typer.Option(
            help="leave out windows the model cannot explain (hands off, assist holding)")]
        = True,
        profile: Annotated[str, typer.Option(
            help="profile likelihood of: none (default), auto (parameters at a bound or "
            "not determined), all, or a comma-separated list; its interval replaces the "
            "Wald one where they differ")] = "none",
        method: Annotated[str, typer.Option(
            help="oe: output error (default); pem: prediction error, the model's Kalman "
            "predictor with the motor noise as process noise (docs/identification.md)")]
        = "oe",
        solver: Annotated[str, typer.Option(
            help="auto: lifted Gauss-Newton, IPOPT where it does not converge (default); "
            "ipopt: IPOPT throughout (the same optimum, slower)")] = "auto",
        data_checks: Annotated[bool, typer.Option(
            help="check every channel before the fit: spikes, held samples, clipping "
            "repaired or left out; flipped signs, wrong units and too little excitation "
            "refused")] = True,
        robust: Annotated[bool, typer.Option(
            help="leave out residual outliers (beyond 6 robust scales) and refit")] = True,
        adequacy: Annotated[bool, typer.Option(
            help="model-adequacy checks: residual-input correlation, the driver refitted "
            "on parts of the log (their spread widens the intervals)")] = True,
        time_limit: Annotated[float | None, typer.Option(
            help="CPU seconds of the whole run (default 40): a main fit not converged by "
            "then is refused; later checks it leaves no time for are skipped (a budget "
            "warning)")]
        = None,
        per_log: Annotated[bool, typer.Option(
            "--per-log", help="one driver per log: identify each log on its own (LOG may be "
            "a folder or a glob); --out is then a folder of results + summary.csv")] = False,
        jobs: Annotated[int, typer.Option(help="worker processes with --per-log")] = 1,
        dask: Annotated[str | None, typer.Option(
            help="with --per-log: run on a Dask cluster, a scheduler ADDRESS or 'local'")]
        = None,
        rerun: Annotated[bool, typer.Option(
            help="with --per-log: identify again logs whose result already exists")] = False,
    ) -> None:
        """Identify a driver's parameters from logs; print a table, write JSON and plots.

        The result is always saved: to --out, else to LOG.ident.json next to the first log.
        """
        set_verbosity(quiet, verbose)
        if fill not in ("split", "interpolate", "none"):
            fail(f"--fill must be split, interpolate or none, got {fill!r}")
        try:
            windows = [_window(item) for item in exclude or []]
            fixed, bound_map = parse_fix(fix), parse_bounds(bounds)
        except ValueError as exc:
            fail(str(exc))
        batch = per_log or dask is not None
        server = None
        if not batch:
            _check_single_run(logs, out, out_dir, plots, jobs)
            # Plots go next to an --out given, else only where --plots says. Their process
            # starts now: it loads matplotlib while this one loads the rest.
            plot_dir = plots if plots is not None else (out.parent if out is not None else None)
            server = _plot_server() if plot_dir is not None else None
        try:
            from mpc_share.identification import IdentifyOptions
            from mpc_share.params import load_vehicle

            try:
                options = IdentifyOptions(
                    outputs=outputs, fix=fixed, bounds=bound_map, init=init,
                    ident_range=ident_range, valid_range=valid_range, track=track,
                    exclude=windows, auto_exclude=auto_exclude, sensor_check=sensor_check,
                    nuisance=nuisance, profile=profile, method=method, solver=solver,
                    rate=rate,
                    mapping=column_map, fill=None if fill == "none" else fill,
                    max_gap=max_gap, data_checks=data_checks, robust=robust,
                    adequacy=adequacy,
                    **({} if time_limit is None else {"time_limit": time_limit}))
                veh = load_vehicle(vehicle)
            except ValueError as exc:
                fail(str(exc))
            if batch:
                if out is not None and out_dir is not None:
                    fail("give --out-dir DIR (or its old spelling --out DIR), not both")
                _run_batch(logs, out_dir if out_dir is not None else out, options, veh,
                           jobs=jobs, dask=dask, rerun=rerun, quiet=quiet or json_output,
                           json_output=json_output)
                return
            out = out if out is not None else default_result_path(logs[0])
            _single_run(logs, out, plot_dir, server, options, veh, quiet=quiet,
                        json_output=json_output)
        finally:
            if server is not None:
                server.cancel()  # no request came (a failure, Ctrl-C): end the child


def _check_single_run(logs: list[Path], out: Path | None, out_dir: Path | None,
                      plots: Path | None, jobs: int) -> None:
    """Refuse, before any work, what a single identification could not read or write."""
    if jobs != 1:
        fail("--jobs needs --per-log (one driver per log)")
    if out_dir is not None:
        fail("--out-dir needs --per-log; a single result is --out FILE.json")
    for log in logs:
        if log.is_dir():
            fail(f"{log} is a folder: name its log files, or give --per-log to identify "
                 "each log in it on its own")
    if out is None:
        out = default_result_path(logs[0])
        if out.parent.is_dir() and not writable(out.parent):
            fail(f"cannot write the result next to the log ({out}): give --out FILE.json")
    if out.suffix.lower() != ".json":
        fail(f"--out {out}: the result file must end in .json")
    if out.is_dir():
        fail(f"--out {out} is a folder")
    if not out.parent.is_dir():
        fail(f"--out {out}: folder {out.parent} does not exist")
    if not writable(out.parent) or (out.exists() and not os.access(out, os.W_OK)):
        fail(f"--out {out}: cannot write there")
    check_plot_dir(plots)
    if plots is not None:
        existing = next(p for p in (plots, *plots.parents) if p.exists())
        if not existing.is_dir() or not writable(existing):
            fail(f"--plots {plots}: cannot create or write that folder")


def _single_run(logs: list[Path], out: Path, plot_dir: Path | None, plots: Prepared | None,
                options, veh, *, quiet: bool, json_output: bool) -> None:
    """One driver from every log: read, fit, write the result (and plots), report."""
    from dataclasses import asdict

    from mpc_share.identification import identify
    from mpc_share.logs import LogError
    from mpc_share.params import ParameterError

    try:
        data = [options.read_log(path, veh) for path in logs]
    except (LogError, ParameterError, ValueError) as exc:
        fail(str(exc))
    samples = sum(len(log["t"]) for log in data)
    progress = _SolverProgress(quiet or json_output, f"identify: {len(data)} log(s), "
                               f"{samples} samples, outputs {options.outputs}")
    indices = list(range(len(data)))

    sent: list[bool] = []

    def draw(segments: list, outputs: Sequence[str], fit: dict) -> None:
        """The figures' data, final once the fit is: drawn while the checks run."""
        if plots is not None and not sent:
            view = SimpleNamespace(segments=segments, outputs=outputs, fit=fit)
            plots.send(pickle.dumps((view, indices)))
            sent.append(True)

    try:
        result = identify(data, veh, options=options, files=[str(p) for p in logs],
                          progress=progress, on_fit=draw)
    except (LogError, ParameterError, ValueError) as exc:
        progress.done()
        fail(str(exc))
    progress.done()
    from mpc_share.cli import check_interrupted

    check_interrupted()  # a Ctrl-C in a solve ends it as failed: report the Ctrl-C
    if not result.solver["success"]:
        # Estimates that are no optimum are no answer: the log cannot be used as it is.
        fail(f"the fit did not converge (solver status {result.solver['status']} after "
             f"{result.solver['iterations']} iterations): this log does not determine "
             "the driver; try a longer or livelier log, --fix some parameters or "
             "another --init")

    from mpc_share._provenance import provenance

    data_out = json.loads(result.to_json())
    data_out["provenance"] = provenance(logs, asdict(options), COMMAND_LINE or None)
    text = json.dumps(data_out, indent=2)
    files: dict[Path, bytes] = {out: (text + "\n").encode()}
    created: list[Path] = []
    if plots is not None:
        draw(result.segments, result.outputs, result.fit)  # (if the fit did not already)
        drawn = pickle.loads(plots.receive())
        for index in indices:
            suffix = "" if len(data) == 1 else f"_{index + 1}"
            for kind, png in drawn[index].items():
                files[plot_dir / f"{_stem(out)}{suffix}_{kind}.png"] = png
        created = [p for p in (plot_dir, *plot_dir.parents) if not p.exists()]
        plot_dir.mkdir(parents=True, exist_ok=True)
    try:
        write_files(files)
    except BaseException:
        for folder in created:  # innermost first: nothing is left of a failed write
            with contextlib.suppress(OSError):
                folder.rmdir()
        raise

    for warning in result.warnings:
        status(f"warning: {warning}")
    for note in result.data.get("notes", []):
        status(f"note: {note['message']}")
    if json_output:
        print(text)
    elif not quiet:
        from mpc_share.identification import format_report

        print(format_report(result))
    for path in files:
        status(f"wrote {path}")


def _stem(path: Path) -> str:
    """``r.json`` → ``r``, ``s1.ident.json`` → ``s1.ident``: the prefix of the plot names."""
    return path.name[:-len(".json")] if path.name.endswith(".json") else path.stem


def _run_batch(logs: list[Path], out: Path | None, options, vehicle, *, jobs: int,
               dask: str | None, rerun: bool, quiet: bool, json_output: bool) -> None:
    """``--per-log``: every log identified on its own, results written as they complete."""
    from mpc_share.identification import (
        BatchInterrupted,
        BatchOptions,
        find_logs,
        identify_batch,
    )

    if out is None or out.suffix:
        fail("--per-log needs --out-dir DIR (or --out DIR): a folder for the results and "
             "summary.csv")
    if not 1 <= jobs <= 64:
        fail(f"--jobs must be within 1–64, got {jobs}")
    if out.exists() and not out.is_dir():
        fail(f"--out {out} exists and is not a folder (--per-log writes one result per log "
             "and summary.csv into a folder)")
    paths: list[Path] = []
    for spec in logs:
        paths += [p for p in find_logs(spec) if p not in paths]
    batch_options = BatchOptions(identify=options, vehicle=vehicle,
                                 threads=1 if (jobs > 1 or dask) else 2)

    def report(done: int, total: int, row: dict) -> None:
        # Same lines as a single run: the log's warnings follow its progress line.
        warnings = row.get("warnings") or []
        if row["status"] != "ok":
            note = f"FAILED: {row['error']}"
        else:
            note = "ok" + (f", {len(warnings)} warning(s)" if warnings else "")
        bar = "#" * int(25 * done / total)
        status(f"[{bar:<25}] {done}/{total} {row['file']}: {note}", quiet)
        for warning in warnings:
            status(f"warning: {row['file']}: {warning}", quiet)

    try:
        rows = identify_batch(paths, out, batch_options, jobs=jobs, dask=dask, rerun=rerun,
                              progress=report,
                              warn=lambda message: print(f"warning: {message}",
                                                         file=sys.stderr))
    except BatchInterrupted as exc:
        from mpc_share.cli import report_interrupt

        report_interrupt(str(exc))
        raise
    failed = [r for r in rows if not r["status"].startswith("ok")]
    warned = [r for r in rows if r["status"].startswith("ok") and r.get("warnings")]
    if json_output:
        print_json({"results": rows, "summary": str(out / "summary.csv")})
    elif not quiet:
        from mpc_share.params import DRIVER_PARAMETERS

        names = list(DRIVER_PARAMETERS)
        print(f"{'log':<28}" + "".join(f"{n:>9}" for n in names) + "  status")
        for row in rows:
            # Parameters the log cannot separate carry a "*": not ordinary numbers.
            loose = set("/".join(str(row.get("unidentifiable") or "").split(";")).split("/"))
            values = "".join(
                f"{format(row[n], '.3g') + ('*' if n in loose else ''):>9}"
                if isinstance(row.get(n), float) else f"{'–':>9}" for n in names)
            note = row["status"]
            if row.get("warnings") and note.startswith("ok"):
                note += f", {len(row['warnings'])} warning(s)"
            print(f"{row['file'][:27]:<28}{values}  {note}")
        if any(row.get("unidentifiable") for row in rows):
            print("* cannot be separated from the others marked in that log (see its warning)")
        print(f"wrote {len(rows) - len(failed)} result(s) and {out / 'summary.csv'}: "
              f"{len(warned)} log(s) with warnings, {len(failed)} failed")
    for row in failed:
        print(f"error: {row['file']} skipped: {row['error']}", file=sys.stderr)
    if failed and len(failed) == len(rows):
        raise typer.Exit(2)


def _window(item: str) -> tuple[float, float]:
    """``"A:B"`` (seconds) → ``(A, B)``; raises ValueError naming ``--exclude``."""
    parts = item.split(":")
    try:
        start, end = (float(p) for p in parts)
    except ValueError:
        raise ValueError(f"--exclude {item!r} must be A:B in seconds") from None
    if not (math.isfinite(start) and math.isfinite(end) and end > start):
        raise ValueError(f"--exclude {item!r}: B must be after A, both finite")
    return start, end
