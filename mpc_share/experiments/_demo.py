"""The main job end to end on built-in data (``mpc-share demo``).

1. A "human" log: ``paper:S1`` with motor and sensor noise drives ``meander`` at a speed
   it chooses itself (slowing in bends, as the paper's participants kept speed control).
2. Identification of the driver from that log: P1→P2, validated on P2→P3.
3. The identified model steers by itself with the human's speed profile and is compared
   with the human (the paper's Figure 4 and its validation figures).
4. The shared-control MPC with the identified driver as partner through a distraction,
   compared with no assist and with the driver-as-disturbance MPC.
5. The C export of that controller, and its check if a compiler is present.
"""

from __future__ import annotations

import json
import os
import subprocess
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from mpc_share._options import option

__all__ = ["run_demo", "paper_validation"]


def paper_validation(log: dict[str, np.ndarray]) -> dict[str, float]:
    """The paper's validation figures of a log: max |y_cg| and its SD (m), SD of delta_sw
    (rad)."""
    return {"max_lateral_m": float(np.max(np.abs(log["y_cg"]))),
            "sd_lateral_m": float(np.std(log["y_cg"])),
            "sd_steering_rad": float(np.std(log["delta_sw"]))}


class _Steps:
    """Numbered steps on the status line, each with timed progress lines inside it."""

    def __init__(self, status: Callable[[str], None], total: int) -> None:
        self.status, self.total, self.index = status, total, 0
        self.started = self.step_started = time.perf_counter()
        self.timings: dict[str, float] = {}
        self.key = ""

    def start(self, key: str, title: str) -> None:
        self.index += 1
        self.key = key
        self.step_started = time.perf_counter()
        self.status(f"[{self.index}/{self.total}] {title}")

    def say(self, message: str) -> None:
        self.status(f"      {time.perf_counter() - self.step_started:5.1f} s  {message}")

    def end(self) -> None:
        elapsed = time.perf_counter() - self.step_started
        self.timings[self.key] = elapsed
        total = time.perf_counter() - self.started
        self.status(f"      {elapsed:5.1f} s  done (total {total:.1f} s)")


def run_demo(out_dir: str | Path, *, seed: int = 7, export: bool = True,
             status: Callable[[str], None] = print) -> dict[str, Any]:
    """Run the five steps, write logs, results and figures to ``out_dir``.

    ``status`` receives one line per step and timed progress lines inside each step
    (compilations of the models, solver iterations, the C export and its build).
    Returns the summary (also written to ``out_dir/summary.json``); ``timings_s`` holds
    the wall time of each step, s.
    """
    from mpc_share import _compiled

    steps = _Steps(status, 5 if export else 4)
    _compiled.set_compile_reporter(steps.say)
    try:
        return _run_demo(Path(out_dir), seed, export, steps)
    finally:
        _compiled.set_compile_reporter(None)


def _run_demo(out: Path, seed: int, export: bool, steps: _Steps) -> dict[str, Any]:
    from mpc_share._compiled import c_compiler
    from mpc_share._modes import ASSIST_MODES, PARTNER
    from mpc_share.experiments._scenarios import Scenario, compare, plot_outcomes
    from mpc_share.identification import identify, render_plots, resolve_range
    from mpc_share.logs import write_log
    from mpc_share.mpc import MPCSettings
    from mpc_share.params import load_driver, load_vehicle
    from mpc_share.plotting import figure4, save_figure, timing_histogram
    from mpc_share.road import load_track
    from mpc_share.sim import (
        Distraction,
        curve_speed_profile,
        lane_half_margin,
        simulate,
        time_profile,
    )

    out.mkdir(parents=True, exist_ok=True)
    # The machine's load says how much of the wall time was waiting for a core.
    summary: dict[str, Any] = {"figures": {}, "load_average_start": list(os.getloadavg())}
    track, vehicle, truth = load_track("meander"), load_vehicle(), load_driver("paper:S1")
    margin = lane_half_margin(track.lane_width, vehicle.width)

    steps.start("simulate", "simulating the 'human' driver paper:S1 on meander (noise on)")
    s_prof, v_prof = curve_speed_profile(track, 70 / 3.6, a_lat=3.0)
    human = simulate(track, vehicle, truth, time_profile(s_prof, v_prof), motor_noise=0.5,
                     measurement_noise=0.01, seed=seed).log
    write_log(out / "human.csv", human)
    steps.say(f"{human['t'][-1]:.0f} s of driving logged to human.csv")
    steps.end()

    steps.start("identify", "identifying the driver from the log (P1→P2, validation P2→P3)")
    ident_range = resolve_range("P1:P2", human, track, option("ident_range"))
    valid_range = resolve_range("P2:P3", human, track, option("valid_range"))

    def iteration(k: int, objective: float, gap: float) -> None:
        if k % 5 == 0:
            steps.say(f"IPOPT iteration {k}: objective {objective:.4e}, max gap {gap:.1e}")

    result = identify(human, vehicle, ident_range=ident_range, valid_range=valid_range,
                      files=["human.csv"], progress=iteration)
    steps.say(f"IPOPT {result.solver['status']} after {result.solver['iterations']} "
              "iterations; drawing the fit and residual plots")
    (out / "identified.json").write_text(result.to_json())
    for name, png in render_plots(result).items():
        path = out / f"identification_{name}.png"
        path.write_bytes(png)
        summary["figures"][f"identification_{name}"] = str(path)
    summary["identification"] = {
        name: {"value": est.value, "ci95": list(est.ci95), "truth": getattr(truth, name)}
        for name, est in result.params.items()}
    summary["fit"] = result.fit
    summary["solver"] = {k: result.solver[k] for k in ("status", "iterations", "wall_s")}
    steps.end()

    steps.start("model", "the identified model steers by itself with the human's speed")
    model = simulate(track, vehicle, result.driver, (human["t"], human["v"])).log
    write_log(out / "model.csv", model)
    fig4 = out / "figure4_human_vs_model.png"
    s_of = np.asarray(human["s"])
    t_of = np.asarray(human["t"])
    to_s = [float(np.interp(t, t_of, s_of)) for t in (*ident_range, *valid_range)]
    save_figure(figure4(human, model, track, ident_range=(to_s[0], to_s[1]),
                        valid_range=(to_s[2], to_s[3]), margin=margin), fig4)
    summary["figures"]["figure4"] = str(fig4)
    summary["validation"] = {"human": paper_validation(human),
                             "model": paper_validation(model)}
    steps.end()

    steps.start("shared_control", "shared-control MPC with the identified driver as partner, "
                "through a distraction")
    bend = track.first_bend_start()
    speed = 60 / 3.6
    scenario = Scenario("demo/distraction", "meander", speed, "paper:S1",
                        str(out / "identified.json"),
                        distractions=(Distraction(bend / speed - 1.0, 3.0),), duration=35.0)
    outcomes = compare([scenario], tuple(ASSIST_MODES),
                       progress=lambda text: steps.say(f"closed loop {text}"))
    for path in plot_outcomes(outcomes, out):
        summary["figures"]["shared_control"] = str(path)
    summary["shared_control"] = {o.mode: {k: o.metrics[k] for k in (
        "max_abs_y", "lane_exit_s", "rms_gamma_a", "conflict_ratio", "conflict_energy",
        "qp_failures") if k in o.metrics} for o in outcomes}
    partner = next(o for o in outcomes if ASSIST_MODES[o.mode] == PARTNER)
    partner_log = partner.result.log
    # One log row per log_dt, one QP per control period: keep one row per QP.
    period = max(1, int(round(MPCSettings().dt / partner.result.info["log_dt"])))
    qp_us = partner_log["qp_solve_us"][::period]
    summary["timing_python_qp_us"] = {"median": float(np.median(qp_us)),
                                      "p99": float(np.percentile(qp_us, 99))}
    timing_png = out / "mpc_timing.png"
    solver = MPCSettings().qp.solver.upper()
    summary["timing_python_qp_us"]["solver"] = solver
    save_figure(timing_histogram({f"Python controller, {solver} solve": qp_us},
                                 context="in the demo's partner run, unpinned, "
                                         "SCHED_OTHER", title=f"{solver} QP solve time",
                                 what=f"time per {solver} solve call"), timing_png)
    summary["figures"]["mpc_timing"] = str(timing_png)
    steps.end()

    summary["export"] = {"done": False}
    if export:
        compiler = c_compiler()
        steps.start("export", "exporting the C solver" + (" and running its check" if compiler
                                                          else " (no C compiler)"))
        from mpc_share.codegen import export_solver

        folder = out / "solver"
        info = export_solver(folder, driver=result.driver, vehicle=vehicle, progress=steps.say)
        summary["export"] = {"done": True, "folder": str(folder), "check": None,
                             **{k: v for k, v in vars(info).items()
                                if isinstance(v, str | int | float | bool)}}
        if compiler:
            steps.say(f"building the C solver: make -j2 all ({compiler} -O2)")
            build = _make(folder, "all", steps.say)
            steps.say("replaying the reference run in C: make check")
            check = _make(folder, "check", steps.say)
            passed = build.returncode == 0 and check.returncode == 0
            summary["export"]["check"] = "passed" if passed else "FAILED"
            summary["export"]["check_output"] = (check.stdout.strip().splitlines()[-3:]
                                                 if build.returncode == 0
                                                 else build.stdout.strip().splitlines()[-3:])
            steps.say(f"check {summary['export']['check']}")
        steps.end()
    summary["timings_s"] = dict(steps.timings)
    summary["wall_s"] = time.perf_counter() - steps.started
    (out / "summary.json").write_text(json.dumps(summary, indent=2, default=float))
    return summary


def _compile_count(folder: Path, target: str) -> int:
    """How many C files ``make TARGET`` will compile (from a dry run)."""
    dry = subprocess.run(["make", "-n", "-C", str(folder), target], capture_output=True,
                         text=True)
    return sum(" -c " in line for line in dry.stdout.splitlines())


def _make(folder: Path, target: str, say: Callable[[str], None], heartbeat_s: float = 15.0
          ) -> subprocess.CompletedProcess:
    """Run ``make -j2 TARGET``, saying which file the compiler starts on (k of n), and
    every ``heartbeat_s`` seconds of silence which files it is still on."""
    import queue
    import threading

    total = _compile_count(folder, target)
    # One merged stream: reading two pipes in turn could block on the other one.
    process = subprocess.Popen(["make", "-j2", "-C", str(folder), target],
                               stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    assert process.stdout is not None
    pending: queue.Queue[str | None] = queue.Queue()

    def pump(stream) -> None:
        for text in stream:
            pending.put(text)
        pending.put(None)

    threading.Thread(target=pump, args=(process.stdout,), daemon=True).start()
    lines: list[str] = []
    running: list[str] = []  # the last two files started (make -j2)
    while True:
        try:
            line = pending.get(timeout=heartbeat_s)
        except queue.Empty:
            say(f"  make still running (last started: {', '.join(running) or 'none'})")
            continue
        if line is None:
            break
        lines.append(line)
        words = line.split()
        if " -c " in line:
            source = next((w for w in words if w.endswith(".c")), words[-1])
            running = [*running[-1:], source]
            say(f"  compiling {source} ({sum(' -c ' in x for x in lines)}/"
                f"{max(total, len(running))})")
        elif words and not words[0].startswith("make"):
            say(f"  {line.strip()[:100]}")
    return subprocess.CompletedProcess(process.args, process.wait(), "".join(lines), "")


def format_summary(summary: dict[str, Any]) -> str:
    """The short text summary printed by ``mpc-share demo``."""
    lines = ["", "Identified driver (truth: paper:S1)",
             f"  {'param':<6} {'value':>9} {'95% CI':>22} {'truth':>8}"]
    for name, est in summary["identification"].items():
        lo, hi = est["ci95"]
        lines.append(f"  {name:<6} {est['value']:>9.4g} [{lo:>9.4g}, {hi:>9.4g}] "
                     f"{est['truth']:>8.4g}")
    fit = summary["fit"]
    lines.append("  fit (NRMSE %): " + ", ".join(
        f"{seg} {out} {fit[seg][out]['fit_percent']:.1f}" for seg in fit for out in fit[seg]))
    sol = summary["solver"]
    lines.append(f"  solver {sol['status']} in {sol['iterations']} iterations, "
                 f"{sol['wall_s']:.2f} s")
    h, m = summary["validation"]["human"], summary["validation"]["model"]
    lines += ["", "Identified model driving alone vs the human (paper: 0.9 vs 0.81 m, SD "
              "steering 0.26 vs 0.21 rad)",
              f"  max lateral deviation {h['max_lateral_m']:.2f} vs {m['max_lateral_m']:.2f} m,"
              f" SD {h['sd_lateral_m']:.2f} vs {m['sd_lateral_m']:.2f} m, SD steering angle "
              f"{h['sd_steering_rad']:.2f} vs {m['sd_steering_rad']:.2f} rad", "",
              "Distraction before the first bend (3 s without visual input)",
              f"  {'assist':<16} {'max|y| m':>9} {'exit s':>7} {'rms Γa':>7} "
              f"{'conflict':>9} {'energy':>8}"]
    for mode, met in summary["shared_control"].items():
        lines.append(f"  {mode:<16} {met['max_abs_y']:>9.3f} {met['lane_exit_s']:>7.2f} "
                     f"{met['rms_gamma_a']:>7.2f} {met['conflict_ratio']:>9.3f} "
                     f"{met['conflict_energy']:>8.2f}")
    tp = summary["timing_python_qp_us"]
    # The solver's own timer: DAQP solves these warm-started QPs in about a microsecond.
    lines.append(f"  Python controller QP solve ({tp.get('solver', 'QP')}'s own timer): "
                 f"median {tp['median']:.2f} µs, p99 {tp['p99']:.2f} µs")
    ex = summary["export"]
    if ex.get("done"):
        lines.append(f"\nC solver exported to {ex['folder']}: check "
                     f"{ex['check'] or 'not run (no C compiler)'}")
    lines.append(f"\nfigures: {', '.join(Path(p).name for p in summary['figures'].values())}")
    timings = ", ".join(f"{k} {v:.1f} s" for k, v in summary.get("timings_s", {}).items())
    lines.append(f"done in {summary['wall_s']:.1f} s ({timings}; load average at the start "
                 f"{summary['load_average_start'][0]:.1f})")
    return "\n".join(lines)
