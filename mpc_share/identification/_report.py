"""Human-readable report of an identification: terminal table and PNG plots.

:func:`format_report` renders the parameter table (value, std, 95 % CI, flags), the fits
(SPEC §8: NRMSE fit %, R², VAF per output on the identification and validation segments)
and the solver line. :func:`render_plots` draws, without touching any file, measured vs
simulated ``gamma_d`` and ``delta_sw`` on both segments and the residual tests
(autocorrelation, residual–input cross-correlation, with the 95 % band of a white
residual) and returns the PNG bytes, so that a caller can write them atomically.
"""

from __future__ import annotations

import io
import math

import numpy as np

from mpc_share.identification._fit import confidence_band, correlation
from mpc_share.identification._result import IdentResult
from mpc_share.params import DRIVER_UNITS

__all__ = ["format_report", "render_plots"]

_OUTPUT_LABELS = {"gamma_d": ("driver torque gamma_d", "N·m"),
                  "delta_sw": ("steering-wheel angle delta_sw", "rad")}
_MAX_LAG_S = 1.0
_MAX_POINTS = 3000  # samples drawn per line (a PNG cannot show more)


def _number(value: float | None, digits: int = 4) -> str:
    if value is None or not math.isfinite(value):
        return "–"
    return f"{value:.{digits}g}"


def format_report(result: IdentResult) -> str:
    """Multi-line text: parameter table, fits and solver status.

    Parameters
    ----------
    result : IdentResult

    Returns
    -------
    str
    """
    groups = {name: g for g in result.identifiability.groups for name in g}
    header = ("param", "unit", "value", "± std", "95% CI", "note")
    rows = [header]
    for name, est in result.params.items():
        note = []
        if est.fixed:
            note.append("fixed")
        if est.at_bound:
            note.append("at bound")
        if name in groups:
            note.append("not separable: " + "/".join(groups[name]))
        ci = "–" if est.ci95 is None else f"[{_number(est.ci95[0])}, {_number(est.ci95[1])}]"
        rows.append((name, DRIVER_UNITS[name], _number(est.value),
                     "–" if est.fixed else _number(est.std, 2), "–" if est.fixed else ci,
                     ", ".join(note)))
    widths = [max(len(r[i]) for r in rows) for i in range(len(header))]
    lines = []
    for r in rows:
        cells = [r[0].ljust(widths[0]), r[1].ljust(widths[1]), r[2].rjust(widths[2]),
                 r[3].rjust(widths[3]), r[4].ljust(widths[4]), r[5]]
        lines.append("  ".join(cells).rstrip())
    lines.append("")
    lines.append(f"{'fit':<30}{'NRMSE fit %':>12}{'R²':>9}{'VAF %':>9}")
    for segment in ("identification", "validation"):
        for output, metrics in result.fit.get(segment, {}).items():
            label = f"{output} ({segment})"
            lines.append(f"{label:<30}{metrics['fit_percent']:>12.1f}{metrics['r2']:>9.3f}"
                         f"{metrics['vaf']:>9.1f}")
    if not result.fit.get("validation"):
        lines.append("(no validation segment)")
    lines.append("")
    solver = result.solver
    lines.append(f"solver: {solver['status']}, {solver['iterations']} iterations, "
                 f"{solver['wall_s']:.2f} s; identifiability: rank "
                 f"{result.identifiability.rank} of {len(result.identifiability.names)}")
    return "\n".join(lines)


def render_plots(result: IdentResult, log_index: int = 0) -> dict[str, bytes]:
    """Draw the fit and residual plots of one log.

    Parameters
    ----------
    result : IdentResult
    log_index : int
        Which input log to draw.

    Returns
    -------
    dict of str to bytes
        ``{"fit": PNG, "residuals": PNG}``.
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    segments = [s for s in result.segments if s.log_index == log_index]
    outputs = result.outputs
    figure = Figure(figsize=(11, 3.0 * len(outputs)))
    FigureCanvasAgg(figure)
    axes = figure.subplots(len(outputs), len(segments), squeeze=False)
    figure.subplots_adjust(left=0.07, right=0.98, top=0.93, bottom=0.1, hspace=0.45,
                           wspace=0.18)
    for col, segment in enumerate(segments):
        for row, output in enumerate(outputs):
            ax = axes[row, col]
            label, unit = _OUTPUT_LABELS[output]
            every = slice(None, None, max(1, segment.t.size // _MAX_POINTS))
            ax.plot(segment.t[every], segment.measured[output][every], lw=0.7, color="0.3",
                    label="measured")
            ax.plot(segment.t[every], segment.simulated[output][every], lw=0.7,
                    color="tab:red", label="model (simulated)")
            metrics = result.fit[segment.kind][output]
            ax.set_title(f"{segment.kind}: {label} — fit {metrics['fit_percent']:.1f} %",
                         fontsize=9)
            ax.set_ylabel(unit)
            ax.set_xlabel("t (s)")
            ax.grid(alpha=0.3)
            if row == 0 and col == 0:
                ax.legend(fontsize=8, loc="upper right")
    fit_png = _png(figure)

    ident = next(s for s in segments if s.kind == "identification")
    inputs = [c for c in ("theta_near", "theta_far", "gamma_s", "v") if c in ident.inputs]
    n = ident.t.size
    dt = float(np.median(np.diff(ident.t)))
    max_lag = int(min(_MAX_LAG_S / dt, n // 4))
    band = confidence_band(n)
    figure = Figure(figsize=(11, 2.6 * len(outputs)))
    FigureCanvasAgg(figure)
    axes = figure.subplots(len(outputs), 2, squeeze=False)
    figure.subplots_adjust(left=0.06, right=0.99, top=0.86, bottom=0.14, hspace=0.6,
                           wspace=0.15)
    for row, output in enumerate(outputs):
        residual = ident.measured[output] - ident.simulated[output]
        lags, values = correlation(residual, max_lag=max_lag)
        auto, cross = axes[row]
        auto.plot(lags * dt, values, lw=0.8, color="tab:blue")
        auto.set_title(f"{output} residual: autocorrelation", fontsize=8)
        for name in inputs:
            lags_x, values_x = correlation(residual, ident.inputs[name], max_lag=max_lag)
            cross.plot(lags_x * dt, values_x, lw=0.8, label=name)
        cross.set_title(f"{output} residual × inputs: cross-correlation", fontsize=8)
        cross.legend(fontsize=7, ncol=len(inputs), loc="upper right")
        for ax in (auto, cross):
            ax.axhspan(-band, band, color="tab:green", alpha=0.2, lw=0)
            ax.axhline(0.0, color="0.5", lw=0.5)
            ax.set_xlabel("lag (s)")
            ax.grid(alpha=0.3)
    figure.suptitle("identification residuals (band: 95 % for a white residual)", fontsize=9)
    return {"fit": fit_png, "residuals": _png(figure)}


def _png(figure) -> bytes:
    buffer = io.BytesIO()
    figure.savefig(buffer, format="png", dpi=80)
    return buffer.getvalue()
