"""Python-level MPC step time: measurements → torque, QP update and solve included.

One closed-loop run of the nominal driver (``paper:S1``) on ``meander`` at 60 km/h per
variant; every ``SharedControlMPC.step`` call is timed with ``perf_counter`` (so the
time covers the estimator, the preview look-ups, the CasADi QP-vector update, the OSQP
update + solve and the limits). Variants: both modes, condensed (default) vs sparse
transcription, CasADi virtual machine (default) vs ``-O1``-compiled Functions. Also the
cost of a matrix update (speed change: re-discretisation, ``P``/``A`` values and
OSQP's refactorisation). The real-time target (docs/benchmarks.md): median ≤ 1 ms,
p99 ≤ 2 ms at N = 50.

    python benchmarks/mpc_step_timing.py [--quick] [--out benchmarks/results/mpc_step_timing.md]

On a shared machine run it with a real-time policy (``chrt -f 10 python …``), as a
real-time target would run the controller: with normal scheduling, and more runnable
processes than cores, the wall-clock p99 is set by the scheduler handing the core to
other processes for whole time slices (~4 ms), which the thread CPU time columns show.
"""

from __future__ import annotations

import argparse
import os
import platform
import time
from pathlib import Path

import numpy as np

from mpc_share.mpc import MPCSettings, QPOptions, SharedControlMPC
from mpc_share.params import load_driver, load_vehicle
from mpc_share.road import load_track
from mpc_share.sim import simulate


def cpu_model() -> str:
    """CPU model name from /proc/cpuinfo (or the platform string)."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def _settings(structure: str) -> MPCSettings:
    """The default settings with ``structure``; the sparse QP runs on OSQP (DAQP, the
    default solver, takes the condensed QP only)."""
    return MPCSettings(qp=QPOptions(structure=structure, solver="osqp" if structure == "sparse"
                                    else QPOptions().solver))


class TimedAssist:
    """Wraps a controller; records the wall time and the thread CPU time of every step, µs.

    On a shared machine the wall time also counts the time other processes held the
    core; the thread CPU time does not.
    """

    def __init__(self, controller: SharedControlMPC) -> None:
        self.controller = controller
        self.period = controller.period
        self.times_us: list[float] = []
        self.cpu_us: list[float] = []

    def step(self, t: float, measurement: dict[str, float]):
        cpu, start = time.thread_time(), time.perf_counter()
        out = self.controller.step(t, measurement)
        self.times_us.append(1e6 * (time.perf_counter() - start))
        self.cpu_us.append(1e6 * (time.thread_time() - cpu))
        return out


def time_variant(mode: str, structure: str, compiled: bool, s_end: float | None) -> dict:
    """Closed-loop run of one variant; step and solve statistics in µs."""
    track = load_track("meander")
    vehicle, driver = load_vehicle(), load_driver("paper:S1")
    settings = _settings(structure)
    controller = SharedControlMPC(mode, track=track, vehicle=vehicle, driver=driver,
                                  settings=settings, compiled=compiled)
    timed = TimedAssist(controller)
    result = simulate(track, vehicle, driver, 60 / 3.6, assist=timed, s_end=s_end)
    steps = np.array(timed.times_us[1:])  # the first step includes the OSQP setup
    cpu = np.array(timed.cpu_us[1:])
    log = result.log
    per = int(round(settings.dt / result.info["log_dt"]))
    solve = log["qp_solve_us"][per::per]
    iters = log["qp_iter"][::per]
    return {
        "mode": mode, "structure": structure, "compiled": compiled, "steps": steps.size,
        "median_us": float(np.median(steps)), "p90_us": float(np.percentile(steps, 90)),
        "p99_us": float(np.percentile(steps, 99)), "max_us": float(steps.max()),
        "cpu_median_us": float(np.median(cpu)), "cpu_p99_us": float(np.percentile(cpu, 99)),
        "solve_median_us": float(np.median(solve)), "solve_p99_us": float(np.percentile(solve, 99)),
        "iter_median": float(np.median(iters)), "iter_p99": float(np.percentile(iters, 99)),
        "qp_failures": int(np.sum(log["qp_status"][::per] != 1)),
        "max_abs_y": result.metrics["max_abs_y"],
    }


def time_matrix_update(mode: str, structure: str, repeats: int = 40) -> float:
    """Median time (µs) of a speed change: model, P/A values, OSQP update (refactor)."""
    track = load_track("meander")
    controller = SharedControlMPC(mode, track=track, vehicle=load_vehicle(),
                                  driver=load_driver("paper:S1"),
                                  settings=_settings(structure))
    controller.set_speed(15.0)  # sets OSQP up
    times = []
    for i in range(repeats):
        start = time.perf_counter()
        controller.set_speed(15.0 + 0.1 * (i + 1))
        times.append(1e6 * (time.perf_counter() - start))
    return float(np.median(times))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="first 600 m of the track only")
    parser.add_argument("--out", type=Path, help="also write the tables as Markdown here")
    args = parser.parse_args()
    s_end = 600.0 if args.quick else None
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    policy = {getattr(os, "SCHED_FIFO", -1): "SCHED_FIFO", getattr(os, "SCHED_RR", -1):
              "SCHED_RR"}.get(os.sched_getscheduler(0), "normal (SCHED_OTHER)") \
        if hasattr(os, "sched_getscheduler") else "unknown"
    variants = [("partner", "condensed", False), ("disturbance", "condensed", False),
                ("partner", "sparse", False), ("disturbance", "sparse", False),
                ("partner", "condensed", True), ("disturbance", "condensed", True)]
    rows = [time_variant(*variant, s_end) for variant in variants]
    updates = {(m, s): time_matrix_update(m, s) for m in ("partner", "disturbance")
               for s in ("condensed", "sparse")}
    lines = [
        f"CPU: {cpu_model()}, {os.cpu_count()} logical cores, load average at start "
        f"{load:.2f}, scheduling {policy}; N = {MPCSettings().horizon}, "
        f"dt = {MPCSettings().dt} s; "
        f"closed loop paper:S1 on meander at 60 km/h" + (" (first 600 m)" if args.quick else ""),
        "",
        "| mode | QP | CasADi | steps | step median µs | p90 | p99 | max | CPU median µs "
        "| CPU p99 | solve median µs | solve p99 | iter median | iter p99 | QP failures "
        "| max abs y [m] |",
        "|---|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for r in rows:
        lines.append(
            f"| {r['mode']} | {r['structure']} | {'compiled -O1' if r['compiled'] else 'VM'} "
            f"| {r['steps']} | {r['median_us']:.0f} | {r['p90_us']:.0f} | {r['p99_us']:.0f} "
            f"| {r['max_us']:.0f} | {r['cpu_median_us']:.0f} | {r['cpu_p99_us']:.0f} "
            f"| {r['solve_median_us']:.0f} | {r['solve_p99_us']:.0f} "
            f"| {r['iter_median']:.0f} | {r['iter_p99']:.0f} | {r['qp_failures']} "
            f"| {r['max_abs_y']:.3f} |")
    lines += ["", "Matrix update on a speed change (model + P/A values + OSQP refactorisation), "
              "median µs:", "",
              "| mode | condensed | sparse |", "|---|---:|---:|"]
    for mode in ("partner", "disturbance"):
        lines.append(f"| {mode} | {updates[(mode, 'condensed')]:.0f} "
                     f"| {updates[(mode, 'sparse')]:.0f} |")
    base = rows[0]
    verdict = "meets" if base["median_us"] <= 1000 and base["p99_us"] <= 2000 else "misses"
    lines += ["", f"Default (partner, condensed, VM): wall median {base['median_us']:.0f} µs, "
              f"p99 {base['p99_us']:.0f} µs — {verdict} the target (median ≤ 1000, p99 ≤ 2000); "
              f"thread CPU time median {base['cpu_median_us']:.0f} µs, p99 "
              f"{base['cpu_p99_us']:.0f} µs."]
    text = "\n".join(lines) + "\n"
    print(text)
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        prefix = (f"chrt -f {os.sched_getparam(0).sched_priority} " if policy == "SCHED_FIFO"
                  else "")
        args.out.write_text("# MPC step timing\n\nCommand: `" + prefix
                            + "python benchmarks/mpc_step_timing.py"
                            + (" --quick" if args.quick else "") + f" --out {args.out}`\n\n"
                            + text)


if __name__ == "__main__":
    main()
