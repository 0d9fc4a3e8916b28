"""How far a lateral offset error of a prepared pose moves the identified driver.

    python benchmarks/pose_offset_sensitivity.py [--driver paper:S1] [--seed 1]
        [--draw 0] [--shifts -2,-1,-0.5,0,0.5,1,2] [--roads meander,curves.xodr]

A GNSS pose measures the car's offset from its lane centre only through the fixes; the
gyro and the heading measure its derivatives. Averaged over a drive, the smoothed offset
keeps the fixes' own averaged error, a few millimetres at 0.1 m and 10 Hz. This script
takes one drive of the round trip (``prepare_roundtrip.py``: the same drive, the same
GNSS noise draw), prepares its pose, and identifies it again with the whole prepared
offset shifted by each of ``--shifts`` (cm), the near and far angles recomputed from the
shifted offset on the road (``mpc_share.prepare.road_angles``). It reports, per shift,
the worst relative error of the seven parameters other than tau_p, the error of Kc, and
the fit of the driver torque and of the steering angle on the identification range; and
the prepared offset's actual mean error over the identification range (known here from
the simulator). Results to ``results/pose_offset_sensitivity.md`` and ``.json``.
"""

from __future__ import annotations

import argparse
import json
import time
import warnings

import numpy as np
from _smoke import reduced
from prepare_roundtrip import (
    HEADING_SIGMA,
    OPENDRIVE_ROAD,
    POSITION_SIGMA,
    RESULTS,
    assess,
    drive,
    pose_draw,
)

from mpc_share.identification import identify
from mpc_share.logs import LogWarning
from mpc_share.params import load_driver, load_vehicle
from mpc_share.prepare import PrepareOptions, prepare_log, road_angles
from mpc_share.road import load_track

ROADS = {"meander": "meander", "curves.xodr": str(OPENDRIVE_ROAD)}
SHIFTS_CM = reduced((-2.0, -1.0, -0.5, 0.0, 0.5, 1.0, 2.0), (0.0, 1.0))


def scan(driver: str, seed: int, draw: int, road_name: str, shifts_cm: list[float]) -> dict:
    """One drive on ``road_name``: its prepared pose identified at each offset shift."""
    vehicle, truth = load_vehicle(), load_driver(driver)
    road = ROADS[road_name]
    track = load_track(road)
    log = drive(track, vehicle, truth, seed)
    complete = assess(identify(log, vehicle), truth, [])
    pose = pose_draw(log, seed, draw)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", LogWarning)
        prepared = prepare_log(pose, PrepareOptions(source="pose"), road=road,
                               vehicle=vehicle).log
    t = prepared["t"]
    # The identification range is the first half (identify's default).
    first_half = t < t[0] + 0.5 * (t[-1] - t[0])
    error = prepared["y_cg"] - np.interp(t, log["t"], log["y_cg"])
    rows = []
    for shift in shifts_cm:
        shifted = dict(prepared)
        shifted["y_cg"] = prepared["y_cg"] + shift / 100.0
        shifted["theta_near"], shifted["theta_far"] = road_angles(
            track, prepared["s"], shifted["y_cg"], prepared["psi_l"], vehicle.l_s)
        result = identify(shifted, vehicle)
        assessed = assess(result, truth, [])
        fit = result.fit["identification"]
        rows.append({"shift_cm": shift, "worst_percent": assessed["worst_percent"],
                     "Kc_percent": 100 * assessed["errors"]["Kc"],
                     "Kp_percent": 100 * assessed["errors"]["Kp"],
                     "fit_gamma_d": fit["gamma_d"]["fit_percent"],
                     "fit_delta_sw": fit["delta_sw"]["fit_percent"],
                     "confident_wrong": assessed["confident_wrong"]})
        print(f"{road_name} shift {shift:+.2f} cm: worst {assessed['worst_percent']:.1f} %",
              flush=True)
    return {"road": road_name, "complete_worst_percent": complete["worst_percent"],
            "mean_offset_error_cm": 100 * float(np.nanmean(error[first_half])),
            "rms_offset_error_cm": 100 * float(np.sqrt(np.nanmean(error[first_half] ** 2))),
            "shifts": rows}


def markdown(cases: list[dict], args: argparse.Namespace, wall: float) -> str:
    lines = ["# A lateral offset error of a prepared pose, and the identified driver", "",
             f"Produced by `python benchmarks/pose_offset_sensitivity.py --driver "
             f"{args.driver} --seed {args.seed} --draw {args.draw}`: the round trip's drive "
             f"of `{args.driver}` (seed {args.seed}), its GNSS pose ({POSITION_SIGMA:g} m, "
             f"{1000 * HEADING_SIGMA:g} mrad, 10 Hz; noise draw {args.draw}) prepared at the "
             "defaults, then identified with the whole prepared offset `y_cg` shifted by "
             "each amount (the near and far angles recomputed on the road). Worst: the "
             "largest relative error of Kp, Kc, T_I, T_L, Kr, Kt, T_N; fits: NRMSE % of "
             "the driver torque / the steering angle on the identification range.", ""]
    for case in cases:
        best = min(case["shifts"], key=lambda r: r["worst_percent"])
        lines += [f"## {case['road']}", "",
                  f"Complete log: worst {case['complete_worst_percent']:.1f} %. The prepared "
                  f"offset's error over the identification range: mean "
                  f"{case['mean_offset_error_cm']:+.2f} cm, rms "
                  f"{case['rms_offset_error_cm']:.2f} cm. Smallest worst error at a shift of "
                  f"{best['shift_cm']:+.2f} cm ({best['worst_percent']:.1f} %).", "",
                  "| shift [cm] | worst [%] | Kc error [%] | Kp error [%] | fit gamma_d / "
                  "delta_sw [%] | confident wrong |", "|---:|---:|---:|---:|---|---|"]
        for r in case["shifts"]:
            lines.append(f"| {r['shift_cm']:+.2f} | {r['worst_percent']:.1f} | "
                         f"{r['Kc_percent']:+.1f} | {r['Kp_percent']:+.1f} | "
                         f"{r['fit_gamma_d']:.2f} / {r['fit_delta_sw']:.2f} | "
                         f"{', '.join(r['confident_wrong']) or 'none'} |")
        lines.append("")
    lines.append(f"Wall time {wall:.0f} s.")
    return "\n".join(lines) + "\n"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--driver", default="paper:S1")
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--draw", type=int, default=0, help="GNSS noise draw of the drive")
    parser.add_argument("--shifts", default=",".join(f"{s:g}" for s in SHIFTS_CM),
                        help="offset shifts, cm (comma-separated)")
    parser.add_argument("--roads", default=",".join(ROADS))
    parser.add_argument("--tag", default="", help="results to ..._TAG.md and .json")
    args = parser.parse_args()
    try:
        shifts = [float(s) for s in args.shifts.split(",")]
    except ValueError:
        parser.error(f"--shifts takes numbers in cm, got {args.shifts!r}")
    roads = args.roads.split(",")
    unknown = [r for r in roads if r not in ROADS]
    if unknown:
        parser.error(f"--roads: unknown {', '.join(unknown)} (choose from {', '.join(ROADS)})")
    started = time.perf_counter()
    cases = [scan(args.driver, args.seed, args.draw, road, shifts) for road in roads]
    wall = time.perf_counter() - started
    stem = "pose_offset_sensitivity" + (f"_{args.tag}" if args.tag else "")
    out = RESULTS / f"{stem}.md"
    out.write_text(markdown(cases, args, wall))
    out.with_suffix(".json").write_text(json.dumps(
        {"driver": args.driver, "seed": args.seed, "draw": args.draw, "cases": cases,
         "wall_s": wall}, indent=1))
    print(f"written {out}")


if __name__ == "__main__":
    main()
