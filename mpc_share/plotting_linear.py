"""Figures of the linear analysis of the driver–vehicle loop (``mpc-share analyze``), in the
style of :mod:`mpc_share.plotting`."""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np
from matplotlib.figure import Figure

from mpc_share.plotting import (
    _figure,
    _styled,
)

__all__ = ["analysis_figures", "bend_response_figure", "bode_figure", "pole_map_figure",
           "robust_pole_figure"]


@_styled
def robust_pole_figure(report: Mapping) -> Figure:
    """The pole cloud of ``analyze --robust``: the closed-loop poles (continuous
    equivalents, 1/s) of every corner of the box, the nominal and the worst point.

    ``report`` is :func:`mpc_share.experiments._robust.robust_analysis`'s dict. Two panels:
    every pole, and a zoom on the slow ones (``|Re| < 15 1/s``).
    """
    figure = _figure(figsize=(11, 4.8), layout="constrained")
    axes = figure.subplots(1, 2)
    cloud = np.array([p for poles in report["cloud"] for p in poles]).reshape(-1, 2)
    nominal = np.array(report["nominal"]["poles"]).reshape(-1, 2)
    worst = np.array(report["worst"]["poles"]).reshape(-1, 2)
    slow = cloud[np.abs(cloud[:, 0]) < 15.0]
    for ax, zoom in zip(axes, (False, True), strict=True):
        ax.scatter(cloud[:, 0], cloud[:, 1], s=6, color="0.6", label="corners of the box")
        ax.plot(nominal[:, 0], nominal[:, 1], "o", mfc="none", color="tab:blue", ms=6,
                label="nominal driver")
        ax.plot(worst[:, 0], worst[:, 1], "x", color="tab:red", ms=8,
                label=f"worst point (abscissa {report['worst']['abscissa']:.3f} 1/s)")
        ax.axvline(0.0, color="k", lw=0.8)
        ax.set_xlabel("real part (1/s)")
        ax.set_ylabel("imaginary part (rad/s)")
        if zoom and slow.size:
            ax.set_xlim(min(slow[:, 0].min() * 1.1, -0.5), max(0.5, slow[:, 0].max() + 0.5))
            ax.set_ylim(min(slow[:, 1].min() * 1.1, -1.0), max(slow[:, 1].max() * 1.1, 1.0))
            ax.set_title("slow poles (|Re| < 15 1/s)")
        else:
            ax.set_title("all poles")
        ax.legend(loc="upper left")
    figure.suptitle(f"closed loop with {report['mode']} over the driver box, "
                    f"v = {report['speed']:.1f} m/s: margin {report['margin']:.3f} 1/s")
    return figure


@_styled
def bode_figure(omega: np.ndarray, magnitude_db: np.ndarray, phase_deg: np.ndarray,
                margins: Mapping[str, float | None], title: str = "") -> Figure:
    """Bode diagram of a loop transfer with its gain and phase margins marked.

    Parameters
    ----------
    omega : frequencies, rad/s.   magnitude_db, phase_deg : the loop's response.
    margins : ``gain_margin_db`` at ``phase_crossover_rad_s`` (phase −180°) and
        ``phase_margin_deg`` at ``gain_crossover_rad_s`` (|L| = 0 dB); ``None`` where the
        loop has no crossover.
    title : figure title.
    """
    figure = _figure(figsize=(8, 6), layout="constrained")
    ax_m, ax_p = figure.subplots(2, 1, sharex=True)
    ax_m.semilogx(omega, magnitude_db, color="tab:blue", label="|L(jω)|")
    ax_p.semilogx(omega, phase_deg, color="tab:blue", label="arg L(jω)")
    ax_m.axhline(0.0, color="k", lw=0.8, ls=":", label="0 dB")
    # The −180° line nearest the phase curve (the phase may be unwrapped by ±360°).
    turn = -180.0 + 360.0 * np.round((np.median(phase_deg) + 180.0) / 360.0)
    ax_p.axhline(turn, color="k", lw=0.8, ls=":", label=f"{turn:.0f}°")
    gm, w_pc = margins.get("gain_margin_db"), margins.get("phase_crossover_rad_s")
    pm, w_gc = margins.get("phase_margin_deg"), margins.get("gain_crossover_rad_s")
    if gm is not None and w_pc is not None:
        level = float(np.interp(np.log(w_pc), np.log(omega), magnitude_db))
        ax_m.annotate("", xy=(w_pc, 0.0), xytext=(w_pc, level),
                      arrowprops={"arrowstyle": "<->", "color": "tab:red"})
        ax_m.plot([w_pc], [level], "o", color="tab:red",
                  label=f"gain margin {gm:.1f} dB at {w_pc:.2f} rad/s")
        ax_p.axvline(w_pc, color="tab:red", lw=0.6, ls="--")
    if pm is not None and w_gc is not None:
        phase = float(np.interp(np.log(w_gc), np.log(omega), phase_deg))
        ax_p.annotate("", xy=(w_gc, phase - pm), xytext=(w_gc, phase),
                      arrowprops={"arrowstyle": "<->", "color": "tab:green"})
        ax_p.plot([w_gc], [phase], "o", color="tab:green",
                  label=f"phase margin {pm:.1f}° at {w_gc:.2f} rad/s")
        ax_m.axvline(w_gc, color="tab:green", lw=0.6, ls="--")
    ax_m.set_ylabel("magnitude (dB)")
    ax_p.set_ylabel("phase (deg)")
    ax_p.set_xlabel("angular frequency ω (rad/s)")
    ax_m.legend(loc="lower left")
    ax_p.legend(loc="lower left")
    figure.suptitle(title or "loop transfer")
    return figure


@_styled
def pole_map_figure(speeds: np.ndarray, poles: np.ndarray, v_mark: float | None = None,
                    title: str = "") -> Figure:
    """Root locus in the speed: the closed-loop poles over a range of speeds.

    Parameters
    ----------
    speeds : speeds, m/s (length n).   poles : complex poles, shape (n, number of states).
    v_mark : speed whose poles are marked, m/s.   title : figure title.

    Two panels: every pole, and a zoom on the slow (dominant) ones.
    """
    figure = _figure(figsize=(11, 4.8), layout="constrained")
    axes = figure.subplots(1, 2)
    values = np.asarray(poles)
    colour = np.repeat(np.asarray(speeds, dtype=float), values.shape[1])
    slow = values[np.abs(values.real) < 15.0]
    for ax, zoom in zip(axes, (False, True), strict=True):
        points = ax.scatter(values.real.ravel(), values.imag.ravel(), c=colour, s=9,
                            cmap="viridis", label="poles over speed")
        if v_mark is not None:
            marked = values[int(np.argmin(np.abs(np.asarray(speeds) - v_mark)))]
            ax.plot(marked.real, marked.imag, "x", color="tab:red", ms=7,
                    label=f"poles at {v_mark:.1f} m/s")
        ax.axvline(0.0, color="k", lw=0.8)
        ax.set_xlabel("real part (1/s)")
        ax.set_ylabel("imaginary part (rad/s)")
        if zoom and slow.size:
            ax.set_xlim(min(slow.real.min() * 1.1, -0.5), max(0.5, slow.real.max() + 0.5))
            ax.set_ylim(min(slow.imag.min() * 1.1, -1.0), max(slow.imag.max() * 1.1, 1.0))
            ax.set_title("slow poles (|Re| < 15 1/s)")
        else:
            ax.set_title("all poles")
    for ax in axes:
        ax.legend(loc="upper left")
    figure.colorbar(points, ax=axes, label="speed v (m/s)")
    figure.suptitle(title or "closed-loop poles over speed (root locus in v)")
    return figure


@_styled
def bend_response_figure(t: np.ndarray, responses: Mapping[str, np.ndarray],
                         steady: Mapping[str, float], units: Mapping[str, str],
                         title: str = "") -> Figure:
    """Response of the closed loop to a bend entry (a step in curvature at t = 0).

    Parameters
    ----------
    t : time, s.   responses : ``{signal: values}``.   steady : ``{signal: final value}``
    (drawn dashed).   units : ``{signal: axis label with unit}``.   title : figure title.
    """
    figure = _figure(figsize=(8, 2.2 * len(responses) + 0.6), layout="constrained")
    axes = np.atleast_1d(figure.subplots(len(responses), 1, sharex=True))
    for ax, (name, values) in zip(axes, responses.items(), strict=True):
        ax.plot(t, values, color="tab:blue", label="response")
        if name in steady:
            ax.axhline(steady[name], color="k", ls="--", lw=0.8,
                       label=f"steady state {steady[name]:.4g}")
        ax.set_ylabel(units.get(name, name))
        ax.legend(loc="lower right")
    axes[-1].set_xlabel("time after the bend entry t (s)")
    figure.suptitle(title or "bend entry")
    return figure


def analysis_figures(vehicle, driver, v: float, *, speeds: Sequence[float] | None = None,
                     omega: np.ndarray | None = None, bend_radius: float = 200.0,
                     duration: float = 10.0) -> dict[str, Figure]:
    """The three figures of ``mpc-share analyze --plots``, linear far angle.

    Parameters
    ----------
    vehicle, driver : parameter sets.   v : speed of the Bode diagram and the bend, m/s.
    speeds : speeds of the pole map, m/s (default 5–40 m/s).
    omega : Bode frequencies, rad/s (default 0.01–100 rad/s).
    bend_radius : radius of the left bend entered at t = 0, m.   duration : s.

    Returns
    -------
    ``{"bode": …, "poles": …, "bend": …}``: the loop broken at the driver torque with its
    margins, the closed-loop poles over speed, the response to a bend entry.
    """
    import control
    import scipy.linalg

    from mpc_share.dynamics import linearize, open_loop_at_driver_torque, steady_state

    name = f"driver {driver.name}, vehicle {vehicle.name}"
    omega = np.logspace(-2, 2, 400) if omega is None else np.asarray(omega)
    loop = open_loop_at_driver_torque(vehicle, driver, v)
    response = loop.frequency_response(omega)
    magnitude_db = 20 * np.log10(np.asarray(response.magnitude).ravel())
    phase_deg = np.degrees(np.unwrap(np.asarray(response.phase).ravel()))
    gm, pm, _, w_pc, w_gc, _ = control.stability_margins(loop, returnall=False)

    def finite(x: float) -> float | None:
        return float(x) if x is not None and np.isfinite(x) else None

    margins = {"gain_margin_db": finite(20 * np.log10(gm)) if gm and np.isfinite(gm) else None,
               "phase_crossover_rad_s": finite(w_pc), "phase_margin_deg": finite(pm),
               "gain_crossover_rad_s": finite(w_gc)}
    bode = bode_figure(omega, magnitude_db, phase_deg, margins,
                       f"loop broken at the driver torque, {name}, v = {v:.1f} m/s "
                       f"({3.6 * v:.0f} km/h)")

    speeds = np.linspace(5.0, 40.0, 36) if speeds is None else np.asarray(speeds, float)
    poles = np.array([linearize(vehicle, driver, float(u)).poles() for u in speeds])
    pole_map = pole_map_figure(speeds, poles, v, f"closed-loop poles over speed (root locus "
                               f"in v), {name}")

    model = linearize(vehicle, driver, v)
    rho = 1.0 / bend_radius
    u = np.zeros(len(model.inputs))
    u[model.inputs.index("rho")] = rho
    t = np.linspace(0.0, duration, 501)
    # Exact step response: x(t) = A⁻¹(e^{At} − I)·B·u from rest.
    forced = np.linalg.solve(model.A, model.B @ u)
    states = np.array([scipy.linalg.expm(model.A * tk) @ forced - forced for tk in t])
    outputs = states @ model.C.T + model.D @ u
    x_ss, out_ss = steady_state(model, rho)
    i_y, i_d, i_g = (model.outputs.index("y_cg"), model.states.index("delta"),
                     model.states.index("gamma_d"))
    bend = bend_response_figure(
        t, {"y_cg": outputs[:, i_y], "delta": states[:, i_d], "gamma_d": states[:, i_g]},
        {"y_cg": float(out_ss[i_y]), "delta": float(x_ss[i_d]),
         "gamma_d": float(x_ss[i_g])},
        {"y_cg": "lateral offset of the CoG\ny_cg, left + (m)",
         "delta": "steering-wheel angle\nδ (rad)", "gamma_d": "driver torque\nγ_d (N·m)"},
        f"entering a left bend of R = {bend_radius:g} m at t = 0, {name}, v = {v:.1f} m/s")
    return {"bode": bode, "poles": pole_map, "bend": bend}


# --------------------------------------------------------------------------- identification
