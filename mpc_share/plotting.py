"""Figures a person reads at a glance: the paper's Figure 4 and the MPC timing histogram.

Every function returns a matplotlib Figure (Agg backend, no window); callers save it.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402

from mpc_share.road._track import Track  # noqa: E402

__all__ = ["figure4", "timing_histogram", "save_figure"]


def _widest_bend(track: Track) -> tuple[float, float]:
    """Arc-length range of the sharpest arc with its entry and exit clothoids, m."""
    starts = track.segment_starts
    arcs = [i for i, seg in enumerate(track.segments) if seg.kind == "arc"]
    if not arcs:
        return 0.0, track.length
    i = max(arcs, key=lambda k: abs(track.segments[k].curvature_start))
    lo = starts[max(i - 1, 0)]
    hi = starts[min(i + 2, len(track.segments))]
    return float(lo), float(hi)


def figure4(human: Mapping[str, np.ndarray], model: Mapping[str, np.ndarray], track: Track,
            bend: tuple[float, float] | None = None,
            labels: tuple[str, str] = ("human (S1 log)", "identified model")) -> Figure:
    """The paper's Figure 4: trajectories in one bend and the speed profiles.

    Parameters
    ----------
    human, model : logs (docs/log-format.md; ``x``, ``y``, ``s``, ``y_cg``, ``v``, ``t`` columns).
    track : the road (lane edges are drawn).
    bend : arc-length range of the bend to show, m (default: the sharpest arc).
    """
    lo, hi = bend if bend is not None else _widest_bend(track)
    fig, (ax_xy, ax_y, ax_v) = plt.subplots(1, 3, figsize=(15, 4.6),
                                            gridspec_kw={"width_ratios": [1.1, 1.2, 1.2]})
    s = np.linspace(lo, hi, 400)
    left, right = track.lane_edges(s)
    cx, cy, _, _ = track.evaluate(s)
    ax_xy.plot(left[:, 0], left[:, 1], "k-", lw=1)
    ax_xy.plot(right[:, 0], right[:, 1], "k-", lw=1)
    ax_xy.plot(cx, cy, "k--", lw=0.6, label="lane centre")
    for log, label, style in ((human, labels[0], "C0-"), (model, labels[1], "C3--")):
        mask = (log["s"] >= lo) & (log["s"] <= hi)
        ax_xy.plot(log["x"][mask], log["y"][mask], style, lw=1.6, label=label)
        ax_y.plot(log["s"][mask], log["y_cg"][mask], style, lw=1.4, label=label)
        ax_v.plot(log["s"], 3.6 * np.asarray(log["v"]), style, lw=1.2, label=label)
    ax_xy.set_aspect("equal", adjustable="datalim")
    ax_xy.set_xlabel("x (m)")
    ax_xy.set_ylabel("y (m)")
    ax_xy.set_title("B: trajectory in one bend")
    ax_xy.legend(fontsize=8, loc="best")
    margin = 0.5 * track.lane_width
    ax_y.axhline(margin, color="k", lw=0.8)
    ax_y.axhline(-margin, color="k", lw=0.8)
    ax_y.set_xlabel("distance along the track (m)")
    ax_y.set_ylabel("lateral offset of the CoG, left + (m)")
    ax_y.set_title("lateral position in the bend (lines: lane edges)")
    ax_v.set_xlabel("distance along the track (m)")
    ax_v.set_ylabel("speed (km/h)")
    ax_v.set_title("C: speed profile")
    ax_v.legend(fontsize=8)
    fig.tight_layout()
    return fig


def timing_histogram(samples_us: Mapping[str, Sequence[float]],
                     deadlines_us: Sequence[float] = (1000.0, 10000.0)) -> Figure:
    """Histogram of step times per implementation, µs (log scale), with deadlines."""
    fig, ax = plt.subplots(figsize=(8, 4.2))
    all_values = np.concatenate([np.asarray(v, dtype=float) for v in samples_us.values()])
    all_values = all_values[all_values > 0]
    bins = np.logspace(np.log10(all_values.min() * 0.8), np.log10(all_values.max() * 1.2), 80)
    for name, values in samples_us.items():
        values = np.asarray(values, dtype=float)
        ax.hist(values, bins=bins, alpha=0.6,
                label=f"{name} (median {np.median(values):.0f} µs)")
    for deadline in deadlines_us:
        ax.axvline(deadline, color="k", ls="--", lw=0.8)
        ax.text(deadline, ax.get_ylim()[1] * 0.9, f" {deadline / 1000:g} ms", fontsize=8)
    ax.set_xscale("log")
    ax.set_xlabel("time per MPC step (µs)")
    ax.set_ylabel("steps")
    ax.set_title("MPC step time on this machine, closed-loop run on meander")
    ax.legend(fontsize=8)
    fig.tight_layout()
    return fig


def save_figure(fig: Figure, path) -> None:
    """Save as PNG (150 dpi) and close the figure."""
    fig.savefig(path, dpi=150)
    plt.close(fig)
