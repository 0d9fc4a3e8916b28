"""Trade-offs of ``mpc-adaptive`` for the engagement section of
``benchmarks/assist_comparison.py``: the lane-risk authority (where it helps, what a lower
onset costs on the nominal runs) and faster tunings of the engagement detector (what
they cost in false alarms)."""

from __future__ import annotations

import numpy as np

from mpc_share.experiments import builtin_scenario, run_scenario, standard_scenarios
from mpc_share.experiments._engagement import detection_report
from mpc_share.mpc import AdaptiveSettings, MPCSettings
from mpc_share.mpc._adaptive import AdaptiveSharedControlMPC
from mpc_share.mpc._engagement import EngagementSettings
from mpc_share.params import load_driver, load_vehicle
from mpc_share.road import load_track
from mpc_share.sim import simulate

MARGIN = 0.85  # lane margin |y_cg| of the default vehicle in a 3.5 m lane, m


def check(name: str, ok: bool, detail: str) -> str:
    """A row of the checks table (a ``|`` in the text escaped, not a cell border)."""
    name, detail = name.replace("|", "\\|"), detail.replace("|", "\\|")
    return f"| {name} | {'PASS' if ok else 'FAIL'} | {detail} |"


# Lane-risk settings compared with the default (risk_onset, risk_full: m from the margin).
RISK_SWEEP = ((0.45, 0.25), (0.55, 0.35), (0.60, 0.40))


def lane_risk_section(checks: list[str], out_nom: list) -> list[str]:
    """The lane-risk authority: where it helps (an engaged driver pushed towards the
    margin by a gust) and what a lower onset would cost on the nominal runs."""
    st = MPCSettings()
    gust = next(s for s in standard_scenarios() if s.name == "highway/gust")
    off = MPCSettings(adaptive=AdaptiveSettings(risk_onset=0.0))
    rows = [("mpc-partner", run_scenario(gust, "mpc-partner")),
            ("mpc-adaptive, lane risk off", run_scenario(gust, "mpc-adaptive", settings=off)),
            ("mpc-adaptive", run_scenario(gust, "mpc-adaptive"))]
    lines = ["### Lane-risk authority", "",
             f"The sharing weight is `e·(1 − r)·w_share`, `r` rising smoothly from 0 to 1 as "
             f"the offset predicted {st.adaptive.risk_preview:g} s ahead comes from "
             f"{st.adaptive.risk_onset:g} m to {st.adaptive.risk_full:g} m of the {MARGIN} m "
             "lane margin "
             "(docs/mpc.md). Highway, gust (S1, engaged: 2000 N for 2 s before the first "
             "bend):", "", "| controller | max_abs_y [m] | max_abs_gamma_a [N·m] | "
             "conflict energy [N²·m²·s] | largest lane risk |", "|---|---:|---:|---:|---:|"]
    for label, o in rows:
        risk = o.result.log.get("lane_risk")
        lines.append(f"| {label} | {o.metrics['max_abs_y']:.3f} | "
                     f"{o.metrics['max_abs_gamma_a']:.2f} | {o.metrics['conflict_energy']:.1f} "
                     f"| {'–' if risk is None else f'{np.nanmax(risk):.2f}'} |")
    partner_y, adaptive_y = rows[0][1].metrics["max_abs_y"], rows[2][1].metrics["max_abs_y"]
    checks.append(check("highway gust: the lane risk lowers mpc-adaptive's max |y_cg| below "
                         "the partner's", adaptive_y < partner_y,
                         f"{adaptive_y:.3f} m vs {partner_y:.3f} m"))
    # The onset trade-off: the engaged S4 driver's line in the arc against the nominal
    # S1 lines, which come as close to the margin in every bend of the meander.
    arc = builtin_scenario("distraction-arc")
    nominal = [s for s in standard_scenarios() if s.name.endswith("/nominal")]
    partner = {o.scenario.name: o.metrics["conflict_energy"] for o in out_nom
               if o.mode == "mpc-partner"}
    no_hold = st.replace(adaptive=st.adaptive.replace(handback_curvature=0.0))
    default = [run_scenario(arc, "mpc-adaptive", settings=no_hold)] + [
        next(o for o in out_nom if o.mode == "mpc-adaptive" and o.scenario.name == s.name)
        for s in nominal]
    closest = [MARGIN - o.metrics["max_abs_y"] for o in out_nom if o.mode == "mpc-partner"]
    lines += ["", "Onset of the lane risk against the targets, the hand-back after a lapse "
              "off (`handback_curvature = 0`): the distraction arc's 30 s (S4; the peak is "
              "the engaged driver's own line in the arc) and the conflict energy of the "
              "nominal runs (S1, whose own line with `mpc-partner` comes within "
              f"{min(closest):.2f}–{max(closest):.2f} m of the margin in the bends; no lapse, "
              "so the hand-back does not act), relative to `mpc-partner`:", "",
              "| risk_onset, risk_full [m] | arc max_abs_y [m] | arc max_abs_gamma_a [N·m] | "
              + " | ".join(f"{s.name} conflict energy [N²·m²·s]" for s in nominal) + " |",
              "|---|---:|---:|" + "---:|" * len(nominal)]
    for onset, full in ((st.adaptive.risk_onset, st.adaptive.risk_full), *RISK_SWEEP):
        if (onset, full) == (st.adaptive.risk_onset, st.adaptive.risk_full):
            label, outs = f"{onset:g}, {full:g} (default)", default
        else:
            sweep = no_hold.replace(adaptive=no_hold.adaptive.replace(risk_onset=onset,
                                                                      risk_full=full))
            label = f"{onset:g}, {full:g}"
            outs = [run_scenario(s, "mpc-adaptive", settings=sweep) for s in (arc, *nominal)]
        ce = [f"{o.metrics['conflict_energy']:.1f} "
              f"({100 * (o.metrics['conflict_energy'] / partner[o.scenario.name] - 1):+.1f} %)"
              for o in outs[1:]]
        lines.append(f"| {label} | {outs[0].metrics['max_abs_y']:.3f} | "
                     f"{outs[0].metrics['max_abs_gamma_a']:.2f} | " + " | ".join(ce) + " |")
    return lines + [""]


# Detector tunings tried against the default (the changed EngagementSettings): the
# previous default (scale learnt over 10 s from sigma_0, no kink blanking, threshold 1.5),
# each of today's three changes alone, and a shorter start-up prior.
PREVIOUS = {"scale_prior": 10.0, "far_jerk": 1.0, "threshold": 1.5, "g_max": 2.25}
TUNINGS = ({}, PREVIOUS, {"scale_prior": 10.0, "far_jerk": 1.0},
           {"far_jerk": 1.0}, {"threshold": 1.5, "g_max": 2.25}, {"scale_prior": 0.25})


def _run_tuned(scenario, engagement: EngagementSettings):
    """``run_scenario(scenario, "mpc-adaptive")`` with another detector tuning (log)."""
    track, vehicle = load_track(scenario.track), load_vehicle()
    assist = AdaptiveSharedControlMPC(track=track, vehicle=vehicle,
                                      driver=load_driver(scenario.controller_driver),
                                      engagement=engagement)
    return simulate(track, vehicle, load_driver(scenario.driver), scenario.speed,
                    duration=scenario.duration, distractions=scenario.distractions,
                    hands_off=scenario.hands_off, gusts=scenario.gusts, assist=assist)


def detector_tuning_section(out_nom: list) -> list[str]:
    """Detection delay on the distraction arc against the false alarms of the runs
    without an event (nominal, and the controller modelling S1 while S4 drives)."""
    arc = builtin_scenario("distraction-arc")
    quiet = [s for s in standard_scenarios() if s.name.split("/")[1] in ("nominal", "mismatch")]
    partner = next(o.metrics["conflict_energy"] for o in out_nom
                   if o.mode == "mpc-partner" and o.scenario.name == "meander/nominal")
    lines = ["### Detector tunings", "",
             "The distraction arc's delay against the runs without an event (meander and "
             "highway, nominal and S4 driving with the S1 model): false alarms, the largest "
             "CUSUM statistic as a share of the threshold, and the conflict energy of the "
             "nominal meander (the engagement estimate `1 − g/threshold` drops as soon as "
             "the statistic rises).", "",
             "| EngagementSettings | arc delay [s] | arc evidence [s] | false alarms | largest "
             "g/threshold | meander/nominal conflict energy [N²·m²·s] |",
             "|---|---:|---:|---:|---:|---:|"]
    for changes in TUNINGS:
        st = EngagementSettings(**changes)
        det = detection_report(_run_tuned(arc, st).log, arc.distractions, st)
        alarms, share, ce = 0.0, 0.0, float("nan")
        for s in quiet:
            result = _run_tuned(s, st)
            alarms += detection_report(result.log, (), st)["false_alarms"]
            share = max(share, float(np.nanmax(result.log["engagement_statistic"])
                                     / st.threshold))
            if s.name == "meander/nominal":
                ce = result.metrics["conflict_energy"]
        label = ", ".join(f"{k} = {v:g}" for k, v in changes.items()) or "default"
        lines.append(f"| {label} | {det['delay_s']:.2f} | {det['evidence_s']:.2f} | "
                     f"{alarms:.0f} | {share:.2f} | {ce:.1f} ({100 * (ce / partner - 1):+.1f} %) |")
    return lines + [""]
