"""The distribution figure of a sweep (``mpc-share sweep``), in the style of
:mod:`mpc_share.plotting`."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
from matplotlib.figure import Figure

from mpc_share.plotting import _MARGIN_STYLE, MODE_COLORS, _figure, _styled

__all__ = ["sweep_figure"]


@_styled
def sweep_figure(rows: Sequence[Mapping[str, Any]], stats: Sequence[Mapping[str, Any]],
                 margin: float | None = None, title: str = "") -> Figure:
    """Distributions of a sweep over its population, one group per (event, mode).

    A: lane-exit rate with its 95 % Wilson interval; B: ``max |y_cg|`` (m) of every run
    (dots, jittered) with the mean and its 95 % interval (bar) and the lane margin; C: the
    conflict energy (N²·m²·s) likewise. ``rows`` are the sweep's runs, ``stats`` the
    output of :func:`mpc_share.sweep.group_statistics`.
    """
    figure = _figure(figsize=(10.5, 3.8), layout="constrained")
    axes = figure.subplots(1, 3)
    labels = [f"{s['event']}\n{s['mode']}" for s in stats]
    x = np.arange(len(stats))
    colors = [MODE_COLORS.get(s["mode"], "tab:gray") for s in stats]
    rng = np.random.default_rng(0)  # jitter only: the same picture every time
    rate = np.array([s["lane_exit_rate"] for s in stats])
    # Clipped at 0: the interval's ends are rounded, and a rate of 0 is its lower end.
    low = np.maximum(rate - np.array([s["lane_exit_rate_lo"] for s in stats]), 0.0)
    high = np.maximum(np.array([s["lane_exit_rate_hi"] for s in stats]) - rate, 0.0)
    axes[0].bar(x, rate, color=colors, alpha=0.7)
    axes[0].errorbar(x, rate, yerr=[low, high], fmt="none", ecolor="k", capsize=4, lw=1)
    axes[0].set_ylim(0, 1.05)
    axes[0].set_ylabel("share of runs leaving the lane (-)")
    axes[0].set_title("A  lane-exit rate, 95 % Wilson interval")
    for ax, metric, unit, name in ((axes[1], "max_abs_y", "m", "B  max |y_cg| per run"),
                                   (axes[2], "conflict_energy", "N²·m²·s",
                                    "C  conflict energy per run")):
        for i, s in enumerate(stats):
            values = np.array([r[metric] for r in rows if r["event"] == s["event"]
                               and r["mode"] == s["mode"] and r.get("status") == "ok"],
                              dtype=float)
            ax.scatter(i + rng.uniform(-0.25, 0.25, values.size), values, s=6,
                       color=colors[i], alpha=0.5, lw=0)
            mean = s[f"{metric}_mean"]
            ax.errorbar([i], [mean], yerr=[[max(mean - s[f"{metric}_mean_lo"], 0.0)],
                                           [max(s[f"{metric}_mean_hi"] - mean, 0.0)]],
                        fmt="o", color="k", ms=4, capsize=5, lw=1.2)
        ax.set_ylabel(f"{metric} ({unit})")
        ax.set_title(name)
    if margin is not None:
        axes[1].axhline(margin, **_MARGIN_STYLE)
        axes[1].text(len(stats) - 0.5, margin, " lane margin", va="bottom", ha="right",
                     fontsize=7)
    for ax in axes:
        ax.set_xticks(x, labels)
        ax.set_xlim(-0.6, len(stats) - 0.4)
    figure.suptitle((title + ": " if title else "") + "dots are runs, black the mean with "
                    "its 95 % interval")
    return figure


# --------------------------------------------------------------------------- output
