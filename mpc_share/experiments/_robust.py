"""Robust stability of shared control over a box of driver parameters.

The closed loop linearised on a straight road: the driver–vehicle model (road frame, the
far angle linear in the curvature, so zero on a straight, docs/model.md) of the *true*
driver, discretised at the MPC's period with a zero-order hold, and the MPC's
*unconstrained* feedback law built on the controller's own driver model. Without its
constraints the condensed QP ``min ½ wᵀPw + qᵀw`` is solved by ``w = −P⁻¹q`` on its torque
variables (the lane slacks decouple without the lane constraints), and ``q`` is linear in
the estimated state ``x0`` and the last torque ``gamma_a_prev``: the applied torque is

    gamma_a,k = K_x·x_k + K_p·gamma_a,k−1,

a discrete controller with one state. The controller sees the true DVR state (the state
estimator is not part of the linear loop). Closed-loop poles ``z`` are reported as their
continuous equivalents ``s = ln(z)/dt``: the spectral abscissa ``max Re s`` (1/s, < 0 is
stable) and the smallest damping ``−Re s/|s|``.

:func:`robust_analysis` searches a box of the true driver's parameters (the 95 %
intervals of an identification result, or the spread of the paper's Table 1) for the
worst spectral abscissa: every corner, then a bounded derivative-free local search
(Powell) from the worst corner; the worst point is then simulated with the nonlinear
simulator (:func:`confirm_worst`).
"""

from __future__ import annotations

import itertools
import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from mpc_share._modes import ADAPTIVE, ASSIST_MODES, NO_ASSIST
from mpc_share.dynamics import linearize
from mpc_share.mpc import (
    MPCSettings,
    QPFormulation,
    build_adaptive_formulation,
    build_formulation,
)
from mpc_share.params import (
    DriverParams,
    ParameterError,
    VehicleParams,
    list_builtin,
    load_driver,
)

__all__ = ["FeedbackLaw", "feedback_law", "closed_loop", "loop_spectrum", "parameter_box",
           "robust_analysis", "confirm_worst", "MAX_CORNER_PARAMS"]

# 2^8 corners at most: every driver parameter free.
MAX_CORNER_PARAMS = len(DriverParams.names())


@dataclass(frozen=True)
class FeedbackLaw:
    """The MPC's unconstrained law ``gamma_a = K_x·x + K_p·gamma_a_prev`` at one speed.

    ``K_x`` (N·m per unit of each DVR state, :data:`mpc_share.dynamics.DVR_STATES`
    order), ``K_p`` (-), ``dt`` the control period (s), ``v`` the speed (m/s).
    """

    K_x: np.ndarray
    K_p: float
    dt: float
    v: float


def _formulation(mode: str, vehicle: VehicleParams, driver: DriverParams,
                 settings: MPCSettings) -> QPFormulation:
    kind = ASSIST_MODES[mode]
    if kind == ADAPTIVE:
        return build_adaptive_formulation(vehicle, driver, settings, loops=False)
    return build_formulation(kind, vehicle, driver, settings, structure="condensed",
                             loops=False)


def feedback_law(mode: str, vehicle: VehicleParams, driver: DriverParams, v: float,
                 settings: MPCSettings | None = None) -> FeedbackLaw:
    """The unconstrained feedback law of the MPC ``mode`` built on ``driver`` at speed
    ``v`` (m/s), from its condensed QP (``mpc-adaptive``: an engaged driver)."""
    if mode == NO_ASSIST or mode not in ASSIST_MODES:
        raise ValueError(f"the robust analysis needs an MPC assist mode, got {mode!r}")
    st = settings or MPCSettings()
    st = st.replace(qp=st.qp.replace(structure="condensed"))
    f = _formulation(mode, vehicle, driver, st)
    if ASSIST_MODES[mode] == ADAPTIVE:
        model = np.array(f.model(v, 1.0, 1.0, driver.to_vector())).ravel()
    else:
        model = np.array(f.model(v)).ravel()
    P_x, _ = (np.array(m).ravel() for m in f.qp_matrices(model))
    rows, colptr = f.P_pattern
    P = np.zeros((f.n, f.n))
    for j in range(f.n):
        for k in range(colptr[j], colptr[j + 1]):
            P[rows[k], j] = P_x[k]
    P = P + np.triu(P, 1).T
    N = st.horizon
    g = np.asarray(f.torque_index)
    free = np.arange(f.n - N)  # torque blocks; the lane slacks are the last N
    zeros = np.zeros(N)

    def q_of(x0: np.ndarray, prev: float) -> np.ndarray:
        q, _, _ = f.qp_vectors(x0, prev, zeros, zeros, 1.0, model)
        return np.array(q).ravel()[free]

    base = q_of(np.zeros(9), 0.0)
    # q is affine in (x0, gamma_a_prev): its columns from unit steps are exact.
    columns = [q_of(np.eye(9)[i], 0.0) - base for i in range(9)]
    columns.append(q_of(np.zeros(9), 1.0) - base)
    J = np.column_stack(columns)
    w_of = -np.linalg.solve(P[np.ix_(free, free)], J)
    full = np.zeros((f.n, J.shape[1]))
    full[free] = w_of
    first = full[g[0]]
    return FeedbackLaw(first[:9].copy(), float(first[9]), st.dt, float(v))


def closed_loop(vehicle: VehicleParams, true_driver: DriverParams, law: FeedbackLaw):
    """The discrete closed loop (python-control ``StateSpace``, sample time ``law.dt``):
    the true driver's DVR model with a zero-order hold, fed back by ``law``; states the
    nine DVR states then the controller's last torque."""
    import control

    lin = linearize(vehicle, true_driver, law.v)
    plant = control.c2d(control.ss(lin.A, lin.B[:, :1], np.eye(lin.A.shape[0]),
                                   np.zeros((lin.A.shape[0], 1))), law.dt, method="zoh")
    controller = control.ss([[law.K_p]], law.K_x[None, :], [[law.K_p]], law.K_x[None, :],
                            law.dt)
    return control.feedback(plant, controller, sign=1)


def loop_spectrum(vehicle: VehicleParams, true_driver: DriverParams,
                  law: FeedbackLaw | None, v: float | None = None) -> dict[str, Any]:
    """Continuous-equivalent closed-loop poles (1/s), spectral abscissa and smallest
    damping; ``law`` ``None``: the driver–vehicle loop alone at ``v`` (m/s, continuous)."""
    if law is None:
        if v is None:
            raise ValueError("the loop without assist needs the speed v")
        poles = np.linalg.eigvals(linearize(vehicle, true_driver, v).A)
    else:
        z = np.asarray(closed_loop(vehicle, true_driver, law).poles(), dtype=complex)
        # A pole at the origin of z (a pure delay) has no continuous equivalent: far left.
        z = np.where(np.abs(z) < 1e-300, 1e-300, z)
        poles = np.log(z) / law.dt
    magnitude = np.abs(poles)
    damping = np.where(magnitude > 1e-12, -poles.real / np.maximum(magnitude, 1e-12), 1.0)
    return {"poles": poles, "abscissa": float(np.max(poles.real)),
            "damping": float(np.min(damping))}


def _table1() -> list[DriverParams]:
    return [load_driver(f"paper:{n}") for n in list_builtin("drivers") if n != "default"]


def parameter_box(source: str | Path, population: bool = False
                  ) -> tuple[DriverParams, dict[str, tuple[float, float]], list[str]]:
    """The nominal driver and the box of the true driver's parameters.

    From an identification result JSON: each parameter's 95 % interval (``ci95``); a
    parameter without one (fixed or not determined by the log) is held at its value and
    listed in the third item. With ``population``: the nominal is the result (or named
    driver) and the box the smallest and largest value of each parameter over the sets
    S1–S5 of the paper's Table 1.
    """
    nominal = load_driver(source, controller=True)  # its intervals mean nothing else
    names = DriverParams.names()
    if population:
        values = np.array([d.to_vector() for d in _table1()])
        return nominal, {n: (float(values[:, i].min()), float(values[:, i].max()))
                         for i, n in enumerate(names)}, []
    path = Path(str(source))
    if path.suffix.lower() != ".json":
        raise ParameterError(f"--robust needs an identification result .json for its 95 % "
                             f"intervals (or --population), got {source}")
    params = json.loads(path.read_text())["params"]
    box, held = {}, []
    for name in names:
        entry = params.get(name)
        ci = entry.get("ci95") if isinstance(entry, dict) else None
        value = getattr(nominal, name)
        if (isinstance(ci, list) and len(ci) == 2
                and all(isinstance(c, (int, float)) and math.isfinite(c) for c in ci)
                and ci[1] > ci[0]):
            lo, hi = DriverParams.PLAUSIBLE[name]
            floor = 1e-3 if name in DriverParams._positive else lo
            box[name] = (max(float(ci[0]), floor), min(float(ci[1]), hi))
        else:
            box[name] = (value, value)
            held.append(name)
    return nominal, box, held


def robust_analysis(vehicle: VehicleParams, nominal: DriverParams,
                    box: dict[str, tuple[float, float]], mode: str, v: float,
                    settings: MPCSettings | None = None, local_search: bool = True
                    ) -> dict[str, Any]:
    """The worst closed-loop spectral abscissa over ``box`` (corners, then a local search).

    The controller's law is built once on ``nominal``; every point of the box is a true
    driver. Returns a JSON-ready dict: ``nominal`` and ``worst`` (parameters, abscissa,
    damping, poles), ``worst_damping`` (the least damped point seen), ``margin`` (minus
    the worst abscissa, 1/s: > 0 means every driver of the box is stable), ``stable``,
    ``corners``, ``evaluations`` and ``cloud`` (the poles of every corner, for a figure).
    """
    law = feedback_law(mode, vehicle, nominal, v, settings)
    names = DriverParams.names()
    free = [n for n in names if box[n][1] > box[n][0]]
    base = nominal.as_dict()

    def driver_at(values: dict[str, float]) -> DriverParams:
        return DriverParams(name="box", **(base | values))

    evaluations = 0

    def spectrum(values: dict[str, float]) -> dict[str, Any]:
        nonlocal evaluations
        evaluations += 1
        return loop_spectrum(vehicle, driver_at(values), law)

    points, cloud = [], []
    for corner in itertools.product(*[(0, 1)] * len(free)):
        values = {n: box[n][c] for n, c in zip(free, corner, strict=True)}
        sp = spectrum(values)
        points.append((values, sp))
        cloud.append(sp["poles"])
    nominal_sp = spectrum({})
    points.append(({}, nominal_sp))
    worst_values, worst = max(points, key=lambda p: p[1]["abscissa"])
    least_damped = min(points, key=lambda p: p[1]["damping"])
    if local_search and free:
        from scipy.optimize import minimize

        lo = np.array([box[n][0] for n in free])
        span = np.array([box[n][1] - box[n][0] for n in free])

        def objective(u: np.ndarray) -> float:
            values = dict(zip(free, (lo + np.clip(u, 0, 1) * span).tolist(), strict=True))
            return -spectrum(values)["abscissa"]

        start = np.array([(worst_values.get(n, base[n]) - box[n][0]) / (box[n][1] - box[n][0])
                          for n in free])
        found = minimize(objective, start, method="Powell", bounds=[(0, 1)] * len(free),
                         options={"maxfev": 40 * len(free), "xtol": 1e-3, "ftol": 1e-6})
        values = dict(zip(free, (lo + np.clip(found.x, 0, 1) * span).tolist(), strict=True))
        sp = spectrum(values)
        if sp["abscissa"] > worst["abscissa"]:
            worst_values, worst = values, sp
    worst_driver = driver_at(worst_values)

    def point(values: dict[str, float], sp: dict[str, Any]) -> dict[str, Any]:
        return {"params": driver_at(values).as_dict(), "abscissa": sp["abscissa"],
                "damping": sp["damping"],
                "poles": [[float(p.real), float(p.imag)] for p in sp["poles"]]}

    return {
        "mode": mode, "speed": float(v), "dt": law.dt,
        "box": {n: list(box[n]) for n in names}, "free": free,
        "gain": {"K_x": law.K_x.tolist(), "K_p": law.K_p},
        "nominal": point({}, nominal_sp),
        "worst": point(worst_values, worst) | {"driver": worst_driver.as_dict()},
        "worst_damping": point(*least_damped),
        "margin": -worst["abscissa"], "stable": bool(worst["abscissa"] < 0),
        "corners": 2 ** len(free), "evaluations": evaluations,
        "cloud": [[[float(p.real), float(p.imag)] for p in poles] for poles in cloud],
    }


def confirm_worst(vehicle: VehicleParams, nominal: DriverParams, worst: DriverParams,
                  mode: str, v: float, settings: MPCSettings | None = None,
                  duration: float = 20.0, offset: float = 0.3) -> dict[str, Any]:
    """The nonlinear simulation of the worst driver with the MPC built on ``nominal``:
    a straight road, the linear far angle (as the linear loop), an initial lateral
    offset of ``offset`` m. Returns the growth rate of ``|y_cg|`` (1/s, from the RMS of
    the first and last quarter), ``diverged`` and ``max_abs_y``."""
    from mpc_share.mpc import build_assist
    from mpc_share.road import Track
    from mpc_share.sim import simulate

    length = v * duration * 1.5 + 50.0
    track = Track.from_dict({"name": "straight", "segment": [
        {"kind": "straight", "length": length}]}, source="robust analysis")
    assist = build_assist(mode, track=track, vehicle=vehicle, driver=nominal,
                          settings=settings)
    try:
        log = simulate(track, vehicle, worst, v, duration=duration, far_point="linear",
                       initial_offset=offset, assist=assist).log
    except FloatingPointError as exc:
        return {"diverged": True, "growth_rate": math.inf, "max_abs_y": math.inf,
                "message": " ".join(str(exc).split()), "unstable": True}
    y, t = np.abs(log["y_cg"]), log["t"]
    quarter = max(len(t) // 4, 1)
    early = float(np.sqrt(np.mean(y[:quarter] ** 2)))
    late = float(np.sqrt(np.mean(y[-quarter:] ** 2)))
    span = float(t[-quarter // 2] - t[quarter // 2])
    rate = math.log(max(late, 1e-300) / max(early, 1e-300)) / span
    return {"diverged": False, "growth_rate": rate, "max_abs_y": float(y.max()),
            "rms_first_quarter": early, "rms_last_quarter": late,
            "unstable": bool(late > early)}
