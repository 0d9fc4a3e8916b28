"""Human-readable report of an identification: terminal table and PNG plots.

:func:`format_report` renders the parameter table (value, std, 95 % CI, flags), the fits
(NRMSE fit %, R², VAF per output on the identification and validation segments, as defined in
docs/result-format.md)
and the solver line. :func:`render_plots` draws, without touching any file, measured vs
simulated ``gamma_d`` and ``delta_sw`` on both segments and the residual tests
(autocorrelation, residual–input cross-correlation, with the 95 % band of a white
residual) and returns the PNG bytes, so that a caller can write them atomically.
"""

from __future__ import annotations

import math

import numpy as np

from mpc_share.identification._fit import confidence_band, correlation
from mpc_share.identification._result import IdentResult
from mpc_share.params import DRIVER_UNITS

__all__ = ["format_report", "render_plots"]

_MAX_LAG_S = 1.0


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
    # Good fits all round R² to 1.000 and VAF to 100.0: 1 − R² in scientific notation and
    # VAF to 5 significant digits keep two fits apart.
    lines.append(f"{'fit':<30}{'NRMSE fit %':>12}{'1 − R²':>10}{'VAF %':>9}")
    for segment in ("identification", "validation"):
        for output, metrics in result.fit.get(segment, {}).items():
            label = f"{output} ({segment})"
            lines.append(f"{label:<30}{metrics['fit_percent']:>12.2f}"
                         f"{1 - metrics['r2']:>10.2e}{metrics['vaf']:>9.5g}")
    if not result.fit.get("validation"):
        lines.append("(no validation segment)")
    lines += _nuisance_lines(result)
    lines.append("")
    solver = result.solver
    lines.append(f"solver: {solver['status']}, {solver['iterations']} iterations, "
                 f"{solver['wall_s']:.2f} s; identifiability: rank "
                 f"{result.identifiability.rank} of {len(result.identifiability.names)}")
    return "\n".join(lines)


def _nuisance_lines(result: IdentResult) -> list[str]:
    """The sensor check, the nuisance terms estimated and the windows left out."""
    lines = []
    if result.sensor_check is not None:
        lines += ["", "sensor check (column model against the logged torque):"]
        lines += ["  " + line for line in result.sensor_check.describe().splitlines()]
    estimated = {n: e for n, e in result.nuisance.items() if not e.fixed}
    if estimated:
        lines += ["", "nuisance terms estimated with the driver:"]
        for name, est in estimated.items():
            spread = "not determined" if est.std is None else f"± {_number(est.std, 2)}"
            lines.append(f"  {name:<18} {_number(est.value):>10}  {spread}")
        for group in result.data.get("offsets_alike", []):
            lines.append(f"  ({' and '.join(group)}: the data determine their common "
                         "effect, not its split)")
    test = result.data.get("offset_test")
    if test is not None:
        names = ", ".join(n.removesuffix("_offset") for n in test["offsets"])
        lines += ["", f"sensor offsets tested ({names}): joint p = {test['p_value']:.2g} "
                      f"at level {test['level']:g}",
                  "  kept: the log calls for them" if test["kept"] else
                  "  not called for by the log: the driver is reported as fitted without them"]
    for index, start, end in result.excluded:
        lines.append(f"left out of the fit: log {index + 1}, {start:.1f}–{end:.1f} s")
    return lines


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
    from mpc_share._forked import run_forked
    from mpc_share.plotting import (
        FIGURE_DPI,
        figure_png,
        identification_fit_figure,
        residual_figure,
    )

    segments = [s for s in result.segments if s.log_index == log_index]

    def fit_png() -> bytes:
        return figure_png(identification_fit_figure(segments, result.outputs, result.fit),
                          FIGURE_DPI)

    def residual_png() -> bytes:
        ident = next(s for s in segments if s.kind == "identification")
        inputs = [c for c in ("theta_near", "theta_far", "gamma_s", "v") if c in ident.inputs]
        n = ident.t.size
        dt = float(np.median(np.diff(ident.t)))
        max_lag = int(min(_MAX_LAG_S / dt, n // 4))
        auto: dict[str, tuple[np.ndarray, np.ndarray]] = {}
        cross: dict[str, dict[str, tuple[np.ndarray, np.ndarray]]] = {}
        for output in result.outputs:
            residual = ident.measured[output] - ident.simulated[output]
            lags, values = correlation(residual, max_lag=max_lag)
            auto[output] = (lags * dt, values)
            cross[output] = {}
            for name in inputs:
                lags, values = correlation(residual, ident.inputs[name], max_lag=max_lag)
                cross[output][name] = (lags * dt, values)
        return figure_png(residual_figure(auto, cross, confidence_band(n)), FIGURE_DPI)

    # matplotlib holds the GIL while it draws: the two figures go to two cores as two
    # processes (a forked child draws the second), so that they are drawn side by side at
    # the end of every identification.
    return run_forked({"fit": fit_png, "residuals": residual_png})
