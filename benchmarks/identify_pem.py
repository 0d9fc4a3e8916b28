"""Output error against prediction error on closed-loop logs with motor noise.

Every seed simulates one drive of `meander` to P3 (40–90 km/h, sensor noise 1 % of each
signal's RMS, motor noise 1 N·m by default) for one of the paper's drivers (S1..S5 and
paper:default), and identifies it on P1→P2 twice with default options: ``method="oe"``
and ``method="pem"``. The motor noise is the driver's own torque noise: it moves the car,
so the logged visual angles respond to it a moment later (a closed loop), which output
error treats as output noise. Per method and parameter it reports the bias (mean error:
relative, tau_p in ms), the RMS error, the 95 % CI coverage (the truth inside the
reported interval; for tau_p the delay the data carry) and the median identify time.

Every run draws its own noise (seed ``7000 + 100·driver index + seed``): with one seed for
all six drivers (``--shared-noise``, the design of earlier versions) the six drivers of a
seed get the same motor-noise sequence and their errors move together, so 60 runs
measure the bias and coverage only as precisely as 10 would. The coverage is reported
with its standard error over runs (the estimates of one run are correlated).

``--open-loop`` asks whether the closed loop is what moves the estimates: each log is the
noise-free closed-loop drive with the response of the true model to the same motor-noise
sequence added afterwards (the car does not respond to it, so the visual angles are
uncorrelated with the output noise), then the sensor noise.

    python benchmarks/identify_pem.py                    # 10 seeds per driver
    python benchmarks/identify_pem.py --seeds 2          # quicker look
    python benchmarks/identify_pem.py --seeds 4 --motor-noise 0.5
    python benchmarks/identify_pem.py --shared-noise     # one noise draw per seed
    python benchmarks/identify_pem.py --first-seed 10    # seeds 10..19: other draws
    python benchmarks/identify_pem.py --open-loop        # the motor noise added open loop

Writes ``results/identify_pem.json`` (every run) and ``results/identify_pem.md``;
``--open-loop``, ``--shared-noise`` and ``--first-seed N`` add ``_open_loop``,
``_shared_noise`` and ``_first_seed_N`` to the names, other seed counts or motor noise
``_partial``.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from mpc_share.identification import identify, resolve_range
from mpc_share.identification._model import build_ident_model
from mpc_share.params import DriverParams, load_driver, load_vehicle
from mpc_share.road import load_track
from mpc_share.sim import simulate
from mpc_share.sim._simulate import NOISY_COLUMNS

RESULTS = Path(__file__).parent / "results"
NAMES = tuple(DriverParams.names())
DRIVERS = ("S1", "S2", "S3", "S4", "S5", "default")
METHODS = ("oe", "pem")
SENSOR_NOISE = 0.01  # fraction of each signal's RMS
# The simulator evaluates the Padé delay at max(tau_p, 1 ms) and holds the visual angles
# over its 1 ms step (0.5 ms on average): the delay its logs carry, s.
SIM_DELAY_FLOOR, SIM_HOLD_DELAY = 1e-3, 0.5e-3


def speed_profile(t):
    """40–90 km/h with a 40 s period, m/s (as in identify_accuracy)."""
    return (65.0 + 25.0 * np.sin(2.0 * np.pi * np.asarray(t) / 40.0)) / 3.6


def truth_in_ci(name: str, truth: DriverParams) -> float:
    """The value a correct interval contains (tau_p: the delay the data carry)."""
    value = getattr(truth, name)
    return max(value, SIM_DELAY_FLOOR) + SIM_HOLD_DELAY if name == "tau_p" else value


def noise_seed(driver: str, seed: int, shared: bool = False) -> int:
    """Random seed of one run's noise: its own per driver unless ``shared``."""
    return 7000 + seed + (0 if shared else 100 * DRIVERS.index(driver))


def open_loop_log(track, vehicle, truth: DriverParams, motor_noise: float,
                  seed: int) -> dict[str, np.ndarray]:
    """The noise-free closed-loop drive, then the motor noise's response added open loop.

    The motor-noise sequence is the one the simulator draws first for ``seed`` (N·m, one
    value per 10 ms sample, entering ``T_N·gamma_d' = … + noise``); its response is
    propagated through the identification model linearised along the true driver
    (``w_{k+1} = A_k·w_k``, the sample's noise added to ``gamma_d`` as ``dt/T_N·e_k``: to
    first order in ``dt``) and added to the logged ``gamma_d`` and ``delta_sw``; then white
    sensor noise of :data:`SENSOR_NOISE` on the simulator's noisy columns.
    """
    log = simulate(track, vehicle, truth, speed_profile, s_start=0.0,
                   s_end=track.marker("P3") + 10.0).log
    model = build_ident_model("both")
    dt = float(log["t"][1] - log["t"][0])
    inputs = np.vstack([log[c] for c in model.inputs])
    states = model.states
    z0 = np.zeros(model.nx)
    z0[states.index("gamma_d")], z0[states.index("delta")] = log["gamma_d"][0], log["delta_sw"][0]
    driver, vehicle_vec = truth.to_vector(), vehicle.to_vector()
    a = model.linearise(model.simulate(z0, inputs, driver, vehicle_vec, dt), inputs, driver,
                        vehicle_vec, dt)[0]
    rng = np.random.default_rng(seed)
    kick = dt / truth.T_N * rng.normal(0.0, motor_noise, inputs.shape[1])
    w = np.zeros((model.nx, inputs.shape[1]))
    for k in range(inputs.shape[1] - 1):
        w[:, k + 1] = a[k] @ w[:, k]
        w[states.index("gamma_d"), k + 1] += kick[k]
    out = {**log, "gamma_d": log["gamma_d"] + w[states.index("gamma_d")],
           "delta_sw": log["delta_sw"] + w[states.index("delta")]}
    sensor = np.random.default_rng([seed, 1])
    for column in NOISY_COLUMNS:
        rms = float(np.sqrt(np.mean(out[column] ** 2)))
        out[column] = out[column] + sensor.normal(0.0, SENSOR_NOISE * rms, out[column].shape)
    return out


def run(driver: str, seed: int, motor_noise: float, shared: bool = False,
        open_loop: bool = False) -> list[dict]:
    """One drive, identified by each method."""
    track, vehicle = load_track("meander"), load_vehicle()
    truth = load_driver(f"paper:{driver}")
    if open_loop:
        log = open_loop_log(track, vehicle, truth, motor_noise,
                            noise_seed(driver, seed, shared))
    else:
        log = simulate(track, vehicle, truth, speed_profile, s_start=0.0,
                       s_end=track.marker("P3") + 10.0, motor_noise=motor_noise,
                       measurement_noise=SENSOR_NOISE,
                       seed=noise_seed(driver, seed, shared)).log
    ranges = {"ident_range": resolve_range("P1:P2", log, track),
              "valid_range": resolve_range("P2:P3", log, track)}
    records = []
    for method in METHODS:
        result = identify(log, vehicle, method=method, **ranges)
        params = {}
        for name in NAMES:
            est, true = result.params[name], getattr(truth, name)
            ci = est.ci95
            params[name] = {
                "value": est.value, "true": true, "std": est.std,
                "error": est.value - true if name == "tau_p" else (est.value - true) / true,
                "covered": None if ci is None else bool(
                    ci[0] <= truth_in_ci(name, truth) <= ci[1])}
        records.append({"driver": driver, "seed": seed, "method": method,
                        "noise_seed": noise_seed(driver, seed, shared),
                        "wall_s": result.solver["wall_s"], "success": result.solver["success"],
                        "noise": result.solver.get("noise"), "params": params})
    return records


def summarise(runs: list[dict]) -> dict:
    """Per method: bias, RMS error and coverage per parameter, overall coverage, time."""
    out = {}
    for method in METHODS:
        chosen = [r for r in runs if r["method"] == method]
        per = {}
        for name in NAMES:
            errors = np.array([r["params"][name]["error"] for r in chosen])
            cover = [r["params"][name]["covered"] for r in chosen
                     if r["params"][name]["covered"] is not None]
            per[name] = {"bias": float(errors.mean()),
                         "rms": float(np.sqrt(np.mean(errors ** 2))),
                         "coverage": float(np.mean(cover)) if cover else None,
                         "without_ci": len(chosen) - len(cover)}
        every = [r["params"][n]["covered"] for r in chosen for n in NAMES
                 if r["params"][n]["covered"] is not None]
        out[method] = {"runs": len(chosen), "params": per,
                       "coverage": float(np.mean(every)) if every else None,
                       "coverage_se": coverage_se(chosen),
                       "median_wall_s": float(np.median([r["wall_s"] for r in chosen])),
                       "failed": sum(not r["success"] for r in chosen)}
    return out


def coverage_se(runs: list[dict]) -> float | None:
    """Standard error of the overall coverage, the noise draws as independent clusters.

    The covered/not covered flags of one noise draw are correlated (it moves every
    estimate of its runs), so the binomial error of the pooled flags would be too small;
    this is the error of a ratio estimator over the draws, ``sqrt(k/(k−1)·Σ_d (c_d −
    p·n_d)²) / Σ_d n_d`` with ``c_d`` the covered and ``n_d`` the intervals of draw ``d``.
    """
    counts: dict[int, list[int]] = {}
    for r in runs:
        cell = counts.setdefault(r.get("noise_seed", id(r)), [0, 0])
        flags = [p["covered"] for p in r["params"].values() if p["covered"] is not None]
        cell[0] += sum(bool(f) for f in flags)
        cell[1] += len(flags)
    table = np.array(list(counts.values()), dtype=float).reshape(-1, 2)
    k, total = table.shape[0], table[:, 1].sum()
    if k < 2 or total == 0:
        return None
    share = table[:, 0].sum() / total
    return float(np.sqrt(k / (k - 1) * np.sum((table[:, 0] - share * table[:, 1]) ** 2))
                 / total)


def _cell(name: str, value: float) -> str:
    return f"{1e3 * value:+.1f} ms" if name == "tau_p" else f"{100 * value:+.1f} %"


def markdown(report: dict) -> str:
    setup = report["setup"]
    lines = [
        "# Output error (OE) against prediction error (PEM) on closed-loop logs",
        "",
        f"`{setup['command']}` — {setup['seeds']} seeds per driver on `meander`, drivers "
        "paper:S1..S5 and paper:default, identification P1→P2, 40–90 km/h, motor noise "
        f"{setup['motor_noise']} N·m "
        + ("(added open loop: the response of the true model to it, the car not "
           "responding)" if setup.get("open_loop") else "(closed loop: the car, and so the "
           "logged visual angles, respond to it)")
        + f", white sensor noise {100 * SENSOR_NOISE:g} % of each signal's RMS; "
        "default options but `method`; "
        + ("one noise draw per seed, shared by the six drivers." if setup.get("shared_noise")
           else "every run its own noise draw."),
        "",
        "Bias: mean error over the runs (relative; tau_p absolute). RMS: root-mean-square "
        "error. Coverage: share of the runs whose reported 95 % interval contains the truth "
        "(overall: ± its standard error over runs).",
        "",
        "| parameter | OE bias | OE RMS | OE coverage | PEM bias | PEM RMS | PEM coverage |",
        "|---|---|---|---|---|---|---|",
    ]
    summary = report["summary"]
    for name in NAMES:
        cells = []
        for method in METHODS:
            p = summary[method]["params"][name]
            coverage = "–" if p["coverage"] is None else f"{p['coverage']:.2f}"
            cells += [_cell(name, p["bias"]), _cell(name, p["rms"]).lstrip("+"), coverage]
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    overall = [f"**{summary[m]['coverage']:.2f}**"
               + ("" if summary[m].get("coverage_se") is None
                  else f" ± {summary[m]['coverage_se']:.2f}") for m in METHODS]
    lines.append(f"| **all** | | | {overall[0]} | | | {overall[1]} |")
    lines += ["", "| method | runs | not converged | median identify time |", "|---|---|---|---|"]
    for method in METHODS:
        s = summary[method]
        lines.append(f"| {method} | {s['runs']} | {s['failed']} | {s['median_wall_s']:.1f} s |")
    lines += ["", f"Total wall time {report['wall_s'] / 60:.1f} min.", ""]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=10, help="seeds per driver (default 10)")
    parser.add_argument("--motor-noise", type=float, default=1.0,
                        help="motor noise, N·m (default 1)")
    parser.add_argument("--first-seed", type=int, default=0,
                        help="first seed (default 0): seeds first..first+seeds-1")
    parser.add_argument("--open-loop", action="store_true",
                        help="the motor noise's response added to a noise-free drive")
    parser.add_argument("--shared-noise", action="store_true",
                        help="one noise draw per seed for all six drivers (earlier design)")
    args = parser.parse_args(argv)
    if args.seeds < 1:
        parser.error("--seeds must be at least 1")
    if args.first_seed < 0 or args.first_seed + args.seeds > 100:
        parser.error("--first-seed and --seeds must keep the seeds within 0..99 (the "
                     "drivers' noise seeds are 100 apart)")
    wall0 = time.perf_counter()
    runs = []
    for seed in range(args.first_seed, args.first_seed + args.seeds):
        for driver in DRIVERS:
            records = run(driver, seed, args.motor_noise, args.shared_noise, args.open_loop)
            runs += records
            print(f"seed {seed} {driver}: " + "; ".join(
                f"{r['method']} " + " ".join(
                    f"{n} {_cell(n, r['params'][n]['error'])}" for n in NAMES)
                for r in records), flush=True)
    command = "python benchmarks/identify_pem.py" + (
        f" --seeds {args.seeds}" if args.seeds != 10 else "") + (
        f" --first-seed {args.first_seed}" if args.first_seed else "") + (
        f" --motor-noise {args.motor_noise:g}" if args.motor_noise != 1.0 else "") + (
        " --shared-noise" if args.shared_noise else "") + (
        " --open-loop" if args.open_loop else "")
    report = {"setup": {"seeds": args.seeds, "first_seed": args.first_seed,
                        "motor_noise": args.motor_noise,
                        "shared_noise": args.shared_noise, "open_loop": args.open_loop,
                        "command": command, "drivers": DRIVERS},
              "summary": summarise(runs), "runs": runs,
              "wall_s": time.perf_counter() - wall0}
    partial = args.seeds != 10 or args.motor_noise != 1.0
    stem = "identify_pem" + ("_open_loop" if args.open_loop else "") + (
        "_shared_noise" if args.shared_noise else "") + (
        f"_first_seed_{args.first_seed}" if args.first_seed else "") + (
        "_partial" if partial else "")
    RESULTS.mkdir(exist_ok=True)
    (RESULTS / f"{stem}.json").write_text(json.dumps(report, indent=1))
    (RESULTS / f"{stem}.md").write_text(markdown(report))
    print(markdown(report))
    return report


if __name__ == "__main__":
    main()
