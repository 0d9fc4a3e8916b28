"""Closed-loop simulation speed: driver + vehicle on `meander` at a 1 ms RK4 step.

Reports the real-time factor of the compiled simulator and, as the baseline measured in
the same run, of the same CasADi graph run by CasADi's interpreter.

    python benchmarks/sim_speed.py            # prints a table, writes results/sim_speed.json
"""

from __future__ import annotations

import json
import platform
import statistics
import time
from pathlib import Path

from mpc_share.params import load_driver, load_vehicle
from mpc_share.road import load_track
from mpc_share.sim import simulate

RESULTS = Path(__file__).parent / "results"


def time_run(compiled: bool, repeats: int) -> tuple[float, float]:
    track, vehicle, driver = load_track("meander"), load_vehicle(), load_driver("paper:S1")
    simulate(track, vehicle, driver, 60 / 3.6, duration=2.0, compiled=compiled)  # build/warm
    walls, sim_s = [], 0.0
    for _ in range(repeats):
        t0 = time.perf_counter()
        result = simulate(track, vehicle, driver, 60 / 3.6, dt=1e-3, compiled=compiled)
        walls.append(time.perf_counter() - t0)
        sim_s = result.info["sim_s"]
    return statistics.median(walls), sim_s


def main() -> dict:
    wall_c, sim_s = time_run(True, 7)
    wall_i, _ = time_run(False, 1)
    report = {
        "track": "meander", "driver": "paper:S1", "speed_kmh": 60, "dt_s": 1e-3,
        "simulated_s": sim_s, "steps": int(round(sim_s / 1e-3)),
        "compiled": {"wall_s": wall_c, "realtime_factor": sim_s / wall_c},
        "interpreted_baseline": {"wall_s": wall_i, "realtime_factor": sim_s / wall_i},
        "speedup_vs_baseline": wall_i / wall_c,
        "cpu": platform.processor() or platform.machine(),
    }
    RESULTS.mkdir(exist_ok=True)
    (RESULTS / "sim_speed.json").write_text(json.dumps(report, indent=2))
    print(f"meander, S1 at 60 km/h, {sim_s:.1f} s simulated at dt = 1 ms "
          f"({report['steps']} RK4 steps)")
    print(f"{'implementation':<24}{'wall (s)':>10}{'x real time':>14}")
    print(f"{'compiled (this project)':<24}{wall_c:>10.3f}{sim_s / wall_c:>14.0f}")
    print(f"{'CasADi interpreter':<24}{wall_i:>10.3f}{sim_s / wall_i:>14.0f}")
    print(f"speed-up vs baseline: {wall_i / wall_c:.1f}x")
    return report


if __name__ == "__main__":
    main()
