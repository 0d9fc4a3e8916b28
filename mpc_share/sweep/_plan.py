"""A sweep plan (``PLAN.toml``, docs/sweep.md): which drivers, tracks, speeds, events and
assist modes, and their Cartesian product as a list of :class:`Run`.

Drivers are named sets (``paper:S1``, a TOML or an identification result JSON) and/or
``n`` drivers sampled from a parameter distribution: the spread of the paper's Table 1
(``from = "table1"``: the mean and standard deviation of S1–S5 per parameter) or of a batch
identification's ``summary.csv`` (its ``ok`` rows). Each parameter is drawn from a normal
distribution with that mean and standard deviation (times ``spread``), independently,
redrawn until it lies in the parameter's plausible range; the draws depend only on
``seed``, so a plan always means the same drivers.

Humans: a driver file's ``[human]`` table makes the simulated human of its runs a variant
(:class:`mpc_share.params.HumanVariant`) while the controller keeps the driver model, and
``[[humans]]`` tables are variant families: ``n`` variants of every driver of the plan,
each number of the family fixed or drawn uniformly from a ``[low, high]`` range (seeded).
"""

from __future__ import annotations

import csv
import hashlib
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from mpc_share._modes import ADAPTIVE, ASSIST_MODES
from mpc_share.params import (
    HUMAN_KEYS,
    DriverParams,
    HumanVariant,
    ParameterError,
    list_builtin,
    load_driver,
    load_human,
    read_toml,
)

if TYPE_CHECKING:
    from mpc_share.mpc import InnovationCalibration

__all__ = ["PlanError", "Event", "Run", "SweepPlan", "HumanFamily", "load_plan",
           "sample_drivers", "EVENT_KINDS", "MAX_RUNS"]

EVENT_KINDS = ("none", "distraction", "gust", "hands-off")
MAX_RUNS = 100_000  # a plan beyond is a typo (hours of CPU per thousand runs with an MPC)
MAX_SAMPLED = 10_000
SPEED_RANGE_KMH = (5.0, 300.0)
# The entry of ``speeds_kmh`` (and its default) for each track's own speed
# (mpc_share.sim.default_speed): an OpenDRIVE road's speed profile, 60 km/h on others.
# A run holds it as ``speed_kmh = nan``.
TRACK_DEFAULT = "default"
DEFAULT_SPEED_KMH = 60.0


class PlanError(ValueError):
    """A sweep plan is invalid (the message names the field and its valid range)."""


@dataclass(frozen=True)
class Event:
    """One event of a run: ``kind`` ``none`` | ``distraction`` | ``gust``; ``t0`` and
    ``duration`` in s, ``force`` in N (gust, > 0 pushes left)."""

    name: str
    kind: str = "none"
    t0: float = 0.0
    duration: float = 0.0
    force: float = 0.0


@dataclass(frozen=True)
class Run:
    """One simulation of a sweep (picklable: it is what a worker receives).

    ``index`` is its place in the plan's product order; ``run_id`` a hash of everything
    that determines its result (the resume key).
    """

    index: int
    driver: DriverParams
    driver_label: str
    track: str
    speed_kmh: float
    event: Event
    mode: str
    duration: float | None
    assist_max: float | None = None
    mpc_settings: str | None = None
    human: HumanVariant | None = None
    # mpc-adaptive: the engagement detector's level from the driver's identification
    # result (its ``innovation`` block), as simulate and compare take it.
    calibration: InnovationCalibration | None = None

    @property
    def human_label(self) -> str:
        """The variant's features (``nm2+delay``), empty for the driver model itself."""
        return "+".join(self.human.features()) if self.human is not None else ""

    @property
    def run_id(self) -> str:
        human = (sorted(self.human.to_mapping().items()) if self.human is not None
                 and self.human.features() else None)
        key: tuple = (self.driver.to_vector().tolist(), self.driver_label, self.track,
                      self.speed_kmh, self.event, self.mode, self.duration, self.assist_max,
                      self.mpc_settings)
        if human is not None:  # the nominal human keeps the run's former id
            key = (*key, human)
        if self.calibration is not None:  # and so does an uncalibrated detector
            key = (*key, sorted(self.calibration.to_dict().items()))
        return hashlib.sha256(repr(key).encode()).hexdigest()[:16]


@dataclass(frozen=True)
class HumanFamily:
    """A family of human variants of a plan (``[[humans]]``).

    ``fixed`` holds the variant's keys with one value, ``ranges`` the numeric keys drawn
    uniformly from ``(low, high)`` (the key's unit, see :class:`HumanVariant`).
    """

    name: str
    n: int
    seed: int
    fixed: dict[str, Any]
    ranges: dict[str, tuple[float, float]]

    def draw(self, driver: DriverParams) -> list[HumanVariant]:
        """The family's ``n`` variants of ``driver``; the same for every call."""
        rng = np.random.default_rng(self.seed)
        return [HumanVariant.from_mapping(driver, self.fixed | {
            key: float(rng.uniform(lo, hi)) for key, (lo, hi) in self.ranges.items()})
            for _ in range(self.n)]


@dataclass(frozen=True)
class SweepPlan:
    """A parsed plan: the factors of the product and the run options."""

    drivers: tuple[tuple[str, DriverParams | HumanVariant], ...]
    tracks: tuple[str, ...]
    speeds_kmh: tuple[float, ...]
    events: tuple[Event, ...]
    modes: tuple[str, ...]
    duration: float | None = None
    logs: bool = False
    assist_max: float | None = None
    mpc_settings: str | None = None
    source: str = "plan"
    factors: dict[str, int] = field(default_factory=dict)
    humans: tuple[HumanFamily, ...] = ()
    # Driver label -> the innovation level of its identification result (mpc-adaptive).
    calibrations: dict[str, InnovationCalibration] = field(default_factory=dict)

    def humans_of(self, label: str, driver: DriverParams | HumanVariant
                  ) -> list[tuple[str, HumanVariant | None]]:
        """The simulated humans of one driver of the plan: the driver (its own
        ``[human]`` table or the model itself), then each family's variants."""
        own = driver if isinstance(driver, HumanVariant) and driver.features() else None
        model = load_driver(driver)
        return [(label, own)] + [(f"{label}+{family.name}-{i:02d}", variant)
                                 for family in self.humans
                                 for i, variant in enumerate(family.draw(model))]

    def runs(self) -> list[Run]:
        """The Cartesian product drivers (and their humans) × tracks × speeds × events ×
        modes, in order."""
        from mpc_share.road import load_track

        runs = []
        for label, driver in self.drivers:
            for human_label, human in self.humans_of(label, driver):
                for track in self.tracks:
                    road = load_track(track).speed_limits is not None
                    for listed in self.speeds_kmh:
                        # Off a road the track's default is 60 km/h: the run id of 60.
                        speed = DEFAULT_SPEED_KMH if math.isnan(listed) and not road \
                            else listed
                        for event in self.events:
                            for mode in self.modes:
                                calibration = (self.calibrations.get(label)
                                               if ASSIST_MODES.get(mode) == ADAPTIVE
                                               else None)
                                runs.append(Run(len(runs), load_driver(driver), human_label,
                                                track, speed, event, mode, self.duration,
                                                self.assist_max, self.mpc_settings, human,
                                                calibration))
        return runs


def _number(table: dict, key: str, where: str, lo: float, hi: float,
            default: float | None = None) -> float:
    value = table.get(key, default)
    if value is None:
        raise PlanError(f"{where}: missing '{key}' (a number within {lo:g}–{hi:g})")
    if isinstance(value, bool) or not isinstance(value, (int, float)) \
            or not math.isfinite(value) or not lo <= value <= hi:
        raise PlanError(f"{where}: '{key}' must be a number within {lo:g}–{hi:g}, "
                        f"got {value!r}")
    return float(value)


def _integer(table: dict, key: str, where: str, lo: int, hi: int,
             default: int | None = None) -> int:
    """A whole number within ``lo``–``hi`` (``2.0`` passes as 2, ``2.5`` does not)."""
    value = _number(table, key, where, lo, hi, default)
    if value != int(value):
        raise PlanError(f"{where}: '{key}' must be a whole number within {lo}–{hi}, "
                        f"got {table.get(key)!r}")
    return int(value)


def _strings(table: dict, key: str, where: str, default: list[str] | None = None) -> list[str]:
    value = table.get(key, default)
    if isinstance(value, str):
        value = [value]
    if not isinstance(value, list) or not value or not all(isinstance(v, str) for v in value):
        raise PlanError(f"{where}: '{key}' must be a non-empty list of strings, got {value!r}")
    return value


def _tracks(table: dict, where: str) -> list[str]:
    """The plan's tracks as track strings: names, files, or OpenDRIVE tables
    ``{file = "ROAD.xodr", road_id = "1", lane = -1}`` (docs/sweep.md)."""
    from mpc_share.road import TrackError, opendrive_spec

    value = table.get("tracks", ["meander"])
    value = [value] if isinstance(value, (str, dict)) else value
    if not isinstance(value, list) or not value:
        raise PlanError(f"{where}: 'tracks' must be a non-empty list, got {value!r}")
    tracks = []
    for entry in value:
        if isinstance(entry, str):
            tracks.append(entry)
            continue
        if not isinstance(entry, dict) or not isinstance(entry.get("file"), str) \
                or set(entry) - {"file", "road_id", "lane"}:
            raise PlanError(f"{where}: tracks: an entry is a name, a file or a table "
                            f"{{file = \"ROAD.xodr\", road_id = \"ID\", lane = N}}, got "
                            f"{entry!r}")
        road_id = entry.get("road_id")
        try:
            tracks.append(opendrive_spec(entry["file"], None if road_id is None
                                         else str(road_id), entry.get("lane")))
        except TrackError as exc:
            raise PlanError(f"{where}: tracks: {exc}") from None
    return tracks


def _unique(values: list, key: str, where: str) -> None:
    """Refuse a factor listing one value twice: its runs would be the same runs, twice,
    under one resume key."""
    seen: list = []
    for value in values:
        if value in seen:
            raise PlanError(f"{where}: '{key}' lists {value!r} twice (each value once)")
        seen.append(value)


def _population(source: str, base: Path) -> tuple[np.ndarray, np.ndarray]:
    """Mean and standard deviation of each driver parameter in a population."""
    names = DriverParams.names()
    if source == "table1":
        sets = [load_driver(f"paper:{n}") for n in list_builtin("drivers") if n != "default"]
        values = np.array([d.to_vector() for d in sets])
    else:
        path = Path(source) if Path(source).is_absolute() else base / source
        if not path.is_file():
            raise PlanError(f"[sample] from: {path} not found (give 'table1' or a batch "
                            "identification's summary.csv)")
        with path.open(newline="") as handle:
            rows = [r for r in csv.DictReader(handle) if r.get("status", "").startswith("ok")]
        missing = [n for n in names if rows and n not in rows[0]]
        if len(rows) < 2 or missing:
            raise PlanError(f"[sample] from: {path} needs at least 2 'ok' rows with the "
                            f"columns {', '.join(names)}")
        try:
            values = np.array([[float(r[n]) for n in names] for r in rows])
        except ValueError as exc:
            raise PlanError(f"[sample] from: {path} has a non-numeric value ({exc})") from None
    return values.mean(axis=0), values.std(axis=0, ddof=1)


def sample_drivers(n: int, mean: np.ndarray, std: np.ndarray, seed: int,
                   spread: float = 1.0) -> list[DriverParams]:
    """``n`` drivers, each parameter normal(mean, spread·std) truncated to its plausible
    range (redrawn), named ``sample-000`` …; reproducible from ``seed``."""
    rng = np.random.default_rng(seed)
    names = DriverParams.names()
    lo = np.array([DriverParams.PLAUSIBLE[k][0] for k in names])
    hi = np.array([DriverParams.PLAUSIBLE[k][1] for k in names])
    positive = np.array([k in DriverParams._positive for k in names])
    drivers = []
    for i in range(n):
        values = rng.normal(mean, spread * std)
        for _ in range(100):
            bad = (values < lo) | (values > hi) | (positive & (values <= 0))
            if not bad.any():
                break
            values[bad] = rng.normal(mean[bad], spread * std[bad])
        else:
            values = np.clip(values, np.maximum(lo, 1e-6), hi)
        drivers.append(DriverParams.from_vector(values, name=f"sample-{i:03d}"))
    return drivers


def _events(raw: Any, where: str) -> tuple[Event, ...]:
    if raw is None:
        return (Event("none"),)
    if not isinstance(raw, list) or not raw or not all(isinstance(e, dict) for e in raw):
        raise PlanError(f"{where}: [[events]] must be a list of tables")
    events = []
    for i, table in enumerate(raw):
        at = f"{where}: event {i + 1}"
        kind = table.get("kind", "none")
        if kind not in EVENT_KINDS:
            raise PlanError(f"{at}: 'kind' must be one of {', '.join(EVENT_KINDS)}, "
                            f"got {kind!r}")
        allowed = {"name", "kind"} | ({"t0", "duration"} if kind != "none" else set()) \
            | ({"force"} if kind == "gust" else set())
        unknown = sorted(set(table) - allowed)
        if unknown:
            raise PlanError(f"{at} ({kind}): unknown field(s) {', '.join(unknown)}")
        name = str(table.get("name", kind))
        if kind == "none":
            events.append(Event(name))
            continue
        t0 = _number(table, "t0", at, 0.0, 3600.0)
        duration = _number(table, "duration", at, 0.01, 3600.0)
        force = _number(table, "force", at, -20000.0, 20000.0) if kind == "gust" else 0.0
        events.append(Event(name, kind, t0, duration, force))
    names = [e.name for e in events]
    if len(set(names)) != len(names):
        raise PlanError(f"{where}: event names must be unique, got {', '.join(names)}")
    return tuple(events)


def _families(raw: Any, where: str) -> tuple[HumanFamily, ...]:
    """The ``[[humans]]`` variant families, validated on a nominal driver."""
    if raw is None:
        return ()
    if not isinstance(raw, list) or not all(isinstance(t, dict) for t in raw):
        raise PlanError(f"{where}: [[humans]] must be a list of tables")
    families = []
    for i, table in enumerate(raw):
        at = f"{where}: humans {i + 1}"
        name = table.get("name")
        if not isinstance(name, str) or not name:
            raise PlanError(f"{at}: missing 'name' (a string naming the family)")
        unknown = sorted(set(table) - {"name", "n", "seed", *HUMAN_KEYS})
        if unknown:
            raise PlanError(f"{at}: unknown field(s) {', '.join(unknown)} (expected name, "
                            f"n, seed, {', '.join(HUMAN_KEYS)})")
        n = int(_number(table, "n", at, 1, MAX_SAMPLED, 1))
        seed = int(_number(table, "seed", at, 0, 2**32 - 1, 0))
        fixed, ranges = {}, {}
        for key in HUMAN_KEYS:
            if key not in table:
                continue
            value = table[key]
            if isinstance(value, list):
                if len(value) != 2 or not all(isinstance(v, (int, float))
                                              and not isinstance(v, bool) for v in value) \
                        or not value[0] <= value[1]:
                    raise PlanError(f"{at}: '{key}' as a range must be [low, high], "
                                    f"got {value!r}")
                ranges[key] = (float(value[0]), float(value[1]))
            else:
                fixed[key] = value
        family = HumanFamily(name, n, seed, fixed, ranges)
        try:  # both ends of every range must make a valid variant
            for end in (0, 1):
                HumanVariant.from_mapping(DriverParams(), fixed | {
                    k: r[end] for k, r in ranges.items()})
        except ParameterError as exc:
            raise PlanError(f"{at}: {exc}") from None
        families.append(family)
    names = [f.name for f in families]
    if len(set(names)) != len(names):
        raise PlanError(f"{where}: human family names must be unique, got {', '.join(names)}")
    return tuple(families)


def load_plan(path: str | Path) -> SweepPlan:
    """Read and validate ``PLAN.toml`` (docs/sweep.md); :class:`PlanError` on bad input.

    Relative paths in the plan (tracks, driver files, ``summary.csv``, MPC settings) are
    relative to the plan's folder.
    """
    # Not from mpc_share.mpc: the parent process builds no QP.
    from mpc_share._modes import ASSIST_MAX_RANGE_NM
    from mpc_share.road import load_track

    path = Path(path)
    data = read_toml(path, "sweep plan", PlanError)
    where = str(path)
    allowed = {"drivers", "sample", "humans", "tracks", "speeds_kmh", "events", "modes",
               "duration", "logs", "assist_max", "mpc_settings"}
    unknown = sorted(set(data) - allowed)
    if unknown:
        raise PlanError(f"{where}: unknown field(s) {', '.join(unknown)} (expected "
                        f"{', '.join(sorted(allowed))})")
    base = path.parent

    def local(spec: str) -> str:
        if spec.startswith("paper:") or Path(spec).is_absolute() or "." not in spec:
            return spec
        return str(base / spec)

    drivers: list[tuple[str, DriverParams | HumanVariant]] = []
    specs = _strings(data, "drivers", where) if "drivers" in data else []
    _unique(specs, "drivers", where)
    for spec in specs:
        try:
            drivers.append((spec, load_human(local(spec))))
        except ValueError as exc:
            raise PlanError(f"{where}: drivers: {exc}") from None
    if "sample" in data:
        sample = data["sample"]
        if not isinstance(sample, dict):
            raise PlanError(f"{where}: [sample] must be a table (n, from, seed, spread)")
        extra = sorted(set(sample) - {"n", "from", "seed", "spread"})
        if extra:
            raise PlanError(f"{where}: [sample]: unknown field(s) {', '.join(extra)}")
        n = _integer(sample, "n", f"{where}: [sample]", 1, MAX_SAMPLED)
        seed = _integer(sample, "seed", f"{where}: [sample]", 0, 2**32 - 1, 0)
        spread = _number(sample, "spread", f"{where}: [sample]", 0.0, 10.0, 1.0)
        source = sample.get("from", "table1")
        if not isinstance(source, str):
            raise PlanError(f"{where}: [sample] from: 'table1' or a summary.csv path")
        mean, std = _population(source, base)
        drivers += [(d.name, d) for d in sample_drivers(n, mean, std, seed, spread)]
    if not drivers:
        raise PlanError(f"{where}: no drivers: give 'drivers' (paper:S1, FILE.json, …) "
                        "and/or a [sample] table")
    tracks = _tracks(data, where)
    _unique([local(t) for t in tracks], "tracks", where)
    for track in tracks:
        try:
            load_track(local(track))
        except ValueError as exc:
            raise PlanError(f"{where}: tracks: {exc}") from None
    speeds = data.get("speeds_kmh", [TRACK_DEFAULT])
    if not isinstance(speeds, list) or not speeds:
        raise PlanError(f"{where}: 'speeds_kmh' must be a non-empty list of numbers")
    _unique(speeds, "speeds_kmh", where)
    lo, hi = SPEED_RANGE_KMH
    words = [s for s in speeds if isinstance(s, str) and s != TRACK_DEFAULT]
    if words:
        raise PlanError(f"{where}: 'speeds_kmh' takes numbers within {lo:g}–{hi:g} and "
                        f"{TRACK_DEFAULT!r} (each track's own speed), got {words[0]!r}")
    speeds_kmh = tuple(math.nan if s == TRACK_DEFAULT else
                       _number({"speeds_kmh": s}, "speeds_kmh", where, lo, hi) for s in speeds)
    modes = _strings(data, "modes", where, ["none"])
    _unique(modes, "modes", where)
    bad = [m for m in modes if m not in ASSIST_MODES]
    if bad:
        raise PlanError(f"{where}: modes: unknown {', '.join(bad)} (choose from "
                        f"{', '.join(ASSIST_MODES)})")
    calibrations = {}
    if any(mode != "none" for mode in modes):
        from mpc_share.mpc import controller_model

        for spec in specs:  # each driver is its runs' controller model too
            try:
                _, calibration = controller_model(local(spec))
            except ValueError as exc:
                raise PlanError(f"{where}: drivers: {exc}") from None
            if calibration is not None:
                calibrations[spec] = calibration
    duration = _number(data, "duration", where, 0.1, 3600.0) if "duration" in data else None
    logs = data.get("logs", False)
    if not isinstance(logs, bool):
        raise PlanError(f"{where}: 'logs' must be true or false, got {logs!r}")
    assist_max = _number(data, "assist_max", where, *ASSIST_MAX_RANGE_NM) \
        if "assist_max" in data else None
    mpc_settings = data.get("mpc_settings")
    if mpc_settings is not None:
        if not isinstance(mpc_settings, str) or not Path(local(mpc_settings)).is_file():
            raise PlanError(f"{where}: mpc_settings: {mpc_settings!r} is not a file")
        mpc_settings = local(mpc_settings)
    events = _events(data.get("events"), where)
    families = _families(data.get("humans"), where)
    plan = SweepPlan(tuple(drivers), tuple(local(t) for t in tracks), speeds_kmh, events,
                     tuple(modes), duration, logs, assist_max, mpc_settings, where,
                     humans=families, calibrations=calibrations)
    n_humans = len(drivers) * (1 + sum(f.n for f in families))
    total = n_humans * len(tracks) * len(speeds_kmh) * len(events) * len(modes)
    if total > MAX_RUNS:
        raise PlanError(f"{where}: {total} runs exceed the limit of {MAX_RUNS}")
    ids = [run.run_id for run in plan.runs()]
    if len(set(ids)) != len(ids):  # e.g. a driver given twice, as a file and a sample
        raise PlanError(f"{where}: two runs of the plan are the same run (the same driver, "
                        "track, speed, event and mode): list each once")
    per_driver = {"humans per driver": n_humans // len(drivers)} if families else {}
    object.__setattr__(plan, "factors", {"drivers": len(drivers), **per_driver,
                                         "tracks": len(tracks),
                                         "speeds": len(speeds_kmh), "events": len(events),
                                         "modes": len(modes), "runs": total})
    return plan
