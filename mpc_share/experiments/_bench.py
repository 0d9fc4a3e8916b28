"""MPC step timing on this machine: Python controller, generated C step, do-mpc and IPOPT
peers.

Results and method: docs/benchmarks.md.

One closed-loop run on a track (default: ``paper:S1`` on ``meander`` at 60 km/h, the
nominal scenario of the MPC comparison) with the shared-control MPC assisting. The run is
recorded by :func:`mpc_share.codegen._export.export_solver`, which writes the C project around
it; then, side by side on the same QPs:

``python``
    every ``SharedControlMPC.solve`` call in the same closed loop run again (it is
    deterministic: the torques are checked equal), timed with ``time.perf_counter``
    (measurements → torque: estimator, preview, matrix update when the speed moved,
    vector update, OSQP solve, limits);
``c``
    the generated ``mpc_share_step()`` replaying the recorded measurements and previews,
    timed inside the C program with ``clock_gettime(CLOCK_MONOTONIC)``
    (``mpc_share_bench``); its torques are checked against the Python ones
    (``mpc_share_check``) in the same benchmark;
``peer``
    the QP of every ``peer_every``-th step (the same matrices and vectors) posed through
    do-mpc's MPC class and solved by its ``make_step``
    (:mod:`~mpc_share.experiments._dompc_peer`);
``peer_ipopt``
    the same QPs solved by IPOPT through CasADi's ``nlpsol``, warm-started at the
    previous peer solution; only the solver call is timed, which favours the peer.

Each is pinned to one core (``os.sched_setaffinity``); the Python and C steps are timed
again with two cores allowed. After every timed step the process sleeps
:data:`PAUSE_US`, as a periodic controller leaves the core to other work. A second run
with the speed sweeping 10–30 m/s (QP matrices rebuilt at most steps) is the worst case.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import tempfile
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from mpc_share._compiled import c_compiler
from mpc_share._modes import PARTNER
from mpc_share.codegen import ReferenceRun, export_solver, record_reference_run, write_reference
from mpc_share.experiments._dompc_peer import (
    DOMPC_IPOPT_OPTIONS,
    DOMPC_PEER_NAME,
    dompc_missing,
    dompc_peer,
)
from mpc_share.experiments._peer import IPOPT_OPTIONS, PEER_NAME, ipopt_peer, qp_sequence
from mpc_share.experiments._scheduling import (
    PAUSE_US,
    REALTIME_PRIORITY,
    Pinned,
    cpu_model,
    first_cores,
    realtime_available,
    schedule,
)
from mpc_share.mpc import MPCSettings
from mpc_share.params import load_driver, load_vehicle
from mpc_share.road import load_track

__all__ = ["DEADLINES_US", "PEER_NAME", "IPOPT_OPTIONS", "TimingStats", "run_benchmark",
           "timing_stats", "cpu_model", "build_c", "run_c_bench", "run_c_check", "ipopt_peer",
           "realtime_available", "save_histogram", "format_report"]

DEADLINES_US = (1000.0, 10000.0)


@dataclass(frozen=True)
class TimingStats:
    """Per-step time statistics, µs, and deadline misses (steps above 1 ms and 10 ms)."""

    median_us: float
    p90_us: float
    p99_us: float
    max_us: float
    steps: int
    miss_1ms: int
    miss_10ms: int

    def to_dict(self) -> dict[str, float | int]:
        """The ``bench --json`` statistics object with the deadline misses (docs/cli.md)."""
        return dict(self.__dict__)


def timing_stats(samples_us: Sequence[float] | np.ndarray) -> TimingStats:
    """Median, p90, p99, max (µs) and deadline misses of ``samples_us``."""
    x = np.asarray(samples_us, dtype=float)
    if x.size == 0:
        raise ValueError("no timing samples")
    p50, p90, p99 = np.percentile(x, [50, 90, 99])
    return TimingStats(median_us=float(p50), p90_us=float(p90), p99_us=float(p99),
                       max_us=float(x.max()), steps=int(x.size),
                       miss_1ms=int(np.sum(x > DEADLINES_US[0])),
                       miss_10ms=int(np.sum(x > DEADLINES_US[1])))


def build_c(folder: Path, targets: Sequence[str] = ("build/mpc_share_bench",),
            jobs: int = 2) -> None:
    """``make -j jobs targets`` in an exported folder; raise with the compiler's output."""
    if shutil.which("make") is None or c_compiler() is None:
        raise RuntimeError("the C benchmark needs make and a C compiler (gcc)")
    result = subprocess.run(["make", "-C", str(folder), f"-j{jobs}", *targets],
                            capture_output=True, text=True)
    if result.returncode != 0:
        raise RuntimeError(f"building the exported solver failed:\n{result.stderr[-2000:]}")


def run_c_bench(folder: Path, reference: Path, cores: set[int], passes: int = 1,
                realtime: bool = False, pause_us: int = 0) -> dict:
    """Replay ``reference`` through the C step on ``cores``; per-step times and counters.

    ``pause_us`` is slept between steps (see ``mpc_share_bench.c``).

    Returns ``{"step_us", "matrices_updated", "qp_iter", "cpu_us"}`` arrays (one entry per
    step; ``cpu_us`` is the thread's CPU time of the step).
    """
    times = folder / "build" / f"times_{reference.stem}_{len(cores)}.txt"
    subprocess.run([str(folder / "build" / "mpc_share_bench"), str(reference), str(times),
                    str(passes), str(pause_us)], check=True, capture_output=True, text=True,
                   preexec_fn=lambda: schedule(cores, realtime))
    data = np.loadtxt(times, ndmin=2)
    return {"step_us": data[:, 0] / 1e3, "matrices_updated": data[:, 1].astype(int),
            "qp_iter": data[:, 2].astype(int), "cpu_us": data[:, 3] / 1e3}


def run_c_check(folder: Path, reference: Path) -> dict:
    """``mpc_share_check`` on ``reference``: pass/fail and the largest torque difference."""
    steps = folder / "build" / f"check_{reference.stem}.txt"
    result = subprocess.run([str(folder / "build" / "mpc_share_check"), str(reference),
                             str(steps)], capture_output=True, text=True)
    gamma_c = np.loadtxt(steps, ndmin=2)[:, 0]
    return {"passed": result.returncode == 0, "gamma_a": gamma_c, "output": result.stdout}


def _limit(target: np.ndarray, previous: np.ndarray, st: MPCSettings) -> np.ndarray:
    """The controller's torque limits: rate box around ``previous``, then torque box."""
    step = np.clip(target - previous, -st.rate_step, st.rate_step)
    return np.clip(previous + step, -st.limits.gamma_a_max, st.limits.gamma_a_max)


def _steady_us(run) -> np.ndarray:
    """Step times (µs) of a timed Python run without its first step, which sets OSQP up
    (allocation, symbolic and numeric factorisation): a real-time target does that at
    initialisation, so it is reported apart (``python_setup_step_us``)."""
    return run.step_us[1:]


def run_benchmark(
    *,
    horizon: int | None = None,
    mode: str = PARTNER,
    driver: str = "paper:S1",
    vehicle: str = "default",
    track: str = "meander",
    speed: float = 60 / 3.6,
    steps: int | None = None,
    peer_every: int = 10,
    settings: MPCSettings | None = None,
    sweep: bool = True,
    realtime: bool = False,
    work_dir: str | Path | None = None,
    progress: Callable[[str], None] | None = None,
) -> dict[str, Any]:
    """Time the three implementations on one closed-loop run; the ``bench --json`` object.

    Parameters
    ----------
    horizon : prediction steps N, replacing the settings' (default: the settings').
    mode : ``partner`` or ``disturbance``.
    driver, vehicle, track : the run (the controller's model is the simulated driver).
    speed : constant speed of the run, m/s.
    steps : limit the run to this many controller steps (default: the whole track).
    peer_every : IPOPT solves every ``peer_every``-th QP of the run (it is slow).
    settings : MPC settings (defaults if ``None``). A
        smaller ``max_iter`` bounds the step time at the cost of plan fallbacks.
    sweep : also replay a 10–30 m/s speed sweep through the C step (worst case).
    realtime : run the timed parts with ``SCHED_FIFO`` priority 10, as a real-time target
        runs its controller (needs root or CAP_SYS_NICE; :func:`realtime_available`).
    work_dir : where the C project is exported and built (default: a temporary folder,
        removed afterwards).
    progress : called with a short message before each phase.

    Returns
    -------
    dict with ``python``, ``c``, ``peer`` statistics (:class:`TimingStats`, µs),
    ``horizon``, ``cpu``, ``cores`` and the details of the run, ratios and settings.
    """
    from mpc_share.codegen import iteration_cap
    from mpc_share.mpc import QP_STATUS, SharedControlMPC, osqp_settings

    if not isinstance(peer_every, int) or peer_every < 1:
        raise ValueError(f"peer_every must be an integer >= 1, got {peer_every!r}")
    if steps is not None and (not isinstance(steps, int) or steps < 10):
        raise ValueError(f"steps must be an integer >= 10, got {steps!r}")
    if realtime and not realtime_available():
        raise PermissionError("realtime scheduling (SCHED_FIFO) is not permitted here")
    say = progress or (lambda message: None)
    drv = load_driver(driver, controller=True)
    veh, trk = load_vehicle(vehicle), load_track(track)
    st = settings or MPCSettings()
    if horizon is not None:
        st = st.replace(horizon=horizon)
    horizon = st.horizon
    cap, capped = iteration_cap(st), QP_STATUS["iteration_cap"]
    duration = None if steps is None else steps * st.dt
    one, two = first_cores(1), first_cores(2)
    load_start = os.getloadavg()
    owned = work_dir is None
    root = Path(tempfile.mkdtemp(prefix="mpc_share_bench_")) if owned else Path(work_dir)
    root.mkdir(parents=True, exist_ok=True)
    try:
        say(f"closed loop on {trk.name}: recording the run and exporting the C solver")
        info = export_solver(root / "solver", mode=mode, driver=drv,
                             vehicle=veh, settings=st, track_for_reference=trk,
                             reference_duration=duration, reference_speed=speed,
                             reference_dropouts=())
        run, folder = info.reference, info.out_dir

        def timed_run(cores: set[int], speed_profile) -> ReferenceRun:
            controller = SharedControlMPC(mode, track=trk, vehicle=veh, driver=drv,
                                          settings=st)
            with Pinned(cores, realtime):
                return record_reference_run(controller, trk, veh, drv, duration=duration,
                                            speed=speed_profile, dropouts=(),
                                            pause=PAUSE_US * 1e-6)

        say("timing the Python controller in the closed loop (1 core, 2 cores)")
        py_one, py_two = timed_run(one, speed), timed_run(two, speed)
        deterministic = bool(np.array_equal(py_one.gamma_a, run.gamma_a)
                             and np.array_equal(py_two.gamma_a, run.gamma_a))
        say("compiling the exported C solver (make -j2; 10–20 s)")
        build_c(folder, ("build/mpc_share_bench", "build/mpc_share_check"))
        reference = folder / "reference.bin"
        check = run_c_check(folder, reference)
        say("timing the C step on the recorded run (1 core, 2 cores)")
        c_one = run_c_bench(folder, reference, one, realtime=realtime, pause_us=PAUSE_US)
        c_two = run_c_bench(folder, reference, two, realtime=realtime, pause_us=PAUSE_US)
        controller = SharedControlMPC(mode, track=trk, vehicle=veh, driver=drv, settings=st)
        qps = qp_sequence(run, controller)
        skipped = {}
        missing = dompc_missing()
        if missing is None:
            say(f"solving every {peer_every}th QP through do-mpc (1 core)")
            peer_dompc = dompc_peer(controller, qps, peer_every, one, realtime)
        else:
            say(f"skipping the do-mpc peer: {missing}")
            skipped[DOMPC_PEER_NAME] = missing
            peer_dompc = None
        say(f"solving every {peer_every}th QP with IPOPT (1 core)")
        peer = ipopt_peer(controller, qps, peer_every, one, realtime)
        sweep_report = None
        if sweep:
            say("a 10–30 m/s speed sweep: Python in the closed loop, C on its recording")
            sweep_run = timed_run(one, None)
            write_reference(folder / "sweep.bin", sweep_run, st.horizon)
            c_sweep = run_c_bench(folder, folder / "sweep.bin", one, realtime=realtime,
                                  pause_us=PAUSE_US)
            sweep_report = {
                "cap_hits": {"python": int(np.sum(sweep_run.qp_status == capped)),
                             "c": int(np.sum(c_sweep["qp_iter"] >= cap))},
                "python": timing_stats(_steady_us(sweep_run)).to_dict(),
                "c": timing_stats(c_sweep["step_us"]).to_dict(),
                "matrix_update_steps": int(c_sweep["matrices_updated"].sum()),
                "c_update_steps_median_us": float(np.median(
                    c_sweep["step_us"][c_sweep["matrices_updated"] == 1])),
                "c_check": run_c_check(folder, folder / "sweep.bin")["passed"],
            }
    finally:
        if owned:
            shutil.rmtree(root, ignore_errors=True)

    solved = [i for i, k in enumerate(peer["steps"]) if run.fallback[k] == 0]
    ks = peer["steps"][solved]
    previous = np.concatenate([[0.0], run.gamma_a[:-1]])[ks]
    peer_gamma = _limit(peer["gamma_plan0"][solved], previous, st)
    python, c, c2 = (timing_stats(_steady_us(py_one)), timing_stats(c_one["step_us"]),
                     timing_stats(c_two["step_us"]))
    peer_stats = timing_stats(peer["step_us"])
    dompc_report, dompc_ratios = None, {}
    if peer_dompc is not None:
        dompc_stats = timing_stats(peer_dompc["step_us"])
        dompc_gamma = _limit(peer_dompc["gamma_plan0"][solved], previous, st)
        dompc_report = {
            **dompc_stats.to_dict(), "name": DOMPC_PEER_NAME, "every": peer_every,
            "timed": "MPC.make_step (IPOPT through do-mpc, warm-started), the first call "
                     "reported apart",
            "first_step_us": peer_dompc["first_step_us"],
            "not_solved": int(sum(s != "Solve_Succeeded" for s in peer_dompc["statuses"])),
            "max_abs_diff_Nm": float(np.max(np.abs(dompc_gamma - run.gamma_a[ks])))
            if solved else float("nan")}
        dompc_ratios = {"peer_over_c_median": dompc_stats.median_us / c.median_us,
                        "peer_over_c_p99": dompc_stats.p99_us / c.p99_us,
                        "peer_over_python_median": dompc_stats.median_us / python.median_us}
    samples = {"python": _steady_us(py_one), "c": c_one["step_us"],
               "peer_ipopt": peer["step_us"]}
    if peer_dompc is not None:
        samples["peer"] = peer_dompc["step_us"]
    return {
        "python": python.to_dict(),
        "c": c.to_dict(),
        "peer": dompc_report,
        "skipped_peers": skipped,
        "peer_ipopt": {**peer_stats.to_dict(), "name": PEER_NAME, "every": peer_every,
                       "timed": "IPOPT call only (nlpsol, warm-started at the previous "
                                "solution)"},
        "solver": {"name": st.qp.solver, "iteration_cap": cap,
                   "cap_hits": {"python": int(np.sum(py_one.qp_status == capped)),
                                "c": int(np.sum(c_one["qp_iter"] >= cap))}},
        "horizon": horizon,
        "cpu": cpu_model(),
        "cores": 1,
        "cores_2": {"python": timing_stats(_steady_us(py_two)).to_dict(), "c": c2.to_dict()},
        "python_setup_step_us": float(py_one.step_us[0]),
        "load_average": {"start": list(load_start), "end": list(os.getloadavg()),
                         "online_cpus": os.cpu_count()},
        "ratios": {
            **dompc_ratios,
            "ipopt_over_c_median": peer_stats.median_us / c.median_us,
            "ipopt_over_c_p99": peer_stats.p99_us / c.p99_us,
            "python_over_c_median": python.median_us / c.median_us,
            "python_over_c_p99": python.p99_us / c.p99_us,
        },
        "run": {
            "track": trk.name, "speed_mps": speed, "driver": drv.name, "mode": mode,
            "dt_s": st.dt, "steps": run.steps,
            "fallback_steps": int(np.sum(run.fallback != 0)),
            "matrix_update_steps": int(c_one["matrices_updated"].sum()),
            "qp_iter": {"median": float(np.median(run.qp_iter)),
                        "p99": float(np.percentile(run.qp_iter, 99)),
                        "max": int(run.qp_iter.max())},
            "qp_not_solved": int(np.sum(run.qp_status != 1)),
        },
        "c_matches_python": {
            "passed": bool(check["passed"]), "python_runs_identical": deterministic,
            "max_abs_diff_Nm": float(np.max(np.abs(check["gamma_a"] - run.gamma_a))),
        },
        "peer_vs_osqp": {
            "compared_steps": int(len(solved)),
            "max_abs_diff_Nm": float(np.max(np.abs(peer_gamma - run.gamma_a[ks])))
            if solved else float("nan"),
            "median_abs_diff_Nm": float(np.median(np.abs(peer_gamma - run.gamma_a[ks])))
            if solved else float("nan"),
            "ipopt_not_solved": int(sum(s != "Solve_Succeeded" for s in peer["statuses"])),
        },
        "speed_sweep_10_30": sweep_report,
        "settings": {
            "mpc": st.to_dict(), "osqp": osqp_settings(st), "ipopt": IPOPT_OPTIONS,
            "dompc_ipopt": DOMPC_IPOPT_OPTIONS,
            "c_flags": "gcc -O2 -Wall -Wextra -Werror", "precision": "double",
            "timers": {"python": "time.perf_counter around SharedControlMPC.solve (the "
                                 "first step, which sets OSQP up, is reported apart)",
                       "c": "clock_gettime(CLOCK_MONOTONIC) around mpc_share_step",
                       "peer": "time.perf_counter around do-mpc's MPC.make_step",
                       "peer_ipopt": "time.perf_counter around the nlpsol call"},
            "pinning": f"1 core: {sorted(one)}; 2 cores: {sorted(two)} (os.sched_setaffinity)",
            "scheduling": f"SCHED_FIFO {REALTIME_PRIORITY}" if realtime else "SCHED_OTHER",
            "pause_between_steps_us": PAUSE_US,
        },
        "samples_us": samples,
    }


def save_histogram(samples_us: dict[str, np.ndarray], path: str | Path,
                   report: dict[str, Any] | None = None) -> None:
    """Density PNG of the per-step times (µs, log scale) with the 1 ms and 10 ms lines,
    written atomically.

    ``report`` (that of :func:`run_benchmark`) puts the cores, the scheduling and the
    peer's sampling (every k-th step) in the title and legend.
    """
    from mpc_share.plotting import save_figure, timing_histogram

    labels = {"python": "Python controller", "c": "generated C step",
              "peer": f"peer: {DOMPC_PEER_NAME}", "peer_ipopt": f"peer: {PEER_NAME}"}
    context, every = "", {}
    if report is not None:
        run, settings = report["run"], report["settings"]
        context = (f"{report.get('cores', 1)} pinned core, {settings['scheduling']}, "
                   f"horizon N = {report['horizon']}, {run['mode']} mode on {run['track']} "
                   f"at {3.6 * run['speed_mps']:.0f} km/h")
        load = report["load_average"]
        context += (f"\n{report['cpu']}, load average {load['start'][0]:.1f} at the start, "
                    f"{load['end'][0]:.1f} at the end ({load['online_cpus']} CPUs)")
        every = {labels["peer"]: int(report["peer_ipopt"]["every"]),
                 labels["peer_ipopt"]: int(report["peer_ipopt"]["every"])}
    figure = timing_histogram({labels.get(k, k): v for k, v in samples_us.items()},
                              DEADLINES_US, context=context, sampled_every=every)
    save_figure(figure, path, dpi=150)


def format_report(report: dict[str, Any]) -> str:
    """The timing table (Markdown) of a :func:`run_benchmark` report, with its context."""
    run = report["run"]
    dompc, every = report["peer"], report["peer_ipopt"]["every"]
    rows = [("Python controller (1 core)", report["python"]),
            ("generated C step (1 core)", report["c"])]
    if dompc is not None:
        rows.append((f"peer {dompc['name']}, every {every}th QP (1 core)", dompc))
    rows += [(f"peer {report['peer_ipopt']['name']}, every {every}th QP (1 core)",
              report["peer_ipopt"]),
            ("Python controller (2 cores)", report["cores_2"]["python"]),
            ("generated C step (2 cores)", report["cores_2"]["c"])]
    sweep = report.get("speed_sweep_10_30")
    if sweep:
        rows += [("Python controller, 10–30 m/s sweep (1 core)", sweep["python"]),
                 ("generated C step, 10–30 m/s sweep (1 core)", sweep["c"])]
    solver = report["solver"]
    load = report["load_average"]
    lines = [f"MPC step time, N = {report['horizon']}, {run['mode']} mode, closed loop on "
             f"{run['track']} at {run['speed_mps']:.3g} m/s ({run['steps']} steps, driver "
             f"{run['driver']}), QP solver {solver['name']}, CPU: {report['cpu']}, "
             f"{report['settings']['scheduling']}",
             f"Load average (1 min): {load['start'][0]:.2f} at the start, "
             f"{load['end'][0]:.2f} at the end, on {load['online_cpus']} CPUs",
             "",
             "| implementation | steps | median µs | p90 µs | p99 µs | max µs | > 1 ms | > 10 ms |",
             "|---|---|---|---|---|---|---|---|"]
    for name, s in rows:
        lines.append(f"| {name} | {s['steps']} | {s['median_us']:.1f} | {s['p90_us']:.1f} | "
                     f"{s['p99_us']:.1f} | {s['max_us']:.1f} | {s['miss_1ms']} | "
                     f"{s['miss_10ms']} |")
    r = report["ratios"]
    dompc_ratio = (f"do-mpc / C: {r['peer_over_c_median']:.0f}x (median), "
                   f"{r['peer_over_c_p99']:.0f}x (p99); do-mpc / Python: "
                   f"{r['peer_over_python_median']:.0f}x (median); ") if dompc else ""
    dompc_diff = (f"do-mpc vs controller torque: max diff {dompc['max_abs_diff_Nm']:.2g} "
                  "N·m; ") if dompc else ""
    lines += ["",
              f"{dompc_ratio}IPOPT / C: "
              f"{r['ipopt_over_c_median']:.0f}x (median); Python / C: "
              f"{r['python_over_c_median']:.1f}x (median), {r['python_over_c_p99']:.1f}x (p99)",
              f"C torques equal the Python ones: {report['c_matches_python']['passed']} "
              f"(max diff {report['c_matches_python']['max_abs_diff_Nm']:.2g} N·m); "
              f"{dompc_diff}IPOPT vs controller torque: "
              "median diff "
              f"{report['peer_vs_osqp']['median_abs_diff_Nm']:.2g} N·m, max "
              f"{report['peer_vs_osqp']['max_abs_diff_Nm']:.2g} N·m",
              f"QP iterations in the run: median {run['qp_iter']['median']:g}, "
              f"p99 {run['qp_iter']['p99']:g}, max {run['qp_iter']['max']} (cap "
              f"{solver['iteration_cap']}, hit by Python {solver['cap_hits']['python']}, "
              f"by C {solver['cap_hits']['c']} times); plan/zero fallbacks: "
              f"{run['fallback_steps']} steps; matrix updates: {run['matrix_update_steps']} steps"]
    lines.append(f"Python's first step (QP solver set-up, not in its rows): "
                 f"{report['python_setup_step_us']:.0f} µs")
    if sweep:
        lines.append(f"10–30 m/s sweep: {sweep['matrix_update_steps']} matrix-update steps; "
                     f"C torques equal the Python ones: {sweep['c_check']}; iteration cap "
                     f"hit by Python {sweep['cap_hits']['python']}, by C "
                     f"{sweep['cap_hits']['c']} times")
    for name, reason in report.get("skipped_peers", {}).items():
        lines.append(f"skipped peer {name}: {reason}")
    return "\n".join(lines)
