"""``mpc-share prepare RAW --from lanes|pose --out LOG``: a vehicle's log to the log format."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from mpc_share.cli._common import (
    JsonOption,
    LaneOption,
    PlotFileOption,
    QuietOption,
    RoadIdOption,
    VehicleOption,
    VerboseOption,
    check_output,
    check_plot_file,
    fail,
    print_json,
    set_verbosity,
    status,
)

__all__ = ["register"]


def _latency(value: str) -> str | float:
    if value == "auto":
        return value
    try:
        seconds = float(value)
    except ValueError:
        fail(f"--latency must be auto or a number of seconds, got {value!r}")
    return seconds


def _auto(name: str, value: str) -> str | float:
    if value == "auto":
        return value
    try:
        return float(value)
    except ValueError:
        fail(f"--{name.replace('_', '-')} must be auto or a number, got {value!r}")


def register(app: typer.Typer) -> None:
    """Add the ``prepare`` command to ``app``."""

    @app.command("prepare")
    def prepare_command(
        raw: Annotated[Path, typer.Argument(
            help="the vehicle's log (.csv, .parquet, .mf4, .mat, .mcap, ROS 2 bag, CAN log)")],
        source: Annotated[str, typer.Option(
            "--from", help="lanes (lane-camera polynomials) | pose (x, y or lat, lon)")],
        out: Annotated[Path, typer.Option("--out", "-o", help="prepared log (.csv|.parquet)")],
        road: Annotated[str | None, typer.Option(
            help="pose: the road, a track (meander|FILE.toml|ROAD.xodr) or a centre-line "
                 "FILE.csv")]
        = None,
        road_id: RoadIdOption = None,
        lane: LaneOption = None,
        map_file: Annotated[Path | None, typer.Option(
            "--map", help="TOML column mapping (docs/column-mappings.md)")] = None,
        vehicle: VehicleOption = "default",
        camera_x: Annotated[float, typer.Option(
            help="lanes: the polynomials are about a point this far ahead of the CG, m")]
        = 0.0,
        lane_width: Annotated[float, typer.Option(
            help="lane width without marking polynomials, m")] = 3.5,
        view_range: Annotated[float, typer.Option(
            help="lanes: how far ahead the polynomial holds, m")] = 50.0,
        min_confidence: Annotated[float, typer.Option(
            help="lanes: drop reports whose lane_confidence is below this, 0–1")] = 0.5,
        smooth: Annotated[bool, typer.Option(
            help="lanes: smoothing spline through the reports (else interpolating)")] = True,
        latency: Annotated[str, typer.Option(
            help="sensor latency removed: auto (estimated against the yaw rate) or s")]
        = "auto",
        max_gap: Annotated[float, typer.Option(
            help="longest interval between reports bridged, s (longer: NaN rows)")] = 0.5,
        sideslip: Annotated[str, typer.Option(
            help="beta for gamma_s: dynamic (lateral equation) | steady (bicycle)")]
        = "dynamic",
        position_sigma: Annotated[str, typer.Option(
            help="pose: position noise, m, or auto (estimated from the fixes)")] = "auto",
        heading_sigma: Annotated[str, typer.Option(
            help="pose: heading noise, rad, or auto (estimated from the fixes)")] = "auto",
        yaw_rate_sigma: Annotated[str, typer.Option(
            help="pose: process noise of the heading error, rad/s/√Hz, or auto (the "
                 "gyro's, from the yaw rate)")] = "auto",
        road_smoothing: Annotated[float, typer.Option(
            help="pose: scatter of a centre-line CSV's points about the line, m")] = 0.05,
        heading_reference: Annotated[str, typer.Option(
            help="pose: heading from east anticlockwise (east) or a compass heading (north)")]
        = "east",
        rate: Annotated[float | None, typer.Option(
            help="resample the raw log onto this rate, Hz")] = None,
        plot: PlotFileOption = None,
        json_output: JsonOption = False,
        quiet: QuietOption = False,
        verbose: VerboseOption = False,
    ) -> None:
        """Derive the near and far angles (and gamma_s) from lane-camera polynomials or a
        map-matched pose, and write a log identify reads (docs/from-your-car.md)."""
        from mpc_share.logs import write_log
        from mpc_share.params import load_vehicle
        from mpc_share.prepare import PrepareOptions, prepare_log

        set_verbosity(quiet, verbose)
        check_output(out)
        check_plot_file(plot)
        if source not in ("lanes", "pose"):
            fail(f"--from must be lanes or pose, got {source!r}")
        if source == "pose" and road is None:
            fail("--from pose needs --road (a track TOML, an OpenDRIVE file or a "
                 "centre-line CSV)")
        if source == "lanes" and road is not None:
            fail("--road applies to --from pose only")
        if road_id is not None or lane is not None:
            if road is None or road.lower().endswith(".csv"):
                fail("--road-id and --lane choose a road and lane of an OpenDRIVE --road")
            from mpc_share.road import load_track

            # The chosen lane's centre line is the road the pose is map-matched onto.
            road = load_track(road, road_id, lane)
        options = PrepareOptions(
            source=source, camera_x=camera_x, lane_width=lane_width, view_range=view_range,
            min_confidence=min_confidence, smooth=smooth, latency=_latency(latency),
            max_gap=max_gap,
            sideslip=sideslip, position_sigma=_auto("position_sigma", position_sigma),
            heading_sigma=_auto("heading_sigma", heading_sigma),
            yaw_rate_sigma=_auto("yaw_rate_sigma", yaw_rate_sigma),
            road_smoothing=road_smoothing, heading_reference=heading_reference)
        prepared = prepare_log(raw, options, road=road, vehicle=load_vehicle(vehicle),
                               mapping=map_file, rate=rate)
        figure = None
        if plot is not None:  # drawn before anything is written
            from mpc_share.plotting import prepared_figure, save_figure

            figure = prepared_figure(prepared.log, prepared.report)
        write_log(out, prepared.log)
        if figure is not None:
            save_figure(figure, plot)
        if json_output:
            print_json({"log": str(out), "plot": None if plot is None else str(plot),
                        **prepared.report.to_dict()})
            return
        if not quiet:
            print(prepared.report.describe(warnings=False))
        status(f"log written to {out}", quiet)
        if plot is not None:
            status(f"figure written to {plot}", quiet)
