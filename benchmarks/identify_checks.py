"""The identification checks on the package simulator's logs with defects applied after
the simulation: how often a clean log warns, what each defect gives, how long a run takes.

Logs: 120 s at 100 Hz on `meander`, 40–90 km/h, motor noise 0.5 N·m, sensor noise 0.5 %,
paper drivers S1, S3, S5 with tau_p set to 50, 80 and 30 ms (the paper's are 0, where a
delay cannot be pulled lower). Defects (`--defects`):

* `clean` — none;
* `spikes_gamma_d`, `spikes_theta_far` — 8 spikes of 3 samples, 8 channel standard
  deviations;
* `clip` — gamma_d clipped at 60 % of its largest magnitude;
* `hold` — both visual angles held over 4 samples (a 25 Hz camera);
* `lag2` — the logged driver torque through a further 60 ms first-order lag (dynamics
  unlike the model's, the sensor check off so that it is not taken for a sensor lag);
* `flip` — gamma_d with the wrong sign (must be refused: LogError);
* `degrees` — theta_near in degrees (must be refused).

A parameter is *confident wrong* when its estimate is more than 20 % off (tau_p: 15 ms),
its 95 % interval excludes the truth and no warning names it.

    python benchmarks/identify_checks.py --seeds 2      # writes results/identify_checks.*
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np
from scipy.signal import lfilter

from mpc_share.identification import identify
from mpc_share.logs import LogError
from mpc_share.params import load_driver, load_vehicle
from mpc_share.road import load_track
from mpc_share.sim import simulate

sys.path.insert(0, str(Path(__file__).resolve().parent))  # the sibling module, from anywhere
from _smoke import reduced  # noqa: E402  # isort: skip  (a sibling script)

RESULTS = Path(__file__).parent / "results"
DRIVERS = {"S1": 0.05, "S3": 0.03, "S5": 0.08}
REFUSED = ("flip", "degrees")


def _speed(t):
    return (65.0 + 25.0 * np.sin(2 * np.pi * np.asarray(t) / 40.0)) / 3.6


def _spikes(log, column, rng):
    x = log[column].copy()
    for k in rng.integers(200, x.size - 10, 8):
        x[k:k + 3] += rng.choice([-1.0, 1.0]) * 8.0 * np.std(log[column])
    return {**log, column: x}


def _lagged(log, time_constant=0.06):
    a = np.exp(-0.01 / time_constant)
    g = log["gamma_d"]
    return {**log, "gamma_d": lfilter([1 - a], [1, -a], g - g[0]) + g[0]}


def _held(log, every=4):
    index = (np.arange(log["t"].size) // every) * every
    return {**log, "theta_near": log["theta_near"][index],
            "theta_far": log["theta_far"][index]}


def _clipped(log, share=0.6):
    limit = share * np.max(np.abs(log["gamma_d"]))
    return {**log, "gamma_d": np.clip(log["gamma_d"], -limit, limit)}


DEFECTS = {
    "clean": lambda log, rng: log,
    "spikes_gamma_d": lambda log, rng: _spikes(log, "gamma_d", rng),
    "spikes_theta_far": lambda log, rng: _spikes(log, "theta_far", rng),
    "clip": lambda log, rng: _clipped(log),
    "hold": lambda log, rng: _held(log),
    "lag2": lambda log, rng: _lagged(log),
    "flip": lambda log, rng: {**log, "gamma_d": -log["gamma_d"]},
    "degrees": lambda log, rng: {**log, "theta_near": np.degrees(log["theta_near"])},
}


def score(result, truth) -> list[str]:
    """The confident wrong parameters of a result."""
    warned = {p for w in result.warnings for p in w.params}
    wrong = []
    for name, est in result.params.items():
        true = getattr(truth, name)
        off = abs(est.value - true) > (0.015 if name == "tau_p" else 0.2 * abs(true))
        lo, hi = est.ci95 if est.ci95 is not None else (-np.inf, np.inf)
        if off and not lo <= true <= hi and name not in warned:
            wrong.append(name)
    return wrong


def run(defect: str, driver: str, seed: int) -> dict:
    truth = load_driver(f"paper:{driver}").replace(tau_p=DRIVERS[driver])
    track = load_track("meander")
    log = simulate(track, load_vehicle(), truth, _speed, duration=120.0,
                   s_start=track.marker("P1"), motor_noise=0.5, measurement_noise=0.005,
                   seed=1000 * seed + list(DRIVERS).index(driver)).log
    log = {k: np.asarray(v, dtype=float) for k, v in log.items()}
    log = DEFECTS[defect](log, np.random.default_rng(seed))
    options = {"sensor_check": False} if defect == "lag2" else {}
    wall, cpu = time.perf_counter(), time.process_time()
    record = {"defect": defect, "driver": driver, "seed": seed}
    try:
        result = identify(log, load_vehicle(), **options)
    except LogError as exc:
        record.update(refused=str(exc))
    else:
        inside = [getattr(truth, n) >= e.ci95[0] and getattr(truth, n) <= e.ci95[1]
                  for n, e in result.params.items() if e.ci95 is not None]
        adequacy = result.data["adequacy"]
        windows, dynamics = adequacy["windows"], adequacy.get("dynamics")
        record.update(dynamics=dynamics, refused=None, warnings=[w.code for w in result.warnings],
                      confident_wrong=score(result, truth), covered=int(sum(inside)),
                      intervals=len(inside),
                      window_ratio=None if windows is None else windows["ratio"],
                      xcorr_min_p=min(c["p_value"] for c in adequacy["input_correlation"]))
    record.update(wall_s=round(time.perf_counter() - wall, 2),
                  cpu_s=round(time.process_time() - cpu, 2))
    return record


def table(records: list[dict]) -> str:
    lines = ["| defect | runs | refused | with a warning | confident wrong runs | "
             "intervals holding the truth | CPU s (max) |", "|---|---|---|---|---|---|---|"]
    for defect in DEFECTS:
        sub = [r for r in records if r["defect"] == defect]
        if not sub:
            continue
        fitted = [r for r in sub if r["refused"] is None]
        covered = sum(r["covered"] for r in fitted)
        intervals = sum(r["intervals"] for r in fitted)
        lines.append(
            f"| {defect} | {len(sub)} | {len(sub) - len(fitted)} | "
            f"{sum(1 for r in fitted if r['warnings'])} | "
            f"{sum(1 for r in fitted if r['confident_wrong'])} | "
            f"{covered}/{intervals} | {max(r['cpu_s'] for r in sub):.1f} |")
    return "\n".join(lines)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seeds", type=int, default=2)
    ap.add_argument("--defects", default=",".join(DEFECTS))
    ap.add_argument("--tag", default="", help="suffix of the result files")
    args = ap.parse_args()
    seeds = range(reduced(args.seeds, 1))
    defects = args.defects.split(",")
    records = []
    for defect in defects:
        for driver in reduced(list(DRIVERS), ["S1"]):
            for seed in seeds:
                records.append(run(defect, driver, seed))
                print(json.dumps(records[-1]), flush=True)
    RESULTS.mkdir(exist_ok=True)
    load = os.getloadavg()[0]
    name = "identify_checks" + (f"_{args.tag}" if args.tag else "")
    command = " ".join(["python benchmarks/identify_checks.py", *sys.argv[1:]])
    ratios = {}
    for r in records:
        for param, value in (r.get("window_ratio") or {}).items():
            ratios[param] = max(ratios.get(param, 0.0), value)
    (RESULTS / f"{name}.json").write_text(json.dumps(records, indent=1) + "\n")
    (RESULTS / f"{name}.md").write_text(
        "# Identification checks on the package simulator's logs\n\n"
        f"`{command}` (load average at the end {load:.1f} on 2 cores)\n\n"
        + table(records) + "\n\nLargest window spread ratio per parameter: "
        + ", ".join(f"{k} {v:.2f}" for k, v in ratios.items()) + "\n")
    print(table(records))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
