"""Closed-loop comparison of the assist modes; writes a Markdown report and PNG plots.

    python benchmarks/assist_comparison.py [--out benchmarks/results/assist_comparison.md]

Sections: the distraction scenario (the headline comparison of docs/mpc.md), the standard
scenarios (meander and highway: nominal driver, distraction, gust, driver/model mismatch), the
sharing-weight trade-off on the nominal meander, the accuracy of the far-angle
previews that justifies the default (``tangent``), and the engagement section
(``mpc-adaptive``, the hold forecast, hands-off, online identification;
``benchmarks/_engagement_section.py``). ``--only engagement`` runs that section alone.
Plots of ``y_cg``, ``gamma_d`` and ``gamma_a`` over distance go to ``<out stem>/`` and a
summary bar chart to ``<out stem>.png``.
"""

from __future__ import annotations

import argparse
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from mpc_share.experiments import (
    Scenario,
    compare,
    distraction_scenario,
    format_table,
    plot_outcomes,
    prediction_errors,
    run_scenario,
    standard_scenarios,
)
from mpc_share.mpc import Limits, MPCSettings, Weights
from mpc_share.params import load_vehicle
from mpc_share.road import load_track
from mpc_share.sim import lane_half_margin

sys.path.insert(0, str(Path(__file__).parent))
from _engagement_section import engagement_section  # noqa: E402

MODES = ("none", "mpc-disturbance", "mpc-partner")


def done_means(lines: list[str]) -> list:
    """Distraction scenario with the default and a doubled torque limit."""
    scenario = distraction_scenario()
    track, vehicle = load_track(scenario.track), load_vehicle()
    margin = lane_half_margin(track.lane_width, vehicle.width)
    outcomes = compare([scenario], MODES)
    strong = replace(scenario, name="distraction-arc/assist-max-10")
    outcomes_10 = compare([strong], MODES[1:],
                          settings=MPCSettings(limits=Limits(gamma_a_max=10.0)))
    by = {o.mode: o.metrics for o in outcomes}
    by10 = {o.mode: o.metrics for o in outcomes_10}
    cut = 1 - by["mpc-partner"]["max_abs_y"] / by["none"]["max_abs_y"]
    lines += [
        "## Distraction scenario (headline comparison)", "",
        "200 m straight then a left arc R = 120 m, 60 km/h, driver and model `paper:S4`, "
        "visual inputs frozen 3 s from t = 10 s, 30 s simulated; lane margin "
        f"|y_cg| ≤ {margin:.2f} m.", "",
        format_table(outcomes, markdown=True),
        "With `gamma_a_max = 10 N·m`:", "",
        "| mode | max_abs_y [m] | lane_exit_s [s] | max_abs_gamma_a [N·m] | qp_failures |",
        "|---|---:|---:|---:|---:|",
    ]
    for mode, m in by10.items():
        lines.append(f"| {mode} | {m['max_abs_y']:.3f} | {m['lane_exit_s']:.2f} "
                     f"| {m['max_abs_gamma_a']:.2f} | {m['qp_failures']:.0f} |")
    checks = [
        ("without assist the car leaves the lane", by["none"]["lane_exit_s"] > 0,
         f"lane_exit_s = {by['none']['lane_exit_s']:.2f} s, max |y| = "
         f"{by['none']['max_abs_y']:.3f} m"),
        ("mpc-partner (5 N·m) cuts max_abs_y by ≥ 60 %", cut >= 0.6, f"cut {100 * cut:.0f} %"),
        ("mpc-partner (10 N·m) keeps |y_cg| ≤ 0.85 m", by10["mpc-partner"]["max_abs_y"] <= margin,
         f"max |y| = {by10['mpc-partner']['max_abs_y']:.3f} m"),
        ("torque never above its limit",
         max(o.metrics["max_abs_gamma_a"] for o in outcomes) <= 5 + 1e-12
         and max(o.metrics["max_abs_gamma_a"] for o in outcomes_10) <= 10 + 1e-12, ""),
    ]
    lines += ["", "| check | result | measured |", "|---|---|---|"]
    lines += [f"| {name} | {'PASS' if ok else 'FAIL'} | {detail} |" for name, ok, detail in checks]
    lines.append("")
    return outcomes + outcomes_10


def findings(outcomes) -> list[str]:
    """Partner against disturbance on each nominal run, in numbers."""
    lines = ["## Conflict at equal lane keeping", ""]
    for name in ("meander/nominal", "highway/nominal"):
        m = {o.mode: o.metrics for o in outcomes if o.scenario.name == name}
        d, p = m["mpc-disturbance"], m["mpc-partner"]
        lines.append(
            f"- {name}: both MPC modes keep the lane (max |y| {d['max_abs_y']:.3f} m "
            f"disturbance, {p['max_abs_y']:.3f} m partner; without assist "
            f"{m['none']['max_abs_y']:.3f} m). Conflict ratio {d['conflict_ratio']:.3f} → "
            f"{p['conflict_ratio']:.3f}, conflict energy {d['conflict_energy']:.1f} → "
            f"{p['conflict_energy']:.1f} N²·m²·s, driver torque RMS {d['rms_gamma_d']:.2f} → "
            f"{p['rms_gamma_d']:.2f} N·m, steering SD {d['sd_delta']:.3f} → "
            f"{p['sd_delta']:.3f} rad (disturbance → partner); the partner mode centres the car "
            f"less and lets the driver keep more of its own line (rms |y| {d['rms_y']:.3f} → "
            f"{p['rms_y']:.3f} m).")
    hw = {o.mode: o.metrics for o in outcomes if o.scenario.name == "highway/nominal"}
    lines += ["", "The disturbance mode does not model that the driver reacts to the assist (the "
              "`+gamma_a` term of the NMS and the stretch reflex on `delta`), so with the same "
              "weights its loop gain through the driver is wrong: it pushes harder against the "
              "driver and, on the highway, keeps oscillating with the driver (steering SD "
              f"{hw['mpc-disturbance']['sd_delta']:.3f} rad against "
              f"{hw['none']['sd_delta']:.3f} rad for the driver alone and "
              f"{hw['mpc-partner']['sd_delta']:.3f} rad with the partner mode; see "
              "`assist_comparison/highway_nominal.png`).", ""]
    return lines


def sharing_tradeoff(lines: list[str]) -> None:
    """Sharing weight against offset weight on the nominal meander, both MPC modes."""
    scenario = standard_scenarios(("meander",))[0]
    lines += ["## Sharing weight on the nominal meander", "",
              "Same weights for both modes; the default is `w_share = 0.5`.", "",
              "| w_share | mode | max_abs_y [m] | rms_y [m] | sd_delta [rad] | rms_gamma_d [N·m] "
              "| conflict_ratio | conflict_energy [N²·m²·s] | qp_failures |",
              "|---:|---|---:|---:|---:|---:|---:|---:|---:|"]
    for w_share in (0.1, 0.5, 1.0):
        settings = MPCSettings(weights=Weights(w_share=w_share))
        for mode in MODES[1:]:
            m = run_scenario(scenario, mode, settings=settings).metrics
            lines.append(f"| {w_share} | {mode} | {m['max_abs_y']:.3f} | {m['rms_y']:.3f} "
                         f"| {m['sd_delta']:.3f} | {m['rms_gamma_d']:.2f} "
                         f"| {m['conflict_ratio']:.3f} | {m['conflict_energy']:.1f} "
                         f"| {m['qp_failures']:.0f} |")
    lines.append("")


def preview_accuracy(lines: list[str]) -> None:
    """Open-loop prediction errors of the partner model per far-angle preview."""
    scenarios = [standard_scenarios(("meander",))[0], standard_scenarios(("highway",))[0],
                 Scenario("distraction-arc/no-distraction", "distraction", 60 / 3.6,
                          "paper:S4", "paper:S4", duration=30.0)]
    lines += ["## Far-angle preview", "",
              "The driver drives alone; every 0.2 s the partner prediction model (DVR, the "
              "driver's own parameters) is run 2 s ahead from the estimated state and "
              "compared with the simulation, which uses the geometric tangent-point far "
              "angle. RMS errors over the horizon (and at its end):", "",
              "| scenario | preview | gamma_d [N·m] | gamma_d at 2 s | y_cg [m] | y_cg at 2 s |",
              "|---|---|---:|---:|---:|---:|"]
    for scenario in scenarios:
        for preview, e in prediction_errors(scenario).items():
            lines.append(f"| {scenario.name} | {preview} | {e['gamma_d_rms']:.3f} "
                         f"| {e['gamma_d_end']:.3f} | {e['y_cg_rms']:.3f} "
                         f"| {e['y_cg_end']:.3f} |")
    lines += ["", "`tangent` = the track's tangent-point table along the previewed arc "
              "length at the measured offset; `held` = the measured far angle held; "
              "`linear` = `D_far·rho` (the synthesis model).", ""]


def summary_plot(outcomes, path: Path) -> None:
    """Bar chart of max |y_cg| and conflict energy per scenario and mode."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = list(dict.fromkeys(o.scenario.name for o in outcomes))
    fig, axes = plt.subplots(2, 1, figsize=(11, 6.5), sharex=True)
    width = 0.27
    for i, mode in enumerate(MODES):
        values = {o.scenario.name: o.metrics for o in outcomes if o.mode == mode}
        x = np.arange(len(names)) + (i - 1) * width
        axes[0].bar(x, [values[n]["max_abs_y"] if n in values else np.nan for n in names],
                    width, label=mode)
        axes[1].bar(x, [values[n]["conflict_energy"] if n in values else np.nan
                        for n in names], width, label=mode)
    axes[0].axhline(0.85, color="k", linestyle="--", linewidth=0.8)
    axes[0].set_ylabel("max |y_cg| [m]")
    axes[1].set_ylabel("conflict energy [N²·m²·s]")
    axes[1].set_xticks(np.arange(len(names)), names, rotation=30, ha="right")
    axes[0].legend(fontsize="small")
    for ax in axes:
        ax.grid(True, axis="y", alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path,
                        help="report (default results/assist_comparison.md, with --only "
                        "engagement results/assist_comparison_engagement.md: a partial "
                        "run does not replace the whole report)")
    parser.add_argument("--only", choices=("all", "engagement"), default="all",
                        help="engagement: only the adaptive-authority section")
    args = parser.parse_args()
    if args.out is None:
        name = "assist_comparison" + ("_engagement" if args.only == "engagement" else "")
        args.out = Path(__file__).parent / "results" / f"{name}.md"
    start = time.perf_counter()
    command = " ".join(["python benchmarks/assist_comparison.py", *sys.argv[1:]])
    lines = ["# Assist comparison", "",
             f"Command: `{command}`. Default MPC settings: `{MPCSettings().to_dict()}`.", ""]
    plot_dir = args.out.with_suffix("")
    if args.only == "engagement":
        engagement_section(lines, plot_dir)
        lines.append(f"Wall time of this report: {time.perf_counter() - start:.0f} s.")
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text("\n".join(lines) + "\n")
        print("\n".join(lines))
        return
    outcomes = done_means(lines)
    standard = compare(standard_scenarios(), MODES)
    lines += findings(standard)
    lines += ["## Standard scenarios", "",
              "Nominal driver `paper:S1` (simulated and in the controller); mismatch: the "
              "controller models S1, `paper:S4` drives. Meander at 60 km/h, highway at "
              "100 km/h. Distraction: visual inputs frozen 3 s from 15 m before the first "
              "bend; gust: 2000 N to the right for 2 s, 3 s before the first bend.", "",
              format_table(standard, markdown=True)]
    sharing_tradeoff(lines)
    preview_accuracy(lines)
    engagement_section(lines, plot_dir)
    lines.append(f"Wall time of this report: {time.perf_counter() - start:.0f} s.")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    plot_outcomes(outcomes + standard, plot_dir)
    summary_plot(outcomes + standard, args.out.with_suffix(".png"))
    args.out.write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    print(f"written {args.out}, {args.out.with_suffix('.png')} and plots in {plot_dir}/")


if __name__ == "__main__":
    main()
