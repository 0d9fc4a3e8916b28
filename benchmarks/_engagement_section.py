"""The engagement / adaptive-authority / online-identification section of
``benchmarks/assist_comparison.py`` (kept apart so that each file stays short)."""

from __future__ import annotations

import os
from dataclasses import replace
from pathlib import Path

import numpy as np
from _adaptive_tradeoffs import MARGIN, detector_tuning_section, lane_risk_section
from _adaptive_tradeoffs import check as _check
from _handback_tradeoffs import handback_section

from mpc_share.experiments import (
    builtin_scenario,
    format_table,
    plot_outcomes,
    run_scenario,
    standard_scenarios,
)
from mpc_share.experiments._engagement import (
    conflict_energy_between,
    detection_report,
    identification_report,
    step_timing,
)
from mpc_share.mpc import MPCSettings
from mpc_share.mpc._engagement import EngagementSettings
from mpc_share.params import load_driver
from mpc_share.plotting import save_figure
from mpc_share.plotting_adaptive import engagement_figure, online_parameters_figure

HOLD = "mpc-disturbance (hold)"


def _run(scenario, mode: str):
    """One outcome; ``HOLD`` is mpc-disturbance with the hold forecast."""
    if mode == HOLD:
        outcome = run_scenario(scenario, "mpc-disturbance",
                               settings=MPCSettings(forecast="hold"))
        return replace(outcome, mode=HOLD)
    return run_scenario(scenario, mode)


def _max_y_between(outcome, t0: float, t1: float) -> float:
    log = outcome.result.log
    inside = (log["t"] >= t0) & (log["t"] < t1)
    return float(np.max(np.abs(log["y_cg"][inside])))


def engagement_section(lines: list[str], plot_dir: Path) -> list:
    """Append the section; returns the outcomes (for the summary plots)."""
    modes = ("none", "mpc-disturbance", HOLD, "mpc-partner", "mpc-adaptive")
    checks: list[str] = []
    lines += ["## Engagement, adaptive authority and online identification", "",
              "`mpc-adaptive`: the partner MPC whose prediction (driver torque equation "
              "scaled by the engagement: a disengaged driver holds the torque) and sharing "
              "weight (`engagement·w_share`) follow the engagement estimated from the "
              "driver-model torque innovation (CUSUM, docs/mpc.md). `mpc-disturbance "
              "(hold)`: the disturbance mode with `forecast = \"hold\"` (the measured "
              "driver torque held over the horizon) instead of today's `model`.", ""]

    # Distraction arc.
    arc = builtin_scenario("distraction-arc")
    out_arc = [_run(arc, m) for m in modes]
    by = {o.mode: o for o in out_arc}
    window = {m: _max_y_between(o, 10.0, 16.0) for m, o in by.items()}
    ad, hold = by["mpc-adaptive"].metrics, by[HOLD].metrics
    lines += ["### Distraction arc", "", format_table(out_arc, markdown=True),
              "max |y_cg| from the start of the distraction to 3 s after its end "
              "(10–16 s): " + ", ".join(f"{m} {v:.3f} m" for m, v in window.items()) + ".",
              ""]
    t_peak = float(by["mpc-partner"].result.log["t"][
        np.argmax(np.abs(by["mpc-partner"].result.log["y_cg"]))])
    t_peak_ad = float(by["mpc-adaptive"].result.log["t"][
        np.argmax(np.abs(by["mpc-adaptive"].result.log["y_cg"]))])
    checks += [
        _check("distraction arc: mpc-adaptive max |y_cg| ≤ 0.40 m over the 30 s",
               ad["max_abs_y"] <= 0.40,
               f"{ad['max_abs_y']:.3f} m at t = {t_peak_ad:.1f} s (partner "
               f"{by['mpc-partner'].metrics['max_abs_y']:.3f} m, its peak at t = "
               f"{t_peak:.1f} s: the engaged driver's own line in the arc); over 10–16 s "
               f"{window['mpc-adaptive']:.3f} m (partner {window['mpc-partner']:.3f} m)"),
        _check("distraction arc: mpc-adaptive |gamma_a| ≤ 5 N·m, rate ≤ 25 N·m/s",
               ad["max_abs_gamma_a"] <= 5 + 1e-9 and ad["max_rate_gamma_a"] <= 25 + 1e-6,
               f"{ad['max_abs_gamma_a']:.2f} N·m, {ad['max_rate_gamma_a']:.1f} N·m/s"),
        _check("distraction arc: mpc-disturbance --forecast hold keeps the lane",
               hold["lane_exit_s"] == 0 and hold["max_abs_y"] <= MARGIN,
               f"max |y| {hold['max_abs_y']:.3f} m, lane exit {hold['lane_exit_s']:.2f} s "
               f"(model forecast: {by['mpc-disturbance'].metrics['max_abs_y']:.3f} m, "
               f"{by['mpc-disturbance'].metrics['lane_exit_s']:.2f} s)"),
    ]

    # Hands-off bend.
    bend = builtin_scenario("hands-off-bend")
    out_bend = [_run(bend, m) for m in modes]
    bb = {o.mode: o.metrics for o in out_bend}
    lines += ["### Hands off at the entry of a bend", "",
              "`bend150`: 200 m straight, then a left arc R = 150 m, 60 km/h, `paper:S1`; "
              "hands off (no driver torque, no neuromuscular stiffness) for 4 s from "
              "t = 12 s, the arc entry.", "", format_table(out_bend, markdown=True)]
    checks.append(_check(
        "hands-off bend: mpc-adaptive |y_cg| ≤ 0.85 m with |gamma_a| ≤ 5 N·m",
        bb["mpc-adaptive"]["max_abs_y"] <= MARGIN
        and bb["mpc-adaptive"]["max_abs_gamma_a"] <= 5 + 1e-9,
        f"{bb['mpc-adaptive']['max_abs_y']:.3f} m, {bb['mpc-adaptive']['max_abs_gamma_a']:.2f} "
        f"N·m (none {bb['none']['max_abs_y']:.2f} m, partner "
        f"{bb['mpc-partner']['max_abs_y']:.3f} m)"))

    # Nominal runs.
    nominal = [s for s in standard_scenarios() if s.name.endswith("/nominal")]
    out_nom = [_run(s, m) for s in nominal for m in ("mpc-partner", HOLD, "mpc-adaptive")]
    lines += ["### Nominal meander and highway (S1)", "", format_table(out_nom, markdown=True)]
    for s in nominal:
        m = {o.mode: o for o in out_nom if o.scenario.name == s.name}
        p, a = m["mpc-partner"].metrics, m["mpc-adaptive"].metrics
        det = detection_report(m["mpc-adaptive"].result.log)
        checks.append(_check(
            f"{s.name}: mpc-adaptive conflict energy ≤ partner + 10 %, lane kept, no alarm",
            a["conflict_energy"] <= 1.1 * p["conflict_energy"] and a["lane_exit_s"] == 0
            and det["false_alarms"] == 0,
            f"{a['conflict_energy']:.1f} vs {p['conflict_energy']:.1f} N²·m²·s "
            f"({100 * (a['conflict_energy'] / p['conflict_energy'] - 1):+.1f} %), max |y| "
            f"{a['max_abs_y']:.3f} m, {det['false_alarms']:.0f} false alarms"))

    # Detection delay and false alarms.
    runs = [(arc.name, by["mpc-adaptive"], arc.distractions),
            (bend.name, next(o for o in out_bend if o.mode == "mpc-adaptive"), bend.hands_off)]
    for s in standard_scenarios():
        if s.name.endswith("/distraction"):
            runs.append((s.name, _run(s, "mpc-adaptive"), s.distractions))
    runs += [(o.scenario.name, o, ()) for o in out_nom if o.mode == "mpc-adaptive"]
    # The controller models S1 while S4 drives (no online identification): no event.
    runs += [(s.name, _run(s, "mpc-adaptive"), ()) for s in standard_scenarios()
             if s.name.endswith("/mismatch")]
    es = EngagementSettings()
    lines += ["### Engagement detection", "",
              "Rule: CUSUM of the normalised innovation "
              f"`z = |gamma_d − gamma_hat|/(s + {es.c_rel:g}·|gamma_hat|)` (`s` the RMS of "
              f"the evidence-free innovation, {es.sigma_floor:g}–{es.sigma_0:g} N·m: a mean "
              f"square with `sigma_0` weighing {es.scale_prior:g} s from start-up, then "
              f"running over {es.scale_time:g} s) with drift {es.kappa:g} and threshold "
              f"{es.threshold:g}, evidence ignored for {es.blank_time:g} s after a jump of "
              "the tangent point (a far-angle step over "
              f"{es.far_jump:g} rad, or a change of the step over {es.far_jerk:g} rad, "
              "between two samples; docs/mpc.md). Delay from the start of the event to the flag; "
              "evidence = the first sample with `z` above the drift (before it the "
              "distracted driver's torque equals an attentive one's: on a straight road "
              "the frozen view is the real one); false alarm = a flag starting outside "
              "every event and the 3 s after it.", "",
              "| run | alarms | false alarms | delay [s] | evidence [s] | delay after "
              "evidence [s] | \\|innovation\\| [N·m] |", "|---|---:|---:|---:|---:|---:|---:|"]
    for name, outcome, events in runs:
        d = detection_report(outcome.result.log, events)
        lines.append(f"| {name} | {d['alarms']:.0f} | {d['false_alarms']:.0f} | "
                     f"{d.get('delay_s', float('nan')):.2f} | "
                     f"{d.get('evidence_s', float('nan')):.2f} | "
                     f"{d.get('delay_after_evidence_s', float('nan')):.2f} | "
                     f"{_innovation(outcome.result.log, events):.3f} |")
    arc_det = detection_report(by["mpc-adaptive"].result.log, arc.distractions)
    lines += ["", "\\|innovation\\|: at the first evidence for the runs with an event, the "
              "largest over the samples the detector weighs for the others (an attentive "
              "driver: the torque evidence of a distraction must exceed it; the samples "
              "blanked after a jump of the tangent point reach "
              + ", ".join(f"{name} {_blanked_max(o.result.log):.3f} N·m"
                          for name, o, events in runs if not events) + ")."]
    checks.append(_check(
        "distraction arc: detection delay ≤ 0.5 s",
        arc_det["delay_s"] <= 0.5,
        f"{arc_det['delay_s']:.2f} s from the start of the distraction, "
        f"{arc_det['delay_after_evidence_s']:.2f} s from the first evidence in the torque "
        f"({arc_det['evidence_s']:.2f} s after the start)"))
    lines.append("")

    lines += lane_risk_section(checks, out_nom)
    lines += handback_section(checks, {name: o for name, o, events in runs if events})
    lines += detector_tuning_section(out_nom)

    # Online identification.
    lines += _online_section(checks, plot_dir)
    lines += ["### Checks", "", "| check | result | measured |", "|---|---|---|", *checks, ""]

    plot_dir.mkdir(parents=True, exist_ok=True)
    save_figure(engagement_figure({"mpc-adaptive": by["mpc-adaptive"].result.log},
                                  arc.events, "distraction arc: engagement detection"),
                plot_dir / "engagement_distraction_arc.png")
    save_figure(engagement_figure(
        {"mpc-adaptive": next(o for o in out_bend if o.mode == "mpc-adaptive").result.log},
        bend.events, "hands-off bend: engagement detection"),
        plot_dir / "engagement_hands_off_bend.png")
    outcomes = out_arc + out_bend
    plot_outcomes(outcomes, plot_dir)
    return outcomes


def _innovation(log, events) -> float:
    """|torque innovation| (N·m) at the first evidence of the first event, or the largest
    over a run without events on the samples the detector weighs (not blanked after a jump
    of the tangent point: there ``z`` is 0 while the innovation is not)."""
    nu = np.abs(np.asarray(log["torque_innovation"], dtype=float))
    t, z = log["t"], np.asarray(log["innovation_z"], dtype=float)
    if not events:
        return float(np.nanmax(nu[~_blanked(log)]))
    ev = events[0]
    evidence = np.flatnonzero((t >= ev.t0) & (z > EngagementSettings().kappa))
    return float(nu[evidence[0]]) if evidence.size else float("nan")


def _blanked(log) -> np.ndarray:
    """Samples blanked after a jump of the tangent point: an innovation the detector
    weighed as z = 0."""
    nu = np.abs(np.asarray(log["torque_innovation"], dtype=float))
    return (np.asarray(log["innovation_z"], dtype=float) == 0) & (nu > 0)


def _blanked_max(log) -> float:
    """Largest |torque innovation| (N·m) on the blanked samples (0 if none)."""
    nu = np.abs(np.asarray(log["torque_innovation"], dtype=float))
    blanked = _blanked(log)
    return float(np.max(nu[blanked])) if blanked.any() else 0.0


def _online_section(checks: list[str], plot_dir: Path) -> list[str]:
    sc = builtin_scenario("mismatch-online")
    truth, prior = load_driver(sc.driver), load_driver(sc.controller_driver)
    knows = replace(sc, name="mismatch-online/knows-S4", controller_driver=sc.driver,
                    online_identification=False)
    online = run_scenario(sc, "mpc-adaptive")
    rows = [("mpc-adaptive, online from paper:default", online),
            ("mpc-adaptive, knows paper:S4", run_scenario(knows, "mpc-adaptive")),
            ("mpc-partner, paper:default", run_scenario(sc, "mpc-partner")),
            ("mpc-partner, knows paper:S4", run_scenario(knows, "mpc-partner"))]
    log = online.result.log
    half = float(log["t"][-1]) / 2
    ident = identification_report(log, truth)
    timing = step_timing(log)
    lines = ["### Online identification (mismatch)", "",
             f"`paper:S4` drives the meander at 40–90 km/h (sinusoid, period 30 s, "
             f"{log['t'][-1]:.0f} s); the controller starts from `paper:default`. Window "
             "20 s, an update every 1 s (3 Gauss–Newton iterations, one per control step), "
             "the offline identifiability guard on every step.", "",
             "| controller | max_abs_y [m] | conflict energy [N²·m²·s] | second half "
             f"(t ≥ {half:.0f} s) [N²·m²·s] |", "|---|---:|---:|---:|"]
    ce2 = {}
    for label, o in rows:
        ce2[label] = conflict_energy_between(o.result.log, half)
        lines.append(f"| {label} | {o.metrics['max_abs_y']:.3f} | "
                     f"{o.metrics['conflict_energy']:.1f} | {ce2[label]:.1f} |")
    lines += ["", "| parameter | S4 | prior | final estimate | error at the end | largest "
              "error after convergence | identifiable |", "|---|---:|---:|---:|---:|---:|---|"]
    for name, p in ident["params"].items():
        lines.append(f"| {name} | {getattr(truth, name):g} | {getattr(prior, name):g} | "
                     f"{p['final']:.4g} | {100 * p['error']:.1f} % | "
                     f"{100 * p['max_error_after']:.1f} % | "
                     f"{'yes' if p['identifiable'] else 'no'} |")
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    lines += ["", f"Every identifiable parameter stays within 10 % of S4 from t = "
              f"{ident['converged_s']:.1f} s on (errors of `tau_p`, whose S4 value is 0, "
              "relative to its typical size 0.1 s).", "",
              f"Times on this machine (2 cores shared, load average {load:.1f} at the end of "
              "the run; CPU time of the controller's thread, and wall time, which also "
              "counts the waits for a core):", "",
              "| quantity | CPU median [ms] | CPU p99 [ms] | CPU max [ms] | wall median [ms] "
              "| wall p99 [ms] | wall max [ms] |", "|---|---:|---:|---:|---:|---:|---:|",
              f"| identification update ({timing['updates']:.0f} windows of 20 s) | "
              f"{timing['update_cpu_ms_median']:.1f} | {timing['update_cpu_ms_p99']:.1f} | "
              f"{timing['update_cpu_ms_max']:.1f} | {timing['update_ms_median']:.1f} | "
              f"{timing['update_ms_p99']:.1f} | {timing['update_ms_max']:.1f} |",
              f"| whole control step (MPC + identification slice) | "
              f"{timing['step_cpu_ms_median']:.2f} | {timing['step_cpu_ms_p99']:.2f} | "
              f"{timing['step_cpu_ms_max']:.1f} | {timing['step_ms_median']:.2f} | "
              f"{timing['step_ms_p99']:.2f} | {timing['step_ms_max']:.1f} |", "",
              f"Control steps over the 40 ms period: {timing['step_cpu_ms_over_period']:.0f} "
              f"in CPU time, {timing['step_ms_over_period']:.0f} in wall time.", ""]
    ref = ce2["mpc-adaptive, knows paper:S4"]
    got = ce2["mpc-adaptive, online from paper:default"]
    checks += [
        _check("mismatch: every identifiable parameter within 10 % of S4 within 60 s",
               ident["converged_s"] <= 60.0, f"from t = {ident['converged_s']:.1f} s on"),
        _check("mismatch: second-half conflict energy within 10 % of the controller "
               "that knows S4", abs(got / ref - 1) <= 0.1,
               f"{got:.1f} vs {ref:.1f} N²·m²·s ({100 * (got / ref - 1):+.1f} %)"),
        _check("mismatch: identification update ≤ 100 ms (median CPU), no step over 40 ms CPU",
               timing["update_cpu_ms_median"] <= 100 and timing["step_cpu_ms_over_period"] == 0,
               f"update median {timing['update_cpu_ms_median']:.1f} ms, p99 "
               f"{timing['update_cpu_ms_p99']:.1f} ms; longest step "
               f"{timing['step_cpu_ms_max']:.1f} ms CPU ({timing['step_ms_max']:.1f} ms wall, "
               f"{timing['step_ms_over_period']:.0f} steps over 40 ms wall)"),
    ]
    plot_dir.mkdir(parents=True, exist_ok=True)
    save_figure(online_parameters_figure(log, truth, prior, "mismatch-online: online "
                                         "identification of paper:S4 from paper:default"),
                plot_dir / "online_identification.png")
    return lines
