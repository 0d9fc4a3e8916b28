"""Closed-loop simulation speed: the compiled step, the whole command, new tracks.

Three measurements, each against a baseline measured in the same run:

1. ``meander`` (2.5 km, S1 at 60 km/h, 1 ms RK4 step): the whole in-process
   ``simulate()`` call, compiled against the same CasADi graph interpreted.
2. Tracks never seen before (written by this script with fresh random bends, so nothing
   about them can be cached), 1 km and 20 km at 60 km/h, ``paper:default``: the command
   users run, ``mpc-share simulate --track T.toml --driver paper:default --speed-kmh 60
   --out run.csv`` in a fresh process, and in process ``simulate()`` + ``write_log()`` on a
   freshly loaded track. The real-time factor *at the margin* is the extra simulated time
   over the extra wall time, 20 km against 1 km: start-up costs drop out, what grows
   with the road stays in (track tables, the step loop, metrics, the log written).
3. The compiled-function cache folder is listed before and after the new-track runs: it
   must be unchanged (no compilation, nothing written).

    python benchmarks/sim_speed.py            # prints tables, writes results/sim_speed.json
    python benchmarks/sim_speed.py --repeats 3 --phases
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import random
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from mpc_share.params import load_driver, load_vehicle
from mpc_share.road import load_track
from mpc_share.sim import simulate

RESULTS = Path(__file__).parent / "results"
SPEED_KMH = 60.0


def time_run(compiled: bool, repeats: int) -> tuple[float, float]:
    track, vehicle, driver = load_track("meander"), load_vehicle(), load_driver("paper:S1")
    simulate(track, vehicle, driver, 60 / 3.6, duration=2.0, compiled=compiled)  # build/warm
    walls, sim_s = [], 0.0
    for _ in range(repeats):
        t0 = time.perf_counter()
        result = simulate(track, vehicle, driver, 60 / 3.6, dt=1e-3, compiled=compiled)
        walls.append(time.perf_counter() - t0)
        sim_s = result.info["sim_s"]
    return statistics.median(walls), sim_s


def write_track(path: Path, length: float, seed: int) -> None:
    """A track of about ``length`` m: bends of radius 80–300 m between clothoids and
    straights, as a TOML file (docs/tracks.md)."""
    rng = random.Random(seed)
    lines = [f'name = "random_{int(length)}_{seed}"', "lane_width = 3.5", ""]

    def segment(kind: str, seg_length: float, **fields: float) -> None:
        lines.extend(["[[segment]]", f'kind = "{kind}"', f"length = {seg_length:.3f}"])
        lines.extend(f"{key} = {value:.6f}" for key, value in fields.items())
        lines.append("")

    segment("straight", 100.0)
    total = 100.0
    while total < length - 300.0:
        curvature = rng.choice((-1.0, 1.0)) / rng.uniform(80.0, 300.0)
        arc, straight = rng.uniform(60.0, 200.0), rng.uniform(30.0, 150.0)
        segment("clothoid", 40.0, curvature_start=0.0, curvature_end=curvature)
        segment("arc", arc, radius=1.0 / curvature)
        segment("clothoid", 40.0, curvature_start=curvature, curvature_end=0.0)
        segment("straight", straight)
        total += 80.0 + arc + straight
    segment("straight", max(length - total, 50.0))
    path.write_text("\n".join(lines))


def cache_listing(folder: Path) -> dict[str, tuple[int, int]]:
    """Name -> (size, mtime_ns) of every file in the compiled-function cache."""
    return {p.name: (p.stat().st_size, p.stat().st_mtime_ns)
            for p in sorted(folder.glob("*")) if p.is_file()} if folder.is_dir() else {}


def cli_run(track: Path, out: Path) -> tuple[float, float]:
    """Wall and CPU time (user + system, every thread) of one ``mpc-share simulate`` in
    a fresh process, s."""
    command = [sys.executable, "-m", "mpc_share.cli", "simulate", "--track", str(track),
               "--driver", "paper:default", "--speed-kmh", f"{SPEED_KMH:g}", "--out",
               str(out), "-q"]
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    subprocess.run(command, check=True)
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    return wall, (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)


def in_process_run(track_path: Path, out: Path) -> tuple[float, float, float, float]:
    """``(wall with the log written, wall of simulate() alone, simulated s, CPU s with
    the log written)`` on a freshly loaded track (its tables are computed in the call, as
    for a new track)."""
    from mpc_share.logs import write_log
    from mpc_share.params import read_toml
    from mpc_share.road import Track

    cpu0 = time.process_time()
    t0 = time.perf_counter()
    track = Track.from_dict(read_toml(track_path, "track"), source=str(track_path))
    result = simulate(track, load_vehicle(), load_driver("paper:default"), SPEED_KMH / 3.6)
    t1 = time.perf_counter()
    write_log(out, result.log)
    return (time.perf_counter() - t0, t1 - t0, result.info["sim_s"],
            time.process_time() - cpu0)


def margin(short: tuple[float, float], long: tuple[float, float]) -> float:
    """Real-time factor at the margin: extra simulated s over extra wall s."""
    return (long[1] - short[1]) / (long[0] - short[0])


def phases(track_path: Path, out: Path) -> dict[str, float]:
    """Where the command's time goes on one track, s: import, set-up, step loop,
    metrics, log writing (in process, as the command does it)."""
    started = time.perf_counter()
    code = ("import time; t=time.perf_counter(); import mpc_share.cli._simulate, "
            "mpc_share.sim, mpc_share.logs, mpc_share.params, mpc_share.road; "
            "print(time.perf_counter()-t)")
    imports = float(subprocess.run([sys.executable, "-c", code], check=True,
                                   capture_output=True, text=True).stdout)
    from mpc_share.logs import write_log
    from mpc_share.params import read_toml
    from mpc_share.road import Track
    from mpc_share.sim._geometry import track_data
    from mpc_share.sim._metrics import closed_loop_metrics

    t0 = time.perf_counter()
    track = Track.from_dict(read_toml(track_path, "track"), source=str(track_path))
    vehicle = load_vehicle()
    track_data(track)  # centre line and tangent-point tables
    t1 = time.perf_counter()
    result = simulate(track, vehicle, load_driver("paper:default"), SPEED_KMH / 3.6)
    t2 = time.perf_counter()
    closed_loop_metrics(result.log, track.lane_width, vehicle.width)
    t3 = time.perf_counter()
    write_log(out, result.log)
    t4 = time.perf_counter()
    del started
    return {"import": imports, "set-up (track tables)": t1 - t0,
            "step loop": result.info["wall_s"],
            "rest of simulate() (inputs, log arrays, metrics)": t2 - t1 - result.info["wall_s"],
            "metrics alone": t3 - t2, "log writing (CSV, at the end)": t4 - t3}


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=5, help="runs per case (median)")
    parser.add_argument("--phases", action="store_true", help="print where the time goes")
    args = parser.parse_args(argv)
    from mpc_share._compiled import cache_dir

    wall_c, sim_s = time_run(True, 7)
    wall_i, _ = time_run(False, 1)
    report: dict = {
        "track": "meander", "driver": "paper:S1", "speed_kmh": 60, "dt_s": 1e-3,
        "simulated_s": sim_s, "steps": int(round(sim_s / 1e-3)),
        "compiled": {"wall_s": wall_c, "realtime_factor": sim_s / wall_c},
        "interpreted_baseline": {"wall_s": wall_i, "realtime_factor": sim_s / wall_i},
        "speedup_vs_baseline": wall_i / wall_c,
        "cpu": platform.processor() or platform.machine(),
    }
    print(f"meander, S1 at 60 km/h, {sim_s:.1f} s simulated at dt = 1 ms "
          f"({report['steps']} RK4 steps)")
    print(f"{'implementation':<24}{'wall (s)':>10}{'x real time':>14}")
    print(f"{'compiled (this project)':<24}{wall_c:>10.3f}{sim_s / wall_c:>14.0f}")
    print(f"{'CasADi interpreter':<24}{wall_i:>10.3f}{sim_s / wall_i:>14.0f}")
    print(f"speed-up vs baseline: {wall_i / wall_c:.1f}x")

    cache = cache_dir()
    with tempfile.TemporaryDirectory() as tmp_text:
        tmp = Path(tmp_text)
        before = cache_listing(cache)
        runs: dict[str, dict[str, list[float]]] = {}
        seed = int.from_bytes(os.urandom(4), "little")
        for repeat in range(args.repeats):
            for length in (1000.0, 20000.0):
                # A new track every run: nothing about it can come from a cache.
                path = tmp / f"track_{int(length)}_{repeat}.toml"
                write_track(path, length, seed + repeat)
                cases = runs.setdefault(f"{int(length)}", {
                    "cli": [], "in_process": [], "simulate": [], "sim_s": [], "cli_cpu": [],
                    "in_process_cpu": []})
                wall, cpu = cli_run(path, tmp / "run.csv")
                cases["cli"].append(wall)
                cases["cli_cpu"].append(cpu)
                total, sim_only, simulated, cpu = in_process_run(path, tmp / "run_py.csv")
                cases["in_process"].append(total)
                cases["simulate"].append(sim_only)
                cases["sim_s"].append(simulated)
                cases["in_process_cpu"].append(cpu)
        after = cache_listing(cache)
        profile = phases(tmp / f"track_20000_{args.repeats - 1}.toml", tmp / "p.csv") \
            if args.phases else None
    med = {length: {key: statistics.median(values) for key, values in cases.items()}
           for length, cases in runs.items()}
    short, long = med["1000"], med["20000"]
    factors = {kind: margin((short[kind], short["sim_s"]), (long[kind], long["sim_s"]))
               for kind in ("cli", "in_process", "simulate", "cli_cpu", "in_process_cpu")}
    report["new_tracks"] = {
        "command": "mpc-share simulate --track T.toml --driver paper:default --speed-kmh 60 "
                   "--out run.csv", "repeats": args.repeats, "median": med,
        "margin_realtime_factor": factors,
        "cache_unchanged": before == after, "cache_files": len(after),
    }
    if profile is not None:
        report["phases_20km_s"] = profile
    print(f"\nnew tracks at {SPEED_KMH:g} km/h, paper:default, median of {args.repeats} "
          "(each run a track never seen before)")
    print(f"{'':<36}{'1 km':>10}{'20 km':>10}{'x real time at the margin':>28}")
    rows = (("mpc-share simulate ... --out run.csv", "cli"),
            ("in process: simulate() + write_log()", "in_process"),
            ("in process: simulate() alone", "simulate"))
    for label, key in rows:
        print(f"{label:<36}{short[key]:>9.2f}s{long[key]:>9.2f}s{factors[key]:>28.0f}")
    # CPU time does not grow when other jobs share the cores (wall time does): the
    # machine's own speed, whatever the load while measuring.
    for label, key in (("  same, CPU time (user + system)", "cli_cpu"),
                       ("  in process + write_log, CPU time", "in_process_cpu")):
        print(f"{label:<36}{short[key]:>9.2f}s{long[key]:>9.2f}s{factors[key]:>28.0f}")
    load = os.getloadavg()[0]
    report["load_average_1min"] = load
    print(f"load average while measuring: {load:.1f} on {os.cpu_count()} cores")
    print(f"simulated: {short['sim_s']:.1f} s and {long['sim_s']:.1f} s; compiled-function "
          f"cache {'unchanged' if before == after else 'CHANGED'} "
          f"({len(after)} files in {cache})")
    if profile is not None:
        print("\nwhere the time goes on 20 km (s):")
        for name, value in profile.items():
            print(f"  {name:<50}{value:>8.3f}")
    RESULTS.mkdir(exist_ok=True)
    (RESULTS / "sim_speed.json").write_text(json.dumps(report, indent=2))
    return report


if __name__ == "__main__":
    main()
