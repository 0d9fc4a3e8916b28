"""The recorded closed-loop run of the Python controller that ``make check`` replays.

:func:`record_reference_run` runs the simulator with the controller as the assist and
records, at every control step, the measurements and previews handed to the controller
and what it returned; :func:`write_reference` / :func:`read_reference` store it as
``reference.bin`` (little-endian float64, layout in the generated README).
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from mpc_share.mpc._estimator import MEASUREMENTS
from mpc_share.params import DriverParams, VehicleParams
from mpc_share.road._track import Track

__all__ = ["REFERENCE_SPEEDS", "REFERENCE_PERIOD", "DROPOUT_STEPS", "REFERENCE_VERSION",
           "ReferenceRun", "record_reference_run", "write_reference", "read_reference",
           "run_description"]

# Reference run: speed sweeping between these (m/s) with this period (s).
REFERENCE_SPEEDS = (10.0, 30.0)
REFERENCE_PERIOD = 40.0
# Controller steps at which the reference run feeds a non-finite near angle (a camera
# dropout), so that the rejection and the fallback paths are recorded and replayed.
DROPOUT_STEPS = (0, 750, 751, 752)
REFERENCE_VERSION = 1.0


@dataclass
class ReferenceRun:
    """A recorded closed-loop run of the Python controller.

    Attributes
    ----------
    t : controller instants, s (steps).   s : arc length, m (steps).
    measurements : steps × 10, in :data:`~mpc_share.mpc._estimator.MEASUREMENTS` order (SI).
    rho, theta_far : steps × N previews, 1/m and rad.
    gamma_a : the Python controller's torque, N·m.   qp_status, qp_iter, fallback : its status.
    step_us : wall time of each Python controller step, µs.
    """

    t: np.ndarray
    s: np.ndarray
    measurements: np.ndarray
    rho: np.ndarray
    theta_far: np.ndarray
    gamma_a: np.ndarray
    qp_status: np.ndarray
    qp_iter: np.ndarray
    fallback: np.ndarray
    step_us: np.ndarray = field(default_factory=lambda: np.zeros(0))

    @property
    def steps(self) -> int:
        """Number of controller steps."""
        return int(self.t.size)

    def to_array(self) -> np.ndarray:
        """The records, one row per step: ``t, s, meas[10], rho[N], theta_far[N], gamma_a,
        qp_status, qp_iter, fallback`` (the layout of ``reference.bin``)."""
        return np.column_stack([self.t, self.s, self.measurements, self.rho, self.theta_far,
                                self.gamma_a, self.qp_status, self.qp_iter, self.fallback])



class _Recorder:
    """An ``Assist`` that runs the controller, records its inputs/outputs and times it."""

    def __init__(self, controller, dropouts: Sequence[int], pause: float = 0.0) -> None:
        self.controller = controller
        self.period = controller.period
        self.dropouts = set(dropouts)
        self.pause = pause
        self.rows: list[tuple] = []

    def step(self, t: float, measurement: dict[str, float]) -> tuple[float, dict]:
        ctrl = self.controller
        # The preview the controller computes inside its step, from the clean measurement.
        rho, far = ctrl.preview(float(measurement["s"]), float(measurement["v"]),
                                float(measurement["y_cg"]), float(measurement["theta_far"]))
        if len(self.rows) in self.dropouts:
            measurement = {**measurement, "theta_near": math.nan}
        t0 = time.perf_counter()
        result = ctrl.solve(t, measurement)
        elapsed = time.perf_counter() - t0
        meas = [measurement[name] for name in MEASUREMENTS]
        self.rows.append((t, measurement["s"], meas, rho.copy(), far.copy(), result.gamma_a,
                          result.qp_status, result.qp_iter, result.fallback, 1e6 * elapsed))
        if self.pause > 0:
            time.sleep(self.pause)
        return result.gamma_a, result.extras()

    def run(self) -> ReferenceRun:
        cols = list(zip(*self.rows, strict=True))
        return ReferenceRun(
            t=np.array(cols[0], dtype=float), s=np.array(cols[1], dtype=float),
            measurements=np.array(cols[2], dtype=float), rho=np.array(cols[3], dtype=float),
            theta_far=np.array(cols[4], dtype=float), gamma_a=np.array(cols[5], dtype=float),
            qp_status=np.array(cols[6], dtype=float), qp_iter=np.array(cols[7], dtype=float),
            fallback=np.array(cols[8], dtype=float), step_us=np.array(cols[9], dtype=float))


def record_reference_run(controller, track: Track, vehicle: VehicleParams,
                         driver: DriverParams, *, duration: float | None = None,
                         speed: float | tuple | None = None,
                         dropouts: Sequence[int] = DROPOUT_STEPS,
                         pause: float = 0.0) -> ReferenceRun:
    """Closed loop on ``track``, recording every MPC step of ``controller``.

    The simulated driver is ``driver``; ``controller`` (a fresh
    :class:`~mpc_share.mpc._controller.SharedControlMPC`) assists. ``speed`` is what
    :func:`~mpc_share.sim._simulate.simulate` takes (m/s or a ``(t, v)`` profile); default: the
    speed sweeping 10–30 m/s with a 40 s period. At the steps in ``dropouts`` the near
    angle handed to the controller is NaN (camera dropout). ``duration`` limits the run
    (s); default: the whole track. ``pause`` (s) is slept after each controller step
    (timing runs: keeps a real-time-scheduled process under the kernel's RT throttling).
    """
    from mpc_share.sim._simulate import simulate
    from mpc_share.sim._speed import sinusoidal_profile

    if speed is None:
        low, high = REFERENCE_SPEEDS
        horizon_s = min(duration if duration is not None else 3600.0, 3600.0)
        speed = sinusoidal_profile(low, high, REFERENCE_PERIOD, horizon_s + 1.0)
    recorder = _Recorder(controller, dropouts, pause)
    simulate(track, vehicle, driver, speed, assist=recorder, duration=duration)
    if not recorder.rows:
        raise ValueError("the reference run is too short: no controller step")
    return recorder.run()


def write_reference(path: Path, run: ReferenceRun, horizon: int) -> None:
    """``reference.bin``: 4 header doubles ``(version, N, steps, record length)``, then the
    records of :meth:`ReferenceRun.to_array`, all little-endian float64."""
    records = run.to_array()
    header = np.array([REFERENCE_VERSION, horizon, records.shape[0], records.shape[1]])
    np.concatenate([header, records.ravel()]).astype("<f8").tofile(path)


def read_reference(path: str | Path) -> ReferenceRun:
    """Read a ``reference.bin`` written by :func:`export_solver` (step times not included)."""
    data = np.fromfile(path, dtype="<f8")
    if data.size < 4 or data[0] != REFERENCE_VERSION:
        raise ValueError(f"{path} is not a reference file of format {REFERENCE_VERSION:g}")
    N, steps, width = (int(v) for v in data[1:4])
    rec = data[4:].reshape(steps, width)
    nm = len(MEASUREMENTS)
    return ReferenceRun(t=rec[:, 0], s=rec[:, 1], measurements=rec[:, 2:2 + nm],
                        rho=rec[:, 2 + nm:2 + nm + N], theta_far=rec[:, 2 + nm + N:2 + nm + 2 * N],
                        gamma_a=rec[:, -4], qp_status=rec[:, -3], qp_iter=rec[:, -2],
                        fallback=rec[:, -1])


def run_description(speed, dropouts: Sequence[int]) -> str:
    if speed is None:
        text = (f"with the speed sweeping {REFERENCE_SPEEDS[0]:g}–{REFERENCE_SPEEDS[1]:g} m/s "
                f"(period {REFERENCE_PERIOD:g} s), so the QP matrices are rebuilt through "
                "`osqp_update_data_mat` many times")
    elif np.isscalar(speed):
        text = f"at {float(speed):g} m/s"
    else:
        text = "on a speed profile"
    if dropouts:
        text += (", with a camera dropout (non-finite near angle handed to the controller) "
                 f"at steps {', '.join(str(k) for k in sorted(dropouts))}")
    return text
