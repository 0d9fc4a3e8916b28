"""Calibration of the excitation check: its numbers on clean and near-straight logs.

Logs of 120 s at 100 Hz from two sources: the package's simulator (``meander`` at about
65 km/h, ``highway`` at about 43 km/h, and a road of 4–7 km bends between straights at
about 72 km/h; motor noise 0.5 N·m, sensor noise 1 %) and ``independent_generator.py``
(its base drive, and its ``low_excitation`` roads of radius 1.5–3 km and 4–8 km), for
several seeds and the drivers paper:S1, paper:S4, paper:default. For each log the check's
two numbers (far-angle RMS, torque signal-to-noise; ``mpc_share.identification``'s
excitation check) and whether it refuses the log; the summary gives the margins of the
clean logs above the thresholds. ``--identify`` also runs ``mpc-share identify`` on the
logs the check should refuse and records exit code and CPU time.

    python benchmarks/identify_excitation.py --seeds 3
    python benchmarks/identify_excitation.py --seeds 1 --drivers paper:S1 --identify

Generated logs are kept in ``--cache`` and reused. Writes
``results/identify_excitation[_TAG].json`` and ``.md``.
"""

from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))  # the sibling module, from anywhere
from independent_generator import (  # noqa: E402  # isort: skip  (a sibling script)
    GeneratorConfig,
    apply_defect,
    generate,
)

from mpc_share import simulate  # noqa: E402
from mpc_share.identification import (  # noqa: E402
    FAR_RMS_MIN,
    TORQUE_SNR_MIN,
    excitation,
    excitation_problem,
)
from mpc_share.logs import check_data, read_log, repair_data, write_log  # noqa: E402
from mpc_share.params import load_driver, load_vehicle  # noqa: E402
from mpc_share.road import load_track  # noqa: E402

RESULTS = Path(__file__).parent / "results"
DRIVERS = ("paper:S1", "paper:S4", "paper:default")
DURATION = 120.0  # s
GENTLE = """name = "gentle"
lane_width = 3.75
[[segment]]
kind = "straight"
length = 200.0
[[segment]]
kind = "arc"
length = 600.0
radius = 5000.0
[[segment]]
kind = "straight"
length = 200.0
[[segment]]
kind = "arc"
length = 700.0
radius = -7000.0
[[segment]]
kind = "straight"
length = 200.0
[[segment]]
kind = "arc"
length = 700.0
radius = 4000.0
"""
# (source, name, mean speed m/s or generator settings, expected: clean logs must pass)
CASES = (
    ("package", "meander", 18.0, "pass"),
    ("package", "highway", 12.0, "pass"),
    ("package", "gentle", 20.0, "refuse"),
    ("independent", "clean", {}, "pass"),
    ("independent", "R=1.5-3km", {"road_radius": (1500.0, 3000.0)}, "refuse"),
    ("independent", "R=4-8km", {"road_radius": (4000.0, 8000.0)}, "refuse"),
)
# --with-defects: usable logs of the misspecification suite's families that touch the
# torque or the angles (the base drive's road), which must pass too.
DEFECT_CASES = (
    ("independent", "clip-40%", {"defect": "clip:gamma_d:0.4"}, "pass"),
    ("independent", "spikes-gamma_d-20", {"defect": "spikes:gamma_d:20"}, "pass"),
    ("independent", "motor-2Nm-0.5s", {"motor_noise": 2.0, "motor_tau": 0.5}, "pass"),
    ("independent", "camera-10Hz", {"camera_rate": 10.0}, "pass"),
)


def make_log(source: str, road: str, setting, driver: str, seed: int, cache: Path) -> Path:
    """The log of one case (generated once, then read from ``cache``)."""
    path = cache / f"{source}_{road.replace('=', '').replace('.', '')}_" \
                   f"{driver.split(':')[1]}_{seed}.parquet"
    if path.exists():
        return path
    if source == "package":
        track_file = cache / "gentle.toml"
        track_file.write_text(GENTLE)
        track = load_track(str(track_file) if road == "gentle" else road)

        def speed(t, v=setting):
            return v + 2.0 * np.sin(2 * np.pi * np.asarray(t) / 40.0)

        log = simulate(track, load_vehicle(), load_driver(driver), speed, s_start=0.0,
                       duration=DURATION, motor_noise=0.5, measurement_noise=0.01,
                       seed=seed).log
    elif "defect" in setting:
        # The base drive's log with the defect, as the generator applies it.
        config = GeneratorConfig(driver=driver, seed=seed, duration=DURATION)
        clean = read_log(make_log(source, "clean", {}, driver, seed, cache))
        log = apply_defect({k: np.asarray(v, dtype=float) for k, v in clean.items()},
                           setting["defect"], config.rng("defect " + setting["defect"]))
    else:
        log, _ = generate(GeneratorConfig(driver=driver, seed=seed, duration=DURATION,
                                          **setting))
    write_log(path, log)
    return path


def identify_cpu(path: Path, out: Path) -> dict:
    """``mpc-share identify`` with default options: exit code, first error line, CPU s."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    proc = subprocess.run([sys.executable, "-m", "mpc_share", "identify", str(path), "--out",
                           str(out), "-q"], capture_output=True, text=True, timeout=300)
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime + after.ru_stime) - (before.ru_utime + before.ru_stime)
    lines = [line for line in proc.stderr.splitlines() if line.strip()]
    return {"exit_code": proc.returncode, "cpu_s": round(cpu, 2),
            "stderr_lines": len(lines), "message": lines[0] if lines else ""}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--drivers", default=",".join(DRIVERS))
    ap.add_argument("--sources", default="package,independent")
    ap.add_argument("--with-defects", action="store_true",
                    help="also usable logs with the suite's torque and camera defects")
    ap.add_argument("--identify", action="store_true",
                    help="run mpc-share identify on the logs to be refused")
    ap.add_argument("--cache", type=Path,
                    default=Path(tempfile.gettempdir()) / "mpc_share_excitation_logs")
    ap.add_argument("--tag", default="")
    args = ap.parse_args(argv)
    args.cache.mkdir(parents=True, exist_ok=True)
    sources = args.sources.split(",")
    rows = []
    cases = CASES + (DEFECT_CASES if args.with_defects else ())
    for source, road, setting, expect in cases:
        if source not in sources:
            continue
        for driver in args.drivers.split(","):
            for seed in range(args.seeds):
                started = time.perf_counter()
                path = make_log(source, road, setting, driver, seed, args.cache)
                log = read_log(path)
                # As identify does: the data checks' repairs first (spikes, clipping).
                log = repair_data(log, check_data(log), ("gamma_d", "delta_sw"))
                cpu0 = time.process_time()
                found = excitation([log], float(np.median(np.diff(log["t"]))))
                check_cpu = time.process_time() - cpu0
                refused = excitation_problem(found) is not None
                row = {"source": source, "road": road, "driver": driver, "seed": seed,
                       "expect": expect, "far_rms_rad": found.far_rms,
                       "torque_snr": found.torque_snr, "refused": refused,
                       "check_cpu_s": round(check_cpu, 4),
                       "generate_s": round(time.perf_counter() - started, 1)}
                if args.identify and expect == "refuse":
                    row["identify"] = identify_cpu(path, args.cache / "r.json")
                rows.append(row)
                print(f"{source:11s} {road:10s} {driver:13s} {seed}  far {found.far_rms:.4f}"
                      f"  snr {found.torque_snr:5.2f}  {'refused' if refused else 'passed'}",
                      flush=True)
    clean = [r for r in rows if r["expect"] == "pass"]
    low = [r for r in rows if r["expect"] == "refuse"]
    summary = {
        "thresholds": {"far_rms_min_rad": FAR_RMS_MIN, "torque_snr_min": TORQUE_SNR_MIN},
        "clean_refused": sum(r["refused"] for r in clean), "clean_runs": len(clean),
        "low_refused": sum(r["refused"] for r in low), "low_runs": len(low),
        "clean_min_far_rms_rad": min((r["far_rms_rad"] for r in clean), default=None),
        "clean_min_torque_snr": min((r["torque_snr"] for r in clean), default=None),
    }
    if clean:
        summary["margin_far"] = summary["clean_min_far_rms_rad"] / FAR_RMS_MIN
        summary["margin_snr"] = summary["clean_min_torque_snr"] / TORQUE_SNR_MIN
    tag = f"_{args.tag}" if args.tag else ""
    RESULTS.mkdir(exist_ok=True)
    (RESULTS / f"identify_excitation{tag}.json").write_text(
        json.dumps({"summary": summary, "runs": rows}, indent=1))
    command = " ".join(["python benchmarks/identify_excitation.py", *(argv or sys.argv[1:])])
    lines = [f"Excitation check (`{command}`):"
             f" thresholds far-angle RMS {FAR_RMS_MIN} rad, torque signal-to-noise "
             f"{TORQUE_SNR_MIN}.", "",
             "| source | road | runs | refused | far RMS min–max (rad) | torque SNR min–max |"
             + (" identify exit / CPU s max |" if args.identify else ""),
             "|---|---|---|---|---|---|" + ("---|" if args.identify else "")]
    for source, road, _, _ in cases:
        group = [r for r in rows if r["source"] == source and r["road"] == road]
        if not group:
            continue
        far = [r["far_rms_rad"] for r in group]
        snr = [r["torque_snr"] for r in group]
        line = (f"| {source} | {road} | {len(group)} | {sum(r['refused'] for r in group)} | "
                f"{min(far):.4f}–{max(far):.4f} | {min(snr):.2f}–{max(snr):.2f} |")
        if args.identify:
            ran = [r["identify"] for r in group if "identify" in r]
            line += (f" {'/'.join(sorted({str(i['exit_code']) for i in ran}))} / "
                     f"{max(i['cpu_s'] for i in ran):.1f} |" if ran else " – |")
        lines.append(line)
    if clean:
        lines += ["", f"Clean logs refused: {summary['clean_refused']} of {len(clean)}; "
                  f"their smallest far-angle RMS is {summary['margin_far']:.2f}× the "
                  f"threshold, their smallest torque SNR {summary['margin_snr']:.2f}×."]
    (RESULTS / f"identify_excitation{tag}.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
