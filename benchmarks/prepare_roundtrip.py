"""The round trip of ``prepare``: simulator -> what a car logs -> prepare -> identify.

Each driver drives `meander` from the start to 1300 m at 40–90 km/h (motor noise 0.5 N·m,
sensor noise 1 %); the simulator's log (with the model's visual angles, which no car
measures) is identified as it is — the complete log — and after turning it into what a
car logs and back:

- lanes: a 20 Hz lane camera (cubic fit of the centre line over 30 m, 60 ms latency,
  noise 2 cm, 1 mrad, 1e-5 1/m, 1e-7 1/m² on the coefficients), a gyro (noise 2 mrad/s),
  no aligning torque;
- pose: a 10 Hz GNSS pose (noise 0.1 m, 5 mrad) map-matched onto the track, the gyro,
  no aligning torque.

Identification on the first half, validation on the second (the defaults). Reported per
run: the worst relative error of the seven parameters other than tau_p, tau_p's absolute
error, and the confident wrong answers — an estimate more than 20 % off (tau_p more than
15 ms) whose 95 % interval excludes the truth while no warning (of identify or prepare)
names the parameter. Results to `results/prepare_roundtrip.md` and `.json`.

    nice python benchmarks/prepare_roundtrip.py              # 3 drivers x 2 seeds
    nice python benchmarks/prepare_roundtrip.py --seeds 1    # quicker look
"""

from __future__ import annotations

import argparse
import json
import time
import warnings
from pathlib import Path

import numpy as np

from mpc_share.experiments import gnss_pose_log, lane_camera_log
from mpc_share.identification import identify
from mpc_share.logs import LogWarning
from mpc_share.params import DriverParams, load_driver, load_vehicle
from mpc_share.prepare import PrepareOptions, prepare_log
from mpc_share.road import load_track
from mpc_share.sim import simulate

RESULTS = Path(__file__).parent / "results"
DRIVERS = ("paper:default", "paper:S1", "paper:S4")
NAMES = DriverParams.names()
S_END = 1300.0
LANE_LATENCY = 0.06  # s
POSITION_SIGMA, HEADING_SIGMA = 0.1, 0.005  # m, rad
WRONG_SHARE, WRONG_TAU_P = 0.20, 0.015  # a "wrong" answer: 20 %, 15 ms


def speed_profile(t):
    """40–90 km/h with a 40 s period, m/s."""
    return (65.0 + 25.0 * np.sin(2.0 * np.pi * np.asarray(t) / 40.0)) / 3.6


def assess(result, truth: DriverParams, prepare_warnings: list[str]) -> dict:
    """Errors and confident wrong answers of one identification."""
    errors, wrong = {}, []
    messages = [w.message for w in result.warnings] + list(prepare_warnings)
    named = {name for w in result.warnings for name in (w.params or ())}
    for name in NAMES:
        estimate, true = result.params[name], getattr(truth, name)
        error = estimate.value - true if name == "tau_p" else (estimate.value - true) / true
        errors[name] = float(error)
        off = abs(error) > (WRONG_TAU_P if name == "tau_p" else WRONG_SHARE)
        interval = estimate.ci95
        excludes = interval is not None and not interval[0] <= true <= interval[1]
        warned = name in named or any(name in message for message in messages)
        if off and excludes and not warned:
            wrong.append(name)
    worst = max(abs(errors[name]) for name in NAMES if name != "tau_p")
    return {"errors": errors, "worst_percent": 100 * worst,
            "tau_p_error_ms": 1000 * errors["tau_p"], "confident_wrong": wrong,
            "warnings": [w.code for w in result.warnings]}


def run(driver_name: str, seed: int) -> dict:
    track, vehicle = load_track("meander"), load_vehicle()
    truth = load_driver(driver_name)
    log = simulate(track, vehicle, truth, speed_profile, s_start=0.0, s_end=S_END,
                   motor_noise=0.5, measurement_noise=0.01, seed=seed).log
    out = {"driver": driver_name, "seed": seed}
    out["complete"] = assess(identify(log, vehicle), truth, [])
    cases = {
        "lanes": (lane_camera_log(log, track, rate=20.0, latency=LANE_LATENCY, seed=seed + 1000),
                  PrepareOptions(), None),
        "pose": (gnss_pose_log(log, rate=10.0, position_sigma=POSITION_SIGMA,
                               heading_sigma=HEADING_SIGMA, seed=seed + 2000),
                 PrepareOptions(source="pose", position_sigma=POSITION_SIGMA,
                                heading_sigma=HEADING_SIGMA), track),
    }
    for name, (raw, options, road) in cases.items():
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", LogWarning)
            prepared = prepare_log(raw, options, road=road, vehicle=vehicle)
        result = identify(prepared.log, vehicle)
        out[name] = assess(result, truth, prepared.report.warnings)
        out[name]["latency_ms"] = (None if prepared.report.latency_s is None
                                   else 1000 * prepared.report.latency_s)
        out[name]["prepare_warnings"] = prepared.report.warnings
    return out


def table(runs: list[dict]) -> str:
    lines = ["| driver | seed | complete: worst % | lanes: worst % (Δ) | pose: worst % (Δ) "
             "| tau_p error ms (complete / lanes / pose) | lanes latency ms | "
             "confident wrong |",
             "|---|---|---|---|---|---|---|---|"]
    for r in runs:
        c, lanes, pose = r["complete"], r["lanes"], r["pose"]
        wrong = sorted({f"{k}:{n}" for k in ("complete", "lanes", "pose")
                        for n in r[k]["confident_wrong"]})
        latency = "–" if lanes["latency_ms"] is None else f"{lanes['latency_ms']:.0f}"
        lines.append(
            f"| {r['driver']} | {r['seed']} | {c['worst_percent']:.1f} | "
            f"{lanes['worst_percent']:.1f} ({lanes['worst_percent'] - c['worst_percent']:+.1f})"
            f" | {pose['worst_percent']:.1f} ({pose['worst_percent'] - c['worst_percent']:+.1f})"
            f" | {c['tau_p_error_ms']:+.1f} / {lanes['tau_p_error_ms']:+.1f} / "
            f"{pose['tau_p_error_ms']:+.1f} | {latency} | {', '.join(wrong) or 'none'} |")
    return "\n".join(lines)


def main() -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=2, help="seeds per driver")
    args = parser.parse_args()
    RESULTS.mkdir(exist_ok=True)
    start = time.perf_counter()
    runs = [run(driver, seed) for driver in DRIVERS for seed in range(1, args.seeds + 1)]
    worst_gap = max(r[k]["worst_percent"] - r["complete"]["worst_percent"]
                    for r in runs for k in ("lanes", "pose"))
    wrong = sum(len(r[k]["confident_wrong"]) for r in runs for k in ("lanes", "pose"))
    summary = {"runs": runs, "worst_gap_points": worst_gap, "confident_wrong": wrong,
               "wall_s": time.perf_counter() - start}
    (RESULTS / "prepare_roundtrip.json").write_text(json.dumps(summary, indent=2) + "\n")
    report = ["# prepare round trip", "",
              "`nice python benchmarks/prepare_roundtrip.py` "
              f"({len(DRIVERS)} drivers × {args.seeds} seeds). Worst relative error of "
              "Kp, Kc, T_I, T_L, Kr, Kt, T_N; Δ against the complete log of the same drive.",
              "", table(runs), "",
              f"Largest gap to the complete log: {worst_gap:+.1f} points; confident wrong "
              f"answers from prepared logs: {wrong}."]
    (RESULTS / "prepare_roundtrip.md").write_text("\n".join(report) + "\n")
    print("\n".join(report))
    return summary


if __name__ == "__main__":
    main()
