"""The round trip of ``prepare``: simulator -> what a car logs -> prepare -> identify.

Each driver drives `meander` from the start to 1300 m at 40–90 km/h (motor noise 0.5 N·m,
sensor noise 1 %); the simulator's log (with the model's visual angles, which no car
measures) is identified as it is — the complete log — and after turning it into what a
car logs and back:

- lanes: a 20 Hz lane camera (cubic fit of the centre line over 30 m, 60 ms latency,
  noise 2 cm, 1 mrad, 1e-5 1/m, 1e-7 1/m² on the coefficients), a gyro (noise 2 mrad/s),
  no aligning torque;
- pose: a 10 Hz GNSS pose (noise 0.1 m, 5 mrad; ``--position-sigma``, ``--heading-sigma``
  for another grade, e.g. an RTK GNSS/INS's 2 cm and 2 mrad) map-matched onto the track,
  the gyro, no aligning torque; prepared at its defaults, which estimate the fixes' noise and the
  gyro's from the log (the estimates are reported per run);
- pose on OpenDRIVE: a second drive, on esmini's curves.xodr (tests/data/opendrive: its
  first right-hand driving lane, spirals and arcs, 1150 m) to 10 m before its end, whose
  pose is map-matched onto the OpenDRIVE file itself; compared with identifying that
  drive's complete log.

With ``--pose-draws N`` each drive's pose is drawn N times (independent GNSS noise, the
same drive): the table shows the first draw, and a summary gives each route's gap over
all draws (median, range, share within 5 points), since one noise draw per drive says
little about how close a pose gets.

Identification on the first half, validation on the second (the defaults). Reported per
run: the worst relative error of the seven parameters other than tau_p, tau_p's absolute
error, and the confident wrong answers — an estimate more than 20 % off (tau_p more than
15 ms) whose 95 % interval excludes the truth while no warning (of identify or prepare)
names the parameter. Results to `results/prepare_roundtrip.md` and `.json`.

    nice python benchmarks/prepare_roundtrip.py              # 3 drivers x 2 seeds
    nice python benchmarks/prepare_roundtrip.py --seeds 2 --jobs 2   # the docs' table
    nice python benchmarks/prepare_roundtrip.py --seeds 1    # quicker look
    nice python benchmarks/prepare_roundtrip.py --jobs 3     # runs in parallel processes
    nice python benchmarks/prepare_roundtrip.py --seeds 2 --jobs 2 --pose-draws 8
    nice python benchmarks/prepare_roundtrip.py --seeds 2 --jobs 2 --pose-draws 8 \
        --position-sigma 0.02 --heading-sigma 0.002 --tag rtk   # an RTK GNSS/INS pose
"""

from __future__ import annotations

import argparse
import json
import time
import warnings
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np
from _smoke import reduced

from mpc_share.experiments import gnss_pose_log, lane_camera_log
from mpc_share.identification import identify
from mpc_share.logs import LogWarning
from mpc_share.params import DriverParams, load_driver, load_vehicle
from mpc_share.prepare import PrepareOptions, prepare_log
from mpc_share.road import load_track
from mpc_share.sim import simulate

RESULTS = Path(__file__).parent / "results"
OPENDRIVE_ROAD = Path(__file__).parents[1] / "tests" / "data" / "opendrive" / "curves.xodr"
DRIVERS = reduced(("paper:default", "paper:S1", "paper:S4"), ("paper:S1",))
NAMES = DriverParams.names()
S_END = reduced(1300.0, 800.0)
LANE_LATENCY = 0.06  # s
POSITION_SIGMA, HEADING_SIGMA = 0.1, 0.005  # m, rad
WRONG_SHARE, WRONG_TAU_P = 0.20, 0.015  # a "wrong" answer: 20 %, 15 ms
# Seeds of the car logs' noise: lanes seed + 1000, pose seed + 2000 (+ 100 per further
# draw, so that no two drives or draws share a noise sequence).
LANE_SEED, POSE_SEED, DRAW_STRIDE = 1000, 2000, 100
TARGET_POINTS = 5.0  # the acceptance gap to the complete log, points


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


def _prepared(raw: dict, options: PrepareOptions, road, vehicle, truth) -> dict:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", LogWarning)
        prepared = prepare_log(raw, options, road=road, vehicle=vehicle)
    out = assess(identify(prepared.log, vehicle), truth, prepared.report.warnings)
    out["latency_ms"] = (None if prepared.report.latency_s is None
                         else 1000 * prepared.report.latency_s)
    out["prepare_warnings"] = prepared.report.warnings
    report = prepared.report
    if report.position_sigma is not None:
        out["noise"] = {"position_sigma_m": report.position_sigma,
                        "heading_sigma_rad": report.heading_sigma,
                        "yaw_rate_noise": report.yaw_rate_noise,
                        "gyro_bias_rad_s": report.gyro_bias, "speed_scale": report.speed_scale}
    return out


def drive(track, vehicle, truth: DriverParams, seed: int) -> dict:
    """The simulator's complete log of one round-trip drive of ``track``."""
    return simulate(track, vehicle, truth, speed_profile, s_start=0.0,
                    s_end=min(S_END, track.length - 10.0), motor_noise=0.5,
                    measurement_noise=0.01, seed=seed).log


def pose_draw(log: dict, seed: int, draw: int,
              gnss: tuple[float, float] = (POSITION_SIGMA, HEADING_SIGMA)) -> dict:
    """Noise draw ``draw`` of the 10 Hz GNSS pose a car logs of the drive ``seed``."""
    return gnss_pose_log(log, rate=10.0, position_sigma=gnss[0], heading_sigma=gnss[1],
                         seed=seed + POSE_SEED + DRAW_STRIDE * draw)


def run(driver_name: str, seed: int, draws: int = 1,
        gnss: tuple[float, float] = (POSITION_SIGMA, HEADING_SIGMA)) -> dict:
    """One drive per road, identified complete and as a car logs it.

    ``draws`` GNSS noise draws of the same drive's pose: the first is ``pose``
    (``pose_xodr``), all of them (gap to the complete log, points) ``pose_draws``
    (``pose_xodr_draws``). ``gnss``: the fixes' position and heading noise (m, rad).
    """
    vehicle, truth = load_vehicle(), load_driver(driver_name)
    pose_options = PrepareOptions(source="pose")
    out = {"driver": driver_name, "seed": seed}
    for suffix, road in (("", "meander"), ("_xodr", str(OPENDRIVE_ROAD))):
        track = load_track(road)
        log = drive(track, vehicle, truth, seed)
        out["complete" + suffix] = assess(identify(log, vehicle), truth, [])
        base = out["complete" + suffix]["worst_percent"]
        cases = []
        for draw in range(draws):
            # Map-matched onto the road as a user gives it: the track, or the OpenDRIVE
            # file.
            cases.append(_prepared(pose_draw(log, seed, draw, gnss), pose_options, road,
                                   vehicle, truth))
        out["pose" + suffix] = cases[0]
        out["pose" + suffix + "_draws"] = [
            {"gap_points": case["worst_percent"] - base, "latency_ms": case["latency_ms"],
             "confident_wrong": case["confident_wrong"]} for case in cases]
        if not suffix:
            lanes = lane_camera_log(log, track, rate=20.0, latency=LANE_LATENCY,
                                    seed=seed + LANE_SEED)
            out["lanes"] = _prepared(lanes, PrepareOptions(), None, vehicle, truth)
    return out


PREPARED = ("lanes", "pose", "pose_xodr")
BASE = {"lanes": "complete", "pose": "complete", "pose_xodr": "complete_xodr"}


def _latency(case: dict) -> str:
    return "–" if case["latency_ms"] is None else f"{case['latency_ms']:.0f}"


def table(runs: list[dict]) -> str:
    lines = ["| driver | seed | complete: worst % | lanes: worst % (Δ) | pose: worst % (Δ) "
             "| OpenDRIVE complete: worst % | OpenDRIVE pose: worst % (Δ) "
             "| tau_p error ms (complete / lanes / pose / OpenDRIVE pose) "
             "| latency removed ms (lanes / pose / OpenDRIVE pose) | confident wrong |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for r in runs:
        wrong = sorted({f"{k}:{n}" for k in (*PREPARED, "complete", "complete_xodr")
                        for n in r[k]["confident_wrong"]})
        cells = [r["driver"], str(r["seed"]), f"{r['complete']['worst_percent']:.1f}"]
        for k in PREPARED:
            gap = r[k]["worst_percent"] - r[BASE[k]]["worst_percent"]
            if k == "pose_xodr":
                cells.append(f"{r['complete_xodr']['worst_percent']:.1f}")
            cells.append(f"{r[k]['worst_percent']:.1f} ({gap:+.1f})")
        cells.append(" / ".join(f"{r[k]['tau_p_error_ms']:+.1f}"
                                for k in ("complete", *PREPARED)))
        cells.append(" / ".join(_latency(r[k]) for k in PREPARED))
        cells.append(", ".join(wrong) or "none")
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def draw_summary(runs: list[dict], draws: int) -> list[str]:
    """Lines on each pose route's gap over every drive and GNSS noise draw."""
    lines = []
    for key, name in (("pose", "pose on meander"), ("pose_xodr", "pose on curves.xodr")):
        gaps = np.array([d["gap_points"] for r in runs for d in r[key + "_draws"]])
        wrong = sum(len(d["confident_wrong"]) for r in runs for d in r[key + "_draws"])
        removed = sum(d["latency_ms"] is not None for r in runs for d in r[key + "_draws"])
        lines.append(f"- {name}: gap median {np.median(gaps):+.1f} points, range "
                     f"{gaps.min():+.1f} to {gaps.max():+.1f}, within {TARGET_POINTS:g} points "
                     f"in {np.sum(gaps <= TARGET_POINTS)} of {gaps.size}; a latency removed "
                     f"in {removed} (the GNSS has none); confident wrong answers: {wrong}")
    return [f"GNSS noise draws: {draws} per drive ({len(runs)} drives), the gap to the "
            "complete log of the same drive:", "", *lines]


def _spread(values: list[float], scale: float, unit: str) -> str:
    return f"{scale * min(values):.3g}–{scale * max(values):.3g} {unit}"


def main() -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=2, help="seeds per driver")
    parser.add_argument("--jobs", type=int, default=1, help="parallel processes")
    parser.add_argument("--pose-draws", type=int, default=1,
                        help="GNSS noise draws of each drive's pose (the table shows the "
                             "first; with more, a summary of the gap over all of them)")
    parser.add_argument("--position-sigma", type=float, default=POSITION_SIGMA,
                        help="GNSS position noise, m (default %(default)s)")
    parser.add_argument("--heading-sigma", type=float, default=HEADING_SIGMA,
                        help="GNSS heading noise, rad (default %(default)s)")
    parser.add_argument("--tag", default="",
                        help="results to results/prepare_roundtrip_TAG.md and .json")
    args = parser.parse_args()
    if args.pose_draws < 1:
        parser.error("--pose-draws must be at least 1")
    if not (args.position_sigma > 0 and args.heading_sigma > 0):
        parser.error("--position-sigma and --heading-sigma must be > 0")
    gnss = (args.position_sigma, args.heading_sigma)
    stem = "prepare_roundtrip" + (f"_{args.tag}" if args.tag else "")
    RESULTS.mkdir(exist_ok=True)
    start = time.perf_counter()
    cases = [(driver, seed) for driver in DRIVERS for seed in range(1, args.seeds + 1)]
    with ProcessPoolExecutor(max_workers=max(1, args.jobs)) as pool:
        runs = list(pool.map(run, *zip(*cases, strict=True),
                             [args.pose_draws] * len(cases), [gnss] * len(cases)))
    gaps = {k: max(r[k]["worst_percent"] - r[BASE[k]]["worst_percent"] for r in runs)
            for k in PREPARED}
    worst_gap = max(gaps.values())
    wrong = sum(len(r[k]["confident_wrong"]) for r in runs for k in PREPARED)
    summary = {"runs": runs, "worst_gap_points": worst_gap, "gap_points": gaps,
               "confident_wrong": wrong, "pose_draws": args.pose_draws,
               "gnss": {"position_sigma_m": gnss[0], "heading_sigma_rad": gnss[1]},
               "wall_s": time.perf_counter() - start}
    (RESULTS / f"{stem}.json").write_text(json.dumps(summary, indent=2) + "\n")
    noise = [r[k]["noise"] for r in runs for k in ("pose", "pose_xodr")]
    command = f"nice python benchmarks/prepare_roundtrip.py --seeds {args.seeds}" + (
        f" --pose-draws {args.pose_draws}" if args.pose_draws > 1 else "") + (
        f" --position-sigma {gnss[0]:g} --heading-sigma {gnss[1]:g}"
        if gnss != (POSITION_SIGMA, HEADING_SIGMA) else "") + (
        f" --tag {args.tag}" if args.tag else "")
    report = ["# prepare round trip", "",
              f"`{command}` "
              f"({len(DRIVERS)} drivers × {args.seeds} seeds). Worst relative error of "
              "Kp, Kc, T_I, T_L, Kr, Kt, T_N; Δ against the complete log of the same drive.",
              "", table(runs), "",
              "Largest gap to the complete log: "
              + ", ".join(f"{k} {gaps[k]:+.1f}" for k in PREPARED)
              + f" points; confident wrong answers from prepared logs: {wrong}.", "",
              f"Pose noise estimated by prepare (true: {gnss[0]:g} m, {1000 * gnss[1]:g} mrad, "
              "gyro 2e-4 rad/s/√Hz): "
              "positions " + _spread([n["position_sigma_m"] for n in noise], 1.0, "m")
              + ", headings " + _spread([n["heading_sigma_rad"] for n in noise], 1000.0, "mrad")
              + ", yaw-rate process noise (with the model's) "
              + _spread([n["yaw_rate_noise"] for n in noise], 1e4, "× 1e-4 rad/s/√Hz") + "."]
    if args.pose_draws > 1:
        report += ["", *draw_summary(runs, args.pose_draws)]
    (RESULTS / f"{stem}.md").write_text("\n".join(report) + "\n")
    print("\n".join(report))
    return summary


if __name__ == "__main__":
    main()
