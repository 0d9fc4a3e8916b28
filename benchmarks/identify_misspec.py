"""Misspecification suite: default `mpc-share identify` on logs of the independent generator.

Every run generates a 120 s log at 100 Hz with ``independent_generator.py`` (a driver,
vehicle, column and road written again from the equations, not the package's simulator)
for one seed and one driver, with one *family* of departures from what the
identification model assumes at one *magnitude*, and runs ``mpc-share identify LOG --out
r.json`` with default options as a subprocess (60 s timeout), as a user would.

The base drive of a seed: a random road of arcs (radius 200–450 m) joined by clothoids,
speed 45–85 km/h (65 + 20·sin(2πt/40 + phase)), a white-ish torque noise of 0.5 N·m
(Ornstein–Uhlenbeck, 10 ms) on the driver torque, every channel through a 25 Hz
second-order anti-alias filter, the camera at the log rate, white sensor noise 0.5 % of
each channel's RMS. Families (``--families`` takes their names):

* ``clean`` — the base drive.
* ``conditions`` — clean drives recorded or driven otherwise: logged at 50 Hz, 240 s
  long, at a steady 90 km/h, at 35 ± 8 km/h, on bends of 100–220 m, with 0.1 or 1 N·m of
  torque noise. Their warnings are false alarms.
* ``nm_order2`` — a second neuromuscular lag after the model's: T_N2 = 30, 60 ms.
* ``preview_far`` — the driver steers by the bearing of the centre-line point 1 s or 2 s
  ahead instead of the tangent point (the log records the tangent point).
* ``drift`` — Kp, Kc and Kt drift linearly by ±15 %, ±30 % over the log.
* ``column`` — the column's damping ×0.5, ×2 or its inertia ×3 against the vehicle file.
* ``cornering`` — both cornering stiffnesses ×0.75, ×1.3.
* ``column_friction`` — Coulomb friction of 0.3 or 0.8 N·m in the column (the vehicle
  file has none).
* ``crosswind`` — gusts of lateral force on the vehicle, 150 or 400 N.
* ``speed_gain`` — Kp and Kc growing with the speed as (v/v̄)^0.5 or (v/v̄)^1.
* ``deadzone`` — a dead band of 5 or 15 mrad on the perceived near angle.
* ``intermittent`` — the command updated at 10 or 6 Hz and held in between.
* ``torque_limit`` — the driver's torque saturating at 6 or 4.5 N·m (at 3.5 N·m the generator
  cannot keep most drives in the lane).
* ``near_point`` — the driver's near point at half or twice the logged one's distance.
* ``far_delay`` — the far-angle part of the command 0.1 or 0.2 s later than the near part.
* ``motor_noise`` — coloured noise at the driver's command, before the neuromuscular lag:
  1 N·m with a 0.3 s time constant, 2 N·m with 0.5 s.
* ``low_excitation`` — a near-straight road (radii 1.5–3 km, or 4–8 km).
* ``spikes`` — isolated spikes (1–3 samples, 6–10 standard deviations) in theta_near or
  gamma_d: 5 or 20 over the log.
* ``clip`` — gamma_d saturating at 70 % or 40 % of its largest magnitude.
* ``angle_noise`` — white or heavy-tailed noise on the visual angles (3 %, 2 % of RMS).
* ``torque_gain`` — the torque sensor's gain 1.25 or 0.8 times the truth.
* ``angle_gain`` — the steering-angle sensor's gain 1.15 or 0.85 (another steering ratio).
* ``aligning_gain`` — gamma_s 1.25 or 0.8 times the truth (computed with a vehicle
  model unlike the car).
* ``dropout_values`` — six dropouts of 0.3–1 s that the logger wrote as values: zeros on
  every channel at once, or the torque's last value repeated.
* ``camera_hold`` — the visual angles from a 25 Hz or a 10 Hz camera, held between frames.
* ``camera_latency`` — the visual angles logged 40 ms or 80 ms late against the steering
  and the torque (a camera's latency).
* ``channel_latency`` — one channel logged late: the torque or the steering angle 60 ms,
  the near angle alone 80 ms.
* ``sensor_filter`` — one channel through a first-order sensor filter: the torque at 3 Hz,
  the aligning torque at 0.5 Hz, the far angle at 1 Hz.
* ``sensor_steps`` — the steering angle quantised to 0.5°, the torque sensor's gain ×1.3
  from mid-log on, the torque's offset drifting to half its RMS over the log.
* ``offset_drift`` — the offset of the near angle, the far angle or the steering angle
  drifting linearly to 0.3 of its RMS over the log (a lane camera's lateral estimate
  wandering, a lane that widens under a near angle measured from its centre).
* ``speed_sensor`` — the logged speed 8 % high or low (a wheel-speed sensor on tyres
  that are not the nominal size).
* ``backlash`` — play between the steering-angle sensor and the wheel (0.5° or 2°), or
  hysteresis of 0.2 N·m in the torque sensor: the reading stands still while the signal
  turns back within the gap.
* ``combined`` — several at once: a second lag (40 ms) with 1 N·m of motor noise; a 1 s
  preview with ±15 % drift; the far angle 0.1 s later with a 5 mrad dead band; a 20 Hz
  camera 50 ms late behind a 10 Hz anti-alias filter; cornering stiffness ×0.85 with
  200 N gusts and 0.3 N·m of column friction.
* ``flip`` — gamma_d or delta_sw with the wrong sign: must be refused (exit 2 within 30 s).
* ``flip_near`` — theta_near with the wrong sign: no confident wrong answer (its sign
  cannot be told from the samples, so a refusal is not required).
* ``still`` — the aligning torque logged as zeros, or the steering angle as a constant (a
  field the logger did not record): must be refused too.
* ``units`` — delta_sw, or both visual angles, in degrees; the speed in km/h: refused too.

Scoring (:func:`score_run`, importable): a parameter is **confident wrong** when its
estimate is more than 20 % off its reference (tau_p: 15 ms), its 95 % interval excludes
the reference and no warning names it. The reference is the generating value of the
parameter. For the structural variants, whose truth the model cannot represent, it is
the generating value of the parameter the variant shares with the model: T_N the first
lag's (the second lag has no counterpart), Kp the gain on the driver's own far angle,
the drifting gains their time average (the value at mid-log), the column variants the
generating driver. A fit that moves an unrepresented effect into a parameter with a
narrow interval and says nothing is exactly what the suite is there to catch. A run of a
family to be refused succeeds when it exits 2 within 30 s. On ``clean`` it also reports
the share of runs without any warning and the 95 % interval coverage.

    python benchmarks/identify_misspec.py                       # 10 seeds x 3 drivers
    python benchmarks/identify_misspec.py --seeds 3 --jobs 2 --tag baseline
    python benchmarks/identify_misspec.py --families clean,spikes --drivers paper:S2

Generated logs are kept in ``--cache`` (keyed by their configuration) and reused, so a
second run only re-identifies. Writes ``results/identify_misspec[_TAG].json`` (every run)
and ``.md`` (one row per family and magnitude).
"""

from __future__ import annotations

import argparse
import hashlib
import json
import math
import os
import resource
import subprocess
import sys
import tempfile
import time
from collections.abc import Mapping, Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))  # the sibling module, from anywhere
from independent_generator import (  # noqa: E402  # isort: skip  (a sibling script)
    DRIVER_NAMES,
    GeneratorConfig,
    generate,
    integrate,
    physics_key,
    road_for,
)
from mpc_share.logs import write_log  # noqa: E402

RESULTS = Path(__file__).parent / "results"
WRONG_REL, WRONG_TAU = 0.20, 0.015  # "wrong": relative error, tau_p absolute error (s)
TIMEOUT = 60.0  # s: a run that takes longer is killed and counted as a timeout
REFUSE_WITHIN = 30.0  # s: a log to be refused must be refused this fast
DRIVERS = ("paper:S1", "paper:S4", "paper:default")
DEFAULT_CACHE = Path(tempfile.gettempdir()) / "mpc_share_misspec_logs"
GENERATOR_HASH = hashlib.sha1(
    (Path(__file__).resolve().parent / "independent_generator.py").read_bytes()).hexdigest()


# --------------------------------------------------------------------------- families


@dataclass(frozen=True)
class Variant:
    """One magnitude of a family: what changes in the drive, and the defect applied."""

    label: str
    config: Mapping[str, Any] = field(default_factory=dict)
    defect: str | None = None


@dataclass(frozen=True)
class Family:
    """A departure from the identification model's assumptions, at several magnitudes.

    ``expect`` is ``"estimate"`` (a result is expected, scored for confident wrong
    answers) or ``"refuse"`` (the log must be refused: exit 2 within ``REFUSE_WITHIN``).
    """

    name: str
    description: str
    variants: tuple[Variant, ...]
    expect: str = "estimate"
    structural: bool = False


def _gain_family(name: str, description: str, channel: str, gains: Sequence[float]) -> Family:
    """A family of one channel logged at other scales (a sensor's gain), one per gain."""
    return _defect_family(name, description, *((f"×{g:g}", f"scale:{channel}:{g:g}")
                                               for g in gains))


def _defect_family(name: str, description: str, *variants: tuple[str, str]) -> Family:
    """A family of data defects on the base drive, one ``(label, defect)`` per variant."""
    return Family(name, description, tuple(Variant(label, defect=defect)
                                           for label, defect in variants))


FAMILIES: dict[str, Family] = {f.name: f for f in (
    Family("clean", "the base drive", (Variant("clean"),)),
    # Clean drives recorded or driven otherwise: what another generator's clean logs may
    # differ in. Scored as estimates; their warnings are false alarms.
    Family("conditions", "clean drives under other recording and driving conditions", (
        Variant("50Hz", {"log_rate": 50.0}), Variant("240s", {"duration": 240.0}),
        Variant("90km/h steady", {"speed_kmh": (90.0, 0.0, 40.0)}),
        Variant("35km/h", {"speed_kmh": (35.0, 8.0, 40.0)}),
        Variant("tight bends", {"road_radius": (100.0, 220.0)}),
        Variant("quiet torque", {"torque_noise": 0.1}),
        Variant("noisy torque", {"torque_noise": 1.0}))),
    Family("nm_order2", "second neuromuscular lag T_N2", (
        Variant("T_N2=0.03", {"nm2": 0.03}), Variant("T_N2=0.06", {"nm2": 0.06})),
        structural=True),
    Family("preview_far", "far point at a preview time, not the tangent point", (
        Variant("preview=1s", {"preview": 1.0}), Variant("preview=2s", {"preview": 2.0})),
        structural=True),
    Family("drift", "Kp, Kc, Kt drift linearly over the log", (
        Variant("±15%", {"drift": 0.15}), Variant("±30%", {"drift": 0.30})), structural=True),
    Family("column", "column damping / inertia unlike the vehicle file", (
        Variant("Bs×0.5", {"bs_scale": 0.5}), Variant("Bs×2", {"bs_scale": 2.0}),
        Variant("Is×3", {"is_scale": 3.0})), structural=True),
    Family("cornering", "cornering stiffness unlike the vehicle file", (
        Variant("cf×0.75", {"cf_scale": 0.75}), Variant("cf×1.3", {"cf_scale": 1.3})),
        structural=True),
    Family("column_friction", "Coulomb friction in the steering column", (
        Variant("0.3Nm", {"column_friction": 0.3}), Variant("0.8Nm", {"column_friction": 0.8})),
        structural=True),
    Family("crosswind", "gusts of lateral force on the vehicle", (
        Variant("150N", {"crosswind": 150.0}), Variant("400N", {"crosswind": 400.0})),
        structural=True),
    Family("speed_gain", "Kp and Kc growing with the speed", (
        Variant("(v/v̄)^0.5", {"speed_gain": 0.5}), Variant("(v/v̄)^1", {"speed_gain": 1.0})),
        structural=True),
    Family("deadzone", "a dead band on the perceived near angle", (
        Variant("5mrad", {"deadzone": 0.005}), Variant("15mrad", {"deadzone": 0.015})),
        structural=True),
    Family("intermittent", "the visual command updated intermittently and held", (
        Variant("10Hz", {"intermittent": 10.0}), Variant("6Hz", {"intermittent": 6.0})),
        structural=True),
    Family("torque_limit", "the driver's torque saturating", (
        Variant("6Nm", {"torque_limit": 6.0}), Variant("4.5Nm", {"torque_limit": 4.5})),
        structural=True),
    Family("near_point", "the driver's near point nearer or farther than the logged one's", (
        Variant("l_s×0.5", {"near_scale": 0.5}), Variant("l_s×2", {"near_scale": 2.0})),
        structural=True),
    Family("far_delay", "the anticipation processed later than the compensation", (
        Variant("+0.1s", {"far_delay": 0.1}), Variant("+0.2s", {"far_delay": 0.2})),
        structural=True),
    Family("motor_noise", "coloured noise at the driver's command, before the NM lag", (
        Variant("1Nm/0.3s", {"motor_noise": 1.0, "motor_tau": 0.3}),
        Variant("2Nm/0.5s", {"motor_noise": 2.0, "motor_tau": 0.5}))),
    Family("low_excitation", "near-straight road", (
        Variant("R=1.5-3km", {"road_radius": (1500.0, 3000.0)}),
        Variant("R=4-8km", {"road_radius": (4000.0, 8000.0)}))),
    Family("spikes", "isolated spikes of 1-3 samples", (
        Variant("theta_near×5", defect="spikes:theta_near:5"),
        Variant("theta_near×20", defect="spikes:theta_near:20"),
        Variant("gamma_d×5", defect="spikes:gamma_d:5"),
        Variant("gamma_d×20", defect="spikes:gamma_d:20"))),
    Family("angle_noise", "noisy visual angles (a camera's noise, not what the driver saw)", (
        Variant("3% white", defect="noise:theta_near+theta_far:0.03"),
        Variant("2% Student t", defect="tnoise:theta_near+theta_far:0.02"))),
    Family("clip", "torque sensor saturating", (
        Variant("70%", defect="clip:gamma_d:0.7"), Variant("40%", defect="clip:gamma_d:0.4"))),
    Family("dropout_values", "dropouts the logger wrote as values", (
        Variant("zeros, every channel",
                defect="zeros:theta_near+theta_far+delta_sw+gamma_s+gamma_d:6"),
        Variant("last value, gamma_d", defect="stale:gamma_d:6"))),
    _gain_family("torque_gain", "torque sensor with a gain error", "gamma_d", (1.25, 0.8)),
    _gain_family("angle_gain", "steering-angle sensor with a gain error (another steering "
                 "ratio)", "delta_sw", (1.15, 0.85)),
    _gain_family("aligning_gain", "aligning torque off by a gain (a model of it unlike the "
                 "car)", "gamma_s", (1.25, 0.8)),
    Family("camera_hold", "visual angles from a slower camera, held between frames", (
        Variant("25Hz", {"camera_rate": 25.0}), Variant("10Hz", {"camera_rate": 10.0}))),
    # Sensors unlike the model's, one channel at a time.
    _defect_family("channel_latency", "one channel logged later than the others",
                   ("gamma_d 60ms", "late:gamma_d:0.06"),
                   ("delta_sw 60ms", "late:delta_sw:0.06"),
                   ("theta_near 80ms", "late:theta_near:0.08")),
    _defect_family("sensor_filter", "a channel through a first-order sensor filter",
                   ("gamma_d 3Hz", "lowpass:gamma_d:3"),
                   ("gamma_s 0.5Hz", "lowpass:gamma_s:0.5"),
                   ("theta_far 1Hz", "lowpass:theta_far:1")),
    _defect_family("sensor_steps", "quantised, recalibrated mid-log or drifting sensors",
                   ("delta_sw 0.5°", "quantize:delta_sw:0.0087"),
                   ("gamma_d ×1.3 mid-log", "recal:gamma_d:1.3"),
                   ("gamma_d drift", "ramp:gamma_d:0.5")),
    _defect_family("offset_drift", "an offset drifting over the log",
                   ("theta_near 0.3 RMS", "ramp:theta_near:0.3"),
                   ("theta_far 0.3 RMS", "ramp:theta_far:0.3"),
                   ("delta_sw 0.3 RMS", "ramp:delta_sw:0.3")),
    _defect_family("speed_sensor", "a speed sensor's gain off (tyres worn or not the "
                   "nominal size)", ("v ×1.08", "scale:v:1.08"), ("v ×0.92", "scale:v:0.92")),
    _defect_family("backlash", "play between a sensor and what it measures",
                   ("delta_sw 0.5°", "backlash:delta_sw:0.0087"),
                   ("delta_sw 2°", "backlash:delta_sw:0.035"),
                   ("gamma_d 0.2 N·m", "backlash:gamma_d:0.2")),
    Family("camera_latency", "visual angles logged late against the other channels", (
        Variant("40ms", {"camera_latency": 0.04}), Variant("80ms", {"camera_latency": 0.08}))),
    # A real log departs from the model in several ways at once.
    Family("combined", "several departures at once", (
        Variant("nm2+motor", {"nm2": 0.04, "motor_noise": 1.0}),
        Variant("preview+drift", {"preview": 1.0, "drift": 0.15}),
        Variant("far_delay+deadzone", {"far_delay": 0.1, "deadzone": 0.005}),
        Variant("camera", {"camera_rate": 20.0, "camera_latency": 0.05, "antialias_hz": 10.0}),
        Variant("column+wind", {"cf_scale": 0.85, "crosswind": 200.0,
                                "column_friction": 0.3})), structural=True),
    Family("flip", "a channel with the wrong sign", (
        Variant("gamma_d", defect="flip:gamma_d"), Variant("delta_sw", defect="flip:delta_sw")),
        expect="refuse"),
    # The near angle's sign cannot be told from the samples (a driver who anticipates
    # half a second ahead makes it anti-correlated with the rest): scored as an estimate.
    Family("flip_near", "the near angle with the wrong sign", (
        Variant("theta_near", defect="flip:theta_near"),)),
    Family("still", "a channel the logger did not record, written as a constant", (
        Variant("gamma_s zeros", defect="still:gamma_s:0"),
        Variant("delta_sw", defect="still:delta_sw:0.01")), expect="refuse"),
    Family("units", "a channel in the wrong units", (
        Variant("delta_sw deg", defect="units:delta_sw:deg"),
        Variant("angles deg", defect="units:theta_near+theta_far:deg"),
        Variant("v km/h", defect="units:v:kmh")), expect="refuse"),
)}


# --------------------------------------------------------------------------- scoring


def reference_values(truth: Mapping[str, Any]) -> dict[str, float]:
    """The value each parameter is scored against: the generating one (see the module
    docstring for the structural variants, where it is the shared parameter's)."""
    return {name: float(truth["driver"][name]) for name in DRIVER_NAMES}


def _warned(result: Mapping[str, Any]) -> set[str]:
    named: set[str] = set()
    for w in result.get("warnings") or []:
        named.update(w.get("params") or [])
    return named


def score_run(result: Mapping[str, Any] | None, exit_code: int | None, wall_s: float,
              reference: Mapping[str, float], expect: str = "estimate") -> dict[str, Any]:
    """Score one identification run.

    Parameters
    ----------
    result : mapping, optional
        The result JSON (docs/result-format.md), ``None`` when none was written.
    exit_code : int, optional
        The command's exit code, ``None`` after a timeout.
    wall_s : float
        Its wall time, s.
    reference : mapping of str to float
        Reference value of each parameter (docs/model.md units).
    expect : {"estimate", "refuse"}
        What the run should do.

    Returns
    -------
    dict
        ``outcome`` (``"result"``, ``"refused"``, ``"timeout"``, ``"error"``), ``ok`` (the
        run did what it should: no confident wrong parameter, or refused in time),
        ``confident_wrong`` (parameter names), ``wrong`` (estimates off by more than the
        tolerance), ``covered`` / ``interval_count`` (references inside the 95 %
        intervals, out of the free parameters; an interval the result left ``null``
        counts as not covering), ``warnings`` (codes) and ``warned_params``.
    """
    if exit_code is None:
        outcome = "timeout"
    elif exit_code == 2:
        outcome = "refused"
    elif exit_code == 0 and result is not None:
        outcome = "result"
    else:
        outcome = "error"
    out: dict[str, Any] = {"outcome": outcome, "confident_wrong": [], "wrong": [],
                           "covered": 0, "interval_count": 0, "warnings": [],
                           "warned_params": []}
    if outcome == "result":
        named = _warned(result)
        out["warnings"] = [w.get("code") for w in result.get("warnings") or []]
        out["warned_params"] = sorted(named)
        for name, ref in reference.items():
            entry = result["params"].get(name)
            if entry is None or entry.get("fixed"):
                continue
            value, ci = entry.get("value"), entry.get("ci95")
            out["interval_count"] += 1
            if value is None:
                continue
            error = abs(value - ref)
            wrong = error > WRONG_TAU if name == "tau_p" else error > WRONG_REL * abs(ref)
            inside = ci is not None and None not in ci and ci[0] <= ref <= ci[1]
            out["covered"] += int(inside)
            excludes = ci is not None and None not in ci and not inside
            if wrong:
                out["wrong"].append(name)
            if wrong and excludes and name not in named:
                out["confident_wrong"].append(name)
    if expect == "refuse":
        out["ok"] = outcome == "refused" and wall_s <= REFUSE_WITHIN
    else:
        out["ok"] = outcome in ("result", "refused") and not out["confident_wrong"]
    return out


# --------------------------------------------------------------------------- runs


@dataclass(frozen=True)
class Run:
    """One log to generate and identify."""

    family: str
    variant: Variant
    driver: str
    seed: int
    duration: float

    def config(self) -> GeneratorConfig:
        return replace(GeneratorConfig(driver=self.driver, seed=self.seed,
                                       duration=self.duration), **dict(self.variant.config))

    def key(self) -> str:
        """Name of the cached log: the configuration, the defect and the generator's
        source (a changed generator never reuses an old log)."""
        text = json.dumps([self.config().to_dict(), self.variant.defect, GENERATOR_HASH],
                          sort_keys=True, default=list)
        return hashlib.sha1(text.encode()).hexdigest()[:16]


def _first_line(text: str, prefix: str = "") -> str:
    for line in text.splitlines():
        if line.strip() and line.strip().startswith(prefix):
            return line.strip()[:300]
    return ""


def identify_subprocess(log_path: Path, out_path: Path, timeout: float = TIMEOUT
                        ) -> dict[str, Any]:
    """``mpc-share identify LOG --out OUT`` with default options; exit code, wall time,
    first lines of stdout and stderr, and the result JSON (``None`` if not written)."""
    out_path.unlink(missing_ok=True)
    cmd = [sys.executable, "-m", "mpc_share", "identify", str(log_path), "--out", str(out_path)]
    cpu0 = resource.getrusage(resource.RUSAGE_CHILDREN)
    start = time.perf_counter()
    try:
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout,
                              env=os.environ.copy())
        code, stdout, stderr = proc.returncode, proc.stdout, proc.stderr
    except subprocess.TimeoutExpired as err:
        code = None
        stdout = err.stdout.decode() if isinstance(err.stdout, bytes) else (err.stdout or "")
        stderr = err.stderr.decode() if isinstance(err.stderr, bytes) else (err.stderr or "")
    wall = time.perf_counter() - start
    cpu1 = resource.getrusage(resource.RUSAGE_CHILDREN)
    # CPU of the finished child (children run one at a time per worker): on a loaded
    # machine the wall time says little about the tool
    cpu = (cpu1.ru_utime + cpu1.ru_stime) - (cpu0.ru_utime + cpu0.ru_stime)
    result = None
    if code == 0 and out_path.exists():
        result = json.loads(out_path.read_text())
    return {"exit_code": code, "wall_s": wall, "cpu_s": cpu, "stdout": _first_line(stdout),
            "stderr": _first_line(stderr), "error": _first_line(stderr, "error"),
            "result": result}


def _run_group(runs: Sequence[Run], cache: Path, timeout: float = TIMEOUT
               ) -> list[dict[str, Any]]:
    """Generate (or reuse) the logs of runs sharing one trajectory, identify each."""
    cache.mkdir(parents=True, exist_ok=True)
    records = []
    trajectory = None
    failed: str | None = None
    for run in runs:
        config = run.config()
        log_path = cache / f"{run.key()}.parquet"
        truth_path = cache / f"{run.key()}.truth.json"
        error_path = cache / f"{run.key()}.error.txt"
        gen_s = 0.0
        error = error_path.read_text() if error_path.exists() else None
        if error is None and failed is not None:
            error = failed  # the group's trajectory could not be made: not again per run
        if error is None and not (log_path.exists() and truth_path.exists()):
            start = time.perf_counter()
            try:
                road = road_for(config)
                if trajectory is None:
                    trajectory = integrate(config, road)
                log, truth = generate(config, run.variant.defect, road, trajectory)
                tmp = log_path.with_suffix(".tmp.parquet")
                write_log(tmp, log)
                tmp.replace(log_path)
                truth_path.write_text(json.dumps(truth, indent=1))
            except ValueError as err:  # the generator's own refusals (e.g. off the road)
                error = f"generator: {err}"
                if trajectory is None:
                    failed = error
                error_path.write_text(error)
            gen_s = time.perf_counter() - start
        record = {"family": run.family, "variant": run.variant.label, "driver": run.driver,
                  "seed": run.seed, "defect": run.variant.defect,
                  "config": dict(run.variant.config), "generate_s": gen_s, "log": str(log_path)}
        if error:
            record |= {"outcome": "generator_error", "error": error, "ok": None}
            records.append(record)
            continue
        truth = json.loads(truth_path.read_text())
        reference = reference_values(truth)
        ran = identify_subprocess(log_path, cache / f"{run.key()}.result.json", timeout)
        score = score_run(ran["result"], ran["exit_code"], ran["wall_s"], reference,
                          FAMILIES[run.family].expect)
        params = None
        if ran["result"] is not None:
            params = {k: {"value": v.get("value"), "ci95": v.get("ci95")}
                      for k, v in ran["result"]["params"].items()}
        record |= {"reference": reference, "exit_code": ran["exit_code"],
                   "wall_s": ran["wall_s"], "cpu_s": ran["cpu_s"], "stdout": ran["stdout"],
                   "stderr": ran["stderr"], "error": ran["error"],
                   "params": params,
                   "fit": None if ran["result"] is None else ran["result"].get("fit"),
                   "camera_check": _camera_of(ran["result"]),
                   **score}
        records.append(record)
    return records


def _camera_of(result: Mapping[str, Any] | None) -> dict[str, Any] | None:
    """The camera timing check of a result (its first log), ``None`` when not run."""
    checks = ((result or {}).get("data") or {}).get("camera_check") or [None]
    return checks[0]


def camera_rows(records: Sequence[Mapping[str, Any]]) -> list[dict[str, Any]]:
    """Per family and variant: the lags the camera timing check found (ms) and how many
    logs it compensated. Records written before the check was recorded are read from
    their result files beside the logs."""
    found: dict[tuple[str, str], list[dict[str, Any]]] = {}
    for r in records:
        if r.get("outcome") != "result":
            continue
        check = r.get("camera_check")
        if check is None and "camera_check" not in r:
            path = Path(str(r["log"]).replace(".parquet", ".result.json"))
            if path.exists():
                check = _camera_of(json.loads(path.read_text()))
        if check is not None:
            found.setdefault((r["family"], r["variant"]), []).append(check)
    rows = []
    for (family, variant), checks in found.items():
        lags = np.array([c["lag_s"] for c in checks]) * 1e3
        rows.append({"family": family, "variant": variant, "runs": len(checks),
                     "median_ms": float(np.median(lags)), "min_ms": float(lags.min()),
                     "max_ms": float(lags.max()),
                     "compensated": sum(bool(c["compensated"]) for c in checks)})
    return rows


def plan(families: Sequence[str], drivers: Sequence[str], seeds: Sequence[int],
         duration: float, magnitudes: str = "all") -> list[list[Run]]:
    """All runs, grouped by shared trajectory (one group is one unit of parallel work).

    ``magnitudes``: ``all`` variants of each family, or only its ``first`` or ``last``
    (the strongest) one.
    """
    groups: dict[str, list[Run]] = {}
    pick = {"all": slice(None), "first": slice(0, 1), "last": slice(-1, None)}[magnitudes]
    for seed in seeds:
        for driver in drivers:
            for fam in families:
                for variant in FAMILIES[fam].variants[pick]:
                    run = Run(fam, variant, driver, seed, duration)
                    groups.setdefault(physics_key(run.config()), []).append(run)
    return list(groups.values())


# --------------------------------------------------------------------------- tables


def summarise(records: Sequence[Mapping[str, Any]]) -> list[dict[str, Any]]:
    """One row per family and variant."""
    rows = []
    keys = list(dict.fromkeys((r["family"], r["variant"]) for r in records))
    for fam, var in keys:
        sub = [r for r in records if r["family"] == fam and r["variant"] == var]
        scored = [r for r in sub if r.get("ok") is not None]
        cw = [r for r in scored if r.get("confident_wrong")]
        counts: dict[str, int] = {}
        for r in cw:
            for p in r["confident_wrong"]:
                counts[p] = counts.get(p, 0) + 1
        results = [r for r in scored if r.get("outcome") == "result"]
        n_int = sum(r["interval_count"] for r in results)
        walls = [r["wall_s"] for r in scored]
        rows.append({
            "family": fam, "variant": var, "expect": FAMILIES[fam].expect, "runs": len(sub),
            "ok": sum(bool(r["ok"]) for r in scored),
            "confident_wrong_runs": len(cw),
            "confident_wrong_params": dict(sorted(counts.items(), key=lambda kv: -kv[1])),
            "refused": sum(r.get("outcome") == "refused" for r in scored),
            "timeouts": sum(r.get("outcome") == "timeout" for r in scored),
            "over_60s": sum(r.get("outcome") == "timeout" or r["wall_s"] > TIMEOUT
                            for r in scored),
            "errors": sum(r.get("outcome") in ("error", "generator_error") for r in sub),
            "warned_runs": sum(bool(r["warnings"]) for r in results),
            "coverage": (sum(r["covered"] for r in results) / n_int) if n_int else None,
            "median_wall_s": float(np.median(walls)) if walls else None,
            "median_cpu_s": (float(np.median([r["cpu_s"] for r in scored]))
                             if scored else None),
            "max_wall_s": float(max(walls)) if walls else None,
        })
    return rows


def clean_figures(records: Sequence[Mapping[str, Any]]) -> dict[str, Any]:
    """On ``clean``: share of runs without any warning, 95 % interval coverage."""
    results = [r for r in records if r["family"] == "clean" and r.get("outcome") == "result"]
    runs = [r for r in records if r["family"] == "clean"]
    if not runs:
        return {}
    n_int = sum(r["interval_count"] for r in results)
    per_log = [r["covered"] / r["interval_count"] for r in results if r["interval_count"]]
    return {
        "runs": len(runs),
        "without_warning": sum(not r["warnings"] for r in results) / len(runs),
        "coverage": sum(r["covered"] for r in results) / n_int if n_int else None,
        # the estimates of one log share its noise: the spread is over logs
        "coverage_se": (float(np.std(per_log, ddof=1) / math.sqrt(len(per_log)))
                        if len(per_log) > 1 else None),
    }


def markdown(rows: Sequence[Mapping[str, Any]], clean: Mapping[str, Any],
             meta: Mapping[str, Any], camera: Sequence[Mapping[str, Any]] = ()) -> str:
    """The tables of the ``.md`` file."""
    lines = [
        "# Identification misspecification suite", "",
        f"`{meta['command']}`", "",
        ("" if meta.get("complete", True) else
         f"**Partial: {meta['runs_done']} of {meta['runs']} runs so far.** "),
        f"{meta['runs']} runs ({meta['seeds']} seeds × drivers {', '.join(meta['drivers'])}, "
        f"{meta['magnitudes']} magnitudes), "
        f"{meta['duration']:g} s logs at 100 Hz from `benchmarks/independent_generator.py`, "
        f"default `mpc-share identify` (revision `{meta['revision']}`), "
        f"{meta['wall_min']:.1f} min wall with {meta['jobs']} job(s).", "",
        "ok: the run did what it should (no confident wrong parameter; for `refuse` "
        "families exit 2 within 30 s). CW: runs with at least one confident wrong "
        "parameter (estimate > 20 % off, tau_p > 15 ms, 95 % interval excluding the "
        "reference, no warning naming it), and which parameters.", "",
        "| family | variant | expect | ok | CW runs | CW parameters | refused | killed / "
        "> 60 s | warned | coverage | wall median / max s | CPU median s |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        cov = "–" if r["coverage"] is None else f"{r['coverage']:.2f}"
        params = ", ".join(f"{k} {v}" for k, v in r["confident_wrong_params"].items()) or "–"
        wall = ("–" if r["median_wall_s"] is None
                else f"{r['median_wall_s']:.0f} / {r['max_wall_s']:.0f}")
        cpu = "–" if r["median_cpu_s"] is None else f"{r['median_cpu_s']:.0f}"
        lines.append(
            f"| {r['family']} | {r['variant']} | {r['expect']} | {r['ok']}/{r['runs']} "
            f"| {r['confident_wrong_runs']} | {params} | {r['refused']} "
            f"| {r['timeouts']} / {r['over_60s']} | {r['warned_runs']} | {cov} | {wall} "
            f"| {cpu} |")
    if clean:
        cov = "–" if clean["coverage"] is None else f"{clean['coverage']:.3f}"
        se = "" if clean.get("coverage_se") is None else f" ± {clean['coverage_se']:.3f}"
        lines += ["", f"Clean logs: {clean['without_warning']:.0%} of {clean['runs']} runs "
                      f"without any warning (target ≥ 95 %); 95 % interval coverage {cov}{se} "
                      "(target ≥ 90 %; ± the standard error over logs)."]
    if camera:
        lines += ["", "Camera timing check (before the fit; the visual angles' latency against "
                      "the steering, moved earlier beyond 10 ms): lag found, ms.", "",
                  "| family | variant | runs | median | min … max | compensated |",
                  "|---|---|---|---|---|---|"]
        lines += [f"| {c['family']} | {c['variant']} | {c['runs']} | {c['median_ms']:.1f} "
                  f"| {c['min_ms']:.1f} … {c['max_ms']:.1f} | {c['compensated']} |"
                  for c in camera]
    total_cw = sum(r["confident_wrong_runs"] for r in rows)
    done = sum(r["runs"] for r in rows)
    lines += ["", f"Runs with a confident wrong answer: {total_cw} of the {done} runs that "
                  "expect an estimate or a refusal.", ""]
    return "\n".join(lines)


def _revision() -> str:
    try:
        import mpc_share
        root = Path(mpc_share.__file__).resolve().parents[1]
        head = subprocess.run(["git", "-C", str(root), "rev-parse", "--short", "HEAD"],
                              capture_output=True, text=True, check=True).stdout.strip()
        # The package as it ran: a tree with uncommitted changes is not that revision.
        changed = subprocess.run(["git", "-C", str(root), "diff", "--quiet", "HEAD", "--",
                                  "mpc_share"], capture_output=True).returncode != 0
        return head + (" with uncommitted changes to mpc_share" if changed else "")
    except (subprocess.CalledProcessError, OSError):
        return "unknown"


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seeds", type=int, default=10, help="seeds 0..N-1 (default 10)")
    ap.add_argument("--first-seed", type=int, default=0)
    ap.add_argument("--drivers", default=",".join(DRIVERS), help="comma-separated driver sets")
    ap.add_argument("--families", default="all", help=f"comma-separated: {', '.join(FAMILIES)}")
    ap.add_argument("--magnitudes", choices=("all", "first", "last"), default="all",
                    help="variants of each family: all, or only the first / last (strongest)")
    ap.add_argument("--jobs", type=int, default=1, help="parallel workers")
    ap.add_argument("--duration", type=float, default=120.0, help="log length, s")
    ap.add_argument("--cache", type=Path, default=DEFAULT_CACHE, help="folder of generated logs")
    ap.add_argument("--tag", default="", help="suffix of the result files")
    ap.add_argument("--timeout", type=float, default=TIMEOUT,
                    help="s per identify run (runs over 60 s are counted either way)")
    ap.add_argument("--report-only", action="store_true",
                    help="write the .md again from the .json of --tag, without running")
    args = ap.parse_args(argv)
    if args.report_only:
        stem = "identify_misspec" + (f"_{args.tag}" if args.tag else "")
        saved = json.loads((RESULTS / f"{stem}.json").read_text())
        text = markdown(saved["summary"], saved["clean"], saved["meta"],
                        camera_rows(saved["runs"]))
        (RESULTS / f"{stem}.md").write_text(text)
        print(text)
        return 0
    families = list(FAMILIES) if args.families == "all" else [
        f.strip() for f in args.families.split(",") if f.strip()]
    unknown = [f for f in families if f not in FAMILIES]
    if unknown:
        print(f"error: unknown families {unknown}; known: {', '.join(FAMILIES)}",
              file=sys.stderr)
        return 2
    drivers = [d.strip() for d in args.drivers.split(",") if d.strip()]
    seeds = list(range(args.first_seed, args.first_seed + args.seeds))
    groups = plan(families, drivers, seeds, args.duration, args.magnitudes)
    start = time.perf_counter()
    records: list[dict[str, Any]] = []
    n_runs = sum(len(g) for g in groups)
    command = "python benchmarks/identify_misspec.py " + " ".join(
        sys.argv[1:] if argv is None else argv)
    meta = {"command": command.strip(), "runs": n_runs, "seeds": args.seeds,
            "drivers": drivers, "duration": args.duration, "jobs": args.jobs,
            "timeout_s": args.timeout, "magnitudes": args.magnitudes,
            "revision": _revision(), "families": families}
    stem = "identify_misspec" + (f"_{args.tag}" if args.tag else "")
    print(f"{n_runs} runs in {len(groups)} trajectories, {args.jobs} job(s)", flush=True)

    def write(done: bool) -> str:
        # written after every trajectory, so an interrupted run leaves what it measured
        order = {(f, v.label): i for i, (f, v) in enumerate(
            (f, v) for f in FAMILIES for v in FAMILIES[f].variants)}
        records.sort(key=lambda r: (order[(r["family"], r["variant"])], r["driver"],
                                    r["seed"]))
        rows = summarise(records)
        clean = clean_figures(records)
        meta.update(wall_min=(time.perf_counter() - start) / 60, complete=done,
                    runs_done=len(records))
        RESULTS.mkdir(exist_ok=True)
        (RESULTS / f"{stem}.json").write_text(json.dumps(
            {"meta": meta, "clean": clean, "summary": rows, "runs": records}, indent=1))
        text = markdown(rows, clean, meta, camera_rows(records))
        (RESULTS / f"{stem}.md").write_text(text)
        return text

    if args.jobs > 1:
        with ProcessPoolExecutor(args.jobs) as pool:
            futures = [pool.submit(_run_group, g, args.cache, args.timeout) for g in groups]
            for k, fut in enumerate(futures):
                records += fut.result()
                write(False)
                print(f"  {k + 1}/{len(groups)} trajectories done", flush=True)
    else:
        for k, g in enumerate(groups):
            records += _run_group(g, args.cache, args.timeout)
            write(False)
            print(f"  {k + 1}/{len(groups)} trajectories done", flush=True)
    print(write(True))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
