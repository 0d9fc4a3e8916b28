"""Identification realism suite: what real-log defects do to `identify` with default options.

Every seed simulates one drive of `meander` to P3 with the project's simulator (drivers
paper:S1..S5 and paper:default in turn, speed 40–90 km/h as 65 + 25·sin(2πt/40) km/h,
motor noise 0.5 N·m, white sensor noise 0.5–1 % of each signal's RMS drawn per seed),
applies one family of defects that real logs have (``realism_perturbations``), and
identifies on P1→P2 (validation P2→P3) with default options. Per case and over the seeds
it reports the worst parameter error, the 95 % CI coverage, how many runs raised a
warning, and the **confident wrong answers**: estimates more than 20 % off (tau_p: more
than 15 ms) whose 95 % interval excludes the truth while no warning names the parameter.

The base drive of a seed (driver, motor noise, white sensor noise) is the same in every
case, so the cases differ from ``clean`` by their defect alone.

Cases (``--cases`` takes names or the group before the first ``_``):

* ``clean`` — reference.
* ``offset_<channel>`` — constant offset: gamma_d +0.3 N·m, delta_sw +0.02 rad,
  theta_near / theta_far +0.01 rad; ``offset_<channel>_random``: random sign, magnitude
  50–150 % of that, per seed.
* ``delay`` — gamma_d logged late by 20, 35 or 50 ms (by seed), shifted by whole samples
  at 100 Hz, so 35 ms is applied as 40 ms.
* ``friction`` — Coulomb friction of 0.2–0.5 N·m (smoothing 0.01–0.02 rad/s) in the
  steering column, simulated physically through the simulator's ``assist`` hook (its
  torque acts on the column; the logged ``gamma_a`` is set back to 0). The driver model
  compensates only through its feedback. ``friction_additive``: the same friction
  overcome exactly by the driver, i.e. logged gamma_d + F·tanh(delta_dot/eps) on an
  otherwise unchanged drive.
* ``ar1`` — AR(1) noise (phi 0.9, stationary sd 1–2 % of the RMS) on theta_near,
  theta_far, delta_sw, gamma_s, gamma_d, on top of the white noise.
* ``quantise`` — delta_sw to 0.1 deg, torques to 0.01 N·m.
* ``rate_50``, ``rate_20`` — every 2nd / 5th sample kept (logger at 50 / 20 Hz, no
  anti-alias filter).
* ``dropouts`` — 2–5 camera dropouts of 0.1–0.5 s between P1 and P3, theta_near and
  theta_far NaN. ``dropouts_fill``: what a user tries next, the log written to a file and
  read back with ``read_log(fill="interpolate")`` (default max_gap, 10 samples);
  ``dropouts_fill_gap50``: the same with ``max_gap=50`` (0.5 s).
* ``hands_off`` — 5 s inside P1→P2 with the hands off the wheel: logged gamma_d ≈ 0
  (sensor noise only) while an assist whose torque the log does not carry holds the
  wheel exactly as the driver did (so the vehicle's motion is the simulated one);
  ``hands_off_assist``: the same with the assist's torque logged in gamma_a. (Hands off a
  free wheel leaves the lane by ~20 m within 5 s on meander, so it is not a case.)
* ``constant_speed`` — 60 km/h throughout; ``constant_speed_fix_Kr``: the same logs with
  ``fix={"Kr": true Kr}``.
* ``combination`` — column friction 0.3 N·m (physical), offsets of 25–75 % of the
  values above with random signs on all four channels, light AR(1) noise (0.5 %),
  quantisation, gamma_d 30 ms late.

A case that `identify` (or `read_log`) refuses is recorded as refused with the message.
For tau_p the truth inside the CI is the delay the data carry: the simulator evaluates
the delay at max(tau_p, 1 ms) and holds the visual angles over its 1 ms step (0.5 ms);
errors are against the nominal tau_p.

    python benchmarks/identify_realism.py                  # 10 seeds, ~15 min
    python benchmarks/identify_realism.py --quick          # 2 seeds, ~3 min
    python benchmarks/identify_realism.py --cases offset,delay --seeds 4 --tag after

Writes ``results/identify_realism_<tag>.json`` (every run) and ``.md`` (one row per case);
with ``--quick`` or ``--cases`` the name gets ``_partial`` so a full result is not
overwritten by a subset.
"""

from __future__ import annotations

import argparse
import json
import math
import re
import sys
import tempfile
import time
import warnings
import zlib
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

# Every import from the package, in one place (the package layout is about to change).
from mpc_share.identification import identify, resolve_range
from mpc_share.logs import LogError, read_log, write_log
from mpc_share.params import DriverParams, load_driver, load_vehicle
from mpc_share.road import load_track
from mpc_share.sim import simulate

sys.path.insert(0, str(Path(__file__).resolve().parent))  # the sibling module, from anywhere
from realism_perturbations import (  # noqa: E402  # isort: skip  (a sibling script)
    ColumnFriction,
    applied_delay_samples,
    draw_offset,
    perturb_ar1_noise,
    perturb_decimate,
    perturb_delay,
    perturb_dropouts,
    perturb_friction,
    perturb_hands_off,
    perturb_offset,
    perturb_quantise,
    perturb_white_noise,
)

RESULTS = Path(__file__).parent / "results"
NAMES = tuple(DriverParams.names())
TRACK = "meander"
IDENT, VALID = "P1:P2", "P2:P3"
DRIVERS = ("S1", "S2", "S3", "S4", "S5", "default")
MOTOR_NOISE = 0.5  # N·m
SENSOR_NOISE = (0.005, 0.01)  # range of the white sensor noise, fraction of each RMS
CONSTANT_SPEED = 60 / 3.6  # m/s
LOG_DT = 0.01  # s: the simulator's log period (100 Hz)
# The simulator evaluates the Padé delay at max(tau_p, 1 ms) and holds the visual angles
# over its 1 ms integration step (0.5 ms on average): the delay its logs carry, s.
SIM_DELAY_FLOOR, SIM_HOLD_DELAY = 1e-3, 0.5e-3
WRONG_REL, WRONG_TAU = 0.20, 0.015  # "wrong": relative error, tau_p absolute error (s)
OFFSETS = {"gamma_d": 0.3, "delta_sw": 0.02, "theta_near": 0.01, "theta_far": 0.01}
DELAYS = (0.020, 0.035, 0.050)  # s, by seed


def speed_profile(t):
    """40–90 km/h with a 40 s period, m/s (as in identify_accuracy)."""
    return (65.0 + 25.0 * np.sin(2.0 * np.pi * np.asarray(t) / 40.0)) / 3.6


# --------------------------------------------------------------------------- drives


@dataclass
class Drive:
    """One seed: driver, noise levels, and its simulated noise-free logs (cached)."""

    seed: int
    track: Any
    vehicle: Any
    driver: str = ""
    truth: DriverParams | None = None
    sensor_rel: float = 0.0
    _sims: dict = field(default_factory=dict)

    def __post_init__(self):
        self.driver = DRIVERS[self.seed % len(DRIVERS)]
        self.truth = load_driver(f"paper:{self.driver}")
        self.sensor_rel = float(self.rng("sensor level").uniform(*SENSOR_NOISE))

    def rng(self, key: str) -> np.random.Generator:
        """A generator for one purpose: the same draws whichever cases run."""
        return np.random.default_rng([self.seed, zlib.crc32(key.encode())])

    def sim(self, speed: str = "varying", friction: tuple[float, float] | None = None
            ) -> dict[str, np.ndarray]:
        """The noise-free log (motor noise only) of this seed's drive, simulated once.

        Parameters
        ----------
        speed : {"varying", "constant"}
            40–90 km/h profile or a constant 60 km/h.
        friction : (float, float), optional
            Column friction torque (N·m) and smoothing velocity (rad/s).
        """
        key = (speed, friction)
        if key not in self._sims:
            assist = None if friction is None else ColumnFriction(
                *friction, inertia=self.vehicle.Is, damping=self.vehicle.Bs, period=LOG_DT)
            log = simulate(self.track, self.vehicle, self.truth,
                           speed_profile if speed == "varying" else CONSTANT_SPEED,
                           s_start=0.0, s_end=self.track.marker("P3") + 10.0,
                           log_dt=LOG_DT, motor_noise=MOTOR_NOISE, measurement_noise=0.0,
                           seed=5000 + self.seed, assist=assist).log
            # The friction torque went through the assist input; no sensor measures it.
            log["gamma_a"] = np.zeros_like(log["t"])
            self._sims[key] = log
        return self._sims[key]

    def noisy(self, log: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        """``log`` with this seed's white sensor noise (the same draws in every case)."""
        return perturb_white_noise(log, self.rng("sensor noise"), rel=self.sensor_rel)

    def marker_times(self) -> dict[str, float]:
        """Times of P1, P2, P3 on the varying-speed drive, s."""
        log = self.sim()
        p1, p2 = resolve_range(IDENT, log, self.track)
        _, p3 = resolve_range(VALID, log, self.track)
        return {"P1": p1, "P2": p2, "P3": p3}


# --------------------------------------------------------------------------- cases


@dataclass(frozen=True)
class Case:
    """A perturbation family and how the user identifies the result.

    ``build(drive)`` returns the log handed to the user and what was applied; ``fix``
    names parameters held at their true value; ``max_gap`` (samples) means the log goes
    through a file and ``read_log(fill="interpolate", max_gap=...)`` first.
    """

    name: str
    description: str
    build: Callable[[Drive], tuple[dict[str, np.ndarray], dict[str, Any]]]
    fix: tuple[str, ...] = ()
    max_gap: int | None = None


def _clean(d: Drive):
    return d.noisy(d.sim()), {}


def _offset(column: str, random: bool):
    def build(d: Drive):
        value = (draw_offset(d.rng(f"offset {column}"), OFFSETS[column], 0.5) if random
                 else OFFSETS[column])
        return perturb_offset(d.noisy(d.sim()), None, column=column, offset=value), {
            "column": column, "offset": value}
    return build


def _delay(d: Drive):
    requested = DELAYS[d.seed % len(DELAYS)]
    log = d.noisy(d.sim())
    applied = applied_delay_samples(log, requested) * LOG_DT
    return perturb_delay(log, None, column="gamma_d", delay=requested), {
        "requested_s": requested, "applied_s": applied}


def _friction_draw(d: Drive) -> tuple[float, float]:
    rng = d.rng("friction")
    return float(rng.uniform(0.2, 0.5)), float(rng.uniform(0.01, 0.02))


def _friction(d: Drive):
    friction, eps = _friction_draw(d)
    return d.noisy(d.sim(friction=(friction, eps))), {"friction_Nm": friction, "eps": eps}


def _friction_additive(d: Drive):
    friction, eps = _friction_draw(d)
    log = perturb_friction(d.sim(), None, friction=friction, eps=eps)
    return d.noisy(log), {"friction_Nm": friction, "eps": eps}


def _ar1(d: Drive):
    rel = float(d.rng("ar1 level").uniform(0.01, 0.02))
    return perturb_ar1_noise(d.noisy(d.sim()), d.rng("ar1"), phi=0.9, rel=rel), {
        "phi": 0.9, "rel": rel}


def _quantise(d: Drive):
    return perturb_quantise(d.noisy(d.sim()), None), {"delta_sw_deg": 0.1, "torque_Nm": 0.01}


def _rate(rate: float):
    def build(d: Drive):
        return perturb_decimate(d.noisy(d.sim()), None, rate=rate), {"rate_hz": rate}
    return build


def _dropouts(d: Drive):
    times = d.marker_times()
    log = perturb_dropouts(d.noisy(d.sim()), d.rng("dropouts"), count=(2, 5),
                           duration=(0.1, 0.5), window=(times["P1"], times["P3"] - 0.5))
    gaps = _nan_runs(log["theta_near"])
    return log, {"dropouts": len(gaps), "samples": [b - a for a, b in gaps],
                 "starts_s": [float(log["t"][a]) for a, _ in gaps]}


def _nan_runs(values: np.ndarray) -> list[tuple[int, int]]:
    bad = np.concatenate(([0], np.isnan(values).astype(np.int8), [0]))
    edges = np.flatnonzero(np.diff(bad))
    return list(zip(edges[::2].tolist(), edges[1::2].tolist(), strict=True))


def _hands_off(assist_logged: bool):
    def build(d: Drive):
        times = d.marker_times()
        t0 = float(d.rng("hands off").uniform(times["P1"] + 5.0, times["P2"] - 10.0))
        log = perturb_hands_off(d.sim(), None, t0=t0, duration=5.0,
                                assist_logged=assist_logged)
        # Sensor noise after the hands leave: the zeroed torque reads the sensor's noise.
        return d.noisy(log), {"t0_s": t0, "duration_s": 5.0, "assist_logged": assist_logged}
    return build


def _constant(d: Drive):
    return d.noisy(d.sim(speed="constant")), {"speed_kmh": 60.0}


def _combination(d: Drive):
    rng = d.rng("combination")
    log = d.noisy(d.sim(friction=(0.3, 0.015)))
    log = perturb_ar1_noise(log, rng, phi=0.9, rel=0.005)
    offsets = {c: draw_offset(rng, 0.5 * v, 0.5) for c, v in OFFSETS.items()}
    for column, value in offsets.items():
        log = perturb_offset(log, rng, column=column, offset=value)
    # The sensor quantises; the bus then delivers the torque late.
    log = perturb_quantise(log, rng)
    log = perturb_delay(log, rng, column="gamma_d", delay=0.03)
    return log, {"friction_Nm": 0.3, "eps": 0.015, "offsets": offsets, "ar1_rel": 0.005,
                 "delay_s": 0.03}


CASES: tuple[Case, ...] = (
    Case("clean", "white sensor noise only", _clean),
    *(case for column, unit, label in (("gamma_d", "N·m", "0.3"), ("delta_sw", "rad", "0.02"),
                                      ("theta_near", "rad", "0.01"),
                                      ("theta_far", "rad", "0.01"))
      for case in (
          Case(f"offset_{column}", f"{column} +{label} {unit}", _offset(column, False)),
          Case(f"offset_{column}_random", f"{column} ±(0.5–1.5)·{label} {unit}",
               _offset(column, True)))),
    Case("delay", "gamma_d late by 20/40/50 ms", _delay),
    Case("friction", "column friction 0.2–0.5 N·m, physical", _friction),
    Case("friction_additive", "gamma_d + F·tanh(δ'/ε), F 0.2–0.5 N·m", _friction_additive),
    Case("ar1", "AR(1) noise phi 0.9, 1–2 % RMS", _ar1),
    Case("quantise", "δ 0.1 deg, torques 0.01 N·m", _quantise),
    Case("rate_50", "every 2nd sample (50 Hz)", _rate(50.0)),
    Case("rate_20", "every 5th sample (20 Hz)", _rate(20.0)),
    Case("dropouts", "2–5 camera dropouts of 0.1–0.5 s", _dropouts),
    Case("dropouts_fill", "same, read_log(fill='interpolate')", _dropouts, max_gap=10),
    Case("dropouts_fill_gap50", "same, fill with max_gap=50", _dropouts, max_gap=50),
    Case("hands_off", "5 s hands off, assist torque not logged", _hands_off(False)),
    Case("hands_off_assist", "5 s hands off, assist torque in gamma_a", _hands_off(True)),
    Case("constant_speed", "60 km/h throughout", _constant),
    Case("constant_speed_fix_Kr", "60 km/h, Kr fixed at the truth", _constant, fix=("Kr",)),
    Case("combination", "friction 0.3, small offsets, AR(1), quantised, 30 ms delay",
         _combination),
)


# --------------------------------------------------------------------------- runs


def _through_file(log: dict[str, np.ndarray], max_gap: int) -> tuple[dict, list[str]]:
    """Write ``log`` to Parquet and read it back with gap filling, as a user would."""
    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / "drive.parquet"
        write_log(path, log)
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            try:
                filled = read_log(path, fill="interpolate", max_gap=max_gap)
            except LogError as exc:
                # The temporary folder's name would make every message distinct.
                raise LogError(str(exc).replace(str(path), path.name)) from None
    return filled, [str(w.message) for w in caught]


def _names(warning: Any) -> set[str]:
    """Parameters a warning names: in its text, or (structured warnings) in ``params``."""
    text = str(warning)
    named = {n for n in NAMES if re.search(rf"(?<![A-Za-z0-9_]){n}(?![A-Za-z0-9_])", text)}
    return named | (set(getattr(warning, "params", ())) & set(NAMES))


def _truth_in_ci(name: str, truth: DriverParams) -> float:
    true = getattr(truth, name)
    return max(true, SIM_DELAY_FLOOR) + SIM_HOLD_DELAY if name == "tau_p" else true


def evaluate(result, truth: DriverParams) -> dict[str, dict[str, Any]]:
    """Per parameter: estimate, error, CI, coverage, warning and confident-wrong flags.

    Error: relative, except tau_p (absolute, s). ``named``: a warning names the parameter.
    ``confident_wrong``: wrong by more than 20 % (tau_p 15 ms), a CI that excludes the
    truth, and no warning naming it.
    """
    named = set().union(*(_names(w) for w in result.warnings)) if result.warnings else set()
    out = {}
    for name in NAMES:
        est, true = result.params[name], getattr(truth, name)
        error = est.value - true if name == "tau_p" else (est.value - true) / true
        ci_truth = _truth_in_ci(name, truth)
        covered = None if est.fixed or est.ci95 is None else bool(
            est.ci95[0] <= ci_truth <= est.ci95[1])
        wrong = abs(error) > (WRONG_TAU if name == "tau_p" else WRONG_REL)
        out[name] = {
            "value": est.value, "std": est.std,
            "ci95": None if est.ci95 is None else [float(v) for v in est.ci95],
            "fixed": est.fixed, "at_bound": est.at_bound, "true": true, "error": error,
            "covered": covered, "named_in_warning": name in named,
            "confident_wrong": bool(not est.fixed and wrong and covered is False
                                    and name not in named),
        }
    return out


def run_one(case: Case, drive: Drive, vehicle) -> dict[str, Any]:
    """Build the case's log for one seed and identify it; never raises on bad data."""
    record: dict[str, Any] = {"case": case.name, "seed": drive.seed, "driver": drive.driver,
                              "sensor_noise_rel": drive.sensor_rel}
    log, record["applied"] = case.build(drive)
    fix = {n: getattr(drive.truth, n) for n in case.fix}
    wall0 = time.perf_counter()
    try:
        if case.max_gap is not None:
            record["stage"] = "read_log"
            log, record["read_log_warnings"] = _through_file(log, case.max_gap)
        record["stage"] = "identify"
        result = identify(log, vehicle, fix=fix or None,
                          ident_range=resolve_range(IDENT, log, drive.track),
                          valid_range=resolve_range(VALID, log, drive.track))
    except LogError as exc:
        return {**record, "status": "refused", "message": str(exc),
                "wall_s": time.perf_counter() - wall0}
    except Exception as exc:  # a crash is a finding too; keep the suite going
        return {**record, "status": "error", "message": f"{type(exc).__name__}: {exc}",
                "wall_s": time.perf_counter() - wall0}
    return {
        **record, "status": "ok", "wall_s": time.perf_counter() - wall0,
        "identify_wall_s": result.solver["wall_s"],
        "params": evaluate(result, drive.truth), "warnings": [str(w) for w in result.warnings],
        "warning_codes": [getattr(w, "code", "") for w in result.warnings],
        "groups": [list(g) for g in result.identifiability.groups],
        "fit_valid": {o: m["fit_percent"] for o, m in result.fit["validation"].items()},
        "fit_ident": {o: m["fit_percent"] for o, m in result.fit["identification"].items()},
        "solver": {k: result.solver[k] for k in ("status", "iterations", "success")},
        "sensor_check": (None if result.sensor_check is None
                         else result.sensor_check.to_dict()),
        "sensor_error": sensor_error(record["applied"], result.sensor_check),
        "offset_test": result.data.get("offset_test"),
    }


def sensor_error(applied: dict[str, Any], check) -> dict[str, float] | None:
    """What the sensor check got wrong of the defect it is for: the torque lag (s,
    absolute), the torque offset and the column friction (relative); ``None`` when the
    case has none of them."""
    out: dict[str, float] = {}
    lag = applied.get("applied_s", applied.get("delay_s"))
    offset = (applied.get("offset") if applied.get("column") == "gamma_d"
              else applied.get("offsets", {}).get("gamma_d"))
    friction = applied.get("friction_Nm")
    found = check.to_dict() if check is not None else None
    if lag is not None:
        out["lag_s"] = (found["lag_s"] - lag) if found else math.inf
    if offset is not None:
        out["offset"] = (found["offset_nm"] - offset) / offset if found else math.inf
    if friction is not None:
        out["friction"] = (found["friction_nm"] - friction) / friction if found else math.inf
    return out or None


def _short(run: dict[str, Any]) -> str:
    if run["status"] != "ok":
        return f"{run['status']}: {run['message'][:90]}"
    worst = max((n for n in NAMES if n != "tau_p" and not run["params"][n]["fixed"]),
                key=lambda n: abs(run["params"][n]["error"]))
    err = run["params"][worst]["error"]
    wrong = [n for n, p in run["params"].items() if p["confident_wrong"]]
    return (f"worst {worst} {100 * err:+.1f} %, tau_p "
            f"{1e3 * run['params']['tau_p']['error']:+.1f} ms, {len(run['warnings'])} "
            f"warning(s), confident wrong: {','.join(wrong) or '-'}")


# --------------------------------------------------------------------------- summary


def summarise(case: Case, runs: list[dict[str, Any]]) -> dict[str, Any]:
    """Per-case figures over its runs (see the module docstring)."""
    ok = [r for r in runs if r["status"] == "ok"]
    summary: dict[str, Any] = {
        "description": case.description, "runs": len(runs), "identified": len(ok),
        "refused": sum(r["status"] == "refused" for r in runs),
        "errors": sum(r["status"] == "error" for r in runs),
        "refusal_messages": [r["message"] for r in runs if r["status"] != "ok"],
    }
    if not ok:
        return summary
    estimates = [(r, n, r["params"][n]) for r in ok for n in NAMES
                 if not r["params"][n]["fixed"]]
    rel = [(abs(p["error"]), n, r["seed"]) for r, n, p in estimates if n != "tau_p"]
    tau = [(abs(p["error"]), r["seed"]) for r, n, p in estimates if n == "tau_p"]
    worst = max(rel)
    worst_run = next(r for r in ok if r["seed"] == worst[2])
    with_ci = [p["covered"] for _, _, p in estimates if p["covered"] is not None]
    wrong = [(n, r["seed"]) for r, n, p in estimates if p["confident_wrong"]]
    by_param: dict[str, int] = {}
    for n, _ in wrong:
        by_param[n] = by_param.get(n, 0) + 1
    summary.update({
        "worst_error": {"param": worst[1], "seed": worst[2],
                        "error": worst_run["params"][worst[1]]["error"]},
        "worst_tau_p_error_s": max(tau)[0] if tau else None,
        "coverage": float(np.mean(with_ci)) if with_ci else None,
        "estimates": len(estimates), "estimates_without_ci": len(estimates) - len(with_ci),
        "at_bound": sum(p["at_bound"] for _, _, p in estimates),
        "runs_with_warning": sum(bool(r["warnings"]) for r in ok),
        "confident_wrong": len(wrong), "confident_wrong_by_param": by_param,
        "confident_wrong_runs": sorted({s for _, s in wrong}),
        "median_identify_wall_s": float(np.median([r["identify_wall_s"] for r in ok])),
        "median_fit_valid": {o: float(np.median([r["fit_valid"][o] for r in ok]))
                             for o in ok[0]["fit_valid"]},
        "solver_failures": sum(not r["solver"]["success"] for r in ok),
    })
    checked = [r["sensor_error"] for r in ok if r.get("sensor_error")]
    if checked:
        summary["sensor_check_worst"] = {
            key: max(abs(c[key]) for c in checked) for key in checked[0]}
    return summary


def _sensor_cell(summary: dict[str, Any]) -> str:
    worst = summary.get("sensor_check_worst")
    if not worst:
        return "–"
    labels = {"lag_s": lambda v: f"lag {1e3 * v:.1f} ms", "offset": lambda v: f"offset "
              f"{100 * v:.0f} %", "friction": lambda v: f"friction {100 * v:.0f} %"}
    return ", ".join(labels[k](v) for k, v in worst.items())


def markdown(report: dict[str, Any]) -> str:
    setup = report["setup"]
    lines = [
        "# Identification realism: default `identify` on logs with real-world defects", "",
        f"`python benchmarks/identify_realism.py --seeds {setup['seeds']} --tag "
        f"{setup['tag']}` — {setup['seeds']} seeds per case on `meander`, drivers "
        "paper:S1..S5 and paper:default in turn, identification P1→P2, validation P2→P3, "
        "40–90 km/h unless stated, motor noise 0.5 N·m, white sensor noise 0.5–1 % of each "
        "signal's RMS; the same base drives in every case. Cases and their parameters: "
        "the script's docstring.", "",
        "Columns: *worst error* — largest relative error over runs and parameters other "
        "than tau_p (seed in brackets); *worst tau_p* — largest absolute tau_p error; "
        "*coverage* — share of the free estimates whose 95 % CI contains the truth (in "
        "brackets: estimates reported without a CI); *warned* — runs with at least one "
        "warning; *confident wrong* — estimates more than 20 % off (tau_p 15 ms) with the "
        "truth outside the CI and no warning naming the parameter; *fit* — median "
        "validation NRMSE fit of delta_sw / gamma_d; *time* — median identify wall time; "
        "*sensor check* — worst error of the torque-channel check on the defect it "
        "measures (lag absolute, offset and friction relative).",
        "",
        "| case | defect | runs | refused | worst error | worst tau_p | coverage | warned "
        "| confident wrong | fit δ / Γ | time | sensor check |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for name, s in report["summary"].items():
        if not s["identified"]:
            lines.append(f"| {name} | {s['description']} | {s['runs']} | {s['refused']} | – "
                         "| – | – | – | – | – | – | – |")
            continue
        w = s["worst_error"]
        wrong = s["confident_wrong"]
        if wrong:
            detail = ", ".join(f"{n}×{k}" for n, k in sorted(
                s["confident_wrong_by_param"].items(), key=lambda item: -item[1]))
            wrong_text = f"**{wrong}** ({detail}; {len(s['confident_wrong_runs'])} runs)"
        else:
            wrong_text = "0"
        fit = s["median_fit_valid"]
        refused = s["refused"] + s["errors"]
        lines.append(
            f"| {name} | {s['description']} | {s['runs']} | {refused} | "
            f"{100 * w['error']:+.1f} % {w['param']} (s{w['seed']}) | "
            f"{1e3 * s['worst_tau_p_error_s']:.1f} ms | {s['coverage']:.2f} "
            f"({s['estimates_without_ci']}) | {s['runs_with_warning']} | {wrong_text} | "
            f"{fit.get('delta_sw', float('nan')):.1f} / {fit.get('gamma_d', float('nan')):.1f}"
            f" % | {s['median_identify_wall_s']:.1f} s | {_sensor_cell(s)} |")
    refusals = [(n, s["refusal_messages"]) for n, s in report["summary"].items()
                if s["refusal_messages"]]
    if refusals:
        lines += ["", "Refusals (the first message of each case):", ""]
        for name, messages in refusals:
            lines.append(f"* {name}, {len(messages)} run(s): `{messages[0]}`")
    versus = versus_clean(report)
    if versus:
        lines += ["", "Dropouts against the clean log of the same seed (the same drive "
                  "and noise): largest difference of an estimate over the seeds and "
                  "parameters (relative; tau_p absolute).", ""]
        for name, (rel, tau, count) in versus.items():
            lines.append(f"* {name}: {100 * rel:.2f} % (tau_p {1e3 * tau:.2f} ms) over "
                         f"{count} seeds")
    lines += ["", f"Total wall time {report['wall_s'] / 60:.1f} min.", ""]
    return "\n".join(lines)


def versus_clean(report: dict[str, Any]) -> dict[str, tuple[float, float, int]]:
    """Per dropout case: the largest relative difference of an estimate (tau_p apart)
    from the clean log's, the largest tau_p difference (s), and the seeds compared."""
    clean = {r["seed"]: r for r in report["runs"].get("clean", []) if r["status"] == "ok"}
    out = {}
    for name, runs in report["runs"].items():
        if not name.startswith("dropouts"):
            continue
        pairs = [(r, clean[r["seed"]]) for r in runs
                 if r["status"] == "ok" and r["seed"] in clean]
        if not pairs:
            continue
        rel = max(abs(r["params"][n]["value"] - c["params"][n]["value"])
                  / abs(c["params"][n]["value"]) for r, c in pairs for n in NAMES
                  if n != "tau_p")
        tau = max(abs(r["params"]["tau_p"]["value"] - c["params"]["tau_p"]["value"])
                  for r, c in pairs)
        out[name] = (rel, tau, len(pairs))
    return out


def _jsonable(value: Any) -> Any:
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_jsonable(v) for v in value]
    if isinstance(value, bool | np.bool_):
        return bool(value)
    if isinstance(value, int | np.integer):
        return int(value)
    if isinstance(value, float | np.floating):
        # Six significant digits: ample for comparing runs, and half the file size.
        return float(f"{value:.6g}") if math.isfinite(value) else None
    return value


def select(spec: str | None) -> list[Case]:
    """Cases named in ``spec`` (comma separated names or groups); all when None."""
    if not spec:
        return list(CASES)
    wanted = [w.strip() for w in spec.split(",") if w.strip()]
    chosen = [c for c in CASES if any(c.name == w or c.name.split("_")[0] == w
                                      for w in wanted)]
    unknown = [w for w in wanted if not any(c.name == w or c.name.split("_")[0] == w
                                            for c in CASES)]
    if unknown:
        raise SystemExit(f"unknown case(s): {', '.join(unknown)}; choose from "
                         f"{', '.join(c.name for c in CASES)}")
    return chosen


def main(argv: list[str] | None = None) -> dict[str, Any]:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=10, help="seeds per case (default 10)")
    parser.add_argument("--cases", help="comma-separated case names or groups (default all)")
    parser.add_argument("--tag", default="before", help="output suffix, e.g. before, after")
    parser.add_argument("--quick", action="store_true", help="2 seeds (a smoke run)")
    args = parser.parse_args(argv)
    seeds = 2 if args.quick else args.seeds
    cases = select(args.cases)
    track, vehicle = load_track(TRACK), load_vehicle()
    wall0 = time.perf_counter()
    runs: dict[str, list[dict[str, Any]]] = {c.name: [] for c in cases}
    total, done = seeds * len(cases), 0
    # Seeds outside, cases inside: each seed's drives are simulated once and dropped after.
    for seed in range(seeds):
        drive = Drive(seed, track, vehicle)
        for case in cases:
            run = run_one(case, drive, vehicle)
            runs[case.name].append(run)
            done += 1
            print(f"[{done}/{total} {time.perf_counter() - wall0:5.0f} s] {case.name} "
                  f"seed {seed} ({drive.driver}): {_short(run)} ({run['wall_s']:.1f} s)",
                  file=sys.stderr, flush=True)
    report = {
        "setup": {"track": TRACK, "identification": IDENT, "validation": VALID,
                  "speed": "65 + 25·sin(2πt/40) km/h unless stated",
                  "motor_noise_Nm": MOTOR_NOISE, "sensor_noise_rel_range": SENSOR_NOISE,
                  "drivers": [f"paper:{d}" for d in DRIVERS], "seeds": seeds,
                  "tag": args.tag, "wrong_threshold": {"relative": WRONG_REL,
                                                       "tau_p_s": WRONG_TAU},
                  "identify_options": "defaults (init paper:default, outputs both)"},
        "cases": {c.name: {"description": c.description, "fix": list(c.fix),
                           "read_log_max_gap": c.max_gap} for c in cases},
        "summary": {c.name: summarise(c, runs[c.name]) for c in cases},
        "runs": runs,
    }
    report["wall_s"] = time.perf_counter() - wall0
    stem = f"identify_realism_{args.tag}" + ("_partial" if args.quick or args.cases else "")
    RESULTS.mkdir(exist_ok=True)
    (RESULTS / f"{stem}.json").write_text(json.dumps(_jsonable(report), indent=1))
    (RESULTS / f"{stem}.md").write_text(markdown(report))
    print(f"wrote {RESULTS / stem}.json and .md in {report['wall_s']:.0f} s", file=sys.stderr)
    return report


if __name__ == "__main__":
    main()
