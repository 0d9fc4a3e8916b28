"""``mpc-share export``: the embeddable C solver of the shared-control MPC."""

from __future__ import annotations

import contextlib
import tempfile
from pathlib import Path
from typing import Annotated

import typer

from mpc_share._modes import MPC_MODES, PARTNER
from mpc_share.cli._common import (
    DriverOption,
    JsonOption,
    QuietOption,
    TrackOption,
    VehicleOption,
    VerboseOption,
    check_writable,
    fail,
    print_json,
    set_verbosity,
    status,
)


def register(app: typer.Typer) -> None:
    """Add the ``export`` command to ``app``."""

    @app.command("export")
    def export_command(
        out: Annotated[Path | None, typer.Option(
            "--out-dir", "--out", "-o", help="folder to write the C project into")] = None,
        fmu: Annotated[Path | None, typer.Option(
            "--fmu", help="also write the controller as an FMI 2.0 co-simulation FMU")] = None,
        driver_fmu: Annotated[Path | None, typer.Option(
            "--driver-fmu", help="write the --driver model as an FMI 2.0 co-simulation FMU")]
        = None,
        horizon: Annotated[int | None, typer.Option(
            help="prediction steps N (2–200); overrides the horizon of --mpc-settings "
                 "(default: the file's, else 50)")] = None,
        use_float: Annotated[bool, typer.Option("--float", help="single precision")] = False,
        driver: DriverOption = "paper:default",
        vehicle: VehicleOption = "default",
        mode: Annotated[str, typer.Option(help="|".join(MPC_MODES))] = PARTNER,
        mpc_settings: Annotated[Path | None, typer.Option(help="MPC settings TOML")] = None,
        track: TrackOption = "meander",
        json_output: JsonOption = False,
        quiet: QuietOption = False,
        verbose: VerboseOption = False,
    ) -> None:
        """Generate the C solver (CasADi + DAQP or OSQP) and its replay check, and FMUs.

        The controller is set up from --mode, --driver and --vehicle (its model; the
        reference run's simulated driver is the same), --track (previewed, and that of
        the recorded reference run; its lane width is the C step's default) and
        --mpc-settings; --horizon, when given, replaces the file's horizon. --fmu packs the
        controller as an FMU (without --out-dir the C project is only a temporary step);
        --driver-fmu writes an FMU of the driver model with the --driver parameters.
        """
        set_verbosity(quiet, verbose)
        if out is None and fmu is None and driver_fmu is None:
            fail("give --out-dir DIR (the C project), --fmu FILE.fmu or --driver-fmu FILE.fmu")
        for option, path in (("--fmu", fmu), ("--driver-fmu", driver_fmu)):
            if path is not None:
                if path.suffix != ".fmu":
                    fail(f"{option} {path}: the file name must end in .fmu")
                if not path.parent.is_dir():
                    fail(f"{option} {path}: folder {path.parent} does not exist")
                if path.is_dir():
                    fail(f"{option} {path} is a folder")
                check_writable(path, option)
        if mode not in MPC_MODES:
            fail(f"--mode must be one of {', '.join(MPC_MODES)}, got {mode!r}")
        if horizon is not None and not 2 <= horizon <= 200:
            fail(f"--horizon must be within 2–200, got {horizon}")
        if out is not None and out.exists() and not out.is_dir():
            fail(f"--out-dir {out} exists and is not a folder")
        check_writable(out, "--out-dir", folder=True)

        from mpc_share._compiled import terminate_raises
        from mpc_share.cli import interrupted
        from mpc_share.mpc import MPCSettings, SharedControlMPC
        from mpc_share.params import load_driver, load_vehicle
        from mpc_share.road import load_track

        drv = load_driver(driver, controller=True)
        veh, trk = load_vehicle(vehicle), load_track(track)
        settings = MPCSettings.from_toml(mpc_settings) if mpc_settings else MPCSettings()
        if horizon is not None:  # the command line's explicit choice beats the file's
            settings = settings.replace(horizon=horizon)
        summary: dict = {}
        if driver_fmu is not None:
            from mpc_share.codegen import driver_fmu as write_driver_fmu

            status(f"writing the driver FMU of {drv.name}", quiet or json_output)
            written = write_driver_fmu(drv, driver_fmu)
            summary["driver_fmu"] = str(written.path)
        if out is not None or fmu is not None:
            with contextlib.ExitStack() as stack:
                stack.enter_context(terminate_raises())  # SIGTERM: remove the temporaries
                folder = out if out is not None else Path(stack.enter_context(
                    tempfile.TemporaryDirectory(prefix="mpc_share_export."))) / "solver"
                controller = SharedControlMPC(mode, track=trk, vehicle=veh, driver=drv,
                                              settings=settings)
                info = controller.export_c(
                    folder, use_float=use_float,
                    progress=lambda message: status(message, quiet or json_output),
                    cancelled=interrupted)
                if fmu is not None:
                    from mpc_share.codegen import controller_fmu

                    status("building the controller FMU", quiet or json_output)
                    summary["fmu"] = str(controller_fmu(info.out_dir, fmu).path)
            summary.update({
                "out": str(info.out_dir) if out is not None else None, "mode": info.mode,
                "horizon": info.horizon, "precision": "single" if info.use_float else "double",
                "tolerance_Nm": info.tolerance, "qp_variables": info.n_variables,
                "qp_constraints": info.n_constraints,
                "reference_steps": info.reference.steps, "files": len(info.files)})
        if json_output:
            print_json(summary)
        elif not quiet:
            if out is not None:
                print(f"C solver written to {info.out_dir} ({summary['precision']} precision, "
                      f"N = {info.horizon}, QP {info.n_variables} x {info.n_constraints}, "
                      f"{info.reference.steps} reference steps)")
                print(f"  build and verify: make -C {out} -j2 check")
            for key, what in (("fmu", "controller"), ("driver_fmu", "driver")):
                if key in summary:
                    print(f"FMU of the {what} written to {summary[key]} (FMI 2.0 "
                          "co-simulation)")
