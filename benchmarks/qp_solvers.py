"""QP solvers of the shared-control MPC side by side: OSQP (ADMM, slack variables) and DAQP
(dual active set, soft lane rows), on the same closed-loop QP sequences.

    python benchmarks/qp_solvers.py [--quick] [--no-c] [--out benchmarks/results/qp_solvers.md]

Partner mode, N = 50, 10 torque moves (the defaults), driver ``paper:S1`` on ``meander``:

1. closed loop in Python, once per solver, at 60 km/h (the ``mpc-share bench`` run) and
   on the C export's reference run (speed sweeping 10–30 m/s, the QP matrices rebuilt at
   most steps, with its injected faults): iterations, iteration-cap hits, fallbacks,
   controller step time, and the torque difference between the two closed loops;
2. the QP sequence recorded at 60 km/h replayed through both solvers, warm-started as
   the controller does: solve time (the call only), iterations, and the distance of the
   torque plans to Clarabel's (an independent interior-point solver, tolerances 1e-10)
   on every 25th QP;
3. unless ``--no-c``: the C export of each solver, built with gcc, replaying both runs
   (``mpc_share_bench``, pinned to one core, normal scheduling): step time and
   iterations; and the measured model of the worst-case step time that the generated
   header states (``mpc_share.codegen._daqp.STEP_TIME_MODEL``, see
   :func:`step_time_model`): a step without solver iterations plus the cap times the
   cost of one iteration, and the share of the measured steps above that bound.

Times on a shared machine are noisy: compare the solvers within one run (ratios).
``--quick`` shortens the runs to 40 s and skips the C part.
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time
from pathlib import Path

import numpy as np

from mpc_share.codegen import export_solver, read_reference
from mpc_share.codegen._reference import record_reference_run
from mpc_share.experiments._bench import build_c, run_c_bench
from mpc_share.experiments._peer import qp_sequence
from mpc_share.experiments._scheduling import PAUSE_US, Pinned, cpu_model, first_cores
from mpc_share.mpc import MPCSettings, QPOptions, SharedControlMPC
from mpc_share.mpc._formulation import OSQP_INFTY
from mpc_share.mpc._solvers import QP_STATUS, make_solver
from mpc_share.params import load_driver, load_vehicle
from mpc_share.road import load_track

SOLVERS = ("osqp", "daqp")
BASE_ITER = {"daqp": 1, "osqp": 5}  # iterations of a step "without" solver work
DRIVER, TRACK, SPEED = "paper:S1", "meander", 60 / 3.6


def _stats(x) -> str:
    x = np.asarray(x, dtype=float)
    return f"{np.median(x):.1f} | {np.percentile(x, 99):.1f} | {x.max():.1f}"


def _iters(x) -> str:
    x = np.asarray(x, dtype=float)
    return f"{np.median(x):g} | {np.percentile(x, 99):g} | {x.max():g}"


def closed_loops(duration: float | None) -> dict:
    """Part 1: both solvers in the closed loop, constant speed and speed sweep."""
    drv, veh, trk = load_driver(DRIVER), load_vehicle(), load_track(TRACK)
    out: dict = {}
    for solver in SOLVERS:
        st = MPCSettings(qp=QPOptions(solver=solver))
        runs = {}
        for name, speed, faults in (("60 km/h", SPEED, False), ("sweep", None, True)):
            controller = SharedControlMPC("partner", track=trk, vehicle=veh, driver=drv,
                                          settings=st)
            kwargs = {} if faults else {"dropouts": (), "faults": {}, "clock_jump": None}
            with Pinned(first_cores(1)):
                runs[name] = record_reference_run(controller, trk, veh, drv,
                                                  duration=duration, speed=speed,
                                                  pause=PAUSE_US * 1e-6, **kwargs)
        out[solver] = runs
    return out


def replay(run, duration_note: str) -> dict:
    """Part 2: the recorded QP sequence through both solvers, and Clarabel on a subset."""
    import clarabel
    import scipy.sparse as sp

    drv, veh, trk = load_driver(DRIVER), load_vehicle(), load_track(TRACK)
    controller = SharedControlMPC("partner", track=trk, vehicle=veh, driver=drv)
    f = controller.formulation
    qps = qp_sequence(run, controller)
    result = {}
    for solver in SOLVERS:
        backend = make_solver(f, MPCSettings(qp=QPOptions(solver=solver)))
        times, iters, plans, last = [], [], [], None
        with Pinned(first_cores(1)):
            for _, (P_x, A_x), (q, lo, up) in qps:
                if last is None or not np.array_equal(P_x, last):
                    backend.set_matrices(P_x, A_x)
                    last = P_x
                lo, up = np.maximum(lo, -OSQP_INFTY), np.minimum(up, OSQP_INFTY)
                t0 = time.perf_counter()
                r = backend.solve(q, lo, up)
                times.append(1e6 * (time.perf_counter() - t0))
                iters.append(r.iterations)
                plans.append(f.torque_plan(r.x) if r.x is not None else np.full(50, np.nan))
                time.sleep(PAUSE_US * 1e-6)
        result[solver] = {"us": np.array(times), "iter": np.array(iters),
                          "plans": np.array(plans)}
    errors = {s: [] for s in SOLVERS}
    settings = clarabel.DefaultSettings()
    settings.verbose = False
    settings.tol_gap_abs = settings.tol_gap_rel = settings.tol_feas = 1e-10
    for i in range(0, len(qps), 25):
        _, (P_x, A_x), (q, lo, up) = qps[i]
        A = sp.csr_matrix(f.A_matrix(A_x))
        hi_, lo_ = up < 1e20, lo > -1e20
        rows = sp.vstack([A[hi_], -A[lo_]]).tocsc()
        b = np.concatenate([up[hi_], -lo[lo_]])
        x = np.array(clarabel.DefaultSolver(f.P_matrix(P_x), q, rows, b,
                                            [clarabel.NonnegativeConeT(int(b.size))],
                                            settings).solve().x)
        for s in SOLVERS:
            errors[s].append(np.max(np.abs(result[s]["plans"][i] - f.torque_plan(x))))
    for s in SOLVERS:
        result[s]["clarabel_max"] = float(np.max(errors[s]))
    result["plan_diff_max"] = float(np.nanmax(np.abs(result["daqp"]["plans"]
                                                     - result["osqp"]["plans"])))
    result["qps"] = len(qps)
    result["note"] = duration_note
    return result


def c_part(loops: dict, work: Path) -> dict:
    """Part 3: the C export of each solver on both recorded runs."""
    from mpc_share.codegen import write_reference

    drv, veh, trk = load_driver(DRIVER), load_vehicle(), load_track(TRACK)
    out = {}
    for solver in SOLVERS:
        st = MPCSettings(qp=QPOptions(solver=solver))
        folder = work / solver
        export_solver(folder, settings=st, driver=drv, vehicle=veh, track_for_reference=trk)
        build_c(folder, ("build/mpc_share_bench",))
        res = {}
        for name, run in loops[solver].items():
            path = folder / f"{name.replace(' ', '_').replace('/', '')}.bin"
            write_reference(path, run, st.horizon)
            res[name] = run_c_bench(folder, path, first_cores(1), pause_us=PAUSE_US)
        reference = read_reference(folder / "reference.bin")
        res["reference_cap_hits"] = int(np.sum(reference.qp_status == QP_STATUS["iteration_cap"]))
        out[solver] = res
    return out


def step_time_model(c: dict, solver: str) -> dict:
    """The worst-case model of the generated header, from the sweep replay of ``solver``.

    On the thread CPU time of the steps that rebuild the QP matrices (the most expensive
    kind; CPU time leaves out the time other processes held the core, which no bound
    covers under normal scheduling): ``rest`` is the largest of those with at most
    ``BASE_ITER`` iterations; the cost of one iteration the p99 of (CPU time − the
    median of the former) / iterations over those with at least 10 iterations (a
    percentile: one step slowed by another process would otherwise set it alone).
    """
    t, it = c["sweep"]["cpu_us"], c["sweep"]["qp_iter"]
    updated = c["sweep"]["matrices_updated"] == 1
    base = updated & (it <= BASE_ITER[solver])
    rest = float(np.max(t[base]))
    many = updated & (it >= 10)
    slope = (t[many] - float(np.median(t[base]))) / it[many]
    per_iter = float(np.percentile(slope, 99)) if many.any() else 0.0
    return {"rest_us": round(rest, 1), "per_iteration_us": round(max(per_iter, 0.0), 2),
            "cpu": cpu_model()}


def report(loops: dict, rep: dict, c: dict | None) -> str:
    st = MPCSettings()
    caps = {"daqp": st.qp.daqp.iter_limit, "osqp": st.qp.osqp.max_iter}
    load = os.getloadavg()[0]
    lines = [f"CPU: {cpu_model()}, {os.cpu_count()} logical cores, load average {load:.2f}, "
             "normal scheduling (SCHED_OTHER), timed parts pinned to one core, "
             f"{PAUSE_US} µs pause after each step; partner mode, N = {st.horizon}, "
             f"{st.torque_moves} torque moves, {DRIVER} on {TRACK}.",
             "", "Command: `python benchmarks/qp_solvers.py --out "
             "benchmarks/results/qp_solvers.md`", "",
             "QP sizes: OSQP 60 variables, 170 rows (50 slack variables and their rows); "
             "DAQP 10 variables, 70 rows (10 simple bounds, 50 soft lane rows, 10 rate rows).",
             "", "### Closed loop in Python (controller step: measurements → torque)", "",
             "| solver | run | steps | iter median | p99 | max | cap | cap hits | fallbacks "
             "| step µs median | p99 | max |", "|---|---|---:|---:|---:|---:|---:|---:|---:|"
             "---:|---:|---:|"]
    for s in SOLVERS:
        for name, run in loops[s].items():
            solved = run.qp_status != 0
            lines.append(f"| {s} | {name} | {run.steps} | {_iters(run.qp_iter[solved])} | "
                         f"{caps[s]} | {int(np.sum(run.qp_status == 7))} | "
                         f"{int(np.sum(run.fallback != 0))} | {_stats(run.step_us[1:])} |")
    for name in loops["daqp"]:
        a, b = loops["daqp"][name], loops["osqp"][name]
        lines.append(f"\nClosed-loop torque, DAQP run vs OSQP run ({name}): max |Δγ_a| = "
                     f"{np.max(np.abs(a.gamma_a - b.gamma_a)):.3g} N·m, median "
                     f"{np.median(np.abs(a.gamma_a - b.gamma_a)):.2g} N·m.")
    lines += ["", f"### Replay of the recorded 60 km/h QP sequence ({rep['qps']} QPs, "
              f"{rep['note']}), solver call only", "",
              "| solver | solve µs median | p99 | max | iter median | p99 | max "
              "| max plan error vs Clarabel, N·m |", "|---|---:|---:|---:|---:|---:|---:|---:|"]
    for s in SOLVERS:
        lines.append(f"| {s} | {_stats(rep[s]['us'])} | {_iters(rep[s]['iter'])} | "
                     f"{rep[s]['clarabel_max']:.2g} |")
    lines.append(f"\nDAQP vs OSQP torque plans: max difference {rep['plan_diff_max']:.3g} N·m "
                 "(OSQP stops at eps 1e-3).")
    if c is not None:
        lines += ["", "### Generated C step (gcc -O2, `mpc_share_bench`)", "",
                  "| solver | run | step µs median | p99 | max | CPU µs median | p99 | max "
                  "| iter median | p99 | max |", "|---|---|---:|---:|---:|---:|---:|---:|---:|"
                  "---:|---:|"]
        for s in SOLVERS:
            for name in loops[s]:
                r = c[s][name]
                lines.append(f"| {s} | {name} | {_stats(r['step_us'])} | "
                             f"{_stats(r['cpu_us'])} | {_iters(r['qp_iter'])} |")
        lines += ["", "Worst-case model (the generated header's `MPC_SHARE_STEP_BOUND_US`; "
                  "matrix-update steps of the sweep):", "",
                  "| solver | cap | rest µs (max CPU, ≤ base iterations) | µs per iteration "
                  "(p99 CPU) | bound µs | steps above it: CPU time, elapsed | C reference "
                  "run cap hits |",
                  "|---|---:|---:|---:|---:|---:|---:|"]
        for s in SOLVERS:
            m = step_time_model(c[s], s)
            bound = m["rest_us"] + caps[s] * m["per_iteration_us"]
            wall = np.concatenate([c[s][name]["step_us"] for name in loops[s]])
            cpu = np.concatenate([c[s][name]["cpu_us"] for name in loops[s]])
            lines.append(f"| {s} | {caps[s]} | {m['rest_us']} | {m['per_iteration_us']} | "
                         f"{bound:.0f} | {int(np.sum(cpu > bound))}, {int(np.sum(wall > bound))}"
                         f" of {wall.size} | {c[s]['reference_cap_hits']} |")
        lines += ["", "STEP_TIME_MODEL = " + json.dumps(
            {s: step_time_model(c[s], s) for s in SOLVERS})]
    return "\n".join(lines) + "\n"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="40 s runs, no C part")
    parser.add_argument("--no-c", action="store_true", help="skip the C export part")
    parser.add_argument("--out", type=Path, help="also write the tables as Markdown here")
    args = parser.parse_args()
    duration = 40.0 if args.quick else None
    loops = closed_loops(duration)
    rep = replay(loops["daqp"]["60 km/h"], "40 s" if args.quick else "whole track")
    c = None
    if not (args.quick or args.no_c):
        with tempfile.TemporaryDirectory(prefix="qp_solvers_") as tmp:
            c = c_part(loops, Path(tmp))
    text = report(loops, rep, c)
    print(text)
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text("# QP solvers: OSQP and DAQP\n\n" + text)


if __name__ == "__main__":
    main()
