"""``mpc-share simulate``: closed loop driver (+ assist) + vehicle on a track."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from mpc_share._modes import ASSIST_MODES, NO_ASSIST
from mpc_share.cli._common import (
    DriverOption,
    JsonOption,
    LaneOption,
    MPCBackendOption,
    PlotFileOption,
    Progress,
    QuietOption,
    RoadIdOption,
    SpeedKmhOption,
    SpeedOption,
    TrackOption,
    VehicleOption,
    VerboseOption,
    check_assist_max,
    check_output,
    check_plot_file,
    check_seed,
    fail,
    print_json,
    resolve_speed,
    set_verbosity,
    status,
    use_mpc_backend,
)


def register(app: typer.Typer) -> None:
    """Add the ``simulate`` command to ``app``."""

    @app.command("simulate")
    def simulate_command(
        driver: DriverOption = "paper:default",
        vehicle: VehicleOption = "default",
        track: TrackOption = "meander",
        road_id: RoadIdOption = None,
        lane: LaneOption = None,
        speed: SpeedOption = None,
        speed_kmh: SpeedKmhOption = None,
        speed_profile: Annotated[Path | None, typer.Option(
            help="log (CSV/Parquet) whose t, v columns give the speed over time")] = None,
        duration: Annotated[float | None, typer.Option(help="maximum simulated time, s")]
        = None,
        far_point: Annotated[str, typer.Option(help="tangent|linear")] = "tangent",
        far_filter: Annotated[float, typer.Option(help="far-angle low-pass time constant, s")]
        = 0.0,
        distraction: Annotated[list[str] | None, typer.Option(
            help="T0:DURATION (s): visual inputs frozen; repeatable")] = None,
        hands_off: Annotated[list[str] | None, typer.Option(
            help="T0:DURATION (s): no driver torque, neuromuscular stiffness released; "
                 "repeatable")] = None,
        gust: Annotated[list[str] | None, typer.Option(
            help="T0:DURATION:FORCE (s, s, N; > 0 pushes left); repeatable")] = None,
        motor_noise: Annotated[float, typer.Option(help="driver torque noise std, N·m")] = 0.0,
        measurement_noise: Annotated[float, typer.Option(
            help="sensor noise on the logged measurements, fraction of each RMS")] = 0.0,
        seed: Annotated[int | None, typer.Option(help="random seed of the noises")] = None,
        assist: Annotated[str, typer.Option(help="|".join(ASSIST_MODES))] = NO_ASSIST,
        controller_driver: Annotated[str | None, typer.Option(
            help="driver model inside the controller (default: --driver)")] = None,
        calibrate_on: Annotated[Path | None, typer.Option(
            help="mpc-adaptive: a log of this driver (docs/log-format.md) to calibrate the "
                 "engagement detector's innovation level on, with the controller's model "
                 "(default: the identification result's own block, else none)")] = None,
        assist_max: Annotated[float | None, typer.Option(help="assist torque limit, N·m")]
        = None,
        mpc_settings: Annotated[Path | None, typer.Option(help="MPC settings TOML")] = None,
        forecast: Annotated[str | None, typer.Option(
            help="mpc-disturbance: driver torque over the horizon, model (an attentive "
                 "driver) | hold (the measured torque held)")] = None,
        online_identification: Annotated[bool, typer.Option(
            "--online-identification",
            help="mpc-adaptive: identify the driver parameters online, the controller "
                 "driver being the prior")] = False,
        mpc_backend: MPCBackendOption = "auto",
        dt: Annotated[float, typer.Option(help="integration step, s")] = 1e-3,
        log_rate: Annotated[float, typer.Option(help="log sample rate, Hz")] = 100.0,
        out: Annotated[Path | None, typer.Option(
            "--out", "-o", help="log file to write (.csv|.parquet)")] = None,
        plot: PlotFileOption = None,
        json_output: JsonOption = False,
        quiet: QuietOption = False,
        verbose: VerboseOption = False,
    ) -> None:
        """Simulate the driver model steering the vehicle along a track; print metrics.

        --plot FILE.png draws the track with the path, y_cg with the lane margins, the
        torques and the road curvature over time, events shaded.
        """
        import numpy as np

        from mpc_share.cli._events import parse_distraction, parse_gust, parse_hands_off
        from mpc_share.logs import read_log, write_log
        from mpc_share.params import load_human, load_vehicle
        from mpc_share.road import load_track
        from mpc_share.sim import (
            ROAD_CRUISE_SPEED,
            ROAD_LATERAL_ACCELERATION,
            SimulationOptions,
            default_speed,
            simulate,
            speed_text,
        )

        set_verbosity(quiet, verbose)
        check_output(out)
        check_plot_file(plot)
        check_seed(seed)
        check_assist_max(assist_max)
        from mpc_share.sim import MAX_DURATION

        if duration is not None and not 0 < duration <= MAX_DURATION:  # False for NaN too
            fail(f"--duration must be > 0 and at most {MAX_DURATION:g} s, got {duration:g}")
        if assist == "none":
            for option, value in (("--mpc-settings", mpc_settings),
                                  ("--assist-max", assist_max),
                                  ("--controller-driver", controller_driver),
                                  ("--calibrate-on", calibrate_on),
                                  ("--forecast", forecast),
                                  ("--online-identification", online_identification or None)):
                if value is not None:
                    fail(f"{option} configures the assist: it needs --assist "
                         "mpc-disturbance|mpc-partner|mpc-adaptive")
        if assist not in ASSIST_MODES:
            fail(f"--assist must be one of {', '.join(ASSIST_MODES)}, got {assist!r}")
        if forecast is not None and assist != "mpc-disturbance":
            fail("--forecast chooses the driver torque forecast of --assist mpc-disturbance")
        if forecast is not None and forecast not in ("model", "hold"):
            fail(f"--forecast must be model or hold, got {forecast!r}")
        if online_identification and assist != "mpc-adaptive":
            fail("--online-identification needs --assist mpc-adaptive")
        if calibrate_on is not None and assist != "mpc-adaptive":
            fail("--calibrate-on calibrates the engagement detector of --assist mpc-adaptive")
        use_mpc_backend(mpc_backend)
        if mpc_backend == "c" and assist == "mpc-adaptive":
            fail("--mpc-backend c: the mpc-adaptive mode has no C step (use auto or python)")
        if not 1 <= log_rate <= 1000:
            fail(f"--log-rate {log_rate:g} Hz must be within 1–1000 Hz")
        log_dt = 1.0 / log_rate
        if not 1e-5 <= dt <= 0.01:
            fail(f"--dt {dt:g} s must be within 1e-05–0.01 s")
        if abs(round(log_dt / dt) * dt - log_dt) > 1e-9:
            fail(f"--log-rate {log_rate:g} Hz: 1/rate must be a whole multiple of --dt {dt:g}")
        try:
            options = SimulationOptions(
                duration=duration, dt=dt, log_dt=log_dt, far_point=far_point,
                far_filter=far_filter, motor_noise=motor_noise,
                measurement_noise=measurement_noise, seed=seed,
                distractions=[parse_distraction(d) for d in distraction or []],
                gusts=[parse_gust(g) for g in gust or []],
                hands_off=[parse_hands_off(h) for h in hands_off or []])
        except ValueError as exc:
            fail(str(exc))
        veh = load_vehicle(vehicle)
        drv = load_human(driver)  # the simulated human: the driver and its [human] table
        trk = load_track(track, road_id, lane)
        if speed_profile is not None:
            if speed is not None or speed_kmh is not None:
                fail("give --speed-profile or a constant speed, not both")
            profile = read_log(speed_profile, required=("v",))
            v_profile: float | tuple = (profile["t"] - profile["t"][0], profile["v"])
            speed_used = f"{speed_text(v_profile)} (the profile of {speed_profile})"
        elif speed is None and speed_kmh is None and trk.speed_limits is not None:
            v_profile = default_speed(trk)
            speed_used = (f"{speed_text(v_profile)} (the road's: its speed limits, "
                          f"{ROAD_CRUISE_SPEED * 3.6:.0f} km/h where it has none, at most "
                          f"{ROAD_LATERAL_ACCELERATION:g} m/s² across in bends)")
        else:
            v_profile = resolve_speed(speed, speed_kmh, ROAD_CRUISE_SPEED)
            speed_used = speed_text(v_profile)
        if trk.speed_limits is not None or speed_profile is not None:
            status(f"speed: {speed_used}", json_output)

        _refuse_unstable(veh, drv.driver, v_profile)
        controller = None
        if assist != NO_ASSIST:
            from mpc_share.mpc import (
                CBackendUnavailable,
                MPCSettings,
                build_assist,
                calibration_from_log,
                controller_model,
                step_provenance,
            )

            settings = (MPCSettings.from_toml(mpc_settings) if mpc_settings is not None
                        else MPCSettings())
            if assist_max is not None:
                settings = settings.replace(limits=settings.limits.replace(gamma_a_max=assist_max))
            if forecast is not None:
                settings = settings.replace(forecast=forecast)
            model_driver, calibration = controller_model(controller_driver or driver)
            if calibrate_on is not None:
                calibration = calibration_from_log(calibrate_on, model_driver, settings.dt)
                status(f"engagement detector calibrated on {calibrate_on}: innovation "
                       f"{calibration.rms:.2f} N·m RMS, {calibration.peak:.2f} N·m at most "
                       f"({calibration.samples} instants)", json_output)
            # How long the run is, for whether compiling the C step pays for itself.
            if duration is not None:
                run_s = duration
            else:
                v_typical = v_profile if isinstance(v_profile, float) else \
                    float(np.mean(v_profile[1]))
                run_s = trk.length / max(v_typical, 0.5)
            try:
                controller = build_assist(assist, track=trk, vehicle=veh, driver=model_driver,
                                          settings=settings,
                                          online_identification=online_identification,
                                          control_steps=int(run_s / settings.dt),
                                          calibration=calibration)
            except CBackendUnavailable as exc:
                fail(f"--mpc-backend c: {exc}")
            status(step_provenance(controller), json_output)

        progress = Progress(f"simulate {trk.name}", quiet=json_output)
        # Without measurement noise (drawn at the end) the log is written while the run
        # goes on, on a second thread: formatting CSV costs as much as simulating.
        stream = _Stream(out) if out is not None and measurement_noise == 0 else None
        try:
            result = simulate(trk, veh, drv, v_profile, options=options, assist=controller,
                              progress=progress, on_rows=stream)
            progress.done()
            from mpc_share.cli import check_interrupted

            check_interrupted()  # native code may have swallowed a Ctrl-C: write nothing
        except FloatingPointError as exc:  # the inputs make the loop diverge: bad input
            progress.done()
            if stream is not None:
                stream.abort()
            fail(str(exc))
        except BaseException:
            if stream is not None:
                stream.abort()
            raise
        if stream is not None:
            stream.close()
        elif out is not None:
            write_log(out, result.log)
        if plot is not None:
            from mpc_share.plotting import save_figure, simulation_figure
            from mpc_share.sim import lane_half_margin

            title = f"driver {drv.name} on {trk.name}, assist {assist}, {speed_text(v_profile)}"
            save_figure(simulation_figure(result.log, trk,
                                          lane_half_margin(trk.lane_width, veh.width),
                                          (*options.distractions, *options.hands_off,
                                           *options.gusts), title), plot)
        summary = {**result.metrics, "duration_s": result.info["sim_s"],
                   "distance_m": float(result.log["s"][-1] - result.log["s"][0]),
                   "completed": result.info["completed"], "wall_s": result.info["wall_s"],
                   "driver": drv.name, "track": trk.name, "assist": assist,
                   "speed": speed_used}
        if controller is not None:
            from mpc_share.mpc import step_provenance

            summary["controller_step"] = step_provenance(controller)
        if "qp_status" in result.log:
            statuses = result.log["qp_status"]
            summary["qp_failures"] = int(np.sum(statuses[np.isfinite(statuses)] != 1))
        if "engagement_flag" in result.log:
            flag = np.nan_to_num(result.log["engagement_flag"]) > 0.5
            summary["engagement_alarms"] = int(np.sum(flag[1:] & ~flag[:-1]) + flag[0])
        online = {k[len("param_"):]: float(v[-1]) for k, v in result.log.items()
                  if k.startswith("param_")}
        if online:
            summary["online_driver"] = online
        if out is not None:
            summary["log"] = str(out)
        if plot is not None:
            summary["plot"] = str(plot)
        if json_output:
            print_json(summary)
        elif not quiet:
            _print_metrics(summary)


class _Stream:
    """``simulate``'s ``on_rows``: a :class:`~mpc_share.logs.LogStream` opened on the first
    rows (their columns, an assist's included, are known only then)."""

    def __init__(self, path: Path):
        self.path = path
        self.stream = None

    def __call__(self, rows: dict) -> None:
        from mpc_share.logs import LogStream
        from mpc_share.logs import ordered_columns as _ordered

        if self.stream is None:
            self.stream = LogStream(self.path, list(_ordered(rows)))
        elif set(rows) != set(self.stream.columns):
            raise RuntimeError("the log's columns changed during the run")
        self.stream.append(rows)

    def close(self) -> None:
        if self.stream is not None:
            self.stream.close()

    def abort(self) -> None:
        if self.stream is not None:
            self.stream.abort()


def _print_metrics(summary: dict) -> None:
    units = {"max_abs_y": "m", "rms_y": "m", "lane_exit_s": "s", "sd_delta": "rad",
             "rms_gamma_d": "N·m", "rms_gamma_a": "N·m", "conflict_ratio": "-",
             "conflict_energy": "N²·m²·s", "duration_s": "s", "distance_m": "m",
             "wall_s": "s"}
    print(f"driver {summary['driver']} on {summary['track']}, assist {summary['assist']}"
          + ("" if summary["completed"] else "  (stopped before the end of the track)"))
    for key, unit in units.items():
        print(f"  {key:<16} {summary[key]:>10.4g} {unit}")
    if "log" in summary:
        status(f"log written to {summary['log']}")
    if "plot" in summary:
        status(f"figure written to {summary['plot']}")


def _refuse_unstable(vehicle, driver, v_profile) -> None:
    """Exit 2 when the linear closed loop is unstable at a speed the run drives at.

    Such a driver leaves the road in any simulation, slowly enough that the state bound
    of the simulator may not catch it: say so before running.
    """
    import numpy as np

    from mpc_share.dynamics import unstable_speed

    if isinstance(v_profile, tuple):
        speeds = np.quantile(np.clip(v_profile[1], 0.5, None), np.linspace(0, 1, 5))
    else:
        speeds = np.array([float(v_profile)])
    found = unstable_speed(vehicle, driver, speeds)
    if found is not None:
        v, pole = found
        fail(f"driver {driver.name!r} and vehicle {vehicle.name!r} make the closed loop "
             f"unstable at {v:.3g} m/s (pole {pole.real:+.3g}±{abs(pole.imag):.3g}j rad/s, "
             "mpc-share analyze shows them all); check the parameters")
