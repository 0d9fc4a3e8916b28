"""Every figure of the project, in one style.

Each function takes arrays (logs, responses, timing samples) and returns a matplotlib
:class:`~matplotlib.figure.Figure` drawn on the Agg canvas (no window, no pyplot state);
:func:`save_figure` and :func:`figure_png` write it. The linear-analysis figures are in
:mod:`mpc_share.plotting_linear`, the sweep figure in :mod:`mpc_share.plotting_sweep`.
The conventions shared by all figures: SI units in every axis label, time in s on the x
axis of closed-loop runs (events are given in seconds, so they are shaded where they
happened), the lane margin ``±(lane_width − width)/2`` drawn dashed and named, a
curvature strip under closed-loop runs, one legend per figure.
"""

from __future__ import annotations

import io
from collections.abc import Callable, Mapping, Sequence
from functools import wraps
from pathlib import Path
from typing import Any

import matplotlib
import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Patch

__all__ = [
    "STYLE",
    "MODE_COLORS",
    "simulation_figure",
    "comparison_figure",
    "figure4",
    "timing_histogram",
    "identification_fit_figure",
    "residual_figure",
    "prepared_figure",
    "save_figure",
    "figure_png",
    "warm_up",
    "FIGURE_DPI",
]

# One style for every figure (applied while a figure is built, never globally).
STYLE: dict[str, Any] = {
    "font.size": 9, "axes.titlesize": 10, "axes.labelsize": 9, "legend.fontsize": 8,
    "xtick.labelsize": 8, "ytick.labelsize": 8, "axes.grid": True, "grid.alpha": 0.3,
    "grid.linewidth": 0.6, "lines.linewidth": 1.2, "axes.spines.top": False,
    "axes.spines.right": False, "legend.frameon": False, "figure.dpi": 100,
}
MODE_COLORS = {"none": "0.45", "mpc-disturbance": "tab:orange", "mpc-partner": "tab:blue",
               "mpc-adaptive": "tab:red", "mpc-disturbance (hold)": "tab:brown"}
HUMAN_STYLE = {"color": "tab:blue", "ls": "-"}
MODEL_STYLE = {"color": "tab:red", "ls": "--"}
_EVENT_COLORS = {"distraction": "tab:purple", "gust": "tab:green", "hands-off": "tab:olive"}
_MARGIN_STYLE = {"color": "k", "ls": "--", "lw": 0.8}
_MAX_POINTS = 4000  # samples drawn per line: a PNG cannot show more


def _styled(build: Callable[..., Figure]) -> Callable[..., Figure]:
    @wraps(build)
    def wrapper(*args: Any, **kwargs: Any) -> Figure:
        with matplotlib.rc_context(STYLE):
            return build(*args, **kwargs)
    return wrapper


def _figure(**kwargs: Any) -> Figure:
    figure = Figure(**kwargs)
    FigureCanvasAgg(figure)
    return figure


def _thin(*arrays: np.ndarray) -> list[np.ndarray]:
    step = max(1, len(arrays[0]) // _MAX_POINTS)
    return [np.asarray(a)[::step] for a in arrays]


# --------------------------------------------------------------------------- shared parts

def _event_label(event: Any) -> tuple[str, str]:
    """(kind, legend label) of a distraction, hands-off period or gust (anything with t0,
    duration[, force])."""
    if type(event).__name__ == "HandsOff":
        return "hands-off", "hands off (no driver torque)"
    force = getattr(event, "force", None)
    if force is None:
        return "distraction", "distraction (visual input frozen)"
    side = "left" if force > 0 else "right"
    return "gust", f"gust {abs(force):.0f} N to the {side}"


def _shade_events(ax, events: Sequence[Any]) -> list[Any]:
    """Shade each event's time window; returns one legend handle per kind of event."""
    handles: dict[str, Any] = {}
    for event in events:
        kind, label = _event_label(event)
        ax.axvspan(event.t0, event.t0 + event.duration, color=_EVENT_COLORS[kind],
                   alpha=0.15, lw=0)
        handles.setdefault(label, Patch(color=_EVENT_COLORS[kind], alpha=0.3, label=label))
    return list(handles.values())


def _margin_lines(ax, margin: float) -> Line2D:
    """Dashed ±margin lines, named on the axis; returns the legend handle."""
    for sign in (1, -1):
        ax.axhline(sign * margin, **_MARGIN_STYLE)
    ax.text(1.0, margin, f" +{margin:.2f} m", transform=ax.get_yaxis_transform(),
            va="center", ha="left", fontsize=7, clip_on=False)
    ax.text(1.0, -margin, f" −{margin:.2f} m", transform=ax.get_yaxis_transform(),
            va="center", ha="left", fontsize=7, clip_on=False)
    return Line2D([], [], label=f"lane margin ±{margin:.2f} m (vehicle inside its lane)",
                  **_MARGIN_STYLE)


def _curvature_strip(ax, t: np.ndarray, rho: np.ndarray, xlabel: str = "time t (s)") -> None:
    t, rho = _thin(t, rho)
    ax.fill_between(t, 0.0, 1000 * rho, color="0.6", lw=0, step="mid")
    ax.axhline(0.0, color="0.3", lw=0.5)
    ax.set_ylabel("curvature\nρ (1/km)")
    ax.set_xlabel(xlabel)
    ax.text(0.005, 0.92, "road curvature (> 0: left bend)", transform=ax.transAxes,
            fontsize=7, va="top")


def _track_map(ax, track, s_range: tuple[float, float] | None = None) -> None:
    lo, hi = s_range if s_range is not None else (0.0, track.length)
    s = np.linspace(lo, hi, max(200, int((hi - lo) / 2)))
    left, right = track.lane_edges(s)
    ax.plot(left[:, 0], left[:, 1], color="k", lw=0.8)
    ax.plot(right[:, 0], right[:, 1], color="k", lw=0.8)
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")


# Half the side of the lane inset's square, in lane widths: enough road either side to
# show the path's approach and recovery, close enough for the edges to stand apart.
_INSET_HALF_LANES = 6.0


def _lane_inset(ax, log: Mapping[str, np.ndarray], track) -> None:
    """A square inset, lane edges to scale, around the sample of the largest ``|y_cg|``.

    At the scale of a whole track the two lane edges (a lane width apart, over hundreds
    of metres) draw as one line under the path: the inset shows them apart."""
    x, y, y_cg = (np.asarray(log[k], dtype=float) for k in ("x", "y", "y_cg"))
    k = int(np.argmax(np.abs(y_cg)))
    half = _INSET_HALF_LANES * track.lane_width
    s_k = float(np.asarray(log["s"])[k])
    s = np.linspace(max(0.0, s_k - 2 * half), min(track.length, s_k + 2 * half), 200)
    left, right = track.lane_edges(s)
    # The corner of the map the path crosses least (in the map's data box).
    span_x, span_y = np.ptp(x) or 1.0, np.ptp(y) or 1.0
    u, w = (x - x.min()) / span_x, (y - y.min()) / span_y
    corners = [(0.56, 0.05), (0.1, 0.05), (0.56, 0.5), (0.1, 0.5)]
    crowd = [np.sum((u >= cx - 0.05) & (u <= cx + 0.47) & (w >= cy - 0.05) & (w <= cy + 0.5))
             for cx, cy in corners]
    inset = ax.inset_axes([*corners[int(np.argmin(crowd))], 0.42, 0.42])
    inset.fill(np.concatenate([left[:, 0], right[::-1, 0]]),
               np.concatenate([left[:, 1], right[::-1, 1]]), color="0.92", lw=0)
    inset.plot(left[:, 0], left[:, 1], color="k", lw=0.8)
    inset.plot(right[:, 0], right[:, 1], color="k", lw=0.8)
    near = (np.abs(x - x[k]) <= half) & (np.abs(y - y[k]) <= half)
    inset.plot(x[near], y[near], color="tab:blue", lw=1.2)
    inset.set_facecolor("white")
    inset.set_zorder(5)
    inset.set_xlim(x[k] - half, x[k] + half)
    inset.set_ylim(y[k] - half, y[k] + half)
    inset.set_aspect("equal")
    inset.tick_params(labelsize=6)
    inset.set_xlabel("x (m)", fontsize=6, labelpad=1)
    inset.set_ylabel("y (m)", fontsize=6, labelpad=1)
    inset.set_title(f"|y_cg| = {abs(y_cg[k]):.2f} m at t = {float(log['t'][k]):.1f} s",
                    fontsize=7)
    ax.indicate_inset_zoom(inset, edgecolor="0.4")


def _finish(figure: Figure, handles: list[Any], title: str, columns: int) -> Figure:
    """One legend for the whole figure, under it, and the title on top."""
    figure.legend(handles=handles, loc="outside lower center",
                  ncol=min(columns, len(handles)))
    if title:
        figure.suptitle(title)
    return figure


# --------------------------------------------------------------------------- closed loop

@_styled
def simulation_figure(log: Mapping[str, np.ndarray], track, margin: float,
                      events: Sequence[Any] = (), title: str = "") -> Figure:
    """One closed-loop run: the track with the path, ``y_cg`` with the lane margins,
    the torques, events shaded, and a curvature strip.

    Parameters
    ----------
    log : a simulated log (``t``, ``x``, ``y``, ``y_cg``, ``gamma_d``, ``gamma_a``,
        ``rho``; SI units).
    track : :class:`~mpc_share.road.Track` the run drove on.
    margin : lane margin on ``|y_cg|``, m.
    events : distractions and gusts (``t0``, ``duration`` in s; gusts carry ``force``, N).
    title : figure title.
    """
    figure = _figure(figsize=(12, 6.8), layout="constrained")
    grid = figure.add_gridspec(3, 2, width_ratios=[1.0, 1.5], height_ratios=[1.0, 1.0, 0.4])
    ax_map = figure.add_subplot(grid[:, 0])
    ax_y = figure.add_subplot(grid[0, 1])
    ax_tq = figure.add_subplot(grid[1, 1], sharex=ax_y)
    ax_rho = figure.add_subplot(grid[2, 1], sharex=ax_y)
    t = np.asarray(log["t"])
    _track_map(ax_map, track, (float(np.min(log["s"])), float(np.max(log["s"]))))
    x, y = _thin(log["x"], log["y"])
    (path_line,) = ax_map.plot(x, y, color="tab:blue", lw=1.4, label="path of the CoG")
    ax_map.plot(x[0], y[0], "o", color="tab:blue", ms=4)
    ax_map.annotate("start", (x[0], y[0]), xytext=(4, 6), textcoords="offset points",
                    fontsize=8)
    for event in events:
        kind, _ = _event_label(event)
        inside = (t >= event.t0) & (t <= event.t0 + event.duration)
        ax_map.plot(np.asarray(log["x"])[inside], np.asarray(log["y"])[inside],
                    color=_EVENT_COLORS[kind], lw=3.0, alpha=0.7)
    _lane_inset(ax_map, log, track)
    ax_map.set_title("track and path (inset: the largest offset, lane edges to scale)")
    handles = _shade_events(ax_y, events)
    _shade_events(ax_tq, events)
    _shade_events(ax_rho, events)
    ty, y_cg = _thin(t, log["y_cg"])
    ax_y.plot(ty, y_cg, color="tab:blue")
    margin_handle = _margin_lines(ax_y, margin)
    ax_y.set_ylabel("lateral offset of the CoG\ny_cg, left + (m)")
    ax_y.set_title("lateral position")
    tt, gamma_d, gamma_a = _thin(t, log["gamma_d"], log.get("gamma_a", np.zeros_like(t)))
    torque_lines = [*ax_tq.plot(tt, gamma_d, color="tab:red", label="driver torque γ_d"),
                    *ax_tq.plot(tt, gamma_a, color="tab:green", label="assist torque γ_a")]
    ax_tq.set_ylabel("torque at the wheel (N·m)")
    ax_tq.set_title("steering torques")
    _curvature_strip(ax_rho, t, np.asarray(log["rho"]))
    for ax in (ax_y, ax_tq):
        ax.tick_params(labelbottom=False)
    return _finish(figure, [path_line, *torque_lines, margin_handle, *handles], title, 6)


@_styled
def comparison_figure(logs: Mapping[str, Mapping[str, np.ndarray]], margin: float,
                      events: Sequence[Any] = (), title: str = "") -> Figure:
    """Assist modes on one scenario: ``y_cg``, ``gamma_d``, ``gamma_a`` over time, events
    shaded, lane margins named, curvature strip, one legend.

    Parameters
    ----------
    logs : ``{mode: log}``, e.g. ``none``, ``mpc-disturbance``, ``mpc-partner``.
    margin : lane margin on ``|y_cg|``, m.
    events : distractions and gusts of the scenario (times in s).
    title : figure title.
    """
    figure = _figure(figsize=(10, 8), layout="constrained")
    axes = figure.subplots(4, 1, sharex=True, gridspec_kw={"height_ratios": [1, 1, 1, 0.4]})
    for mode, log in logs.items():
        color = MODE_COLORS.get(mode)
        t, y_cg, gamma_d, gamma_a = _thin(log["t"], log["y_cg"], log["gamma_d"],
                                          log["gamma_a"])
        axes[0].plot(t, y_cg, color=color, label=mode)
        axes[1].plot(t, gamma_d, color=color)
        axes[2].plot(t, gamma_a, color=color)
    handles = []
    for ax in axes:
        handles = _shade_events(ax, events)
    margin_handle = _margin_lines(axes[0], margin)
    axes[0].set_ylabel("lateral offset\ny_cg, left + (m)")
    axes[1].set_ylabel("driver torque\nγ_d (N·m)")
    axes[2].set_ylabel("assist torque\nγ_a (N·m)")
    first = next(iter(logs.values()))
    _curvature_strip(axes[3], np.asarray(first["t"]), np.asarray(first["rho"]))
    mode_lines = axes[0].get_lines()[:len(logs)]
    return _finish(figure, [*mode_lines, margin_handle, *handles], title, 4)


@_styled
def figure4(human: Mapping[str, np.ndarray], model: Mapping[str, np.ndarray], track,
            ident_range: tuple[float, float] | None = None,
            valid_range: tuple[float, float] | None = None,
            bend: tuple[float, float] | None = None, margin: float | None = None,
            labels: tuple[str, str] = ("human (S1 log)", "identified model")) -> Figure:
    """The paper's Figure 4: (A) the track with the identification and validation
    stretches, (B) the trajectory in one bend, human against model, (C) the lateral
    position along the validation stretch, with the speed both were driven at.

    Parameters
    ----------
    human, model : logs (``x``, ``y``, ``s``, ``y_cg``, ``v`` columns, SI units); the model
        was driven with the human's speed, so speed is drawn once, as the shared input.
    track : the road.
    ident_range, valid_range : arc-length ranges (m) of identification and validation
        (default: the track's markers P1→P2 and P2→P3 if it has them).
    bend : arc-length range of the bend of panel B, m (default: the sharpest arc).
    margin : lane margin on ``|y_cg|``, m (default: none drawn).
    labels : legend labels of the human and the model.
    """
    markers = track.markers
    if ident_range is None and {"P1", "P2"} <= set(markers):
        ident_range = (markers["P1"], markers["P2"])
    if valid_range is None and {"P2", "P3"} <= set(markers):
        valid_range = (markers["P2"], markers["P3"])
    lo, hi = bend if bend is not None else _sharpest_bend(track, valid_range)
    figure = _figure(figsize=(15, 5.2), layout="constrained")
    grid = figure.add_gridspec(2, 3, width_ratios=[1.1, 1.0, 1.5], height_ratios=[1, 0.28])
    ax_a = figure.add_subplot(grid[:, 0])
    ax_b = figure.add_subplot(grid[:, 1])
    ax_c = figure.add_subplot(grid[0, 2])
    ax_v = figure.add_subplot(grid[1, 2], sharex=ax_c)

    # A: the whole track, the stretches used, the bend of B.
    s = np.linspace(0.0, track.length, 2000)
    cx, cy, _, _ = track.evaluate(s)
    ax_a.plot(cx, cy, color="0.7", lw=3.0, label="track")
    for rng, color, name in ((ident_range, "tab:green", "identification"),
                             (valid_range, "tab:orange", "validation")):
        if rng is not None:
            inside = (s >= rng[0]) & (s <= rng[1])
            ax_a.plot(cx[inside], cy[inside], color=color, lw=1.6,
                      label=f"{name} ({rng[0]:.0f}–{rng[1]:.0f} m)")
    for name, position in markers.items():
        mx, my, _, _ = track.evaluate(np.array([position]))
        ax_a.plot(mx, my, "k.", ms=6)
        ax_a.annotate(name, (mx[0], my[0]), xytext=(4, 4), textcoords="offset points",
                      fontsize=8)
    bx, by, _, _ = track.evaluate(np.linspace(lo, hi, 100))
    ax_a.plot(bx, by, color="k", lw=1.0, label="bend of panel B")
    ax_a.set_aspect("equal", adjustable="datalim")
    ax_a.set_xlabel("x (m)")
    ax_a.set_ylabel("y (m)")
    ax_a.set_title("A: track, identification and validation stretches")
    ax_a.legend(loc="best")

    # B: one bend, both trajectories between the lane edges.
    _track_map(ax_b, track, (lo, hi))
    for log, label, style in ((human, labels[0], HUMAN_STYLE), (model, labels[1],
                                                                MODEL_STYLE)):
        mask = (log["s"] >= lo) & (log["s"] <= hi)
        ax_b.plot(log["x"][mask], log["y"][mask], lw=1.4, label=label, **style)
    ax_b.plot([], [], color="k", lw=0.8, label="lane edges")
    ax_b.set_title(f"B: trajectory in one bend ({lo:.0f}–{hi:.0f} m)")
    ax_b.legend(loc="best")

    # C: lateral position along the validation stretch (the model never saw it).
    c_lo, c_hi = valid_range if valid_range is not None else (0.0, track.length)
    for log, label, style in ((human, labels[0], HUMAN_STYLE), (model, labels[1],
                                                                MODEL_STYLE)):
        mask = (log["s"] >= c_lo) & (log["s"] <= c_hi)
        s_m, y_m = _thin(log["s"][mask], log["y_cg"][mask])
        ax_c.plot(s_m, y_m, lw=1.0, label=label, **style)
    handles = ax_c.get_lines()[:2]
    if margin is not None:
        handles = [*handles, _margin_lines(ax_c, margin)]
    ax_c.axvspan(lo, hi, color="0.88", lw=0, zorder=0)
    if margin is not None:  # headroom above the margin for the legend
        ax_c.set_ylim(-1.7 * margin, 1.7 * margin)
    ax_c.set_ylabel("lateral offset of the CoG\ny_cg, left + (m)")
    ax_c.set_title("C: lateral position on the validation stretch (shaded: bend of B)")
    ax_c.legend(handles=handles, loc="upper right", ncol=len(handles))
    ax_c.tick_params(labelbottom=False)
    mask = (human["s"] >= c_lo) & (human["s"] <= c_hi)
    s_v, v_v = _thin(human["s"][mask], 3.6 * np.asarray(human["v"])[mask])
    ax_v.plot(s_v, v_v, color="0.4", lw=0.9)
    ax_v.set_ylabel("speed (km/h)")
    ax_v.set_xlabel("distance along the track s (m)")
    ax_v.set_title("speed of the human, given to the model as its input", fontsize=8,
                   loc="left")
    return figure


def _sharpest_bend(track, within: tuple[float, float] | None = None) -> tuple[float, float]:
    """Arc-length range (m) of the sharpest arc with its entry and exit clothoids, among
    the arcs inside ``within`` (m) if any are, else on the whole track."""
    starts = track.segment_starts
    count = len(track.segments)

    def span(k: int) -> tuple[float, float]:
        return float(starts[max(k - 1, 0)]), float(starts[min(k + 2, count)])

    arcs = [i for i, seg in enumerate(track.segments) if seg.kind == "arc"]
    if within is not None:
        inside = [i for i in arcs if within[0] <= span(i)[0] and span(i)[1] <= within[1]]
        arcs = inside or arcs
    if not arcs:
        return 0.0, track.length
    return span(max(arcs, key=lambda k: abs(track.segments[k].curvature_start)))


# --------------------------------------------------------------------------- timing

@_styled
def timing_histogram(samples_us: Mapping[str, Sequence[float]],
                     deadlines_us: Sequence[float] = (1000.0, 10000.0), *,
                     context: str = "", sampled_every: Mapping[str, int] | None = None,
                     title: str = "MPC step time",
                     what: str = "time per MPC step") -> Figure:
    """Step-time distributions per implementation as densities over log-spaced bins.

    Parameters
    ----------
    samples_us : ``{label: step times in µs}``.
    deadlines_us : vertical lines (µs), labelled in ms.
    context : what the title says about the run (cores, scheduling, track); may hold a
        second line.
    sampled_every : ``{label: k}`` for implementations timed on every k-th step only
        (their density is comparable, their count is not).
    title : what is timed, the start of the title (``"QP solve time"`` when only the
        solver call is).
    what : the x axis' name of one sample, without its unit.

    Each curve integrates to 1 over log10 of the step time (over the samples on the
    axis), so implementations with different sample counts compare; the legend gives each
    one's number of samples (``n``). The axis spans the bulk of the samples (from the
    0.1th percentile of the fastest implementation): a handful of much faster outliers
    would otherwise leave most of it empty; how many samples lie left of it is said in
    the legend.
    """
    figure = _figure(figsize=(8.5, 4.4), layout="constrained")
    ax = figure.subplots()
    arrays = {k: np.asarray(v, dtype=float) for k, v in samples_us.items()}
    positive = np.concatenate([a[a > 0] for a in arrays.values()])
    left = min(float(np.percentile(a[a > 0], 0.1)) for a in arrays.values() if np.any(a > 0))
    left = max(left / 1.5, float(positive.min()) * 0.8)
    edges = np.logspace(np.log10(left), np.log10(positive.max() * 1.25), 70)
    width_decades = np.diff(np.log10(edges))
    sampled_every = sampled_every or {}
    for label, values in arrays.items():
        values = values[values > 0]
        counts, _ = np.histogram(values, bins=edges)
        # Over the samples on the axis: each curve integrates to 1 there.
        density = counts / (max(int(counts.sum()), 1) * width_decades)
        note = (f", every {sampled_every[label]}th step" if sampled_every.get(label, 1) > 1
                else "")
        hidden = int(np.sum(values < left))
        if hidden:
            note += f"; {hidden} below {left:.2g} µs, off the axis"
        ax.stairs(density, edges, fill=True, alpha=0.45,
                  label=f"{label}: n = {values.size}{note}, median {np.median(values):.0f} µs")
    # A deadline far right of every sample would stretch the axis over nothing: it is
    # named in a corner instead.
    right = float(edges[-1])
    shown = [d for d in deadlines_us if d <= 2 * right]
    for deadline in shown:
        ax.axvline(deadline, color="k", ls="--", lw=0.8)
        ax.text(deadline, 0.97, f" {deadline / 1000:g} ms", transform=ax.get_xaxis_transform(),
                fontsize=8, va="top")
    beyond = [d for d in deadlines_us if d > 2 * right]
    if beyond:
        ax.text(0.995, 0.97, "no step near the " + ", ".join(f"{d / 1000:g}" for d in beyond)
                + " ms deadline" + ("s" if len(beyond) > 1 else "") + " →",
                transform=ax.transAxes, ha="right", va="top", fontsize=8)
    ax.set_xscale("log")
    ax.set_xlim(left, max([right, *(d * 1.3 for d in shown)]))
    ax.set_xlabel(f"{what} (µs, log scale)")
    ax.set_ylabel("probability density\n(per decade of step time)")
    ax.set_title(title + (f" — {context}" if context else ""))
    ax.legend(loc="upper left", bbox_to_anchor=(0.0, -0.18), ncol=1)
    return figure


# --------------------------------------------------------------------------- linear analysis

_OUTPUT_LABELS = {"gamma_d": ("driver torque γ_d", "γ_d (N·m)"),
                  "delta_sw": ("steering-wheel angle δ", "δ (rad)")}


@_styled
def identification_fit_figure(segments: Sequence[Any], outputs: Sequence[str],
                              fit: Mapping[str, Mapping[str, Mapping[str, float]]]) -> Figure:
    """Measured against simulated outputs on each segment of one log.

    Parameters
    ----------
    segments : objects with ``kind``, ``t`` (s), ``measured`` and ``simulated`` dicts.
    outputs : fitted columns (``gamma_d``, ``delta_sw``).
    fit : ``fit[kind][output]`` metrics (``fit_percent``, ``r2``, ``vaf``).
    """
    height = 3.0 * len(outputs) + 0.5
    # Fixed margins (in inches, so any number of rows fits): the command line draws this
    # figure after every identification, and a constrained layout would draw it twice.
    figure = _figure(figsize=(11, height))
    axes = figure.subplots(len(outputs), len(segments), squeeze=False)
    figure.subplots_adjust(left=0.75 / 11, right=1 - 0.2 / 11, top=1 - 0.35 / height,
                           bottom=0.85 / height, hspace=1.0 / 3.0, wspace=0.2)
    for col, segment in enumerate(segments):
        for row, output in enumerate(outputs):
            ax = axes[row, col]
            name, ylabel = _OUTPUT_LABELS.get(output, (output, output))
            t, measured, simulated = _thin(segment.t, segment.measured[output],
                                           segment.simulated[output])
            ax.plot(t, measured, lw=0.7, color="0.3", label="measured")
            ax.plot(t, simulated, lw=0.7, color="tab:red", label="model (simulated)")
            m = fit[segment.kind][output]
            # The title at a fixed height: matplotlib would otherwise lay out every tick
            # label once more to see whether an offset text (here none: no offset on the
            # axis) reaches it, a quarter of the figure's drawing time.
            ax.ticklabel_format(axis="y", useOffset=False)
            ax.set_title(f"{segment.kind}: {name} — fit {m['fit_percent']:.1f} % "
                         f"(1 − R² = {1 - m['r2']:.2e})", y=1.0)
            ax.set_ylabel(ylabel)
            ax.set_xlabel("time t (s)")
    handles = axes[0, 0].get_lines()[:2]
    figure.legend(handles=handles, loc="lower center", ncol=2)
    return figure


@_styled
def residual_figure(autocorrelation: Mapping[str, tuple[np.ndarray, np.ndarray]],
                    cross: Mapping[str, Mapping[str, tuple[np.ndarray, np.ndarray]]],
                    band: float) -> Figure:
    """Residual tests of an identification: autocorrelation of each output's residual and
    its cross-correlation with each input, with the 95 % band of a white residual.

    Parameters
    ----------
    autocorrelation : ``{output: (lags in s, values)}`` (normalised, 1 at lag 0).
    cross : ``{output: {input: (lags in s, values)}}`` (normalised).
    band : half-width of the 95 % band.
    """
    outputs = list(autocorrelation)
    height = 2.7 * len(outputs) + 0.95
    figure = _figure(figsize=(11, height))  # fixed margins, as the fit figure
    axes = figure.subplots(len(outputs), 2, squeeze=False)
    # The inputs' legend goes under the panels (0.35 in), where it covers no curve.
    figure.subplots_adjust(left=0.8 / 11, right=1 - 0.15 / 11, top=1 - 0.65 / height,
                           bottom=0.85 / height, hspace=1.0 / 2.7, wspace=0.2)
    for row, output in enumerate(outputs):
        auto_ax, cross_ax = axes[row]
        auto_ax.plot(*autocorrelation[output], color="tab:blue", lw=0.9)
        # Titles at a fixed height, as in the fit figure (correlations need no offset).
        auto_ax.set_title(f"{output} residual: autocorrelation", y=1.0)
        auto_ax.set_ylabel(f"autocorrelation of\nε_{output} (–)")
        for name, (lags, values) in cross[output].items():
            cross_ax.plot(lags, values, lw=0.9, label=name)
        cross_ax.set_title(f"{output} residual × inputs: cross-correlation", y=1.0)
        cross_ax.set_ylabel(f"cross-correlation\nε_{output} × input (–)")
        for ax in (auto_ax, cross_ax):
            ax.axhspan(-band, band, color="tab:green", alpha=0.2, lw=0)
            ax.axhline(0.0, color="0.5", lw=0.5)
            ax.set_xlabel("lag (s)")
    handles = axes[0, 1].get_lines()[:len(cross[outputs[0]])] if outputs else []
    figure.legend(handles=handles, loc="lower center", ncol=max(1, len(handles)))
    figure.suptitle(f"identification residuals (green band: ±{band:.3f}, 95 % for a white "
                    "residual)")
    return figure


@_styled
def prepared_figure(log: Mapping[str, np.ndarray], report: Any) -> Figure:
    """What ``prepare`` derived: the visual angles, the car's offset and heading error,
    the curvature, and ``gamma_s`` against time.

    Parameters
    ----------
    log : the prepared log (docs/log-format.md).
    report : its :class:`~mpc_share.prepare.PrepareReport` (the title names the source).
    """
    panels = [("theta_near", "near angle (rad)"), ("theta_far", "far angle (rad)"),
              ("y_cg", "offset y_cg (m)"), ("psi_l", "heading error psi_L (rad)"),
              ("gamma_s", "aligning torque gamma_s (N·m)")]
    panels = [(name, label) for name, label in panels if name in log]
    figure = _figure(figsize=(10, 1.7 * (len(panels) + 1)), constrained_layout=True)
    axes = figure.subplots(len(panels) + 1, 1, sharex=True)
    t = np.asarray(log["t"])
    for ax, (name, label) in zip(axes, panels, strict=False):
        tt, values = _thin(t, np.asarray(log[name]))
        ax.plot(tt, values, lw=0.8, color="tab:blue")
        ax.set_ylabel(label)
    _curvature_strip(axes[-1], t, np.asarray(log.get("rho", np.zeros_like(t))))
    latency = ("no latency removed" if report.latency_s is None
               else f"{1000 * report.latency_s:.0f} ms latency removed")
    figure.suptitle(f"prepared from {report.source}: reports at "
                    f"{report.sensor_rate_hz:.1f} Hz, {latency}, gamma_s from "
                    f"{report.gamma_s}, {len(report.warnings)} warning(s)")
    return figure


def warm_up() -> None:
    """Load what the first figure of a process needs (matplotlib's font files, glyph
    cache, Agg renderer) by drawing a tiny one; a caller can run this on a thread while
    it computes, so that its figures later start at full speed."""
    with matplotlib.rc_context(STYLE):
        figure = _figure(figsize=(1, 1))
        ax = figure.subplots()
        ax.plot([0.0, 1.0], [0.0, 1.0])
        ax.set_title("γ_d δ ε × – ±")
        figure.savefig(io.BytesIO(), format="png", dpi=20)


# --------------------------------------------------------------------------- sweeps

# Resolution of every PNG the package writes (dots per inch): one value, so that figures
# shown side by side in the docs and reports have the same text size.
FIGURE_DPI = 130


def figure_png(figure: Figure, dpi: int = FIGURE_DPI) -> bytes:
    """The figure as PNG bytes (for callers that write files atomically)."""
    buffer = io.BytesIO()
    figure.savefig(buffer, format="png", dpi=dpi)
    return buffer.getvalue()


def save_figure(figure: Figure, path: str | Path, dpi: int = FIGURE_DPI) -> None:
    """Write the figure as a PNG file atomically (nothing left behind on failure)."""
    from mpc_share._atomic import write_files

    write_files({Path(path): figure_png(figure, dpi)})
