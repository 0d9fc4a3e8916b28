"""How the default driver keeps the lane of esmini's sample roads (tests/data/opendrive).

For each sample road with bends, ``mpc-share simulate --track ROAD.xodr`` as it runs with
nothing else given (the default driver and vehicle, the road's speed profile,
docs/tracks.md), then the same at constant speeds. Reported per road: the lane width,
the tightest radius of the lane centre, the speed driven, the largest lateral offset of
the centre of gravity against the lane's margin (half the lane less half the car), where
it happens, the time outside the margin, and the distance from the last position to
the lane's end. Results to `results/opendrive_lanes.md` and `.json`.

    nice python benchmarks/opendrive_lanes.py
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import numpy as np

import mpc_share
from mpc_share.params import load_human, load_vehicle
from mpc_share.road import load_track
from mpc_share.sim import default_speed, lane_half_margin, simulate, speed_text

sys.path.insert(0, str(Path(__file__).resolve().parent))  # the sibling module, from anywhere
from _smoke import reduced  # noqa: E402  # isort: skip  (a sibling script)

RESULTS = Path(__file__).parent / "results"
# The repository's sample roads (found from the package: the checks run a copy of this
# folder elsewhere).
DATA = Path(mpc_share.__file__).resolve().parents[1] / "tests" / "data" / "opendrive"
ROADS = reduced(("curves.xodr", "velodrome.xodr", "tunnels.xodr", "jolengatan.xodr"),
                ("curves.xodr",))
CONSTANT_KMH = reduced((30, 40, 50, 60), (60,))


def _run(track, speed) -> dict:
    vehicle = load_vehicle()
    result = simulate(track, vehicle, load_human("paper:default"), speed)
    log = result.log
    worst = int(np.argmax(np.abs(log["y_cg"])))
    x, y, _, _ = (float(a) for a in track.evaluate(track.length))
    return {"speed": speed_text(speed),
            "max_abs_y": result.metrics["max_abs_y"],
            "margin": lane_half_margin(track.lane_width, vehicle.width),
            "at_s": float(log["s"][worst]),
            "lane_exit_s": result.metrics["lane_exit_s"],
            "end_distance": float(np.hypot(log["x"][-1] - x, log["y"][-1] - y)),
            "completed": bool(result.info["completed"])}


def main() -> None:
    started = time.process_time()
    rows = []
    for name in ROADS:
        track = load_track(DATA / name)
        s = np.arange(0.0, track.length, 0.5)
        radius = 1 / float(np.max(np.abs(track.curvature(s))))
        row = {"road": name, "lane_width": track.lane_width, "tightest_radius": radius,
               "default": _run(track, default_speed(track)),
               "constant": {kmh: _run(track, kmh / 3.6)["max_abs_y"] for kmh in CONSTANT_KMH}}
        rows.append(row)
        d = row["default"]
        print(f"{name}: {d['speed']}, max |y_cg| {d['max_abs_y']:.3f} m of "
              f"{d['margin']:.3f} m, outside {d['lane_exit_s']:.2f} s, end "
              f"{d['end_distance']:.2f} m", flush=True)
    lines = [
        "# The default driver in esmini's sample lanes",
        "",
        "`mpc-share simulate --track ROAD.xodr` (paper:default, the default vehicle 1.8 m "
        "wide, the road's speed profile), then the same road at constant speeds. "
        "`margin` = (lane width − car width)/2: the largest |y_cg| inside the lane.",
        "",
        "| road | lane m | tightest radius m | speed | max abs y_cg m (at s m) | margin m "
        "| outside s | end distance m | " + " | ".join(f"{k} km/h" for k in CONSTANT_KMH)
        + " |",
        "|---" * (8 + len(CONSTANT_KMH)) + "|",
    ]
    for row in rows:
        d = row["default"]
        lines.append(
            f"| `{row['road']}` | {row['lane_width']:.2f} | {row['tightest_radius']:.0f} | "
            f"{d['speed']} | {d['max_abs_y']:.3f} ({d['at_s']:.0f}) | {d['margin']:.3f} | "
            f"{d['lane_exit_s']:.2f} | {d['end_distance']:.2f} | "
            + " | ".join(f"{row['constant'][k]:.3f}" for k in CONSTANT_KMH) + " |")
    lines += ["", f"Process CPU time: {time.process_time() - started:.0f} s."]
    RESULTS.mkdir(exist_ok=True)
    (RESULTS / "opendrive_lanes.md").write_text("\n".join(lines) + "\n")
    (RESULTS / "opendrive_lanes.json").write_text(json.dumps(rows, indent=1) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
