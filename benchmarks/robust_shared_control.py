"""Shared control closed on humans the controller does not know.

    nice python benchmarks/robust_shared_control.py [--out FILE.md] [--families a,b]
        [--drivers S1,S3] [--ident-assist mpc-partner|none] [--scenario-noise N·m]

For every human variant family × driver: the variant drives the meander with motor noise
and the car's assist on (the identification log), ``identify`` fits the driver model to
that log and measures the engagement detector's innovation level on it, and the
same variant then drives the nominal meander, the distraction scenario and the hands-off
scenario with ``mpc-adaptive`` built on the identified model, on the nominal paper
parameters (``paper:default``: what an engineer who has not identified this driver
builds, the baseline the identification must beat), on that driver's own Table 1
parameters (an oracle no engineer has for a driver they have not met, for reference),
and with no assist. Writes a Markdown table and a JSON of every run next
to it (``.json``); the human files and the identification results go to ``<out stem>/``.
"""

from __future__ import annotations

import argparse
import json
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from mpc_share.experiments import (
    Scenario,
    distraction_scenario,
    hands_off_scenario,
    run_scenario,
)
from mpc_share.experiments._engagement import (
    RECOVERY_ALLOWANCE,
    conflict_energy_between,
    detection_report,
)
from mpc_share.identification import identify
from mpc_share.logs import LogError
from mpc_share.mpc import MPCSettings, build_assist, innovation_calibration
from mpc_share.params import HumanVariant, ParameterError, load_driver, load_vehicle
from mpc_share.road import load_track
from mpc_share.sim import lane_half_margin, simulate

FAMILIES = {
    "nm2": {"neuromuscular_order": 2, "T_N2": 0.08},
    "preview": {"far_point": "preview", "preview_time": 1.0},
    "delay": {"reaction_delay": 0.15},
    "coloured-noise": {"motor_noise": 1.0, "motor_noise_tau": 0.5},
    # Two departures at once: a slower, exactly delayed reaction through a second lag.
    "nm2-delay": {"neuromuscular_order": 2, "T_N2": 0.08, "reaction_delay": 0.15},
}
DRIVERS = ("S1", "S3", "S5")
MODE = "mpc-adaptive"
CONTROLLERS = ("identified", "nominal", "table-1", "none")
NOMINAL_MODEL = "paper:default"  # the controller built without identifying the driver
SCENARIOS = ("meander/nominal", "distraction-arc", "hands-off-bend")
# The identification log: the variant on the meander at 60 km/h with white motor noise of
# 1 N·m (the excitation a real drive has), 90 s, with the car's assist on: mpc-partner
# built on the population's default driver. A drive alone never shows how the driver
# answers the assist torque, which is what the partner model and the engagement detector
# predict once the assist is on (``--ident-assist none``: the drive alone).
IDENT_NOISE, IDENT_SECONDS = 1.0, 90.0
IDENT_ASSIST, IDENT_MODEL = "mpc-partner", "paper:default"
DISTRACTION_LIMIT = 0.5  # m: the distraction's max |y_cg| target with mpc-adaptive


def scenarios(human: str) -> list[Scenario]:
    """The three scenarios with ``human`` driving (its controller set later)."""
    return [Scenario("meander/nominal", "meander", 60 / 3.6, human, human),
            distraction_scenario(human), hands_off_scenario(human)]


def identify_variant(human: HumanVariant, folder: Path, seed: int,
                     ident_assist: str = IDENT_ASSIST) -> tuple[Path, dict]:
    """Simulate the identification log of ``human`` (with the assist ``ident_assist``
    built on :data:`IDENT_MODEL`, or ``none``), identify it; the result's path and what
    the report keeps of the identification (with the drive itself as ``log``)."""
    track, vehicle = load_track("meander"), load_vehicle()
    assist = build_assist(ident_assist, track=track, vehicle=vehicle,
                          driver=load_driver(IDENT_MODEL))
    log = simulate(track, vehicle, human, 60 / 3.6, duration=IDENT_SECONDS,
                   motor_noise=IDENT_NOISE, seed=seed, assist=assist).log
    started = time.perf_counter()
    result = identify(log, vehicle)
    path = folder / f"{human.name}.result.json"
    path.write_text(result.to_json())
    written = json.loads(result.to_json())
    return path, {"ident_s": time.perf_counter() - started, "fit": written["fit"],
                  "innovation": written.get("innovation"), "ident_assist": ident_assist,
                  "log": log}


def run_case(family: str, driver_name: str, folder: Path, seed: int,
             ident_assist: str = IDENT_ASSIST, scenario_noise: float = 0.0) -> dict:
    """Every scenario × controller of one variant of one driver; ``scenario_noise``
    (N·m): white motor noise of the human in every scenario run too, as in the
    identification drive (a family with a motor noise of its own keeps it)."""
    driver = load_driver(f"paper:{driver_name}")
    features = FAMILIES[family]
    if scenario_noise > 0 and "motor_noise" not in features:
        features = {**features, "motor_noise": scenario_noise}
    human = HumanVariant.from_mapping(driver, features)
    human_file = folder / f"{human.name}.toml"
    human.to_toml(human_file)
    result_file, ident = identify_variant(human, folder, seed, ident_assist)
    log = ident.pop("log")
    identified = load_driver(result_file)
    case = {"family": family, "driver": driver_name, "human": human.to_mapping(),
            "identified": identified.as_dict(), **ident, "runs": []}
    calibration = None
    try:
        load_driver(result_file, controller=True)
        built_on = str(result_file)
    except ParameterError as exc:
        # The tool builds no controller on a fit that did not converge; what the engineer
        # then deploys is the nominal controller, its engagement detector calibrated on
        # the same drive (``simulate --calibrate-on LOG``). Its rows stay ``identified``
        # (the pipeline's outcome), and the case says why.
        case["refused"] = " ".join(str(exc).split())
        built_on = NOMINAL_MODEL
        calibration = innovation_calibration([log], load_driver(NOMINAL_MODEL),
                                             period=MPCSettings().dt)
        case["fallback_calibration"] = calibration.to_dict()
    for scenario in scenarios(str(human_file)):
        events = [*scenario.distractions, *scenario.hands_off]
        for controller in CONTROLLERS:
            model = {"identified": built_on, "nominal": NOMINAL_MODEL,
                     "table-1": f"paper:{driver_name}",
                     "none": f"paper:{driver_name}"}[controller]
            mode = "none" if controller == "none" else MODE
            outcome = run_scenario(replace(scenario, controller_driver=model), mode,
                                   calibration=calibration if controller == "identified"
                                   else None)
            m = outcome.metrics
            row = {"scenario": scenario.name, "controller": controller,
                   "lane_kept": m["lane_exit_s"] == 0.0, "max_abs_y": m["max_abs_y"],
                   "conflict_energy": m["conflict_energy"],
                   "conflict_attentive": attentive_conflict(outcome.result.log, events),
                   "rms_gamma_a": m["rms_gamma_a"],
                   "max_abs_gamma_a": m["max_abs_gamma_a"]}
            if mode != "none":
                report = detection_report(outcome.result.log, events)
                row["false_alarms"] = report["false_alarms"]
                row["detect_delay_s"] = report.get("delay_s", float("nan"))
                row["flagged_at_start"] = bool(report.get("flagged_at_start", 0.0))
                if "innovation_unreliable" in outcome.result.log:
                    row["unreliable_share"] = float(
                        (outcome.result.log["innovation_unreliable"] > 0.5).mean())
            case["runs"].append(row)
    return case


def attentive_conflict(log: dict, events: list) -> float:
    """Conflict energy (N²·m²·s) over the part of a run where the driver is attentive:
    outside every event and its :data:`RECOVERY_ALLOWANCE` (the whole run without
    events). During a lapse the automation is meant to overrule the driver; the conflict
    that measures how much an assist fights its driver is the attentive one."""
    windows = sorted((ev.t0, ev.t0 + ev.duration + RECOVERY_ALLOWANCE) for ev in events)
    total, start = 0.0, -np.inf
    for t0, t1 in windows:
        total += conflict_energy_between(log, start, t0)
        start = max(start, t1)
    return total + conflict_energy_between(log, start)


def _by_run(case: dict) -> dict:
    """A case's runs by (scenario, controller)."""
    return {(r["scenario"], r["controller"]): r for r in case["runs"]}


def _energy(runs: dict, key: str, baseline: str = "nominal",
            scenarios: tuple[str, ...] = SCENARIOS) -> bool:
    """The identified model's conflict energy (``key``: whole run or attentive part) at
    most the ``baseline`` controller's in every one of ``scenarios``."""
    return all(runs[(s, "identified")][key] <= runs[(s, baseline)][key] * (1 + 1e-9)
               for s in scenarios)


def checks(cases: list[dict]) -> list[tuple[str, bool, str]]:
    """The targets per family × driver (identified model inside the MPC)."""
    out = []
    for case in cases:
        label = f"{case['family']} × {case['driver']}"
        if "error" in case:
            out.append((f"{label}: the identification", False, case["error"]))
            continue
        runs = _by_run(case)
        nominal = runs[("meander/nominal", "identified")]
        distraction = runs[("distraction-arc", "identified")]
        detail = "; ".join(f"{s} {runs[(s, 'identified')]['conflict_energy']:.1f} vs "
                           f"{runs[(s, 'nominal')]['conflict_energy']:.1f}" for s in SCENARIOS)
        out += [
            (f"{label}: lane kept on the nominal meander", nominal["lane_kept"],
             f"max |y| {nominal['max_abs_y']:.3f} m"),
            (f"{label}: conflict energy ≤ the nominal controller's (every scenario)",
             _energy(runs, "conflict_energy") and "refused" not in case,
             f"{detail} N²·m²·s" if "refused" not in case else
             "no identified model to pay for itself: the identification did not converge, "
             "the pipeline fell back to the nominal controller"),
            (f"{label}: distraction max |y_cg| ≤ {DISTRACTION_LIMIT} m",
             distraction["max_abs_y"] <= DISTRACTION_LIMIT,
             f"{distraction['max_abs_y']:.3f} m"),
            (f"{label}: no false engagement alarm on the nominal meander",
             nominal["false_alarms"] == 0, f"{nominal['false_alarms']:.0f} alarms"),
        ]
    return out


def summary(cases: list[dict]) -> list[str]:
    """One row per family × driver: the targets' numbers side by side (a Markdown table)."""
    lines = [
        "| family | driver | nominal max abs y, identified / nominal / table-1 / none [m] "
        "| conflict energy nominal, identified / nominal / table-1 | distraction max abs y, "
        "identified / nominal / table-1 / none [m] | false alarms nominal, identified / "
        "nominal / table-1 | innovation unreliable (share of nominal run, identified) | "
        "distraction detect delay, identified / nominal / table-1 [s] |",
        "|---|---|---|---|---|---|---:|---|",
    ]
    for case in cases:
        if "error" in case:
            lines.append(f"| {case['family']} | {case['driver']} | identification failed: "
                         f"{case['error']} | | | | | |")
            continue
        r = _by_run(case)
        nom = [r[("meander/nominal", c)] for c in CONTROLLERS]
        dis = [r[("distraction-arc", c)] for c in CONTROLLERS]
        share = nom[0].get("unreliable_share", float("nan"))
        # A fit that did not converge: the identified rows are the pipeline's fallback.
        driver = case["driver"] + (" (fallback)" if "refused" in case else "")
        lines.append(
            f"| {case['family']} | {driver} | "
            + " / ".join(f"{x['max_abs_y']:.3f}" for x in nom)
            + " | " + " / ".join(f"{x['conflict_energy']:.0f}" for x in nom[:3]) + " | "
            + " / ".join(f"{x['max_abs_y']:.3f}" for x in dis)
            + " | " + " / ".join(f"{x['false_alarms']:.0f}" for x in nom[:3])
            + f" | {share:.2f} | " + " / ".join(_delay(x) for x in dis[:3]) + " |")
    return lines


def _fallbacks(cases: list[dict]) -> list[str]:
    """A paragraph on the cases whose identification did not converge (none: nothing)."""
    refused = [f"{c['family']} × {c['driver']}" for c in cases if "refused" in c]
    if not refused:
        return []
    return [f"*(fallback)*: the identification of {', '.join(refused)} did not converge; "
            "the tool builds no controller on it, so its `identified` rows are the "
            "nominal controller with the engagement detector calibrated on the "
            "identification drive (`simulate --calibrate-on LOG`), and its conflict target "
            "counts as not met (no identified model paid for itself).", ""]


def _scenario_noise(cases: list[dict]) -> list[str]:
    """A paragraph when the humans carry white motor noise into the scenario runs
    (``--scenario-noise``); none otherwise."""
    levels = {c["human"]["motor_noise"] for c in cases
              if c["human"].get("motor_noise") and not c["human"].get("motor_noise_tau")}
    if not levels:
        return []
    return [f"Every human also has white motor noise of {', '.join(map(str, sorted(levels)))}"
            " N·m in the scenario runs (`--scenario-noise`), as in the identification "
            "drive; `coloured-noise` keeps its own.", ""]


def _ident_drive(cases: list[dict]) -> str:
    """How the identification drives were made, for the report's first paragraph."""
    modes = {c.get("ident_assist", "none") for c in cases}
    if modes == {"none"}:
        return "alone"
    return "with " + " / ".join(f"`{m}`" for m in sorted(modes)) + f" built on `{IDENT_MODEL}`"


def _delay(run: dict) -> str:
    """A run's detection delay for a table: s, ``up before`` (flagged before the event)
    or ``missed``."""
    if run.get("flagged_at_start"):
        return "up before"
    delay = run.get("detect_delay_s", float("nan"))
    return "missed" if delay != delay else f"{delay:.2f}"


def markdown(cases: list[dict], results: list[tuple[str, bool, str]], wall: float) -> str:
    """The report: a summary per family × driver, then one row per family × driver ×
    scenario × controller."""
    margin = lane_half_margin(load_track("meander").lane_width, load_vehicle().width)
    lines = [
        "# Shared control on humans the controller does not know", "",
        "Produced by `nice python benchmarks/robust_shared_control.py`. Each human variant "
        f"drives the meander for {IDENT_SECONDS:.0f} s with {IDENT_NOISE:g} N·m of "
        f"white motor noise, {_ident_drive(cases)}; `identify` fits the driver model to "
        "that log (and measures the engagement detector's innovation level on it, the "
        "result's `innovation` block); the variant then "
        f"drives each scenario with `{MODE}` built on the identified model (`identified`), "
        f"on the nominal paper parameters (`nominal`, `{NOMINAL_MODEL}`: the controller "
        "built without identifying the driver, the baseline of the targets), on the "
        "driver's own Table 1 parameters (`table-1`: an oracle no engineer has for a driver "
        "they have not met, for reference), and without assist (`none`). Lane "
        f"margin |y_cg| ≤ {margin:.2f} m. Conflict energy in N²·m²·s, assist torque RMS in "
        "N·m; *attentive*: outside the events and the "
        f"{RECOVERY_ALLOWANCE:g} s after them (the driver attentive; during a lapse the "
        "automation is meant to overrule them); false alarms: engagement flags outside "
        "the events.", "",
        "Families: " + "; ".join(f"`{k}` = {v}" for k, v in FAMILIES.items()
                                 if k in {c["family"] for c in cases}) + ".", "",
        *_scenario_noise(cases),
        "## Summary", "", *summary(cases), "", *_fallbacks(cases), "## Every run", "",
        "| family | driver | scenario | controller | lane kept | max abs y [m] | "
        "conflict energy | conflict energy, attentive | rms gamma_a [N·m] | false alarms | "
        "detect delay [s] |",
        "|---|---|---|---|---|---:|---:|---:|---:|---:|---:|",
    ]
    for case in cases:
        for r in case["runs"]:
            alarms = f"{r['false_alarms']:.0f}" if "false_alarms" in r else "–"
            delay = r.get("detect_delay_s", float("nan"))
            shown = ("up before" if r.get("flagged_at_start")
                     else "–" if delay != delay else f"{delay:.2f}")
            lines.append(
                f"| {case['family']} | {case['driver']} | {r['scenario']} | {r['controller']} "
                f"| {'yes' if r['lane_kept'] else 'NO'} | {r['max_abs_y']:.3f} "
                f"| {r['conflict_energy']:.1f} | {r.get('conflict_attentive', float('nan')):.1f} "
                f"| {r['rms_gamma_a']:.3f} | {alarms} "
                f"| {shown} |")
    lines += ["", "## Identified models", "",
              "| family | driver | " + " | ".join(load_driver().names()) + " |",
              "|---|---|" + "---:|" * len(load_driver().names())]
    for case in cases:
        if "error" not in case:
            lines.append(f"| {case['family']} | {case['driver']} | "
                         + " | ".join(f"{v:.3g}" for v in case["identified"].values()) + " |")
    lines += ["", "## Targets", ""]
    lines += [f"- [{'x' if ok else ' '}] {name} ({detail})" for name, ok, detail in results]
    passed = sum(ok for _, ok, _ in results)
    done = [c for c in cases if "error" not in c]
    attentive = sum(_energy(_by_run(c), "conflict_attentive") for c in done
                    if all("conflict_attentive" in r for r in c["runs"]))
    lines += ["", "Conflict energy with the attentive driver (outside the events and their "
              "recovery) ≤ the nominal controller's in every scenario: "
              f"{attentive} of {len(done)} cases (not a target: a controller that takes the "
              "authority on a lapse hands it back to a returning driver, one that misses "
              "the lapse has none to hand back)."]
    oracle = sum(_energy(_by_run(c), "conflict_energy", baseline="table-1") for c in done
                 if "refused" not in c)
    meander = sum(_energy(_by_run(c), "conflict_energy", scenarios=SCENARIOS[:1])
                  for c in done if "refused" not in c)
    lines += ["", "Conflict energy on the nominal meander alone (the attentive driver "
              f"throughout) ≤ the nominal controller's: {meander} of {len(done)} cases "
              "(the target above asks for every scenario)."]
    lines += ["", "Conflict energy ≤ the `table-1` controller's (the driver's own paper "
              f"parameters, an oracle) in every scenario: {oracle} of {len(done)} cases "
              "(not a target: no engineer has these parameters for a driver they have "
              "not met)."]
    timing = f"; wall time {wall:.0f} s" if wall == wall else ""
    lines += ["", f"{passed} of {len(results)} targets met{timing}.", ""]
    return "\n".join(lines)


def _seed(family: str, driver: str, i: int, j: int) -> int:
    """The identification drive's seed: fixed by the family's and driver's places in
    :data:`FAMILIES` and :data:`DRIVERS` (a subset reruns the same drives), by their
    places in the command line for others."""
    i = list(FAMILIES).index(family) if family in FAMILIES else i
    j = DRIVERS.index(driver) if driver in DRIVERS else j
    return 10 * i + j


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default="benchmarks/results/robust_shared_control.md")
    parser.add_argument("--families", default=",".join(FAMILIES))
    parser.add_argument("--drivers", default=",".join(DRIVERS))
    parser.add_argument("--scenario-noise", type=float, default=0.0,
                        help="white motor noise (N·m) of the human in the scenario runs")
    parser.add_argument("--ident-assist", default=IDENT_ASSIST,
                        help="assist mode of the identification drive (none: alone)")
    parser.add_argument("--from-json", action="store_true",
                        help="rewrite the Markdown from the JSON of a finished run")
    args = parser.parse_args()
    out = Path(args.out)
    if args.from_json:
        data = json.loads(out.with_suffix(".json").read_text())
        results = checks(data["cases"])
        data["targets"] = [{"name": n, "ok": ok, "detail": d} for n, ok, d in results]
        out.with_suffix(".json").write_text(json.dumps(data, indent=1))
        out.write_text(markdown(data["cases"], results, data.get("wall_s", float("nan"))))
        return
    folder = out.with_suffix("")
    folder.mkdir(parents=True, exist_ok=True)
    started = time.perf_counter()
    cases = []
    for i, family in enumerate(args.families.split(",")):
        for j, driver in enumerate(args.drivers.split(",")):
            print(f"{family} × {driver} …", flush=True)
            try:
                cases.append(run_case(family, driver, folder,
                                      seed=_seed(family, driver, i, j),
                                      ident_assist=args.ident_assist,
                                      scenario_noise=args.scenario_noise))
            except LogError as exc:
                # A drive the identification refuses (a human who loses the car alone).
                cases.append({"family": family, "driver": driver, "runs": [],
                              "error": " ".join(str(exc).split())})
    results = checks(cases)
    wall = time.perf_counter() - started
    out.write_text(markdown(cases, results, wall))
    out.with_suffix(".json").write_text(json.dumps(
        {"cases": cases, "wall_s": wall, "targets": [{"name": n, "ok": ok, "detail": d}
                                     for n, ok, d in results]}, indent=1))
    print(f"{sum(ok for _, ok, _ in results)} of {len(results)} targets met; "
          f"written {out}")


if __name__ == "__main__":
    main()
