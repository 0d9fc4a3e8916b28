"""``mpc-share bench``: MPC step timing on this machine (Python, generated C, do-mpc and
IPOPT peers)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from mpc_share._modes import MPC_MODES, PARTNER
from mpc_share.cli._common import (
    DriverOption,
    JsonOption,
    PlotFileOption,
    QuietOption,
    SpeedKmhOption,
    SpeedOption,
    TrackOption,
    VehicleOption,
    VerboseOption,
    check_plot_file,
    fail,
    print_json,
    resolve_speed,
    set_verbosity,
    status,
)


def register(app: typer.Typer) -> None:
    """Add the ``bench`` command to ``app``."""

    @app.command("bench")
    def bench_command(
        horizon: Annotated[int | None, typer.Option(
            help="prediction steps N (2–200); overrides the horizon of --mpc-settings "
                 "(default: the file's, else 50)")] = None,
        steps: Annotated[int | None, typer.Option(
            help="limit the closed-loop run to this many controller steps (default: the "
                 "whole track)")] = None,
        peer_every: Annotated[int, typer.Option(
            help="solve every K-th QP with the do-mpc and IPOPT peers (they are slow)")] = 10,
        mode: Annotated[str, typer.Option(help="|".join(MPC_MODES))] = PARTNER,
        driver: DriverOption = "paper:S1",
        vehicle: VehicleOption = "default",
        track: TrackOption = "meander",
        speed: SpeedOption = None,
        speed_kmh: SpeedKmhOption = None,
        mpc_settings: Annotated[Path | None, typer.Option(
            help="MPC settings TOML (e.g. [qp] solver = \"osqp\", or another iteration cap)")]
        = None,
        sweep: Annotated[bool, typer.Option(
            help="also replay a 10–30 m/s speed sweep through the C step")] = True,
        realtime: Annotated[bool, typer.Option(
            help="time with SCHED_FIFO priority 10 (needs root or CAP_SYS_NICE)")] = False,
        plot: PlotFileOption = None,
        json_output: JsonOption = False,
        quiet: QuietOption = False,
        verbose: VerboseOption = False,
    ) -> None:
        """Time one closed-loop MPC run: Python controller, generated C step, do-mpc and
        IPOPT peers (the same QPs).

        The run is at a constant speed (default 60 km/h); the C step also replays a
        10–30 m/s sweep unless --no-sweep. The whole track takes a few minutes on an idle
        machine and several times that under load (the report gives the CPU and the load
        average); --steps 400 --no-sweep is under a minute. Without do-mpc installed
        (pip install 'mpc-share[peer]') its peer is skipped and said so. --plot FILE.png
        draws the step-time densities.
        """
        set_verbosity(quiet, verbose)
        if mode not in MPC_MODES:
            fail(f"--mode must be one of {', '.join(MPC_MODES)}, got {mode!r}")
        if horizon is not None and not 2 <= horizon <= 200:
            fail(f"--horizon must be within 2–200, got {horizon}")
        if steps is not None and steps < 10:
            fail(f"--steps must be >= 10, got {steps}")
        if peer_every < 1:
            fail(f"--peer-every must be >= 1, got {peer_every}")
        v = resolve_speed(speed, speed_kmh, 60 / 3.6)
        check_plot_file(plot)

        from mpc_share._compiled import c_compiler
        from mpc_share.experiments import realtime_available, run_benchmark
        from mpc_share.mpc import MPCSettings

        if c_compiler() is None:
            fail("the benchmark needs a C compiler (gcc) to build the exported solver")
        if realtime and not realtime_available():
            fail("--realtime: SCHED_FIFO is not permitted for this user")
        settings = MPCSettings.from_toml(mpc_settings) if mpc_settings else None
        report = run_benchmark(horizon=horizon, mode=mode, driver=driver, vehicle=vehicle,
                               track=track,
                               speed=v, steps=steps, peer_every=peer_every,
                               settings=settings, sweep=sweep,
                               realtime=realtime,
                               progress=lambda message: status(message, quiet or json_output))
        samples = report.pop("samples_us")
        if plot is not None:
            from mpc_share.experiments import save_histogram

            save_histogram(samples, plot, report)
            status(f"figure written to {plot}", json_output)
        if json_output:
            print_json(report)
        elif not quiet:
            from mpc_share.experiments import format_report

            print(format_report(report))
