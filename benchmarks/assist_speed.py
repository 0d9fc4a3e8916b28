"""Assisted simulation speed: the controller step in generated C against the Python step.

``mpc-share simulate --track T.toml --driver paper:default --speed-kmh 60 --assist
mpc-partner --mpc-backend c|python --out run.csv`` in a fresh process on tracks never seen
before (fresh random bends, :func:`sim_speed.write_track`), 1 km and 5 km; the real-time
factor *at the margin* is the extra simulated time over the extra wall (and CPU) time, 5
km against 1 km of the same repeat (the median over the repeats), so that start-up costs
(imports, the QP set-up, loading the cached C library) drop out and what grows with the
road stays in (the step loop, the controller steps, the log written). The unassisted
command is measured in the same run as the reference. Wall time grows with the load of a
shared machine, CPU time much less: both are reported, with the load average.

The C library is compiled (once, into the cache) before the timed runs.

Per control period, in one process (steadier than fresh processes): the command's
``main`` in-process, warm, on a 1 km and a 5 km road alternated seven times, the minimum
time of each (the road's tables are then cached, so they drop out), for the C step in the
simulator's native loop, the same C step called from the Python loop (its native step
withheld), and no assist.

    python benchmarks/assist_speed.py                 # writes results/assist_speed.json
    python benchmarks/assist_speed.py --repeats 3
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))
from _smoke import reduced  # noqa: E402
from sim_speed import SPEED_KMH, margin, write_track  # noqa: E402

RESULTS = Path(__file__).parent / "results"
LENGTHS = reduced((1000.0, 5000.0), (400.0, 800.0))
CASES = {"c": ("--assist", "mpc-partner", "--mpc-backend", "c"),
         "python": ("--assist", "mpc-partner", "--mpc-backend", "python"),
         "none": ()}


def cli_run(track: Path, out: Path, extra: tuple[str, ...]) -> tuple[float, float, dict]:
    """Wall and CPU time (user + system, s) of one ``mpc-share simulate`` in a fresh
    process, and its JSON summary."""
    command = [sys.executable, "-m", "mpc_share.cli", "simulate", "--track", str(track),
               "--driver", "paper:default", "--speed-kmh", f"{SPEED_KMH:g}", *extra,
               "--out", str(out), "--json"]
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    # As a user runs it: Python keeps the compiled bytecode of the modules (a set-up that
    # turns that off compiles every module again in every fresh process).
    env = {k: v for k, v in os.environ.items() if k != "PYTHONDONTWRITEBYTECODE"}
    done = subprocess.run(command, check=True, capture_output=True, text=True, env=env)
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    summary = json.loads(done.stdout)
    if extra and summary.get("controller_step") is None:
        raise RuntimeError("an assisted run without its controller_step line")
    return wall, (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime), \
        summary


IN_PROCESS_ROUNDS = 7
PERIOD_S = 0.04  # the default control period


def in_process(tmp: Path, seed: int) -> dict[str, dict[str, float]]:
    """µs of wall time per control period at the margin and × real time, in-process."""
    import contextlib
    import io

    from mpc_share.cli import main as cli_main
    from mpc_share.mpc import SharedControlMPC

    paths = {}
    for length in LENGTHS:
        paths[length] = tmp / f"in_process_{int(length)}.toml"
        write_track(paths[length], length, seed)
    cases = {"c": CASES["c"], "c_python_loop": CASES["c"], "none": ()}
    native_step = SharedControlMPC.native_step
    result = {}
    for case, extra in cases.items():
        best = {length: math.inf for length in LENGTHS}
        sim_s = {}
        if case == "c_python_loop":
            SharedControlMPC.native_step = lambda self: None  # the Python loop
        try:
            for _ in range(IN_PROCESS_ROUNDS):
                for length in LENGTHS:
                    out = io.StringIO()
                    t0 = time.perf_counter()
                    with contextlib.redirect_stdout(out), contextlib.suppress(SystemExit):
                        cli_main(["simulate", "--track", str(paths[length]), "--driver",
                                  "paper:default", "--speed-kmh", f"{SPEED_KMH:g}", *extra,
                                  "--out", str(tmp / "in_process.csv"), "--json"])
                    best[length] = min(best[length], time.perf_counter() - t0)
                    sim_s[length] = json.loads(out.getvalue())["duration_s"]
        finally:
            SharedControlMPC.native_step = native_step
        short, long = LENGTHS
        extra_s = best[long] - best[short]
        periods = (sim_s[long] - sim_s[short]) / PERIOD_S
        result[case] = {"us_per_period": 1e6 * extra_s / periods,
                        "realtime_factor": (sim_s[long] - sim_s[short]) / extra_s}
    return result


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=2, help="runs per case (median)")
    args = parser.parse_args(argv)
    load_start = os.getloadavg()[0]
    runs: dict[str, dict[str, dict[str, list[float]]]] = {}
    steps: dict[str, str] = {}
    with tempfile.TemporaryDirectory() as tmp_text:
        tmp = Path(tmp_text)
        warm = tmp / "warm.toml"
        write_track(warm, 1000.0, 1)
        cli_run(warm, tmp / "warm.csv", CASES["c"])  # compiles the C step once if needed
        seed = int.from_bytes(os.urandom(4), "little")
        for repeat in range(args.repeats):
            paths = {}
            for length in LENGTHS:
                paths[length] = tmp / f"track_{int(length)}_{repeat}.toml"
                write_track(paths[length], length, seed + repeat)  # a new road every repeat
            for case, extra in CASES.items():
                # The two roads of a pair back to back, in alternating order: the machine's
                # speed drifts (other tenants, clock), and a pair must see the same one.
                for length in LENGTHS[::1 if repeat % 2 == 0 else -1]:
                    wall, cpu, summary = cli_run(paths[length], tmp / "run.csv", extra)
                    cell = runs.setdefault(case, {}).setdefault(
                        f"{int(length)}", {"wall": [], "cpu": [], "sim_s": []})
                    cell["wall"].append(wall)
                    cell["cpu"].append(cpu)
                    cell["sim_s"].append(summary["duration_s"])
                    if extra:
                        steps[case] = summary["controller_step"]
        warm = in_process(tmp, seed + args.repeats)
    load_end = os.getloadavg()[0]
    med = {case: {length: {k: statistics.median(v) for k, v in cell.items()}
                  for length, cell in by_length.items()} for case, by_length in runs.items()}
    # Each repeat pairs its two roads, run back to back: the median of the paired extra
    # times is less moved by a load that drifts over the run than the medians' difference.
    factors = {}
    for case, by_length in runs.items():
        short, long = (by_length[f"{int(length)}"] for length in LENGTHS)
        factors[case] = {kind: statistics.median(
            margin((a, a_sim), (b, b_sim)) for a, a_sim, b, b_sim in
            zip(short[kind], short["sim_s"], long[kind], long["sim_s"], strict=True))
            for kind in ("wall", "cpu")}
    report = {
        "command": "mpc-share simulate --track T.toml --driver paper:default --speed-kmh 60 "
                   "--assist mpc-partner --mpc-backend c|python --out run.csv",
        "lengths_m": list(LENGTHS), "repeats": args.repeats, "median": med, "runs": runs,
        "margin_realtime_factor": factors, "controller_step": steps,
        "c_over_python": {kind: factors["c"][kind] / factors["python"][kind]
                          for kind in ("wall", "cpu")},
        "in_process": warm,
        "load_average_1min": [load_start, load_end], "cores": os.cpu_count(),
        "cpu": platform.processor() or platform.machine(),
    }
    print(f"new tracks at {SPEED_KMH:g} km/h, paper:default, fresh process, log written; "
          f"median of {args.repeats}")
    print(f"{'case':<26}{f'{LENGTHS[0]:g} m wall':>13}{f'{LENGTHS[1]:g} m wall':>13}"
          f"{'x real time at the margin':>27}"
          f"{'(CPU time)':>12}")
    labels = {"c": "mpc-partner, C step", "python": "mpc-partner, Python step",
              "none": "no assist"}
    for case, label in labels.items():
        short, long = (med[case][f"{int(length)}"] for length in LENGTHS)
        print(f"{label:<26}{short['wall']:>12.2f}s{long['wall']:>12.2f}s"
              f"{factors[case]['wall']:>27.0f}{factors[case]['cpu']:>12.0f}")
    print(f"C step / Python step: {report['c_over_python']['wall']:.1f}x (wall), "
          f"{report['c_over_python']['cpu']:.1f}x (CPU)")
    print("in one process, warm, per 40 ms control period at the margin:")
    for case, label in (("c", "C step, native loop"), ("c_python_loop", "C step, Python loop"),
                        ("none", "no assist")):
        print(f"  {label:<24}{warm[case]['us_per_period']:>7.1f} us"
              f"{warm[case]['realtime_factor']:>8.0f}x real time")
    print(f"load average: {load_start:.1f} at the start, {load_end:.1f} at the end, on "
          f"{os.cpu_count()} cores")
    RESULTS.mkdir(exist_ok=True)
    (RESULTS / "assist_speed.json").write_text(json.dumps(report, indent=2) + "\n")
    return report


if __name__ == "__main__":
    main()
