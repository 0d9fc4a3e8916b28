"""``mpc-share compare``: the assist modes side by side on the standard scenarios."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from mpc_share.cli._common import (
    LaneOption,
    MPCBackendOption,
    PlotDirOption,
    QuietOption,
    RoadIdOption,
    VerboseOption,
    check_plot_dir,
    fail,
    mpc_step_note,
    print_json,
    set_verbosity,
    status,
    use_mpc_backend,
)

SCENARIO_KINDS = ("nominal", "distraction", "gust", "mismatch")
# Scenarios with their own track and driver (the README's distraction-arc, the hands-off
# bend and the online identification of a mismatched driver).
NAMED_SCENARIOS = ("distraction-arc", "hands-off-bend", "mismatch-online")
# Named sets of scenarios: ``engagement`` is the adaptive-authority comparison.
SCENARIO_SETS = {"engagement": ("distraction-arc", "hands-off-bend", "mismatch-online",
                                "nominal")}


def _split(text: str, option: str, allowed: tuple[str, ...] | None = None) -> list[str]:
    items = [item.strip() for item in text.split(",") if item.strip()]
    if not items:
        fail(f"{option} needs at least one comma-separated value")
    if allowed is not None:
        unknown = [item for item in items if item not in allowed]
        if unknown:
            fail(f"{option}: unknown value(s) {', '.join(unknown)} (choose from "
                 f"{', '.join(allowed)})")
    return items


def register(app: typer.Typer) -> None:
    """Add the ``compare`` command to ``app``."""

    @app.command("compare")
    def compare_command(
        tracks: Annotated[str, typer.Option(
            help="comma-separated tracks (names, TOML or OpenDRIVE .xodr files)")]
        = "meander,highway",
        road_id: RoadIdOption = None,
        lane: LaneOption = None,
        scenarios: Annotated[str, typer.Option(
            help="comma-separated: kinds run on each --tracks (nominal, distraction, gust, "
                 "mismatch), built-in scenarios with their own track (distraction-arc: "
                 "200 m straight, left arc R = 120 m, 60 km/h, paper:S4, visual input "
                 "frozen 3 s from t = 10 s, 30 s; hands-off-bend: left arc R = 150 m at "
                 "60 km/h, paper:S1, hands off 4 s at its entry; mismatch-online: "
                 "paper:S4 on the meander at 40–90 km/h, controller from paper:default, "
                 "mpc-adaptive identifying online) and the set engagement (these three "
                 "and nominal)")]
        = ",".join(SCENARIO_KINDS),
        modes: Annotated[str, typer.Option(help="comma-separated assist modes")]
        = "none,mpc-disturbance,mpc-partner",
        driver: Annotated[str | None, typer.Option(
            help="nominal driver, simulated and inside the controller (default: paper:S1, "
                 "and paper:S4 for distraction-arc)")] = None,
        mismatch_driver: Annotated[str, typer.Option(
            help="simulated driver of the mismatch scenario")] = "paper:S4",
        vehicle: Annotated[str, typer.Option(help="default|FILE.toml")] = "default",
        assist_max: Annotated[float | None, typer.Option(help="assist torque limit, N·m")]
        = None,
        mpc_settings: Annotated[Path | None, typer.Option(help="MPC settings TOML")] = None,
        forecast: Annotated[str | None, typer.Option(
            help="driver torque forecast of mpc-disturbance: model | hold")] = None,
        mpc_backend: MPCBackendOption = "auto",
        plots: PlotDirOption = None,
        markdown: Annotated[bool, typer.Option("--markdown", help="print Markdown tables")]
        = False,
        json_output: Annotated[bool, typer.Option("--json", help="print JSON")] = False,
        quiet: QuietOption = False,
        verbose: VerboseOption = False,
    ) -> None:
        """Run the assist modes (default none / mpc-disturbance / mpc-partner; also
        mpc-adaptive) on each scenario; print the closed-loop metrics side by side
        (--plots DIR: one figure per scenario over time)."""
        from mpc_share.experiments import (
            builtin_scenario,
            compare,
            format_table,
            outcomes_to_json,
            plot_outcomes,
            standard_scenarios,
        )
        from mpc_share.mpc import ASSIST_MODES, MPCSettings
        from mpc_share.params import load_driver, load_human, load_vehicle
        from mpc_share.road import load_track, opendrive_spec, split_opendrive_spec

        set_verbosity(quiet, verbose)
        names = _split(scenarios, "--scenarios",
                       SCENARIO_KINDS + NAMED_SCENARIOS + tuple(SCENARIO_SETS))
        names = list(dict.fromkeys(member for name in names
                                   for member in SCENARIO_SETS.get(name, (name,))))
        kinds = [n for n in names if n in SCENARIO_KINDS]
        named = [n for n in names if n in NAMED_SCENARIOS]
        track_list = _split(tracks, "--tracks") if kinds else []
        if road_id is not None or lane is not None:
            # The road and lane go with every OpenDRIVE track of the list.
            if not any(split_opendrive_spec(name) is not None for name in track_list):
                fail("--road-id and --lane choose a road and lane of the OpenDRIVE (.xodr) "
                     "tracks of --tracks, and it has none")
            track_list = [opendrive_spec(name, road_id, lane)
                          if split_opendrive_spec(name) is not None else name
                          for name in track_list]
        mode_list = _split(modes, "--modes", tuple(ASSIST_MODES))
        use_mpc_backend(mpc_backend)
        if mpc_backend == "c" and "mpc-adaptive" in mode_list:
            fail("--mpc-backend c: the mpc-adaptive mode has no C step (use auto or python)")
        check_plot_dir(plots)
        for name in track_list:
            load_track(name)  # bad names fail here, before any simulation
        if driver is not None:
            load_human(driver)  # the simulated human may be a variant ([human] table)
            if any(mode != "none" for mode in mode_list):
                load_driver(driver, controller=True)  # before any run, not after the first
        load_human(mismatch_driver)
        veh = load_vehicle(vehicle)
        settings = MPCSettings.from_toml(mpc_settings) if mpc_settings else MPCSettings()
        if assist_max is not None:
            if not assist_max > 0:
                fail(f"--assist-max must be > 0 N·m, got {assist_max:g}")
            settings = settings.replace(limits=settings.limits.replace(gamma_a_max=assist_max))
        if forecast is not None:
            if forecast not in ("model", "hold"):
                fail(f"--forecast must be model or hold, got {forecast!r}")
            settings = settings.replace(forecast=forecast)

        selected = [builtin_scenario(name, driver) for name in named]
        selected += [sc for sc in standard_scenarios(track_list, driver or "paper:S1",
                                                     mismatch_driver)
                     if sc.name.split("/")[-1] in kinds]
        note = mpc_step_note(mpc_backend, mode_list)
        if note is not None:
            status(note, json_output)
        outcomes = compare(selected, mode_list, settings=settings, vehicle=veh,
                           progress=lambda text: status(f"running {text}", json_output))
        written = plot_outcomes(outcomes, plots, veh) if plots is not None else []
        if json_output:
            data = outcomes_to_json(outcomes, settings)
            data["plots"] = [str(p) for p in written]
            data["controller_step"] = note
            print_json(data)
            return
        if not quiet:
            print(format_table(outcomes, markdown=markdown), end="")
        for path in written:
            status(f"plot written to {path}")
