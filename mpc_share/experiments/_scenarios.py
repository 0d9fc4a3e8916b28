"""Closed-loop evaluation of the assist modes on standard scenarios (docs/mpc.md, docs/metrics.md).

A :class:`Scenario` is one simulated situation (track, speed, simulated driver, the
driver model inside the controller, events). :func:`compare` runs every scenario with
every assist mode and returns :class:`Outcome` rows that carry the metrics of docs/metrics.md and
the QP statistics of the run; :func:`format_table` and :func:`plot_outcomes` present them.
The comparison command, the benchmark script and the demo all call these functions.
"""

from __future__ import annotations

import re
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from mpc_share._modes import ADAPTIVE
from mpc_share.mpc import (
    ASSIST_MODES,
    FALLBACK,
    SOLVED,
    InnovationCalibration,
    MPCSettings,
    build_assist,
    controller_model,
)
from mpc_share.params import VehicleParams, load_driver, load_human, load_vehicle
from mpc_share.road import load_track
from mpc_share.sim import Distraction, Gust, HandsOff, SimulationResult, lane_half_margin, simulate

__all__ = [
    "Scenario",
    "Outcome",
    "standard_scenarios",
    "distraction_scenario",
    "hands_off_scenario",
    "mismatch_online_scenario",
    "builtin_scenario",
    "BUILTIN_SCENARIOS",
    "run_scenario",
    "compare",
    "format_table",
    "outcomes_to_json",
    "plot_outcomes",
    "prediction_errors",
    "MeasurementRecorder",
]

# Speeds of the standard scenarios, m/s.
TRACK_SPEEDS = {"meander": 60 / 3.6, "highway": 100 / 3.6}


@dataclass(frozen=True)
class Scenario:
    """One closed-loop situation.

    Attributes
    ----------
    name : label, e.g. ``meander/distraction``.   track : track name or TOML path.
    speed : constant speed (m/s) or a ``(t, v)`` profile (s, m/s).
    driver : simulated driver (``paper:S4``, a file).
    controller_driver : driver model inside the controller (the prior of an online
        identification).
    distractions, gusts, hands_off : events of :func:`mpc_share.sim._simulate.simulate`.
    duration : simulated time, s (``None``: to the end of the track).
    online_identification : ``mpc-adaptive`` identifies the driver online in this
        scenario (the other modes keep ``controller_driver``).
    seed : random seed of the simulated driver's noises (a human variant's motor noise),
        the same for every assist mode so that modes are compared on one draw and a run
        can be repeated exactly.
    """

    name: str
    track: str
    speed: float | tuple
    driver: str
    controller_driver: str
    distractions: tuple[Distraction, ...] = ()
    gusts: tuple[Gust, ...] = ()
    duration: float | None = None
    hands_off: tuple[HandsOff, ...] = ()
    online_identification: bool = False
    seed: int = 0

    @property
    def events(self) -> tuple:
        """Every event of the scenario (for plots)."""
        return (*self.distractions, *self.hands_off, *self.gusts)

    @property
    def speed_text(self) -> str:
        """The speed for titles: ``60 km/h`` or ``40–90 km/h``."""
        if isinstance(self.speed, tuple):
            v = np.asarray(self.speed[1], dtype=float) * 3.6
            return f"{v.min():.0f}–{v.max():.0f} km/h"
        return f"{self.speed * 3.6:.0f} km/h"


@dataclass
class Outcome:
    """Result of one scenario with one assist mode.

    ``metrics`` holds the closed-loop metrics (docs/metrics.md) plus the QP statistics ``qp_steps``,
    ``qp_failures`` (steps whose QP was not solved to tolerance or not attempted),
    ``fallback_steps``, ``max_abs_gamma_a`` (N·m), ``max_rate_gamma_a`` (N·m/s) and
    ``qp_iter_p99``.
    """

    scenario: Scenario
    mode: str
    metrics: dict[str, float]
    result: SimulationResult = field(repr=False)


def distraction_scenario(driver: str = "paper:S4") -> Scenario:
    """The distraction-arc scenario: 200 m straight, then a left arc of R = 120 m, 60 km/h,
    visual inputs frozen 3 s from t = 10 s (just before the arc), 30 s simulated (the
    car is then well into the arc; the README's figures are over these 30 s)."""
    return Scenario("distraction-arc", "distraction", 60 / 3.6, driver, driver,
                    distractions=(Distraction(10.0, 3.0),), duration=30.0)


def hands_off_scenario(driver: str = "paper:S1") -> Scenario:
    """The hands-off-bend scenario: 200 m straight, then a left arc of R = 150 m
    (``bend150``), 60 km/h; the driver lets go of the wheel for 4 s at the entry of the
    arc (t = 12 s); 30 s simulated."""
    return Scenario("hands-off-bend", "bend150", 60 / 3.6, driver, driver,
                    hands_off=(HandsOff(12.0, 4.0),), duration=30.0)


def mismatch_online_scenario(driver: str = "paper:S4",
                             prior: str = "paper:default") -> Scenario:
    """The mismatch-online scenario: ``driver`` drives the meander at a speed varying
    sinusoidally between 40 and 90 km/h (period 30 s), the controller starts from the
    model ``prior``; ``mpc-adaptive`` identifies the driver online."""
    from mpc_share.sim import sinusoidal_profile

    return Scenario("mismatch-online", "meander", sinusoidal_profile(40 / 3.6, 90 / 3.6,
                                                                     30.0, 400.0),
                    driver, prior, online_identification=True)


# Scenarios that carry their own track and driver (``mpc-share compare --scenarios NAME``).
BUILTIN_SCENARIOS: dict[str, Callable[[str], Scenario]] = {
    "distraction-arc": distraction_scenario,
    "hands-off-bend": hands_off_scenario,
    "mismatch-online": mismatch_online_scenario,
}
# Their default simulated driver (also the controller's model, but for mismatch-online,
# whose controller starts from paper:default).
BUILTIN_DRIVERS = {"distraction-arc": "paper:S4", "hands-off-bend": "paper:S1",
                   "mismatch-online": "paper:S4"}


def builtin_scenario(name: str, driver: str | None = None) -> Scenario:
    """A built-in scenario by name (see :data:`BUILTIN_SCENARIOS`), optionally with
    another driver (simulated and inside the controller)."""
    if name not in BUILTIN_SCENARIOS:
        raise ValueError(f"unknown scenario {name!r}: choose from "
                         f"{', '.join(BUILTIN_SCENARIOS)}")
    return BUILTIN_SCENARIOS[name](driver or BUILTIN_DRIVERS[name])


def standard_scenarios(tracks: Sequence[str] = ("meander", "highway"),
                       driver: str = "paper:S1",
                       mismatch_driver: str = "paper:S4") -> list[Scenario]:
    """Nominal, distraction, gust and mismatch scenarios on each track.

    - ``nominal``: the simulated driver is the controller's model (``driver``);
    - ``distraction``: visual inputs frozen for 3 s, 15 m before the first bend;
    - ``gust``: a lateral wind gust of 2000 N (pushing right) for 2 s, from 3 s before
      the first bend;
    - ``mismatch``: the controller models ``driver`` but ``mismatch_driver`` drives.
    """
    from mpc_share.sim import default_speed

    scenarios = []
    for name in tracks:
        track = load_track(name)
        speed = TRACK_SPEEDS[name] if name in TRACK_SPEEDS else default_speed(track)
        s_bend = track.first_bend_start()
        t_bend = _time_at(speed, s_bend)
        scenarios += [
            Scenario(f"{name}/nominal", name, speed, driver, driver),
            Scenario(f"{name}/distraction", name, speed, driver, driver,
                     distractions=(Distraction(max(_time_at(speed, s_bend, -15.0), 1.0),
                                               3.0),)),
            Scenario(f"{name}/gust", name, speed, driver, driver,
                     gusts=(Gust(max(t_bend - 3.0, 1.0), 2.0, -2000.0),)),
            Scenario(f"{name}/mismatch", name, speed, mismatch_driver, driver),
        ]
    return scenarios


def _time_at(speed: float | tuple, s: float, before: float = 0.0) -> float:
    """When a run at ``speed`` (m/s, or a ``(t, v)`` profile) has driven ``s + before``
    metres (``before`` < 0: ahead of ``s``)."""
    if not isinstance(speed, tuple):
        return s / speed + before / speed
    t, v = (np.asarray(a, dtype=float) for a in speed)
    driven = np.concatenate([[0.0], np.cumsum(0.5 * (v[1:] + v[:-1]) * np.diff(t))])
    return float(np.interp(s + before, driven, t))


def _qp_statistics(log: dict[str, np.ndarray], period_samples: int) -> dict[str, float]:
    """QP and limit statistics of an assisted log (one row per control step)."""
    gamma_a = log["gamma_a"]
    dt = float(log["t"][1] - log["t"][0])
    rate = np.abs(np.diff(gamma_a)) / (dt * period_samples)
    stats = {"max_abs_gamma_a": float(np.max(np.abs(gamma_a))),
             "max_rate_gamma_a": float(np.max(rate)) if rate.size else 0.0}
    if "qp_status" not in log:
        return stats
    steps = slice(0, None, period_samples)
    status = log["qp_status"][steps]
    stats.update({
        "qp_steps": float(status.size),
        "qp_failures": float(np.sum(status != SOLVED)),
        "fallback_steps": float(np.sum(log["mpc_fallback"][steps] != FALLBACK["none"])),
        "qp_iter_p99": float(np.percentile(log["qp_iter"][steps], 99)),
    })
    return stats


def run_scenario(scenario: Scenario, mode: str, *, settings: MPCSettings | None = None,
                 vehicle: VehicleParams | None = None,
                 calibration: InnovationCalibration | None = None) -> Outcome:
    """Simulate ``scenario`` with the assist ``mode`` (``none``, ``mpc-disturbance``,
    ``mpc-partner``, ``mpc-adaptive``); returns the :class:`Outcome`.

    ``calibration``: the engagement detector's innovation level (``mpc-adaptive``); by
    default the ``innovation`` block of the controller's identification result, if any.
    """
    vehicle = vehicle or load_vehicle()
    settings = settings or MPCSettings()
    track = load_track(scenario.track)
    online = scenario.online_identification and ASSIST_MODES.get(mode) == ADAPTIVE
    model, level = ((load_driver(scenario.controller_driver), None)
                    if ASSIST_MODES.get(mode) is None
                    else controller_model(scenario.controller_driver))
    assist = build_assist(mode, track=track, vehicle=vehicle, driver=model,
                          settings=settings, online_identification=online,
                          control_steps=None if scenario.duration is None
                          else int(scenario.duration / settings.dt),
                          calibration=calibration or level)
    result = simulate(track, vehicle, load_human(scenario.driver), scenario.speed,
                      duration=scenario.duration, distractions=scenario.distractions,
                      gusts=scenario.gusts, hands_off=scenario.hands_off, assist=assist,
                      seed=scenario.seed)
    per_step = int(round(settings.dt / result.info["log_dt"]))
    # The assist changes its torque once per control period: sample the log there.
    period = per_step if assist is not None else 1
    metrics = {**result.metrics, **_qp_statistics(result.log, period)}
    return Outcome(scenario, mode, metrics, result)


def compare(scenarios: Iterable[Scenario], modes: Sequence[str] = tuple(ASSIST_MODES), *,
            settings: MPCSettings | None = None, vehicle: VehicleParams | None = None,
            progress: Callable[[str], None] | None = None) -> list[Outcome]:
    """Run every scenario with every mode; returns the outcomes in (scenario, mode) order."""
    unknown = [m for m in modes if m not in ASSIST_MODES]
    if unknown:
        raise ValueError(f"unknown assist mode(s) {', '.join(unknown)}: choose from "
                         f"{', '.join(ASSIST_MODES)}")
    outcomes = []
    for scenario in scenarios:
        for mode in modes:
            if progress is not None:
                progress(f"{scenario.name}: {mode}")
            outcomes.append(run_scenario(scenario, mode, settings=settings, vehicle=vehicle))
    return outcomes


# Rows of the table: the closed-loop metrics, then the QP statistics (unit, format).
TABLE_ROWS = {
    "max_abs_y": ("m", ".3f"), "rms_y": ("m", ".3f"), "lane_exit_s": ("s", ".2f"),
    "sd_delta": ("rad", ".3f"), "rms_gamma_d": ("N·m", ".2f"), "rms_gamma_a": ("N·m", ".2f"),
    "conflict_ratio": ("-", ".3f"), "conflict_energy": ("N²·m²·s", ".1f"),
    "max_abs_gamma_a": ("N·m", ".2f"), "max_rate_gamma_a": ("N·m/s", ".1f"),
    "qp_failures": ("steps", ".0f"), "qp_iter_p99": ("-", ".0f"),
}


def _grouped(outcomes: Sequence[Outcome]) -> dict[str, dict[str, Outcome]]:
    groups: dict[str, dict[str, Outcome]] = {}
    for outcome in outcomes:
        groups.setdefault(outcome.scenario.name, {})[outcome.mode] = outcome
    return groups


def format_table(outcomes: Sequence[Outcome], markdown: bool = False) -> str:
    """The metrics side by side: one block per scenario, one column per mode.

    Plain text by default, a Markdown table with ``markdown=True``.
    """
    lines = []
    for name, by_mode in _grouped(outcomes).items():
        modes = list(by_mode)
        first = next(iter(by_mode.values())).scenario
        title = (f"{name}: driver {first.driver}, controller model {first.controller_driver}, "
                 f"{first.speed_text}")
        if markdown:
            lines += [f"**{title}**", "", "| metric | unit | " + " | ".join(modes) + " |",
                      "|---|---|" + "---:|" * len(modes)]
        else:
            lines += [title, f"  {'metric':<18}{'unit':<10}" + "".join(f"{m:>17}" for m in modes)]
        for key, (unit, fmt) in TABLE_ROWS.items():
            cells = [format(by_mode[m].metrics[key], fmt) if key in by_mode[m].metrics else "–"
                     for m in modes]
            if markdown:
                lines.append(f"| {key} | {unit} | " + " | ".join(cells) + " |")
            else:
                lines.append(f"  {key:<18}{unit:<10}" + "".join(f"{c:>17}" for c in cells))
        lines.append("")
    return "\n".join(lines).rstrip() + "\n"


def outcomes_to_json(outcomes: Sequence[Outcome], settings: MPCSettings | None = None
                     ) -> dict[str, Any]:
    """A JSON-ready dict: ``{"scenarios": [{"name", "track", "speed", "driver",
    "controller_driver", "results": {mode: metrics}}], "settings": {...}}``."""
    scenarios = []
    for name, by_mode in _grouped(outcomes).items():
        sc = next(iter(by_mode.values())).scenario
        scenarios.append({
            "name": name, "track": sc.track, "driver": sc.driver,
            "speed": ([list(map(float, a)) for a in sc.speed] if isinstance(sc.speed, tuple)
                      else sc.speed),
            "controller_driver": sc.controller_driver,
            "results": {mode: dict(o.metrics) for mode, o in by_mode.items()},
        })
    return {"scenarios": scenarios, "settings": (settings or MPCSettings()).to_dict()}


def plot_outcomes(outcomes: Sequence[Outcome], folder: str | Path,
                  vehicle: VehicleParams | None = None) -> list[Path]:
    """One PNG per scenario: ``y_cg``, ``gamma_d`` and ``gamma_a`` over time, per mode.

    Events are shaded, the lane margin ``±(lane_width − width)/2`` of ``vehicle`` (default
    vehicle if ``None``) is drawn and named, and a strip shows the road curvature. Returns
    the paths written (``<folder>/<scenario name, / and other characters a file name
    may not hold as _>.png``), atomically.
    """
    from mpc_share.plotting import comparison_figure, save_figure

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    paths = []
    for name, by_mode in _grouped(outcomes).items():
        sc = next(iter(by_mode.values())).scenario
        track = load_track(sc.track)
        margin = lane_half_margin(track.lane_width, (vehicle or VehicleParams()).width)
        title = (f"{name}: driver {sc.driver}, controller model {sc.controller_driver}, "
                 f"{sc.speed_text} on {track.name}")
        figure = comparison_figure({mode: o.result.log for mode, o in by_mode.items()},
                                   margin, sc.events, title)
        # Any character a file name may not hold (an OpenDRIVE track's "#road=1:lane=-1")
        path = folder / f"{re.sub(r'[^A-Za-z0-9._-]', '_', name)}.png"
        save_figure(figure, path)
        paths.append(path)
    return paths


class MeasurementRecorder:
    """An assist (``Assist`` protocol) that applies no torque and keeps every measurement."""

    def __init__(self, period: float = 0.04) -> None:
        self.period = period
        self.measurements: list[dict[str, float]] = []

    def step(self, t: float, measurement: dict[str, float]) -> float:
        self.measurements.append(dict(measurement))
        return 0.0


def prediction_errors(scenario: Scenario, settings: MPCSettings | None = None,
                      previews: Sequence[str] = ("tangent", "held", "linear"),
                      vehicle: VehicleParams | None = None, stride: int = 5
                      ) -> dict[str, dict[str, float]]:
    """Open-loop accuracy of the partner prediction model for each far-angle preview.

    The scenario's driver drives alone; every ``stride`` control steps the DVR prediction
    model (the controller's driver model, ``gamma_a = 0``) is run over the horizon from
    the estimated state with the previewed curvature and far angle, and compared with
    what the simulation then did. Returns, per preview, the RMS errors of ``gamma_d``
    (N·m) and ``y_cg`` (m) over the horizon and at its end (keys ``gamma_d_rms``,
    ``gamma_d_end``, ``y_cg_rms``, ``y_cg_end``).
    """
    from mpc_share.dynamics import DVR_STATES, cg_offset, discretize
    from mpc_share.mpc import (
        PREDICTION_VIEWS,
        DriverStateEstimator,
        TrackPreview,
        prediction_models,
    )

    vehicle = vehicle or load_vehicle()
    settings = settings or MPCSettings()
    track = load_track(scenario.track)
    model_driver = load_driver(scenario.controller_driver, controller=True)
    recorder = MeasurementRecorder(settings.dt)
    simulate(track, vehicle, load_human(scenario.driver), scenario.speed,
             duration=scenario.duration, distractions=scenario.distractions,
             gusts=scenario.gusts, assist=recorder)
    meas = recorder.measurements
    estimator = DriverStateEstimator(vehicle, model_driver)
    states = np.array([estimator.update(m, settings.dt) for m in meas])
    A, B = (np.array(M) for M in prediction_models(vehicle, model_driver)["dvr"](
        scenario.speed))
    inputs = PREDICTION_VIEWS["dvr"].inputs
    Ad, Bd = discretize(A, B, settings.dt)
    N = settings.horizon
    gamma_d = np.array([m["gamma_d"] for m in meas])
    y_cg = np.array([m["y_cg"] for m in meas])
    out = {}
    for preview_kind in previews:
        preview = TrackPreview(track, vehicle, settings.replace(far_preview=preview_kind))
        err_gd, err_y = [], []
        for i in range(0, len(meas) - N, stride):
            m = meas[i]
            rho, theta_far = preview(m["s"], m["v"], m["y_cg"], m["theta_far"])
            x = states[i].copy()
            pred = np.empty((N, 2))
            for k in range(N):
                x = Ad @ x + Bd @ inputs.pack({"gamma_a": 0.0, "rho": rho[k],
                                               "theta_far": theta_far[k]})
                state = DVR_STATES.unpack(x)
                pred[k] = state["gamma_d"], cg_offset(state["psi_L"], state["y_L"], vehicle.l_s)
            err_gd.append(pred[:, 0] - gamma_d[i + 1:i + 1 + N])
            err_y.append(pred[:, 1] - y_cg[i + 1:i + 1 + N])
        e_gd, e_y = np.array(err_gd), np.array(err_y)
        out[preview_kind] = {
            "gamma_d_rms": float(np.sqrt(np.mean(e_gd**2))),
            "gamma_d_end": float(np.sqrt(np.mean(e_gd[:, -1] ** 2))),
            "y_cg_rms": float(np.sqrt(np.mean(e_y**2))),
            "y_cg_end": float(np.sqrt(np.mean(e_y[:, -1] ** 2))),
        }
    return out
