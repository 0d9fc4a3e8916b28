"""Identification speed and robustness against a single-shooting least-squares baseline.

One 120 s log at 100 Hz (S1 on `meander`, 40–90 km/h, motor noise 1 N·m, sensor noise
1 %), identified on its first half (6000 samples), validated on the second:

- the whole `mpc-share identify LOG --out result.json` command (a fresh process: imports,
  log reading, model build, solve, analysis, JSON and PNG plots), with the compiled-model
  cache warm and, once, cold (empty cache: includes the C compilation);
- the library call `identify()` in-process;
- baseline A: `scipy.optimize.least_squares` on the SAME discretised model (the compiled
  step of `mpc_share.identification._model`), single shooting from the data-initialised state,
  finite-difference Jacobian, the same bounds — a strong baseline that shares this
  project's fast, L-stable simulator;
- baseline B, what a typical user would write: the same least squares, but simulating the
  same ODE (`IdentModel.rhs`) with `scipy.integrate.solve_ivp(method="LSODA")` (the model
  is stiff at small tau_p), the inputs interpolated linearly and a finite-difference step
  of 1e-3 (the default one sees only the integrator's noise). One simulation is
  timed; its solve time is projected as (evaluations baseline A needed) × (time of one
  simulation), unless `--full-typical` runs it to convergence (minutes to an hour);
- 20 random initial guesses uniform inside the bounds, for both: share that reach the
  optimum found from `paper:default` (every parameter within 0.1 %, tau_p within 1e-4 s);
- with `--against REV`, the whole command of an earlier revision of this repository (a
  temporary git worktree), alternated with this tree's: a ratio measured in the same run.

    python benchmarks/identify_speed.py     # writes results/identify_speed.{json,md}
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from scipy.integrate import solve_ivp
from scipy.optimize import least_squares

from mpc_share.dynamics import TAU_P_FLOOR
from mpc_share.identification import DEFAULT_BOUNDS, build_ident_model, identify
from mpc_share.logs import write_log
from mpc_share.params import DriverParams, load_driver, load_vehicle
from mpc_share.road import load_track
from mpc_share.sim import simulate

sys.path.insert(0, str(Path(__file__).resolve().parent))  # the sibling module, from anywhere
from _smoke import reduced  # noqa: E402  # isort: skip  (a sibling script)

RESULTS = Path(__file__).parent / "results"
NAMES = DriverParams.names()
SCALE = np.array([1.0, 10.0, 1.0, 1.0, 0.1, 1.0, 10.0, 0.1])
STARTS = reduced(20, 2)  # random initial guesses (2 in a smoke run)
LOAD_AT_START = os.getloadavg()[0]


def make_log() -> dict[str, np.ndarray]:
    track = load_track("meander")
    return simulate(track, load_vehicle(), load_driver("paper:S1"),
                    lambda t: (65 + 25 * np.sin(2 * np.pi * np.asarray(t) / 40)) / 3.6,
                    duration=120.0, s_start=track.marker("P1"), motor_noise=1.0,
                    measurement_noise=0.01, seed=7).log


def bounds() -> tuple[np.ndarray, np.ndarray]:
    lower = np.array([DEFAULT_BOUNDS[n][0] for n in NAMES])
    upper = np.array([DEFAULT_BOUNDS[n][1] for n in NAMES])
    lower[NAMES.index("tau_p")] = 1.001 * TAU_P_FLOOR  # as the estimator does
    return lower, upper


class SingleShooting:
    """Baseline: least squares on the simulated outputs, parameters only.

    ``simulator`` is ``"compiled"`` (the project's discretised step, baseline A) or
    ``"solve_ivp"`` (scipy's LSODA on the continuous model, baseline B).
    """

    def __init__(self, log: dict[str, np.ndarray], simulator: str = "compiled") -> None:
        self.simulator = simulator
        self.model = build_ident_model("both")
        half = log["t"] <= 0.5 * (log["t"][0] + log["t"][-1]) + 1e-9
        self.inputs = np.vstack([log[c] for c in self.model.inputs])[:, half]
        self.measured = np.vstack([log[c] for c in self.model.outputs])[:, half]
        self.weight = 1.0 / self.measured.std(axis=1)
        delta = log["delta_sw"][half]
        self.z0 = np.array([log["theta_near"][0], 0.0, log["gamma_d"][0], delta[0],
                            (delta[1] - delta[0]) / 0.01])
        self.vehicle = load_vehicle().to_vector()
        self.evaluations = 0

    def trajectory(self, driver: np.ndarray) -> np.ndarray:
        if self.simulator == "compiled":
            return self.model.simulate(self.z0, self.inputs, driver, self.vehicle, 0.01)
        n = self.inputs.shape[1]
        times = 0.01 * np.arange(n)

        def rhs(t: float, z: np.ndarray) -> np.ndarray:
            k = min(int(t / 0.01), n - 2)
            u = self.inputs[:, k] + (t / 0.01 - k) * (self.inputs[:, k + 1] - self.inputs[:, k])
            return np.array(self.model.rhs(z, u, driver, self.vehicle)).ravel()

        solution = solve_ivp(rhs, (0.0, times[-1]), self.z0, method="LSODA", t_eval=times,
                             rtol=1e-6, atol=1e-8)
        return solution.y

    def residual(self, scaled: np.ndarray) -> np.ndarray:
        self.evaluations += 1
        out = self.trajectory(scaled * SCALE)[list(self.model.output_states)]
        return ((out - self.measured) * self.weight[:, None]).ravel()

    def solve(self, start: np.ndarray) -> tuple[np.ndarray, bool]:
        lower, upper = bounds()
        x0 = np.clip(start, lower, upper) / SCALE
        # Through an adaptive integrator (rtol 1e-6) the default finite-difference step
        # (~1e-8) measures the integrator's noise: baseline B then "converges" at its
        # start (measured: 16 simulations, parameters unchanged). A step of 1e-3 works.
        step = 1e-3 if self.simulator == "solve_ivp" else None
        result = least_squares(self.residual, x0, bounds=(lower / SCALE, upper / SCALE),
                               diff_step=step)
        return result.x * SCALE, bool(result.success)


def same(a: np.ndarray, b: np.ndarray) -> bool:
    tol = np.array([1e-4 if n == "tau_p" else 1e-3 * abs(v) for n, v in zip(NAMES, b,
                                                                          strict=True)])
    return bool(np.all(np.abs(a - b) <= tol))


def command_time(csv: Path, out: Path, env: dict[str, str], cwd: Path | None = None) -> float:
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-m", "mpc_share", "identify", str(csv), "--out",
                    str(out), "--quiet"], check=True, env=env, cwd=cwd)
    return time.perf_counter() - t0


def with_bytecode(env: dict[str, str]) -> dict[str, str]:
    """``env`` letting Python write its bytecode caches: a warm-up run with it leaves
    both trees compiled, as any installed package is (a sandbox may set
    ``PYTHONDONTWRITEBYTECODE``, which would make every run compile the modules it
    imports again, the release's all of them: a bias in this tree's favour)."""
    return {k: v for k, v in env.items() if k != "PYTHONDONTWRITEBYTECODE"}


def against_release(revision: str, csv: Path, tmp: Path, env: dict[str, str],
                    pairs: int) -> dict:
    """The whole command of this tree and of an earlier ``revision`` (a git worktree of this
    repository, run from source), alternated ``pairs`` times so that both see the same
    machine: a ratio that holds on a machine slower or busier than the README's."""
    import mpc_share

    # The repository of the package under test (this script may run from a copy).
    repo = Path(mpc_share.__file__).resolve().parents[1]
    tree = tmp / "release"
    subprocess.run(["git", "-C", str(repo), "worktree", "add", "--detach", "--force",
                    str(tree), revision], check=True, capture_output=True)
    try:
        theirs_env = {**env, "PYTHONPATH": str(tree),
                      "MPC_SHARE_CACHE": str(tmp / "release_cache")}
        # Run inside the worktree: its package comes first on the path. The warm-up fills
        # its compile cache and writes its bytecode, as this tree's warm-up does for it.
        command_time(csv, tmp / "release.json", with_bytecode(theirs_env), tree)
        ours_s, theirs_s = [], []
        for _ in range(pairs):
            ours_s.append(command_time(csv, tmp / "r.json", env))
            theirs_s.append(command_time(csv, tmp / "release.json", theirs_env, tree))
    finally:
        subprocess.run(["git", "-C", str(repo), "worktree", "remove", "--force", str(tree)],
                       check=False, capture_output=True)
    return {"revision": revision, "pairs": pairs, "ours_all": ours_s, "theirs_all": theirs_s,
            "ours_median": statistics.median(ours_s),
            "theirs_median": statistics.median(theirs_s),
            "ratio": statistics.median(ours_s) / statistics.median(theirs_s)}


def main() -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--full-typical", action="store_true",
                        help="run baseline B to convergence (most of an hour)")
    parser.add_argument("--against", metavar="REV",
                        help="also time the whole command of an earlier git revision of "
                        "this repository, alternated with this tree's (e.g. 4bab1c1, the "
                        "release before the sensor checks and nuisance terms)")
    parser.add_argument("--pairs", type=int, default=reduced(7, 1),
                        help="alternated runs with --against (default 7)")
    args = parser.parse_args()
    log = make_log()
    lower, upper = bounds()
    with tempfile.TemporaryDirectory() as tmp:
        csv = Path(tmp) / "s1_120s.csv"
        write_log(csv, log)
        env = dict(os.environ)
        command_time(csv, Path(tmp) / "warmup.json", with_bytecode(env))
        warm = [command_time(csv, Path(tmp) / "r.json", env) for _ in range(reduced(5, 1))]
        cold_env = {**env, "MPC_SHARE_CACHE": str(Path(tmp) / "empty_cache")}
        cold = command_time(csv, Path(tmp) / "cold.json", cold_env)
        release = (against_release(args.against, csv, Path(tmp), env, args.pairs)
                   if args.against else None)

    identify(log)  # warm the in-process caches
    library = []
    for _ in range(reduced(3, 1)):
        t0 = time.perf_counter()
        ours = identify(log)
        library.append(time.perf_counter() - t0)
    # The same call with IPOPT for every solve (solver="ipopt"): what the lifted
    # Gauss-Newton path saves, and that it reaches the same driver.
    with_ipopt = []
    for _ in range(reduced(3, 1)):
        t0 = time.perf_counter()
        theirs = identify(log, solver="ipopt")
        with_ipopt.append(time.perf_counter() - t0)
    ipopt_gap = max(abs(theirs.params[n].value - ours.params[n].value)
                    / max(abs(ours.params[n].value), 1e-3) for n in NAMES)
    reference = np.array([e.value for e in ours.params.values()])
    reference[NAMES.index("tau_p")] = max(reference[NAMES.index("tau_p")], lower[4])

    baseline = SingleShooting(log)
    t0 = time.perf_counter()
    base_ref, base_ok = baseline.solve(load_driver("paper:default").to_vector())
    baseline_wall = time.perf_counter() - t0
    baseline_evals = baseline.evaluations

    typical = SingleShooting(log, simulator="solve_ivp")
    t0 = time.perf_counter()
    typical.residual(load_driver("paper:default").to_vector() / SCALE)
    typical_sim = time.perf_counter() - t0
    typical_solve, typical_outcome = None, None
    if args.full_typical:
        typical.evaluations = 0
        t0 = time.perf_counter()
        typical_values, typical_ok = typical.solve(load_driver("paper:default").to_vector())
        typical_solve = time.perf_counter() - t0
        # Did it reach the optimum (the same criterion as the random starts)?
        typical_outcome = {"success": typical_ok, "residual_evaluations": typical.evaluations,
                           "same_optimum_as_ours": same(typical_values, reference),
                           "values": dict(zip(NAMES, typical_values.tolist(), strict=True))}

    rng = np.random.default_rng(0)
    starts = lower + (upper - lower) * rng.uniform(size=(STARTS, len(NAMES)))
    ours_same, base_same, ours_walls, base_walls = [], [], [], []
    for start in starts:
        t0 = time.perf_counter()
        result = identify(log, init=DriverParams.from_vector(start))
        ours_walls.append(time.perf_counter() - t0)
        values = np.array([e.value for e in result.params.values()])
        values[4] = max(values[4], lower[4])
        ours_same.append(result.solver["success"] and same(values, reference))
        t0 = time.perf_counter()
        values, ok = baseline.solve(start)
        base_walls.append(time.perf_counter() - t0)
        base_same.append(ok and same(values, base_ref))

    report = {
        "log": {"duration_s": 120.0, "rate_hz": 100.0, "identification_samples":
                int(np.count_nonzero(log["t"] <= 0.5 * log["t"][-1] + 1e-9)),
                "driver": "paper:S1", "speed": "40–90 km/h"},
        "command_wall_s": {"warm_median": statistics.median(warm), "warm_all": warm,
                           "cold_cache": cold},
        "library_wall_s": {"median": statistics.median(library), "all": library,
                           "iterations": ours.solver["iterations"],
                           "algorithm": ours.solver.get("algorithm", "IPOPT")},
        "library_ipopt_wall_s": {"median": statistics.median(with_ipopt), "all": with_ipopt,
                                 "iterations": theirs.solver["iterations"],
                                 "largest_relative_difference": ipopt_gap},
        "baseline_wall_s": baseline_wall, "baseline_residual_evaluations": baseline_evals,
        "speedup_vs_baseline": baseline_wall / statistics.median(library),
        "typical_user": {"one_simulation_s": typical_sim,
                         "projected_solve_s": typical_sim * baseline_evals,
                         "measured_solve_s": typical_solve,
                         "measured_outcome": typical_outcome,
                         "speedup_projected": typical_sim * baseline_evals
                         / statistics.median(library)},
        "random_starts": {"count": STARTS, "ours_same_optimum": float(np.mean(ours_same)),
                          "baseline_same_optimum": float(np.mean(base_same)),
                          "ours_median_wall_s": statistics.median(ours_walls),
                          "baseline_median_wall_s": statistics.median(base_walls)},
        "optimum": {"ours": dict(zip(NAMES, reference.tolist(), strict=True)),
                    "baseline": dict(zip(NAMES, base_ref.tolist(), strict=True)),
                    "baseline_success": base_ok},
        "cpu": platform.processor() or platform.machine(), "cores": os.cpu_count(),
        "load_average_at_start": LOAD_AT_START,
    }
    if release is not None:
        report["command_against_release"] = release
    RESULTS.mkdir(exist_ok=True)
    (RESULTS / "identify_speed.json").write_text(json.dumps(report, indent=2))
    (RESULTS / "identify_speed.md").write_text(markdown(report))
    print(markdown(report))
    return report


def markdown(r: dict) -> str:
    cmd, lib = r["command_wall_s"], r["library_wall_s"]
    rs = r["random_starts"]
    typical = r["typical_user"]
    measured = typical["measured_solve_s"]
    rows = [
        "# Identification speed and robustness",
        "",
        "`python benchmarks/identify_speed.py" + (" --full-typical" if measured else "")
        + "` — S1, 120 s at 100 Hz (identification on "
        f"the first {r['log']['identification_samples']} samples), {r['cores']} cores. "
        "Baseline A: `scipy.optimize.least_squares`, single shooting, finite differences, "
        "on this project's compiled discretised model. Baseline B (what a typical user "
        "writes): the same on the same ODE integrated by `solve_ivp(LSODA)`"
        + ("." if measured else "; its solve time is projected from one timed simulation "
           "× the number of simulations baseline A needed."),
        "",
        "| measurement | this project (multiple shooting) | baseline A | baseline B |",
        "|---|---|---|---|",
        f"| whole `mpc-share identify LOG --out r.json` (fresh process, incl. model build, "
        f"JSON, plots), warm cache | {cmd['warm_median']:.2f} s | – | – |",
        f"| same, cold compiled-model cache (includes the C compilation) | "
        f"{cmd['cold_cache']:.2f} s | – | – |",
        f"| estimator from `paper:default` (in-process) | {lib['median']:.2f} s "
        f"({lib['iterations']} {lib.get('algorithm', 'IPOPT')} iterations) | "
        f"{r['baseline_wall_s']:.1f} s "
        f"({r['baseline_residual_evaluations']} simulations) | "
        + (f"{measured:.0f} s ({typical['measured_outcome']['residual_evaluations']} "
           f"simulations; "
           + ("reaches the same optimum" if typical["measured_outcome"]["same_optimum_as_ours"]
              else "stops away from the optimum") + ")"
           if measured else
           f"≈ {typical['projected_solve_s']:.0f} s projected "
           f"({typical['one_simulation_s']:.1f} s per simulation)") + " |",
        f"| the same with `solver=\"ipopt\"` (IPOPT for every solve) | "
        f"{r['library_ipopt_wall_s']['median']:.2f} s "
        f"({r['library_ipopt_wall_s']['iterations']} iterations; estimates within "
        f"{r['library_ipopt_wall_s']['largest_relative_difference']:.1e} relative) | – | – |",
        f"| speed-up of this project | 1× | {r['speedup_vs_baseline']:.1f}× | "
        f"{(measured or typical['projected_solve_s']) / lib['median']:.0f}× |",
        f"| {rs['count']} random starts inside the bounds reaching the same optimum | "
        f"{100 * rs['ours_same_optimum']:.0f} % (median {rs['ours_median_wall_s']:.2f} s) | "
        f"{100 * rs['baseline_same_optimum']:.0f} % (median "
        f"{rs['baseline_median_wall_s']:.1f} s) | not run |",
        "",
        f"Load average when the run started: {r['load_average_at_start']:.2f}.",
        "",
    ]
    release = r.get("command_against_release")
    if release:
        rows += [
            f"Whole command against revision `{release['revision']}`, alternated "
            f"{release['pairs']} times (medians): this tree {release['ours_median']:.2f} s, "
            f"that revision {release['theirs_median']:.2f} s, ratio "
            f"**{release['ratio']:.2f}**.",
            "",
        ]
    return "\n".join(rows)


if __name__ == "__main__":
    main()
