"""The hand-back of authority after a lapse (``handback_curvature``, ``handback_share``)
for the engagement section of ``benchmarks/assist_comparison.py``: what holding part of
the authority to the end of the bend buys on the distraction arc and what it costs in
conflict on the runs with a lapse."""

from __future__ import annotations

import numpy as np
from _adaptive_tradeoffs import check

from mpc_share.experiments import run_scenario
from mpc_share.mpc import MPCSettings

# handback_share values compared with the default; None: no hold (handback_curvature 0).
SHARES = (None, 0.75, 0.0)
LATE = 20.0  # s: on the arc the driver is back and the bend goes on to the end (30 s)


def _late(outcome) -> tuple[float, float]:
    """RMS driver and assist torque after ``LATE`` s, N·m."""
    log = outcome.result.log
    late = log["t"] >= LATE
    return (float(np.sqrt(np.mean(log["gamma_d"][late] ** 2))),
            float(np.sqrt(np.mean(log["gamma_a"][late] ** 2))))


def _held(outcome) -> str:
    """The span of the hold, ``t0–t1 s``, or ``–``."""
    log = outcome.result.log
    hold = np.asarray(log["handback_hold"], dtype=float) > 0
    return f"{log['t'][hold][0]:.1f}–{log['t'][hold][-1]:.1f} s" if hold.any() else "–"


def handback_section(checks: list[str], defaults: dict) -> list[str]:
    """``defaults``: the default ``mpc-adaptive`` outcome of each run with a lapse (the
    distraction arc first), by scenario name."""
    st = MPCSettings()
    names = list(defaults)
    lines = ["### Hand-back after a lapse", "",
             "After a lapse (the detector's flag) in a bend the sharing factor is capped at "
             f"`handback_share` = {st.adaptive.handback_share:g} while the previewed road "
             "still turns "
             "the way it turned during the lapse (curvature of at least "
             f"`handback_curvature` = {st.adaptive.handback_curvature:g} 1/m), and handed back in "
             "full at the schedule's rate once it does not (docs/mpc.md). Runs without a "
             "lapse never hold. Hold of the default: "
             + ", ".join(f"{n} {_held(o)}" for n, o in defaults.items()) + ".", "",
             "| hand-back | arc max_abs_y [m] | arc max_abs_gamma_a [N·m] | arc RMS "
             f"gamma_d, gamma_a after {LATE:g} s [N·m] | "
             + " | ".join(f"{n} conflict energy [N²·m²·s]" for n in names) + " | "
             + " | ".join(f"{n} max_abs_y [m]" for n in names[1:]) + " |",
             "|---|---:|---:|---:|" + "---:|" * (2 * len(names) - 1)]
    rows = []
    for share in (st.adaptive.handback_share, *SHARES):
        if share == st.adaptive.handback_share:
            label, outs = f"handback_share = {share:g} (default)", list(defaults.values())
        else:
            changed = st.replace(adaptive=st.adaptive.replace(handback_curvature=0.0)
                                 if share is None
                                 else st.adaptive.replace(handback_share=share))
            label = ("none (`handback_curvature = 0`)" if share is None
                     else f"handback_share = {share:g}")
            outs = [run_scenario(o.scenario, "mpc-adaptive", settings=changed)
                    for o in defaults.values()]
        rows.append((share, outs))
        gd, ga = _late(outs[0])
        arc = outs[0].metrics
        lines.append(f"| {label} | {arc['max_abs_y']:.3f} | {arc['max_abs_gamma_a']:.2f} | "
                     f"{gd:.2f}, {ga:.2f} | "
                     + " | ".join(f"{o.metrics['conflict_energy']:.1f}" for o in outs) + " | "
                     + " | ".join(f"{o.metrics['max_abs_y']:.3f}" for o in outs[1:]) + " |")
    off = next(outs for share, outs in rows if share is None)
    default = rows[0][1]
    growth = [d.metrics["conflict_energy"] / o.metrics["conflict_energy"]
              for d, o in zip(default, off, strict=True)]
    lines += ["", "Conflict energy of the default against no hold: "
              + ", ".join(f"{n} ×{g:.2f}" for n, g in zip(names, growth, strict=True))
              + ". The driver who is back steers against the part of the authority kept "
              "until the end of the bend: on the arc the peak without the hold is S4's own "
              "line in the bend, 17 s after the lapse.", ""]
    checks.append(check(
        "lapse runs: the hand-back keeps the lane and the torque limit",
        all(o.metrics["lane_exit_s"] == 0 and o.metrics["max_abs_gamma_a"] <= st.limits.gamma_a_max
            + 1e-9 for o in default),
        ", ".join(f"{o.scenario.name} {o.metrics['max_abs_y']:.3f} m, "
                  f"{o.metrics['max_abs_gamma_a']:.2f} N·m" for o in default)))
    return lines
