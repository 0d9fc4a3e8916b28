"""Figures of the adaptive shared control: the engagement estimate and its detection flag
over time, and the online-identified driver parameters against their true values.

Same style and conventions as :mod:`mpc_share.plotting` (figures without pyplot, events
shaded, one legend under the figure).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
from matplotlib.figure import Figure
from matplotlib.lines import Line2D

from mpc_share.params import DRIVER_PARAMETERS, DriverParams
from mpc_share.plotting import (
    MODE_COLORS,
    _figure,
    _finish,
    _shade_events,
    _styled,
    _thin,
)

__all__ = ["engagement_figure", "online_parameters_figure"]


@_styled
def engagement_figure(logs: Mapping[str, Mapping[str, np.ndarray]], events: Sequence[Any] = (),
                      title: str = "") -> Figure:
    """Engagement detection on one or more runs: normalised torque innovation, the
    detector's engagement estimate with its flag, and the engagement the MPC is scheduled
    with (``authority_engagement``) with, dashed, the sharing factor of its QP
    (``authority_share``: the engagement times ``1 −`` the lane risk, capped after a
    lapse until the end of its bend), over time.

    Parameters
    ----------
    logs : ``{label: log}`` of ``mpc-adaptive`` runs (``innovation_z``,
        ``driver_engagement``, ``engagement_flag``, ``authority_engagement``).
    events : distractions / hands-off periods to shade (times in s).
    title : figure title.
    """
    figure = _figure(figsize=(10, 6.5), layout="constrained")
    axes = figure.subplots(3, 1, sharex=True)
    for label, log in logs.items():
        color = MODE_COLORS.get(label)
        t, z, e, flag, sched = _thin(log["t"], log["innovation_z"], log["driver_engagement"],
                                     log["engagement_flag"], log["authority_engagement"])
        axes[0].plot(t, z, color=color, label=label)
        axes[1].plot(t, e, color=color)
        axes[1].fill_between(t, 0, flag, color=color or "tab:red", alpha=0.15, step="mid",
                             lw=0)
        axes[2].plot(t, sched, color=color)
        if "authority_share" in log:
            _, share = _thin(log["t"], log["authority_share"])
            axes[2].plot(t, share, color=color, ls="--")
    handles: list[Any] = []
    for ax in axes:
        handles = _shade_events(ax, events)
    axes[0].set_ylabel("normalised\ninnovation z (-)")
    axes[0].set_yscale("symlog", linthresh=1.0)
    axes[1].set_ylabel("engagement\nestimate (-)")
    axes[1].set_ylim(-0.05, 1.05)
    axes[2].set_ylabel("scheduled\nengagement,\nsharing (-)")
    axes[2].set_ylim(-0.05, 1.05)
    axes[2].set_xlabel("time t (s)")
    lines = axes[0].get_lines()[:len(logs)]
    flag_patch = Line2D([], [], color="0.5", lw=6, alpha=0.3, label="flagged disengaged")
    share = Line2D([], [], color="0.3", ls="--",
                   label="sharing factor min(e·(1 − lane risk), hand-back cap)")
    return _finish(figure, [*lines, flag_patch, share, *handles], title, 4)


@_styled
def online_parameters_figure(log: Mapping[str, np.ndarray], truth: DriverParams | None = None,
                             prior: DriverParams | None = None, title: str = "",
                             tolerance: float = 0.1) -> Figure:
    """The online estimate of each driver parameter (``param_*`` columns) over time,
    relative to ``truth`` (±``tolerance`` band) or in its unit when no truth is given; the
    prior is drawn dashed.

    Each error is relative to the true value, in percent; a parameter whose true value is
    0 has no relative error, so its panel shows the error in the parameter's unit, the
    band being ``tolerance`` times the parameter's typical size (said in the panel).
    """
    names = DriverParams.names()
    figure = _figure(figsize=(10, 7), layout="constrained")
    axes = figure.subplots(4, 2, sharex=True).ravel()
    t = np.asarray(log["t"])
    absolute = False  # a panel in the parameter's unit (true value 0)
    for ax, name in zip(axes, names, strict=True):
        values = np.asarray(log[f"param_{name}"])
        spec = DRIVER_PARAMETERS[name]
        if truth is not None:
            true = getattr(truth, name)
            # Percent of the true value, or (true value 0) the unit itself.
            ref, unit = (abs(true) / 100, "%") if true != 0 else (1.0, spec.unit)
            half = 100 * tolerance if true != 0 else tolerance * spec.scale
            tt, err = _thin(t, (values - true) / ref)
            ax.plot(tt, err, color="tab:red")
            ax.axhspan(-half, half, color="tab:green", alpha=0.12, lw=0)
            if prior is not None:
                ax.axhline((getattr(prior, name) - true) / ref, color="0.4", ls="--",
                           lw=0.8)
            ax.set_ylabel(f"{name} error ({unit})")
            ax.set_ylim(-6 * half, 6 * half)
            if true == 0:
                absolute = True
                ax.text(0.99, 0.05, f"true value 0: error in {spec.unit}, band "
                        f"±{half:.3g} {spec.unit} ({100 * tolerance:.0f} % of its typical "
                        f"size {spec.scale:g} {spec.unit})", transform=ax.transAxes,
                        ha="right", va="bottom", fontsize=7)
        else:
            tt, vv = _thin(t, values)
            ax.plot(tt, vv, color="tab:red")
            if prior is not None:
                ax.axhline(getattr(prior, name), color="0.4", ls="--", lw=0.8)
            ax.set_ylabel(f"{name} ({spec.unit})")
    for ax in axes[-2:]:
        ax.set_xlabel("time t (s)")
    handles = [Line2D([], [], color="tab:red", label="online estimate")]
    if prior is not None:
        handles.append(Line2D([], [], color="0.4", ls="--", label="prior"))
    if truth is not None:
        handles.append(Line2D([], [], color="tab:green", lw=6, alpha=0.3,
                              label=f"±{100 * tolerance:.0f} % of the true value"
                              + (" (of the typical size where it is 0)" if absolute else "")))
    return _finish(figure, handles, title, 3)
