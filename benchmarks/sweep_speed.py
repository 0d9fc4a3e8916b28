"""A sweep over a driver population: --jobs 1 vs --jobs 2 vs --dask local, and resume.

    python benchmarks/sweep_speed.py          # results/sweep_speed.{md,json}, sweep_population.png
    python benchmarks/sweep_speed.py --drivers 10   # a quicker, smaller population

The plan: N drivers sampled from the spread of the paper's Table 1 (seed 1) × a
distraction and a gust × no assist and the partner MPC, on ``meander`` at 60 km/h, 30 s
each (200 runs for N = 50). Each configuration runs the command users run,
``mpc-share sweep PLAN.toml --out DIR``, in a fresh process and a fresh folder; the figure
of merit is the wall-time ratio jobs-2 / jobs-1 (target ≤ 0.6). The Dask table must equal
the local one (metrics to 1e-9), and a sweep interrupted by SIGINT (Ctrl-C) after a
third of its runs must, when rerun, compute only the runs it had not saved, leaving the
saved ones untouched.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

RESULTS = Path(__file__).parent / "results"
PLAN = """\
# {runs} runs: {n} drivers sampled from the spread of Table 1 x 2 events x 2 modes.
tracks = ["meander"]
speeds_kmh = [60]
modes = ["none", "mpc-partner"]
duration = 30.0

[sample]
n = {n}
from = "table1"
seed = 1

[[events]]
name = "distraction"
kind = "distraction"
t0 = 8.0
duration = 3.0

[[events]]
name = "gust"
kind = "gust"
t0 = 8.0
duration = 2.0
force = -2000.0
"""
METRICS = ("max_abs_y", "rms_y", "lane_exit_s", "sd_delta", "rms_gamma_d", "rms_gamma_a",
           "conflict_ratio", "conflict_energy")


CPU_S: dict[Path, float] = {}  # folder -> CPU time of its sweep (every process), s


def sweep(plan: Path, out: Path, *extra: str) -> float:
    """Wall time of one ``mpc-share sweep`` in a fresh process, s (its CPU time, workers
    included, goes to :data:`CPU_S`)."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-m", "mpc_share.cli", "sweep", str(plan), "--out",
                    str(out), "-q", *extra], check=True)
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    CPU_S[out] = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return wall


def table(out: Path) -> dict[str, np.ndarray]:
    from mpc_share.sweep import read_table

    return read_table(out / "sweep.parquet")


def max_difference(a: dict, b: dict) -> float:
    assert list(a["run_id"]) == list(b["run_id"]), "the tables hold different runs"
    return max(float(np.max(np.abs(a[m].astype(float) - b[m].astype(float))))
               for m in METRICS)


def interrupted_then_resumed(plan: Path, out: Path, total: int) -> dict:
    """SIGINT once a third of the runs are saved; rerun; what the rerun computed."""
    runs = out / "runs"
    process = subprocess.Popen([sys.executable, "-m", "mpc_share.cli", "sweep", str(plan),
                                "--out", str(out), "-q", "--jobs", "2"],
                               stderr=subprocess.PIPE, text=True)
    while process.poll() is None and (not runs.is_dir()
                                      or len(list(runs.glob("*.json"))) < total // 3):
        time.sleep(0.2)
    process.send_signal(signal.SIGINT)
    _, err = process.communicate(timeout=60)
    saved = {p.name: p.stat().st_mtime_ns for p in runs.glob("*.json")}
    t0 = time.perf_counter()
    done = subprocess.run([sys.executable, "-m", "mpc_share.cli", "sweep", str(plan),
                           "--out", str(out), "--json", "--no-plot", "--jobs", "2"],
                          check=True, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    summary = json.loads(done.stdout)
    untouched = all((runs / name).stat().st_mtime_ns == mtime for name, mtime in saved.items())
    return {"exit_code_interrupted": process.returncode,
            "interrupt_message": err.strip().splitlines()[-1] if err.strip() else "",
            "saved_before_resume": len(saved), "computed_on_resume": summary["computed"],
            "done_before": summary["done_before"], "saved_rows_untouched": untouched,
            "resume_wall_s": wall}


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--drivers", type=int, default=50, help="sampled drivers")
    parser.add_argument("--repeats", type=int, default=2,
                        help="rounds of the three runs, back to back (median)")
    args = parser.parse_args(argv)
    total = args.drivers * 4
    with tempfile.TemporaryDirectory() as tmp_text:
        tmp = Path(tmp_text)
        plan = tmp / "plan.toml"
        plan.write_text(PLAN.format(n=args.drivers, runs=total))
        warm = tmp / "warm.toml"  # compiles what a first run compiles, outside the timing
        warm.write_text(PLAN.format(n=1, runs=4).replace("duration = 30.0", "duration = 1.0"))
        sweep(warm, tmp / "warm")
        # Rounds of the three runs back to back, each in a fresh folder: on a shared
        # machine the load changes between minutes, the ratio within a round less.
        configs = {"jobs 1": ("j1", ("--jobs", "1")), "jobs 2": ("j2", ("--jobs", "2")),
                   "dask local (2 workers, start-up included)":
                       ("dask", ("--dask", "local", "--jobs", "2"))}
        rounds: dict[str, list[float]] = {key: [] for key in configs}
        cores: dict[str, list[float]] = {key: [] for key in configs}
        for repeat in range(args.repeats):
            for key, (folder, extra) in configs.items():
                target = tmp / f"{folder}_{repeat}"
                rounds[key].append(sweep(plan, target, *extra))
                # Cores the command had on average (CPU time of every process it waited
                # for, over its wall time).
                cores[key].append(CPU_S[target] / rounds[key][-1])
                if repeat == args.repeats - 1:
                    target.rename(tmp / folder)
                else:
                    shutil.rmtree(target)
        walls = {key: float(np.median(values)) for key, values in rounds.items()}
        ratios = {key: float(np.median([v / b for v, b in zip(values, rounds["jobs 1"],
                                                               strict=True)]))
                  for key, values in rounds.items()}
        equal_jobs = max_difference(table(tmp / "j1"), table(tmp / "j2"))
        equal_dask = max_difference(table(tmp / "j1"), table(tmp / "dask"))
        resume = interrupted_then_resumed(plan, tmp / "resumed", total)
        equal_resumed = max_difference(table(tmp / "j1"), table(tmp / "resumed"))
        figure = (tmp / "j2" / "sweep.png").is_file()
        if figure:
            RESULTS.mkdir(exist_ok=True)
            shutil.copyfile(tmp / "j2" / "sweep.png", RESULTS / "sweep_population.png")
    report = {
        "plan": f"{args.drivers} sampled drivers (Table 1 spread) x distraction, gust x "
                "none, mpc-partner on meander at 60 km/h, 30 s each",
        "runs": total, "repeats": args.repeats, "wall_s": walls, "wall_s_rounds": rounds,
        "cores_used": {k: float(np.median(v)) for k, v in cores.items()},
        "load_average_1min": os.getloadavg()[0],
        "ratio_to_jobs_1": ratios,
        "runs_per_s": {k: total / v for k, v in walls.items()},
        "max_metric_difference": {"jobs 2 vs jobs 1": equal_jobs,
                                  "dask vs jobs 1": equal_dask,
                                  "interrupted + resumed vs jobs 1": equal_resumed},
        "resume": resume, "figure_written": figure,
    }
    lines = [f"{total} runs: {report['plan']}; median of {args.repeats} rounds", "",
             "| run | wall | ratio to jobs 1 (same round) | runs/s | cores used | every round |",
             "|---|---:|---:|---:|---:|---|"]
    for key, wall in walls.items():
        every = ", ".join(f"{v:.1f}" for v in rounds[key])
        used = report["cores_used"][key]
        lines.append(f"| `{key}` | {wall:.1f} s | {ratios[key]:.2f} | {total / wall:.2f} | "
                     f"{used:.2f} | {every} s |")
    lines += ["", f"max |metric difference|: jobs 2 {equal_jobs:.1e}, dask {equal_dask:.1e}, "
              f"interrupted + resumed {equal_resumed:.1e}",
              f"resume: SIGINT after {resume['saved_before_resume']} saved runs (exit "
              f"{resume['exit_code_interrupted']}); the rerun computed "
              f"{resume['computed_on_resume']} and took {resume['done_before']} as done "
              f"(saved rows untouched: {resume['saved_rows_untouched']})"]
    text = "\n".join(lines) + "\n"
    print(text, end="")
    RESULTS.mkdir(exist_ok=True)
    (RESULTS / "sweep_speed.md").write_text(text)
    (RESULTS / "sweep_speed.json").write_text(json.dumps(report, indent=2))
    return report


if __name__ == "__main__":
    main()
