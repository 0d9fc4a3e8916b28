"""``mpc-share analyze``: linear analysis of a driver + vehicle at a speed (docs/model.md)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from mpc_share.cli._common import (
    DriverOption,
    JsonOption,
    QuietOption,
    SpeedKmhOption,
    SpeedOption,
    VehicleOption,
    VerboseOption,
    check_plot_dir,
    fail,
    print_json,
    resolve_speed,
    set_verbosity,
    status,
)


def register(app: typer.Typer) -> None:
    """Add the ``analyze`` command to ``app``."""

    @app.command("analyze")
    def analyze_command(
        driver: DriverOption = "paper:default",
        vehicle: VehicleOption = "default",
        speed: SpeedOption = None,
        speed_kmh: SpeedKmhOption = None,
        f_min: Annotated[float, typer.Option(help="Bode lowest frequency, Hz")] = 0.01,
        f_max: Annotated[float, typer.Option(help="Bode highest frequency, Hz")] = 10.0,
        points: Annotated[int, typer.Option(help="Bode points")] = 60,
        plots: Annotated[Path | None, typer.Option(
            "--plots", "--plot", help="folder for analyze_bode.png (loop with its margins), "
            "analyze_poles.png (root locus in the speed), analyze_bend.png (bend entry)")]
        = None,
        assist: Annotated[str, typer.Option(
            help="with --robust: the MPC mode whose unconstrained law closes the loop "
            "(mpc-disturbance|mpc-partner|mpc-adaptive)")] = "none",
        robust: Annotated[bool, typer.Option(
            "--robust", help="search the driver's 95 % intervals (an identify result "
            "--driver) for the worst closed-loop spectral abscissa with the assist; "
            "confirm it by a nonlinear simulation (docs/robust-shared-control.md)")] = False,
        population: Annotated[bool, typer.Option(
            "--population", help="with --robust: the box is the spread of the paper's "
            "Table 1 (S1–S5) instead of the result's intervals")] = False,
        json_output: JsonOption = False,
        quiet: QuietOption = False,
        verbose: VerboseOption = False,
    ) -> None:
        """Poles, damping, stability margins and Bode data of the driver–vehicle loop;
        with --robust, the worst closed-loop stability with an assist over the
        uncertainty of the driver."""
        from mpc_share.dynamics import analyze, check_bode
        from mpc_share.params import load_driver, load_vehicle

        set_verbosity(quiet, verbose)
        check_plot_dir(plots)
        v = resolve_speed(speed, speed_kmh, 18.0)
        if population and not robust:
            fail("--population chooses the box of --robust")
        if robust:
            _robust(driver, vehicle, v, assist, population, plots, json_output, quiet)
            return
        if assist != "none":
            fail("--assist closes the loop of --robust: add --robust")
        check_bode(f_min, f_max, points)  # before the work and the figures' folder
        veh, drv = load_vehicle(vehicle), load_driver(driver)
        report = analyze(veh, drv, v, f_min=f_min, f_max=f_max, points=points)
        if plots is not None:
            report["plots"] = [str(p) for p in _write_figures(plots, veh, drv, v, f_min, f_max)]
        if json_output:
            print_json(report)
            return
        if quiet:
            return
        print(f"driver {report['driver']}, vehicle {report['vehicle']}, v = {v:.2f} m/s "
              f"({v * 3.6:.1f} km/h): {'stable' if report['stable'] else 'UNSTABLE'}")
        print(f"  {'pole (1/s)':>28} {'damping':>9} {'wn (rad/s)':>11}")
        for (re, im), zeta, wn in zip(report["poles"], report["damping"],
                                      report["natural_frequency"], strict=True):
            print(f"  {re:>13.4f} {im:+13.4f}j {zeta:>9.3f} {wn:>11.3f}")
        m = report["margins"]
        print(f"  loop broken at the driver torque: gain margin {m['gain_margin_db']:.2f} dB "
              f"at {m['gain_crossover_rad_s']:.3f} rad/s, phase margin "
              f"{m['phase_margin_deg']:.1f}° at {m['phase_crossover_rad_s']:.3f} rad/s")
        print("  Bode data of the driver's visual-to-torque transfers: use --json")
        for path in report.get("plots", []):
            status(f"figure written to {path}")


def _robust(driver: str, vehicle: str, v: float, assist: str, population: bool,
            plots: Path | None, json_output: bool, quiet: bool) -> None:
    """``analyze --robust``: the worst point of the box, its margin, the confirming run."""
    from mpc_share.experiments import confirm_worst, parameter_box, robust_analysis
    from mpc_share.mpc import ASSIST_MODES, NO_ASSIST
    from mpc_share.params import DriverParams, load_vehicle

    modes = [m for m in ASSIST_MODES if m != NO_ASSIST]
    if assist not in modes:
        fail(f"--robust needs --assist {'|'.join(modes)}, got {assist!r}")
    veh = load_vehicle(vehicle)
    nominal, box, held = parameter_box(driver, population)
    status(f"searching {2 ** sum(hi > lo for lo, hi in box.values())} corners of the box",
           quiet or json_output)
    report = robust_analysis(veh, nominal, box, assist, v)
    report["held"] = held
    report["driver"] = nominal.name
    worst = DriverParams(name="worst", **report["worst"]["params"])
    status("simulating the worst point", quiet or json_output)
    report["confirmation"] = confirm_worst(veh, nominal, worst, assist, v)
    report["confirmation"]["agrees"] = bool(report["confirmation"]["unstable"]
                                            == (not report["stable"]))
    if plots is not None:
        from mpc_share._atomic import write_files
        from mpc_share.plotting import figure_png
        from mpc_share.plotting_linear import robust_pole_figure

        path = plots / "analyze_robust_poles.png"
        plots.mkdir(parents=True, exist_ok=True)
        write_files({path: figure_png(robust_pole_figure(report), 130)})
        report["plots"] = [str(path)]
    if json_output:
        print_json(report)
        return
    if quiet:
        return
    c = report["confirmation"]
    print(f"driver {nominal.name} with {assist} at v = {v:.2f} m/s: "
          f"{'stable over the box' if report['stable'] else 'UNSTABLE inside the box'}; "
          f"margin {report['margin']:.4f} 1/s (worst spectral abscissa "
          f"{report['worst']['abscissa']:.4f} 1/s, damping {report['worst']['damping']:.3f})")
    print("  worst point: " + ", ".join(f"{k} = {val:.4g}"
                                        for k, val in report["worst"]["params"].items()))
    if held:
        print(f"  held at their value (no interval): {', '.join(held)}")
    print(f"  least damped: {report['worst_damping']['damping']:.3f}; "
          f"{report['corners']} corners, {report['evaluations']} evaluations")
    print(f"  nonlinear run of the worst point: |y_cg| growth rate {c['growth_rate']:.4f} 1/s"
          f"{' (diverged)' if c['diverged'] else ''}, max |y_cg| {c['max_abs_y']:.3g} m")
    for path in report.get("plots", []):
        status(f"figure written to {path}")


def _write_figures(folder: Path, vehicle, driver, v: float, f_min: float,
                   f_max: float) -> list[Path]:
    """The three analysis figures as PNG files in ``folder`` (written together)."""
    import numpy as np

    from mpc_share._atomic import write_files
    from mpc_share.plotting import figure_png
    from mpc_share.plotting_linear import analysis_figures

    omega = 2 * np.pi * np.logspace(np.log10(f_min), np.log10(f_max), 400)
    figures = analysis_figures(vehicle, driver, v, omega=omega)
    files = {folder / f"analyze_{kind}.png": figure_png(fig, 130)
             for kind, fig in figures.items()}
    folder.mkdir(parents=True, exist_ok=True)
    write_files(files)
    return list(files)
