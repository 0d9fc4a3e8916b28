"""Identification accuracy: the paper's Table 1 experiment in simulation, and CI coverage.

1. Table 1: the five drivers S1–S5 drive `meander` (40–90 km/h, sensor noise 1 %, motor
   noise 0.5 and 1 N·m); each is identified from P1→P2 starting at `paper:default`, and
   validated on P2→P3. Identified vs true parameters and fits go to
   `results/identify_table1.md`.
2. Coverage: the same experiment (motor noise 1 N·m) over many seeds per driver (and
   `paper:default`, whose tau_p is not at a bound), seeds distinct between drivers: share
   of runs whose 95 % interval contains the truth, per parameter, for the reported
   (autocorrelation-corrected sandwich) interval and the plain Gauss–Newton one; share of
   runs with every parameter within 5 % (tau_p within 0.01 s), at both noise levels.
3. Constant speed: S1 at 60 km/h — the flagged group, then the estimate with Kr fixed.
   Written with (2) to `results/identify_coverage.md`; everything to
   `results/identify_accuracy.json`.

    python benchmarks/identify_accuracy.py              # 20 seeds per driver (~8 min)
    python benchmarks/identify_accuracy.py --seeds 5    # quicker look
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from mpc_share.dynamics import TAU_P_FLOOR
from mpc_share.identification import identify, resolve_range
from mpc_share.params import DRIVER_UNITS, DriverParams, load_driver, load_vehicle
from mpc_share.road import load_track
from mpc_share.sim import simulate

RESULTS = Path(__file__).parent / "results"
NAMES = DriverParams.names()
DRIVERS = ("S1", "S2", "S3", "S4", "S5")
PAPER_ANGLE_FIT = {"S1": 70, "S2": 68, "S3": 68, "S4": 75, "S5": 62}
MOTOR_NOISE = (0.5, 1.0)  # N·m: moderate, strong
SENSOR_NOISE = 0.01  # fraction of each signal's RMS
Z95 = 1.959963984540054
# The simulator holds the visual angles over its 1 ms integration step (0.5 ms of delay on
# average) and evaluates the Padé block at max(tau_p, TAU_P_FLOOR): the delay the data
# actually carry.
SIM_HOLD_DELAY = 0.5e-3


def speed_profile(t):
    """40–90 km/h with a 40 s period, m/s."""
    return (65.0 + 25.0 * np.sin(2.0 * np.pi * np.asarray(t) / 40.0)) / 3.6


def run(driver_name: str, seed: int, motor_noise: float, speed=speed_profile):
    """Simulate one drive to P3; identify on P1→P2, validate on P2→P3."""
    track, vehicle = load_track("meander"), load_vehicle()
    log = simulate(track, vehicle, load_driver(f"paper:{driver_name}"), speed, s_start=0.0,
                   s_end=track.marker("P3") + 10.0, motor_noise=motor_noise,
                   measurement_noise=SENSOR_NOISE, seed=seed).log
    result = identify(log, vehicle, ident_range=resolve_range("P1:P2", log, track),
                      valid_range=resolve_range("P2:P3", log, track))
    return log, result


def errors(result, truth: DriverParams) -> dict[str, float]:
    """Relative error per parameter (absolute, s, for tau_p)."""
    out = {}
    for name in NAMES:
        value, true = result.params[name].value, getattr(truth, name)
        out[name] = value - true if name == "tau_p" else (value - true) / true
    return out


def within_target(err: dict[str, float]) -> bool:
    return all(abs(e) <= (0.01 if n == "tau_p" else 0.05) for n, e in err.items())


def covered(est, true: float, plain: bool) -> bool:
    if plain and not est.at_bound:
        return est.std_gauss_newton is not None and abs(est.value - true) <= (
            Z95 * est.std_gauss_newton)
    return est.ci95 is not None and est.ci95[0] <= true <= est.ci95[1]


def table_row(name: str, result) -> dict:
    err = errors(result, load_driver(f"paper:{name}"))
    return {
        "driver": name, "value": {n: e.value for n, e in result.params.items()},
        "std": {n: e.std for n, e in result.params.items()}, "error": err,
        "fit_ident": {o: m["fit_percent"] for o, m in result.fit["identification"].items()},
        "fit_valid": {o: m["fit_percent"] for o, m in result.fit["validation"].items()},
        "ranges": [result.data["identification_range"], result.data["validation_range"]],
        "solver": result.solver["status"], "iterations": result.solver["iterations"],
        "wall_s": result.solver["wall_s"], "within_target": within_target(err),
    }


def table1(rows: list[dict]) -> str:
    head = "| set | " + " | ".join(f"{n} ({DRIVER_UNITS[n]})" for n in NAMES)
    head += " | max error | angle fit (valid.) | torque fit (valid.) | paper angle fit |"
    lines = [head, "|" + "---|" * (len(NAMES) + 5)]
    for row in rows:
        truth = load_driver(f"paper:{row['driver']}")
        lines.append(f"| {row['driver']} true | " + " | ".join(
            f"{getattr(truth, n):g}" for n in NAMES) + " | | | | "
            f"{PAPER_ANGLE_FIT[row['driver']]} % |")
        cells = []
        for n in NAMES:
            value, std = row["value"][n], row["std"][n]
            cells.append(f"{value:.4g} ± {std:.2g}" if std is not None else f"{value:.4g}")
        worst = max(abs(e) for n, e in row["error"].items() if n != "tau_p")
        lines.append(f"| {row['driver']} identified | " + " | ".join(cells)
                     + f" | {100 * worst:.1f} % (tau_p {abs(row['error']['tau_p']):.4f} s)"
                     f" | {row['fit_valid']['delta_sw']:.1f} % | "
                     f"{row['fit_valid']['gamma_d']:.1f} % | |")
    return "\n".join(lines)


def coverage_study(seeds: int) -> dict:
    """Coverage and accuracy over seeds (motor noise 1 N·m), within-target share at both."""
    drivers = (*DRIVERS, "default")
    hits = {d: {n: [] for n in NAMES} for d in drivers}
    hits_gn = {d: {n: [] for n in NAMES} for d in drivers}
    hits_tau_effective = {d: [] for d in drivers}
    z = {d: {n: [] for n in NAMES} for d in drivers}
    target = {noise: {d: [] for d in drivers} for noise in MOTOR_NOISE}
    for index, d in enumerate(drivers):
        truth = load_driver(f"paper:{d}")
        tau_effective = max(truth.tau_p, TAU_P_FLOOR) + SIM_HOLD_DELAY
        for noise in MOTOR_NOISE:
            for k in range(seeds):
                _, result = run(d, seed=10_000 * (index + 1) + 1000 * int(2 * noise) + k,
                                motor_noise=noise)
                target[noise][d].append(within_target(errors(result, truth)))
                if noise != max(MOTOR_NOISE):
                    continue
                for n in NAMES:
                    est, true = result.params[n], getattr(truth, n)
                    hits[d][n].append(covered(est, true, plain=False))
                    hits_gn[d][n].append(covered(est, true, plain=True))
                    if est.std and not est.at_bound:
                        z[d][n].append((est.value - true) / est.std)
                tau = result.params["tau_p"]
                hits_tau_effective[d].append(tau.ci95 is not None and
                                             tau.ci95[0] <= tau_effective <= tau.ci95[1])
        print(f"coverage {d}: " + " ".join(f"{n} {np.mean(hits[d][n]):.2f}" for n in NAMES))
    return {
        "coverage": {d: {n: float(np.mean(hits[d][n])) for n in NAMES} for d in drivers},
        "coverage_gauss_newton": {d: {n: float(np.mean(hits_gn[d][n])) for n in NAMES}
                                  for d in drivers},
        "coverage_tau_p_effective": {d: float(np.mean(v)) for d, v in
                                     hits_tau_effective.items()},
        "z_rms": {d: {n: float(np.sqrt(np.mean(np.square(z[d][n])))) if z[d][n] else None
                      for n in NAMES} for d in drivers},
        "z_mean": {d: {n: float(np.mean(z[d][n])) if z[d][n] else None for n in NAMES}
                   for d in drivers},
        "all_within_target": {str(noise): {d: float(np.mean(v)) for d, v in t.items()}
                              for noise, t in target.items()},
    }


def constant_speed_study(seeds: int) -> dict:
    """S1 at 60 km/h: is Kp/Kc/Kr flagged, and does fixing Kr recover the rest?"""
    truth = load_driver("paper:S1")
    track, vehicle = load_track("meander"), load_vehicle()
    flagged, fixed_errors = [], []
    for k in range(seeds):
        log, free = run("S1", seed=90_000 + k, motor_noise=max(MOTOR_NOISE), speed=60 / 3.6)
        flagged.append([sorted(g) for g in free.identifiability.groups])
        fixed = identify(log, vehicle, fix={"Kr": truth.Kr},
                         ident_range=resolve_range("P1:P2", log, track),
                         valid_range=resolve_range("P2:P3", log, track))
        fixed_errors.append({n: e for n, e in errors(fixed, truth).items() if n != "Kr"})
    group = ["Kc", "Kp", "Kr"]
    result = {
        "share_flagged_Kp_Kc_Kr": float(np.mean([group in f for f in flagged])),
        "other_groups": sorted({str(g) for f in flagged for g in f if g != group}),
        "fixed_Kr_share_within_target": float(np.mean([within_target(e)
                                                      for e in fixed_errors])),
        "fixed_Kr_max_abs_error": {n: float(max(abs(e[n]) for e in fixed_errors))
                                   for n in fixed_errors[0]},
        "fixed_Kr_rms_error": {n: float(np.sqrt(np.mean([e[n] ** 2 for e in fixed_errors])))
                               for n in fixed_errors[0]},
    }
    print(f"constant speed: group flagged in {result['share_flagged_Kp_Kc_Kr']:.2f} of runs; "
          f"Kr fixed, all within target in {result['fixed_Kr_share_within_target']:.2f}")
    return result


def main() -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=20, help="noisy logs per driver")
    args = parser.parse_args()
    RESULTS.mkdir(exist_ok=True)
    wall0 = time.perf_counter()
    tables = {}
    for noise in MOTOR_NOISE:
        rows = []
        for index, name in enumerate(DRIVERS):
            _, result = run(name, seed=1 + index, motor_noise=noise)
            rows.append(table_row(name, result))
            worst = max(abs(e) for n, e in rows[-1]["error"].items() if n != "tau_p")
            print(f"motor noise {noise:g} N·m, {name}: max rel. error {100 * worst:.2f} %, "
                  f"tau_p error {rows[-1]['error']['tau_p']:+.4f} s")
        tables[str(noise)] = rows
    report = {
        "setup": {"track": "meander", "identification": "P1:P2", "validation": "P2:P3",
                  "speed": "65 + 25·sin(2πt/40) km/h", "motor_noise_Nm": MOTOR_NOISE,
                  "measurement_noise_rel": SENSOR_NOISE, "init": "paper:default",
                  "seeds_per_driver": args.seeds},
        "table1": tables,
        **coverage_study(args.seeds),
        "constant_speed": constant_speed_study(args.seeds),
    }
    report["wall_s"] = time.perf_counter() - wall0
    (RESULTS / "identify_accuracy.json").write_text(json.dumps(report, indent=2, default=float))
    intro = (
        "# Table 1 in simulation: identified vs true driver parameters\n\n"
        "`python benchmarks/identify_accuracy.py` — meander, identification P1→P2, "
        "validation P2→P3, speed 40–90 km/h (65 + 25·sin(2πt/40) km/h), sensor noise "
        f"{100 * SENSOR_NOISE:g} % of each signal's RMS, initial guess `paper:default`, "
        "both outputs. Identified values ± standard error (autocorrelation-corrected "
        "sandwich). Fits are NRMSE fit % on the validation segment; the paper's column is "
        "the real drivers' angle fit (a model fitted to its own simulation plus noise fits "
        "far better than to a human).\n")
    body = "".join(f"\n## Motor noise {noise} N·m\n\n{table1(rows)}\n"
                   for noise, rows in tables.items())
    (RESULTS / "identify_table1.md").write_text(intro + body)
    (RESULTS / "identify_coverage.md").write_text(coverage_markdown(report))
    print(f"wrote {RESULTS / 'identify_table1.md'} and {RESULTS / 'identify_coverage.md'} "
          f"in {report['wall_s']:.0f} s")
    return report


def coverage_markdown(report: dict) -> str:
    seeds = report["setup"]["seeds_per_driver"]
    noise = max(MOTOR_NOISE)
    lines = ["# Identification: 95 % CI coverage and accuracy over noisy logs", "",
             f"`python benchmarks/identify_accuracy.py --seeds {seeds}` — {seeds} logs per "
             f"driver (distinct seeds), setup of `identify_table1.md`, motor noise "
             f"{noise:g} N·m. Coverage = share of runs whose reported 95 % interval "
             "contains the true value (target ≈ 0.95). `sandwich` is the reported interval "
             "(Gauss–Newton information, score variance corrected for the residual "
             "autocorrelation); `plain GN` is residual variance × inverse information. "
             "`z mean`, `z rms`: mean and RMS of (estimate − truth)/std over the runs not "
             "at a bound (0 and 1 when estimate and std are right).", "",
             "| driver | interval | " + " | ".join(NAMES) + " | mean |",
             "|---|---|" + "---|" * (len(NAMES) + 1)]
    for d in report["coverage"]:
        for label, key in (("sandwich", "coverage"), ("plain GN", "coverage_gauss_newton")):
            values = [report[key][d][n] for n in NAMES]
            lines.append(f"| {d} | {label} | " + " | ".join(f"{v:.2f}" for v in values)
                         + f" | {np.mean(values):.2f} |")
        for label, key in (("z mean", "z_mean"), ("z rms", "z_rms")):
            values = [report[key][d][n] for n in NAMES]
            lines.append(f"| {d} | {label} | " + " | ".join(
                "–" if v is None else f"{v:+.2f}" if label == "z mean" else f"{v:.2f}"
                for v in values) + " | |")
    cov = report["coverage"]
    overall = np.mean([cov[d][n] for d in cov for n in NAMES])
    no_tau = np.mean([cov[d][n] for d in cov for n in NAMES if n != "tau_p"])
    overall_gn = np.mean([report["coverage_gauss_newton"][d][n] for d in cov for n in NAMES])
    tau_eff = report["coverage_tau_p_effective"]
    lines += ["", f"Overall coverage: sandwich {overall:.3f} ({no_tau:.3f} without tau_p), "
              f"plain Gauss–Newton {overall_gn:.3f}.", "",
              "tau_p: the simulator holds the visual angles over its 1 ms step and floors the "
              f"delay at {1e3 * TAU_P_FLOOR:g} ms, so the data carry a delay of about "
              f"max(tau_p, {1e3 * TAU_P_FLOOR:g} ms) + {1e3 * SIM_HOLD_DELAY:g} ms; coverage "
              "of that effective delay: " + ", ".join(f"{d} {v:.2f}" for d, v in
                                                     tau_eff.items()) + ".", ""]
    for level, shares in report["all_within_target"].items():
        lines.append(f"Share of runs with every parameter within 5 % (tau_p within 0.01 s), "
                     f"from `paper:default`, motor noise {level} N·m: " + ", ".join(
                         f"{d} {v:.2f}" for d, v in shares.items()) + ".")
    const = report["constant_speed"]
    lines += ["", f"Constant 60 km/h (S1, P1→P2, {seeds} seeds, motor noise {noise:g} N·m): "
              f"group Kp/Kc/Kr flagged in {const['share_flagged_Kp_Kc_Kr']:.2f} of the runs "
              f"(other groups flagged: {const['other_groups'] or 'none'}); with "
              "`--fix Kr=1.07` every other parameter within target in "
              f"{const['fixed_Kr_share_within_target']:.2f} of the runs; RMS / max error: "
              + ", ".join(
                  f"{n} {100 * const['fixed_Kr_rms_error'][n]:.1f} / "
                  f"{100 * const['fixed_Kr_max_abs_error'][n]:.1f} %" if n != "tau_p" else
                  f"{n} {const['fixed_Kr_rms_error'][n]:.4f} / "
                  f"{const['fixed_Kr_max_abs_error'][n]:.4f} s"
                  for n in const["fixed_Kr_rms_error"]) + ".", ""]
    return "\n".join(lines)


if __name__ == "__main__":
    main()
