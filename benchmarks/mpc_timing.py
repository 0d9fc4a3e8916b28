"""MPC step timing: Python controller vs generated C step vs do-mpc and IPOPT peers.

One closed-loop run of the nominal driver (``paper:S1``) on ``meander`` at 60 km/h with the
shared-control MPC (partner mode, N = 50) assisting; see :mod:`mpc_share.experiments` (the
benchmark runner) for what is timed and how. Also replays a 10–30 m/s speed sweep (QP
matrices rebuilt at most steps) through the C step. Writes ``results/mpc_timing.{md,json,png}``.

    python benchmarks/mpc_timing.py [--steps N] [--peer-every K] [--no-realtime]

By default the timed parts run with ``SCHED_FIFO`` priority 10 when the user may do so
(a real-time target runs its controller that way; with normal scheduling on a shared
machine the p99 and max are those of the scheduler's time slices). The same object is
printed by ``mpc-share bench --json``.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from mpc_share._atomic import write_files
from mpc_share.experiments import format_report, realtime_available, run_benchmark, save_histogram
from mpc_share.mpc import MPCSettings

RESULTS = Path(__file__).parent / "results"


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=None,
                        help="limit the run to this many controller steps (default: all)")
    parser.add_argument("--peer-every", type=int, default=10,
                        help="IPOPT solves every K-th QP (default 10)")
    parser.add_argument("--max-iter", type=int, default=None,
                        help="OSQP iteration cap (default: the MPC settings'); the variant "
                             "is written to results/mpc_timing_max_iter_N.*")
    parser.add_argument("--torque-moves", type=int, default=None,
                        help="move blocking, free torques over the horizon (default: the MPC "
                             "settings'; 0: every step); the variant is written to "
                             "results/mpc_timing_torque_moves_N.*")
    parser.add_argument("--check-interval", type=int, default=None,
                        help="OSQP termination-check interval (default: the MPC settings'); "
                             "the variant is written to results/mpc_timing_check_interval_N.*")
    parser.add_argument("--no-sweep", action="store_true",
                        help="skip the 10–30 m/s speed sweep")
    parser.add_argument("--no-realtime", action="store_true",
                        help="normal scheduling even if SCHED_FIFO is permitted")
    args = parser.parse_args(argv)
    realtime = realtime_available() and not args.no_realtime
    variant = {name: value for name in ("max_iter", "torque_moves", "check_interval")
               if (value := getattr(args, name)) is not None}
    settings = None
    if variant:
        st = MPCSettings()
        osqp = {k: v for k, v in variant.items() if k != "torque_moves"}
        settings = st.replace(torque_moves=variant.get("torque_moves", st.torque_moves),
                              qp=st.qp.replace(osqp=st.qp.osqp.replace(**osqp)))
    report = run_benchmark(steps=args.steps, peer_every=args.peer_every, settings=settings,
                           realtime=realtime, sweep=not args.no_sweep,
                           progress=lambda message: print(message, file=sys.stderr))
    samples = report.pop("samples_us")
    RESULTS.mkdir(exist_ok=True)
    given = sys.argv[1:] if argv is None else argv
    command = " ".join(["python benchmarks/mpc_timing.py", *given])
    report["command"] = command
    stem = "_".join(["mpc_timing", *(f"{name}_{value}" for name, value in variant.items())])
    table = format_report(report)
    save_histogram(samples, RESULTS / f"{stem}.png", report)
    write_files({
        RESULTS / f"{stem}.json": json.dumps(report, indent=2, default=float) + "\n",
        RESULTS / f"{stem}.md": "# MPC step timing: Python, generated C, do-mpc and IPOPT "
                                f"peers\n\n"
                                f"Command: `{command}`\n\n{table}\n\n"
                                f"![histogram]({stem}.png)\n",
    })
    print(table)
    return report


if __name__ == "__main__":
    main()
