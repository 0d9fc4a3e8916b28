"""Batch identification of a fleet: 8 simulated drivers, sequential vs --jobs 2 vs Dask.

    python benchmarks/batch_identify.py      # writes results/batch_identify.{md,json}

Each driver is a perturbation of the paper's sets driving `meander` with speed variation
(40–90 km/h) and noise. The three runs identify the same logs into fresh folders; the
ratio jobs-2 / sequential is the figure of merit (target ≤ 0.6), and the Dask run's
table must equal the local one.
"""

from __future__ import annotations

import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from mpc_share.identification import BatchOptions, identify_batch
from mpc_share.logs import write_log
from mpc_share.params import DriverParams, load_driver, load_vehicle
from mpc_share.road import load_track
from mpc_share.sim import simulate, sinusoidal_profile

sys.path.insert(0, str(Path(__file__).resolve().parent))  # the sibling module, from anywhere
from _smoke import reduced  # noqa: E402  # isort: skip  (a sibling script)

RESULTS = Path(__file__).parent / "results"
NAMES = DriverParams.names()


def make_fleet(folder: Path, count: int = 8) -> list[Path]:
    rng = np.random.default_rng(11)
    track, vehicle = load_track("meander"), load_vehicle()
    profile = sinusoidal_profile(40 / 3.6, 90 / 3.6, 40.0, 130.0)
    paths = []
    for i in range(count):
        base = load_driver(f"paper:S{i % 5 + 1}")
        driver = base.replace(**{n: getattr(base, n) * float(rng.uniform(0.9, 1.1))
                                 for n in ("Kp", "Kc", "T_I", "T_L", "Kt")})
        log = simulate(track, vehicle, driver, profile, duration=reduced(120.0, 40.0),
                       motor_noise=0.5,
                       measurement_noise=0.01, seed=i).log
        path = folder / f"driver_{i:02d}.parquet"
        write_log(path, log)
        paths.append(path)
    return paths


def timed(paths, out, **kw):
    t0 = time.perf_counter()
    rows = identify_batch(paths, out, BatchOptions(threads=kw.pop("threads", 1)), **kw)
    return time.perf_counter() - t0, rows


def main() -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        paths = make_fleet(tmp, count=reduced(8, 2))
        # Warm the compiled-model cache so no run pays the one-off compilation.
        identify_batch(paths[:1], tmp / "warm", BatchOptions())
        seq_s, seq = timed(paths, tmp / "seq", jobs=1, threads=2)
        par_s, par = timed(paths, tmp / "par", jobs=2)
        dask_s, dask = timed(paths, tmp / "dask", jobs=2, dask="local")
    same = all(abs(a[n] - b[n]) <= 1e-9 * max(1.0, abs(a[n]))
               for a, b in zip(par, dask, strict=True) for n in NAMES)
    report = {"logs": len(paths), "log_duration_s": 120.0, "sequential_s": seq_s,
              "jobs2_s": par_s, "dask_local_2_workers_s": dask_s,
              "ratio_jobs2_to_sequential": par_s / seq_s,
              "ratio_dask_to_sequential": dask_s / seq_s,
              "dask_table_equals_local": same,
              "failed": [r["file"] for r in par if r["status"] != "ok"]}
    RESULTS.mkdir(exist_ok=True)
    (RESULTS / "batch_identify.json").write_text(json.dumps(report, indent=2))
    text = "\n".join([
        "# Batch identification of 8 drivers",
        "",
        "`python benchmarks/batch_identify.py` — 8 drivers (paper sets ±10 %), 120 s at "
        "100 Hz each on meander, 40–90 km/h, noise; warm compiled-model cache.",
        "",
        "| run | wall (s) | ratio to sequential |",
        "|---|---:|---:|",
        f"| sequential (1 process, solver on 2 threads) | {seq_s:.1f} | 1.00 |",
        f"| `--jobs 2` (2 processes, 1 thread each) | {par_s:.1f} | {par_s / seq_s:.2f} |",
        f"| `--dask local` (LocalCluster, 2 workers) | {dask_s:.1f} | {dask_s / seq_s:.2f} |",
        "",
        f"Dask table equals the local table: {'yes' if same else 'NO'}.",
    ])
    (RESULTS / "batch_identify.md").write_text(text + "\n")
    print(text)
    return report


if __name__ == "__main__":
    main()
