"""The recorded closed-loop run of the Python controller that ``make check`` replays.

:func:`record_reference_run` runs the simulator with the controller as the assist and
records, at every control step, the measurements and previews handed to the controller
and what it returned; :func:`write_reference` / :func:`read_reference` store it as
``reference.bin`` (little-endian float64, layout in the generated README).
"""

from __future__ import annotations

import math
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from mpc_share.mpc import MEASUREMENTS
from mpc_share.params import DriverParams, VehicleParams
from mpc_share.road import Track

__all__ = ["REFERENCE_SPEEDS", "REFERENCE_PERIOD", "DROPOUT_STEPS", "REFERENCE_FAULTS",
           "REFERENCE_CLOCK_JUMP", "REFERENCE_VERSION",
           "ReferenceRun", "record_reference_run", "write_reference", "read_reference",
           "run_description"]

# Reference run: speed sweeping between these (m/s) with this period (s).
REFERENCE_SPEEDS = (10.0, 30.0)
REFERENCE_PERIOD = 40.0
# Controller steps at which the reference run feeds a non-finite near angle (a camera
# dropout), so that the rejection and the fallback paths are recorded and replayed.
DROPOUT_STEPS = (0, 750, 751, 752)
# Further single faulty samples of the reference run (step: values replacing the
# measurement's; ``t_offset`` is added to the time stamp): absurd but finite values and
# clock jumps that the controllers' validation layer must reject without losing the
# following steps, so that ``make check`` replays the rejection in C.
REFERENCE_FAULTS: dict[int, dict[str, float]] = {
    300: {"theta_near": 1e300},
    420: {"v": 1e-300},
    540: {"t_offset": 1000.0},
    660: {"gamma_d": 1e6},
    900: {"theta_far": -math.inf},
    1020: {"t_offset": -1000.0},
    1140: {"delta": -1e9, "y_cg": math.nan},
}
# From this step on the clock handed to the controller runs this many seconds ahead (a
# lasting clock jump: one sample rejected, then the controller resynchronises).
REFERENCE_CLOCK_JUMP = (1300, 5.0)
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

    def __init__(self, controller, dropouts: Sequence[int], pause: float = 0.0,
                 faults: Mapping[int, Mapping[str, float]] | None = None,
                 clock_jump: tuple[int, float] | None = None) -> None:
        self.controller = controller
        self.period = controller.period
        self.dropouts = set(dropouts)
        self.faults = dict(faults or {})
        self.clock_jump = clock_jump
        self.pause = pause
        self.rows: list[tuple] = []

    def corrupt(self, step: int, t: float, measurement: dict[str, float]
                ) -> tuple[float, dict[str, float]]:
        """The time and measurement handed to the controller at ``step`` (faults added)."""
        if step in self.dropouts:
            measurement = {**measurement, "theta_near": math.nan}
        if self.clock_jump is not None and step >= self.clock_jump[0]:
            t += self.clock_jump[1]
        changes = dict(self.faults.get(step, {}))
        t += changes.pop("t_offset", 0.0)
        return t, {**measurement, **changes}

    def step(self, t: float, measurement: dict[str, float]) -> tuple[float, dict]:
        ctrl = self.controller
        t, measurement = self.corrupt(len(self.rows), t, measurement)
        rho, far = preview_of(ctrl, measurement)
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


def preview_of(controller, measurement: Mapping[str, float]) -> tuple[np.ndarray, np.ndarray]:
    """The preview ``(rho[N], theta_far[N])`` the controller computes inside its step.

    This is what the C step receives from its caller. Where the controller could not
    compute one (a non-finite arc length, speed or offset) it is NaN, as a map with no
    position would give: the C step then rejects the sample as the controller does.
    """
    values = [float(measurement.get(k, math.nan)) for k in ("s", "v", "y_cg", "theta_far")]
    if not all(math.isfinite(x) for x in values[:3]):
        nan = np.full(controller.settings.horizon, math.nan)
        return nan, nan.copy()
    return controller.preview(*values)


def record_reference_run(controller, track: Track, vehicle: VehicleParams,
                         driver: DriverParams, *, duration: float | None = None,
                         speed: float | tuple | None = None,
                         dropouts: Sequence[int] = DROPOUT_STEPS,
                         pause: float = 0.0,
                         faults: Mapping[int, Mapping[str, float]] | None = None,
                         clock_jump: tuple[int, float] | None = None) -> ReferenceRun:
    """Closed loop on ``track``, recording every MPC step of ``controller``.

    The simulated driver is ``driver``; ``controller`` (a fresh
    :class:`~mpc_share.mpc._controller.SharedControlMPC`) assists. ``speed`` is what
    :func:`~mpc_share.sim._simulate.simulate` takes (m/s or a ``(t, v)`` profile); default: the
    speed sweeping 10–30 m/s with a 40 s period. At the steps in ``dropouts`` the near
    angle handed to the controller is NaN (camera dropout); at the steps of ``faults``
    the given values replace the measurement's (``t_offset`` shifts the time stamp), and
    from step ``clock_jump[0]`` on the clock runs ``clock_jump[1]`` s ahead (see
    :data:`REFERENCE_FAULTS`, :data:`REFERENCE_CLOCK_JUMP`). ``duration`` limits the run
    (s); default: the whole track. ``pause`` (s) is slept after each controller step
    (timing runs: keeps a real-time-scheduled process under the kernel's RT throttling).
    """
    from mpc_share.sim import simulate, sinusoidal_profile

    if speed is None:
        low, high = REFERENCE_SPEEDS
        horizon_s = min(duration if duration is not None else 3600.0, 3600.0)
        speed = sinusoidal_profile(low, high, REFERENCE_PERIOD, horizon_s + 1.0)
    recorder = _Recorder(controller, dropouts, pause, faults, clock_jump)
    simulate(track, vehicle, driver, speed, assist=recorder, duration=duration)
    if not recorder.rows:
        raise ValueError("the reference run is too short: no controller step")
    return recorder.run()


def write_reference(path: Path, run: ReferenceRun, horizon: int) -> None:
    """``reference.bin``: 4 header doubles ``(version, N, steps, record length)``, then the
    records of :meth:`ReferenceRun.to_array`, all little-endian float64."""
    records = run.to_array()
    header = np.array([REFERENCE_VERSION, horizon, records.shape[0], records.shape[1]])
    data = np.concatenate([header, records.ravel()]).astype("<f8").tobytes()
    # Written by Python, not ndarray.tofile: a short write (full disk, a file-size limit)
    # then fails with its errno and this file's name instead of "N requested, M written".
    try:
        with open(path, "wb") as stream:
            stream.write(data)
    except OSError as exc:
        raise OSError(exc.errno, exc.strerror or str(exc), str(path)) from exc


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


def run_description(speed, dropouts: Sequence[int],
                    faults: Mapping[int, Mapping[str, float]] | None = None,
                    clock_jump: tuple[int, float] | None = None) -> str:
    """One sentence describing the reference run, for the generated README."""
    if speed is None:
        text = (f"with the speed sweeping {REFERENCE_SPEEDS[0]:g}–{REFERENCE_SPEEDS[1]:g} m/s "
                f"(period {REFERENCE_PERIOD:g} s), so the QP matrices are rebuilt many times")
    elif np.isscalar(speed):
        text = f"at {float(speed):g} m/s"
    else:
        text = "on a speed profile"
    if dropouts:
        text += (", with a camera dropout (non-finite near angle handed to the controller) "
                 f"at steps {', '.join(str(k) for k in sorted(dropouts))}")
    if faults:
        items = "; ".join(f"step {k}: " + ", ".join(
            f"time stamp {v:+g} s" if name == "t_offset" else f"{name} = {v:g}"
            for name, v in faults[k].items()) for k in sorted(faults))
        text += f", with absurd samples the controller must reject ({items})"
    if clock_jump is not None:
        text += (f", and the clock handed to the controller jumping {clock_jump[1]:g} s ahead "
                 f"for good at step {clock_jump[0]}")
    return text
