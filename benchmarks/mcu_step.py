"""Instruction count of the controller step on an emulated Cortex-M4, and its flash/RAM.

    python benchmarks/mcu_step.py [--horizon 50] [--double] [--duration SECONDS]
                                  [--out benchmarks/results/mcu_step]

Exports the controller (single precision unless ``--double``; the default reference run,
or its first ``--duration`` seconds), cross-compiles it with ``make mcu``
(arm-none-eabi-gcc, Cortex-M4, hard float) and runs ``make mcu-replay``: every step of
the recorded run through ``mpc_share_step()`` on qemu's ``mps2-an386`` board with
``-icount shift=0`` (one guest instruction per nanosecond of virtual time). The
firmware reads SysTick around each step; a loop of exactly 2·10⁶ instructions,
timed the same way first, turns ticks into instructions. The replay also compares every
torque with the Python controller's (the ``make check`` bound).

The count is of executed instructions, not cycles: on a real Cortex-M4 loads, branches
and the FPU's divide and square root take more than one cycle, and flash wait states
add more, so cycles are higher (typically 1.2–2x at zero wait states). Needs
arm-none-eabi-gcc with newlib and qemu-system-arm.
"""

from __future__ import annotations

import argparse
import json
import re
import shutil
import subprocess
import tempfile
from pathlib import Path

import numpy as np

from mpc_share.codegen import export_solver
from mpc_share.mpc import MPCSettings

CALIBRATION_INSTRUCTIONS = 2_000_000  # the firmware's known_loop(1000000): subs + bne


def run(horizon: int, use_float: bool, duration: float | None) -> dict:
    """Export, cross-build and replay on qemu; the measured figures."""
    for tool in ("arm-none-eabi-gcc", "qemu-system-arm", "make"):
        if shutil.which(tool) is None:
            raise SystemExit(f"error: {tool} not found (apt-get install gcc-arm-none-eabi "
                             "libnewlib-arm-none-eabi qemu-system-arm)")
    with tempfile.TemporaryDirectory(prefix="mcu_step.") as tmp:
        out = Path(tmp) / "solver"
        export_solver(out, settings=MPCSettings(horizon=horizon), use_float=use_float,
                      reference_duration=duration)
        sizes = json.loads((out / "export.json").read_text())["mcu"]
        done = subprocess.run(["make", "-C", str(out), "mcu-replay"], capture_output=True,
                              text=True, timeout=3600)
        printed = done.stdout + done.stderr
        if done.returncode != 0:
            raise SystemExit(f"error: mcu-replay failed: {printed[-600:]}")
    ticks_cal = int(re.search(r"calibration \d+ instructions (\d+) ticks", printed).group(1))
    per_tick = CALIBRATION_INSTRUCTIONS / ticks_cal
    rows = np.array([[int(x) for x in m] for m in
                     re.findall(r"^step (\d+) (\d+) (-?\d+) ([01])$", printed, re.M)])
    instructions = rows[:, 1] * per_tick
    iterations, rebuilt = rows[:, 2], rows[:, 3] == 1
    worst = re.search(r"= (\d+) uN\.m, steps beyond the tolerance: (\d+)", printed)
    q = np.percentile(instructions, [50, 99])
    fit = ~rebuilt & (iterations > 0)

    def median(mask: np.ndarray) -> float | None:
        return float(np.median(instructions[mask])) if mask.any() else None

    # The steps the speed sweep made rebuild the QP matrices, and the others: a
    # constant-speed drive pays only the second kind.
    split = {"matrices_rebuilt": {"steps": int(rebuilt.sum()), "median": median(rebuilt)},
             "same_matrices": {"steps": int((~rebuilt).sum()),
                               "median": median(~rebuilt & (iterations >= 0))}}
    return {
        "horizon": horizon, "precision": "single" if use_float else "double",
        "steps": int(rows.shape[0]), "instructions_per_tick": per_tick,
        "instructions": {"median": float(q[0]), "p99": float(q[1]),
                         "max": float(instructions.max()), "first": float(instructions[0]),
                         "mean": float(instructions.mean())},
        # Slope over the steps on unchanged matrices: a rebuild would confound it.
        "instructions_per_qp_iteration": float(np.polyfit(iterations[fit], instructions[fit],
                                                          1)[0]) if np.sum(fit) > 2 else None,
        "by_kind": split,
        "max_torque_difference_Nm": int(worst.group(1)) * 1e-6,
        "steps_beyond_tolerance": int(worst.group(2)),
        "flash_bytes": sizes["flash_bytes"], "ram_bytes": sizes["ram_bytes"],
        "toolchain": sizes["toolchain"], "flags": sizes["flags"],
        "qemu": subprocess.run(["qemu-system-arm", "--version"], capture_output=True,
                               text=True).stdout.splitlines()[0],
    }


def report(r: dict) -> str:
    i = r["instructions"]
    per_iter = r["instructions_per_qp_iteration"]
    return "\n".join([
        f"# Controller step on an emulated Cortex-M4 (N = {r['horizon']}, "
        f"{r['precision']} precision)", "",
        f"qemu `mps2-an386`, `-icount shift=0` ({r['qemu']}); {r['toolchain']} "
        f"`{r['flags']} -O2`; {r['steps']} steps of the export's reference run.", "",
        "| | instructions per step |", "|---|---|",
        f"| median | {i['median']:.0f} |", f"| 99th percentile | {i['p99']:.0f} |",
        f"| max | {i['max']:.0f} |", f"| first step | {i['first']:.0f} |",
        f"| mean | {i['mean']:.0f} |",
        f"| median, {r['by_kind']['matrices_rebuilt']['steps']} steps rebuilding the QP "
        f"matrices (speed changed) | {r['by_kind']['matrices_rebuilt']['median'] or 0:.0f} |",
        f"| median, {r['by_kind']['same_matrices']['steps']} steps on the same matrices | "
        f"{r['by_kind']['same_matrices']['median'] or 0:.0f} |", "",
        f"Per QP iteration (least-squares slope over the steps on unchanged matrices): "
        f"{per_iter:.0f} instructions." if per_iter
        else "", "",
        f"Flash {r['flash_bytes']} bytes ({r['flash_bytes'] / 1024:.1f} KiB), RAM "
        f"{r['ram_bytes']} bytes ({r['ram_bytes'] / 1024:.1f} KiB) of static storage "
        "(`make mcu`, bare-metal link with vector table and main loop; plus an 8 KiB stack).",
        "",
        f"Torque against the Python controller: max difference "
        f"{r['max_torque_difference_Nm']:.6f} N·m, {r['steps_beyond_tolerance']} steps "
        "beyond the export's bound.", "",
        f"Calibration: {r['instructions_per_tick']:g} instructions per SysTick tick "
        "(a loop of 2,000,000 instructions).", ""])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--horizon", type=int, default=50)
    parser.add_argument("--double", action="store_true", help="double-precision export")
    parser.add_argument("--duration", type=float, default=None,
                        help="reference run length, s (default: the whole track)")
    parser.add_argument("--out", type=Path, default=Path("benchmarks/results/mcu_step"))
    args = parser.parse_args()
    result = run(args.horizon, not args.double, args.duration)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.with_suffix(".json").write_text(json.dumps(result, indent=2) + "\n")
    args.out.with_suffix(".md").write_text(report(result))
    print(report(result))


if __name__ == "__main__":
    main()
