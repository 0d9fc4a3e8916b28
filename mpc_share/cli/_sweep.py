"""``mpc-share sweep``: simulations over a driver population (docs/sweep.md)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from mpc_share.cli._common import (
    JsonOption,
    MPCBackendOption,
    QuietOption,
    VerboseOption,
    check_writable,
    fail,
    mpc_step_note,
    print_json,
    set_verbosity,
    status,
    use_mpc_backend,
)

# Least assisted runs per controller model (driver and mode) for which ``--mpc-backend
# auto`` compiles the C step in a sweep: compiling a model's library costs about what the
# C step saves over this many runs of a minute (docs/mpc.md).
AUTO_C_MIN_RUNS = 20


def _runs_per_model(plan) -> float:
    """Assisted runs of ``plan`` per distinct (driver, mode) controller model."""
    assisted = [run for run in plan.runs() if run.mode != "none"]
    models = {(tuple(run.driver.to_vector()), run.mode) for run in assisted}
    return len(assisted) / max(len(models), 1)


def register(app: typer.Typer) -> None:
    """Add the ``sweep`` command to ``app``."""

    @app.command("sweep")
    def sweep_command(
        plan: Annotated[Path, typer.Argument(help="the sweep plan, PLAN.toml (docs/sweep.md)")],
        out: Annotated[Path, typer.Option(
            "--out", "--out-dir", "-o",
            help="folder: sweep.parquet, runs/, summary.csv, sweep.png (and logs/)")],
        jobs: Annotated[int, typer.Option(help="worker processes (1–64)")] = 1,
        dask: Annotated[str | None, typer.Option(
            help="run on Dask: 'local' (a LocalCluster of --jobs workers) or a scheduler "
                 "address")] = None,
        logs: Annotated[bool | None, typer.Option(
            "--logs/--no-logs", help="write each run's log to DIR/logs/ (default: the "
                                     "plan's 'logs')")] = None,
        plot: Annotated[bool, typer.Option(
            "--plot/--no-plot", help="draw DIR/sweep.png (distributions per mode)")] = True,
        mpc_backend: MPCBackendOption = "auto",
        json_output: JsonOption = False,
        quiet: QuietOption = False,
        verbose: VerboseOption = False,
    ) -> None:
        """Run the Cartesian product of a plan's drivers, tracks, speeds, events and assist
        modes; one metrics row per run in DIR/sweep.parquet, resumable (a rerun skips the
        runs already done), summarised per event and mode with 95 % intervals."""
        import time

        from mpc_share.sweep import (
            SweepInterrupted,
            format_statistics,
            group_statistics,
            load_plan,
            run_sweep,
        )

        set_verbosity(quiet, verbose)
        if not 1 <= jobs <= 64:
            fail(f"--jobs must be within 1–64, got {jobs}")
        if out.suffix:
            fail(f"--out {out} must be a folder (no extension): the sweep writes "
                 "sweep.parquet, runs/, summary.csv and sweep.png into it")
        if out.exists() and not out.is_dir():
            fail(f"--out {out} exists and is not a folder")
        check_writable(out, "--out", folder=True)
        use_mpc_backend(mpc_backend)
        the_plan = load_plan(plan)  # PlanError (bad input, exit 2) before any output
        if mpc_backend == "c" and "mpc-adaptive" in the_plan.modes:
            fail("--mpc-backend c: the mpc-adaptive mode has no C step (use auto or python)")
        note = mpc_step_note(mpc_backend, the_plan.modes)
        if mpc_backend == "auto" and note is not None and note.startswith("controller step: "
                                                                          "generated C"):
            # The driver's parameters are compiled into the C step: one library per driver
            # and mode. Compiling one costs about what the C step saves over
            # AUTO_C_MIN_RUNS assisted runs, so a plan with fewer runs per controller model
            # (a sampled population) steps in Python.
            per_model = _runs_per_model(the_plan)
            if per_model < AUTO_C_MIN_RUNS:
                use_mpc_backend("python")
                note = (f"controller step: Python (auto: {per_model:.1f} run(s) per driver "
                        f"and mode, each model would compile its own C step; fewer than "
                        f"{AUTO_C_MIN_RUNS}; --mpc-backend c to use it anyway)")
        if note is not None:
            status(note, quiet or json_output)
        total = the_plan.factors["runs"]
        status(f"{total} runs: " + " × ".join(f"{v} {k}" for k, v in the_plan.factors.items()
                                               if k != "runs"), quiet or json_output)
        started = time.perf_counter()

        def report(done: int, total: int, row: dict) -> None:
            # Every run under -v, else every 10th, the last and every failure.
            shown = verbose or done % 10 == 0 or done == total or row["status"] != "ok"
            bar = "#" * int(25 * done / total)
            note = "ok" if row["status"] == "ok" else f"FAILED: {row['error']}"
            status(f"[{bar:<25}] {done}/{total} {row['driver']} {row['event']} "
                   f"{row['mode']}: {note}", quiet or json_output or not shown)

        try:
            rows, skipped = run_sweep(the_plan, out, jobs=jobs, dask=dask, logs=logs,
                                      progress=report)
        except SweepInterrupted as exc:
            from mpc_share.cli import report_interrupt

            report_interrupt(str(exc))
            raise
        wall = time.perf_counter() - started
        stats = group_statistics(rows)
        _write_statistics(out / "summary.csv", stats)
        figure_path = None
        if plot:
            from mpc_share.params import load_vehicle
            from mpc_share.plotting import save_figure
            from mpc_share.plotting_sweep import sweep_figure
            from mpc_share.road import load_track
            from mpc_share.sim import lane_half_margin

            margin = lane_half_margin(load_track(the_plan.tracks[0]).lane_width,
                                      load_vehicle().width)
            figure_path = out / "sweep.png"
            save_figure(sweep_figure(rows, stats, margin, title=f"{len(rows)} runs of "
                                     f"{plan.name}"), figure_path)
        computed = len(rows) - skipped
        summary = {"runs": len(rows), "computed": computed, "done_before": skipped,
                   "failed": sum(r["status"] != "ok" for r in rows), "wall_s": wall,
                   "runs_per_s": computed / wall if wall > 0 else None,
                   "table": str(out / "sweep.parquet"), "statistics": stats,
                   "figure": str(figure_path) if figure_path else None,
                   "controller_step": note}
        if json_output:
            print_json(summary)
            return
        if not quiet:
            print(format_statistics(stats), end="")
            print(f"{computed} run(s) computed ({skipped} done before) in {wall:.1f} s"
                  + (f", {computed / wall:.2f} runs/s" if computed and wall > 0 else "")
                  + f"; table {out / 'sweep.parquet'}")
        if figure_path is not None:
            status(f"figure written to {figure_path}", quiet)
        if summary["failed"]:
            status(f"warning: {summary['failed']} of {len(rows)} run(s) failed (status "
                   f"'failed' in {out / 'sweep.parquet'}, the reason in 'error')", quiet)


def _write_statistics(path: Path, stats: list[dict]) -> None:
    import csv

    from mpc_share._atomic import temporary_sibling

    with temporary_sibling(path) as temp, open(temp, "w", newline="") as handle:
        writer = csv.DictWriter(handle, fieldnames=list(stats[0]) if stats else ["event"])
        writer.writeheader()
        writer.writerows(stats)
