"""The shared-control MPC as an assist for the simulator (docs/mpc.md, the ``Assist`` protocol).

Lifecycle of :class:`SharedControlMPC`: the QP of :mod:`mpc_share.mpc._formulation` is set
up in the solver ``settings.qp.solver`` names (:mod:`mpc_share.mpc._solvers`: DAQP by
default, or OSQP) once; every step updates its vectors (measurements, previewed curvature
and far angle), every speed change of more than ``speed_tolerance`` its matrix values
(same pattern), then solves warm-started from the previous step (DAQP: its working set;
OSQP: its last iterate, not the previous solution shifted by one step: over a steady
bend the optimal multipliers are nearly the same from one step to the next but vary
strongly along the horizon, so a shifted start is further from the answer;
docs/benchmarks.md has the comparison.)

Faults never produce garbage. Every sample first passes one validation layer
(:func:`check_sample`, limits in :data:`MEASUREMENT_LIMITS`, :data:`PREVIEW_LIMITS` and
:data:`MAX_SAMPLE_GAP`; the generated C step applies the very same limits): a value that is
missing, not finite or outside its plausibility range, or a time stamp that does not
advance by more than 0 and at most :data:`MAX_SAMPLE_GAP`, rejects the sample before it
reaches the estimator, the clock or the QP. A rejected sample, a QP vector or matrix
update that is refused, and a QP that is not solved to tolerance (iteration cap,
infeasibility certificate, NaN) all lead to a fallback torque that respects the torque and
rate limits — the next torque of the last good plan, else a rate-limited return to zero —
and the step logs what happened: ``qp_status`` (:data:`NO_QP`, :data:`QP_ERROR` or the
solver-neutral status of :data:`~mpc_share.mpc._solvers.QP_STATUS`: 1 solved, 7 iteration
cap, …) and ``mpc_fallback`` (:data:`FALLBACK`).

Because a rejected sample changes nothing but the applied torque, and the next accepted
one is handled as if that sample had never come (the estimator integrates over the longer
interval), the torque returns to that of a controller that never saw the bad sample
within :data:`RECOVERY_STEPS` control steps, to :data:`RECOVERY_TOLERANCE` (checked by
the tests on adversarial streams).

``backend="c"`` runs the same step in the generated C of the export
(:mod:`mpc_share.codegen`'s ``mpc_share_step()``, with the road preview, compiled once into
the cache and called through ctypes); the Python objects are still built (the export,
the properties and :meth:`SharedControlMPC.python_step` use them).
"""

from __future__ import annotations

import contextlib
import functools
import math
import numbers
import os
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from mpc_share._buffered import Buffered
from mpc_share._compiled import compile_function
from mpc_share.dynamics import linear_far_angle
from mpc_share.mpc._estimator import MEASUREMENTS, DriverStateEstimator
from mpc_share.mpc._formulation import OSQP_INFTY, QPFormulation, build_formulation
from mpc_share.mpc._settings import MPCSettings
from mpc_share.mpc._solvers import QP_STATUS, make_solver
from mpc_share.params import DriverParams, VehicleParams
from mpc_share.road import Track
from mpc_share.sim import NativeStep, lane_half_margin

if TYPE_CHECKING:
    from mpc_share.codegen import ExportInfo, FMUInfo

# The QPs built in this process, by (mode, vehicle, driver, settings): building one costs
# a few tenths of a second (most of a short assisted run) and its Functions are immutable,
# so controllers of the same model (a sweep's events and repeats) share it. About 6 MB each.
_shared_formulation = functools.lru_cache(maxsize=8)(build_formulation)

__all__ = ["BACKENDS", "CBackendUnavailable", "FALLBACK", "NO_QP", "QP_ERROR",
           "MEASUREMENT_LIMITS", "PREVIEW_LIMITS",
           "MAX_SAMPLE_GAP", "RECOVERY_STEPS", "RECOVERY_TOLERANCE", "SharedControlMPC",
           "StepResult", "TrackPreview",
           "check_sample", "needs_new_model", "osqp_settings"]

# Where a controller step runs: this module's Python step, or the generated C step
# (mpc_share_step(), the C export's) compiled into a shared library and called through
# ctypes. The two agree within mpc_share.codegen.DOUBLE_TOLERANCE (make check's bound).
BACKENDS = ("python", "c")
# The cached C step library of each (mode, vehicle, driver, settings) of this process, so
# that the controllers of a sweep do not generate and hash the sources again.
_c_libraries: dict[tuple, Path] = {}


class CBackendUnavailable(RuntimeError):
    """The C backend was asked for but cannot run here (no C compiler, compilation
    switched off with ``MPC_SHARE_NO_COMPILE``, or the compilation failed)."""


# ``mpc_fallback`` codes in the log: the QP solution, the shifted previous plan, zero.
FALLBACK = {"none": 0, "plan": 1, "zero": 2}
# ``qp_status`` when no QP was solved: the sample was rejected (NO_QP), or the QP data were
# not finite or the solver refused a vector, matrix or warm-start update (QP_ERROR);
# otherwise the solver-neutral status of the solve (QP_STATUS: 1 = solved, 2 = solved
# inaccurate, 7 = iteration cap, …; OSQP's numbering, DAQP's exit flags mapped onto it).
NO_QP = 0
QP_ERROR = -1
SOLVED = QP_STATUS["solved"]

# Plausibility range of each measurement, SI units (inclusive). Wide enough for any car on
# any road (a steering wheel turns at most about ±10 rad lock to lock, driver and
# self-aligning torques stay within ±20 N·m, yaw rates within ±2 rad/s), narrow enough
# that the QP data stay finite and well scaled. A sample outside is a sensor fault: it is
# rejected whole. The generated C step is compiled with the same table.
MEASUREMENT_LIMITS: dict[str, tuple[float, float]] = {
    "v": (0.1, 100.0),            # m/s
    "theta_near": (-10.0, 10.0),  # rad
    "theta_far": (-10.0, 10.0),   # rad
    "delta": (-50.0, 50.0),       # rad (steering wheel)
    "delta_dot": (-200.0, 200.0),  # rad/s
    "gamma_s": (-200.0, 200.0),   # N·m
    "r": (-10.0, 10.0),           # rad/s
    "gamma_d": (-200.0, 200.0),   # N·m
    "y_cg": (-100.0, 100.0),      # m
    "psi_l": (-10.0, 10.0),       # rad
}
# Largest magnitude of the previewed curvature (1/m) and far angle (rad).
PREVIEW_LIMITS = {"rho": 1.0, "theta_far": 10.0}
# Largest accepted time between two accepted samples, s. A sample further from the last
# accepted one is taken for a clock fault and rejected; if the next sample follows it
# within this gap too, the clock really jumped and the controller resynchronises on it
# (the estimator then integrates over the gap between those two samples).
MAX_SAMPLE_GAP = 1.0
# After a single rejected sample, the torque is back within RECOVERY_TOLERANCE (N·m, 1 %
# of the default torque limit) of that of a controller that never saw the sample at most
# RECOVERY_STEPS control steps later. (The two differ at first because the fallback
# torque is the previous plan's, not a new solve's; through the rate term of the cost the
# difference then decays by about a third per step, measured on the distraction track.)
RECOVERY_STEPS = 10
RECOVERY_TOLERANCE = 0.05


_V, _Y_CG, _THETA_FAR = (MEASUREMENTS.index(name) for name in ("v", "y_cg", "theta_far"))
# What a step reads from its measurement mapping: the measurements, then the arc length.
_READ = (*MEASUREMENTS, "s")
_FLOATS = {float}
# The plan of a C step's result (the C step does not hand its plan out).
_NO_PLAN = np.zeros(0)
_NO_PLAN.flags.writeable = False


def check_sample(meas: np.ndarray, s: float) -> str | None:
    """Why a sample is implausible (``None`` when it is not).

    Parameters
    ----------
    meas : measurements in :data:`~mpc_share.mpc._estimator.MEASUREMENTS` order, SI.
    s : arc length along the track, m (only its finiteness matters).

    Returns
    -------
    ``None``, or a short reason naming the first offending measurement and its range.
    """
    if not math.isfinite(s):
        return f"s = {s} m is not finite"
    for name, value in zip(MEASUREMENTS, meas, strict=True):
        lo, hi = MEASUREMENT_LIMITS[name]
        if not lo <= value <= hi:  # also False for NaN
            return f"{name} = {value:g} is outside {lo:g}…{hi:g}"
    return None


def _real_scalar(name: str, value: object) -> float:
    """``value`` as a float: a real number, or ``None`` for a missing value (NaN, which
    the step rejects as a sample); anything else (text, a complex number, an array, a
    bool) is a programming error, a ``TypeError`` naming the field."""
    if type(value) is float:  # what the simulator passes, every step: no ABC look-up
        return value
    if value is None and name != "t":
        return math.nan
    if isinstance(value, np.ndarray) and value.ndim == 0:
        value = value[()]
    if isinstance(value, numbers.Real) and not isinstance(value, (bool, np.bool_)):
        return float(value)
    raise TypeError(f"SharedControlMPC: {name} must be a real number, got "
                    f"{type(value).__name__} {value!r:.40}")


def _preview_ok(rho: np.ndarray, theta_far: np.ndarray) -> bool:
    # Written so that NaN fails too.
    return bool(np.all(np.abs(rho) <= PREVIEW_LIMITS["rho"])
                and np.all(np.abs(theta_far) <= PREVIEW_LIMITS["theta_far"]))


def osqp_settings(settings: MPCSettings) -> dict[str, float | int | bool]:
    """OSQP options of the controller (also what an embedded OSQP must be generated with):
    ``settings.qp.osqp`` as ``osqp.OSQP.setup`` keywords (see
    :class:`~mpc_share.mpc.OSQPOptions`)."""
    return settings.qp.osqp.to_osqp()


class TrackPreview:
    """Road ahead over the horizon: curvature and the far angle the driver will see.

    The values are taken at the middle of each prediction interval, at the arc lengths
    ``s + v·dt·(k + ½)``, ``k = 0 … N−1`` (the ZOH input that best represents the
    interval). The far angle follows ``settings.far_preview`` (see :class:`MPCSettings`).
    """

    def __init__(self, track: Track, vehicle: VehicleParams, settings: MPCSettings) -> None:
        self.track = track
        self.vehicle = vehicle
        self.settings = settings
        table = track.table
        self._s, self._rho = table["s"], table["curvature"]
        self._far_s, self._far_off, self._far = track.far_angle_table()
        self._ahead = settings.dt * (np.arange(settings.horizon) + 0.5)

    def tables(self) -> tuple[np.ndarray, ...]:
        """The look-up tables as contiguous float arrays, for a native preview:
        ``(s, rho, far_s, far_offset, far_angle, ahead)`` (m, 1/m, m, m, rad[s, offset],
        s: the prediction instants ``dt·(k + ½)``)."""
        return tuple(np.ascontiguousarray(a, dtype=float) for a in (
            self._s, self._rho, self._far_s, self._far_off, self._far, self._ahead))

    def __call__(self, s: float, v: float, y_cg: float,
                 theta_far: float) -> tuple[np.ndarray, np.ndarray]:
        """``(rho[N] [1/m], theta_far[N] [rad])`` from the vehicle at arc length ``s`` (m)."""
        s_pred = s + v * self._ahead
        rho = np.interp(s_pred, self._s, self._rho)
        mode = self.settings.far_preview
        if mode == "linear":
            return rho, linear_far_angle(rho, self.vehicle.as_dict())
        if mode == "held":
            return rho, np.full_like(rho, theta_far)
        return rho, self._far_angle(s_pred, y_cg)

    def _far_angle(self, s: np.ndarray, offset: float) -> np.ndarray:
        """Bilinear look-up of the tangent-point table (uniform grids) at ``(s, offset)``."""
        gs, go, tab = self._far_s, self._far_off, self._far
        fs = np.clip((s - gs[0]) / (gs[1] - gs[0]), 0, gs.size - 1 - 1e-9)
        fo = min(max((offset - go[0]) / (go[1] - go[0]), 0), go.size - 1 - 1e-9)
        i, j = fs.astype(int), int(fo)
        a, b = fs - i, fo - j
        return ((1 - a) * ((1 - b) * tab[i, j] + b * tab[i, j + 1])
                + a * ((1 - b) * tab[i + 1, j] + b * tab[i + 1, j + 1]))


@dataclass
class StepResult:
    """What one controller step did (also returned, flattened, as the log extras)."""

    gamma_a: float
    qp_status: int
    qp_iter: int
    fallback: int
    solve_us: float
    plan: np.ndarray = field(default_factory=lambda: np.zeros(0))

    def extras(self) -> dict[str, float]:
        """Log columns: ``qp_status, qp_iter, qp_solve_us, mpc_fallback``."""
        return {"qp_status": float(self.qp_status), "qp_iter": float(self.qp_iter),
                "qp_solve_us": self.solve_us, "mpc_fallback": float(self.fallback)}


# The C step's outputs (gamma_a, qp_status, qp_iter, fallback, step time, rebuilt) that
# are the log extras of StepResult.extras, in its order.
_EXTRA_NAMES = ("qp_status", "qp_iter", "qp_solve_us", "mpc_fallback")
_EXTRA_OUTS = [1, 2, 4, 3]


def _native_extras(outs: np.ndarray) -> tuple[tuple[str, ...], np.ndarray]:
    """The log extras (:meth:`StepResult.extras`) of C steps, one row of outputs each."""
    return _EXTRA_NAMES, outs[:, _EXTRA_OUTS]


def needs_new_model(v_model: float | None, v: float, settings: MPCSettings) -> bool:
    """Whether the QP matrices must be rebuilt for speed ``v`` (m/s).

    ``v_model`` is the (clipped) speed of the current matrices, ``None`` before the first
    step. The comparison is made in the discretised range ``v_min…v_max``: beyond it the
    model cannot change, so no rebuild happens at every step there.
    """
    if v_model is None:
        return True
    return abs(min(max(v, settings.v_min), settings.v_max) - v_model) > settings.speed_tolerance


class SharedControlMPC:
    """Shared-control MPC implementing the simulator's ``Assist`` protocol.

    Parameters
    ----------
    mode : {"partner", "disturbance"}
        The driver as a partner inside the prediction model, or as a predicted
        disturbance (docs/mpc.md).
    track : Track
        Road whose curvature (and tangent-point far angle) is previewed.
    vehicle : VehicleParams
        Vehicle parameters of the prediction model.
    driver : DriverParams
        Driver parameters of the prediction model (e.g. an identified driver).
    settings : MPCSettings, optional
        Defaults if ``None``.
    compiled : bool
        Evaluate the CasADi Functions as native code compiled with ``-O1`` (one
        compilation per vehicle/driver/settings, cached; then a faster step,
        docs/benchmarks.md) instead of CasADi's virtual machine (default); results agree
        to rounding.
    backend : {"python", "c"}
        Where a step runs: the Python step of this class (default), or the generated C
        step of :meth:`export_c` compiled once into the compiled-function cache (its key:
        the hash of the generated C, which holds the mode, settings, driver and vehicle
        parameters, horizon and precision) and called through :mod:`ctypes`, together
        with the road preview, in one foreign call. Each controller loads a
        private copy of the library (the C step keeps its state in static storage).
        Torques, statuses and fallbacks agree with the Python step within
        :data:`mpc_share.codegen.DOUBLE_TOLERANCE`; the log's ``qp_solve_us`` is then
        the time of the whole C step, and :attr:`last` has no ``plan``. Not for the
        adaptive mode (``ValueError``). Without a C compiler (or with
        ``MPC_SHARE_NO_COMPILE`` set) :class:`CBackendUnavailable` is raised.

    Attributes
    ----------
    period : float
        Control period, s (``settings.dt``).
    formulation : QPFormulation
        The QP (its Functions are what a C export needs).
    last : StepResult or None
        The result of the latest step.
    """

    def __init__(self, mode: str, *, track: Track, vehicle: VehicleParams,
                 driver: DriverParams, settings: MPCSettings | None = None,
                 compiled: bool = False, backend: str = "python") -> None:
        if backend not in BACKENDS:
            raise ValueError(f"backend must be one of {', '.join(BACKENDS)}, got {backend!r}")
        self.backend = backend
        # Why the Python step runs where the C step could have (set by build_assist).
        self.backend_note: str | None = None
        self._c = None
        self.settings = settings or MPCSettings()
        self.period = self.settings.dt
        self.track = track
        self.formulation: QPFormulation = self._build_formulation(mode, vehicle, driver)
        self.estimator = DriverStateEstimator(vehicle, driver)
        self.preview = TrackPreview(track, vehicle, self.settings)
        self.y_max = (lane_half_margin(track.lane_width, vehicle.width)
                      - self.settings.limits.lane_backoff)
        f = self.formulation
        wrap = (lambda fn: compile_function(fn, flags=("-O1",))) if compiled else (lambda fn: fn)
        self._model = Buffered(wrap(f.model))
        self._matrices = Buffered(wrap(f.qp_matrices))
        self._vectors = Buffered(wrap(f.qp_vectors))
        self._estimate = Buffered(wrap(self.estimator.function))
        self._estimate_init = Buffered(wrap(self.estimator.init_function))
        self._solver = make_solver(self.formulation, self.settings)
        self._c_key = (mode, vehicle, driver, self.settings)
        if backend == "c":
            self._c = self._load_c_step()
        self.reset()

    def use_c_step(self, *, compile: bool = True) -> bool:
        """Run the following steps in the generated C (``backend`` becomes ``"c"``).

        ``compile=False`` takes the C step only if it is already compiled in the cache.
        Returns whether the C step is in use; where it cannot run (no compiler, not
        compiled with ``compile=False``) the Python step stays. Call it before the first
        step or after :meth:`reset`.

        Raises
        ------
        ValueError
            The mode has no C step (adaptive).
        """
        try:
            self._c = self._load_c_step(compile=compile)
        except CBackendUnavailable:
            return False
        self.backend = "c"
        self.reset()
        return True

    def _load_c_step(self, *, compile: bool = True):
        """This controller's private instance of the compiled C step."""
        from mpc_share._modes import MPC_MODES
        from mpc_share.codegen import CStep, step_library

        if self.formulation.mode not in MPC_MODES:
            raise ValueError(f"the C backend covers the {' and '.join(MPC_MODES)} modes, not "
                             f"{self.formulation.mode!r}")
        key = self._c_key
        library = _c_libraries.get(key)
        if library is None or not library.is_file() or os.environ.get("MPC_SHARE_NO_COMPILE"):
            library = step_library(self, compile=compile)
            if library is None:
                raise CBackendUnavailable("the C backend needs a C compiler (none found, "
                                          "MPC_SHARE_NO_COMPILE set, or compiling failed)")
            _c_libraries[key] = library
        return CStep(library, self)

    @contextlib.contextmanager
    def python_step(self) -> Iterator[SharedControlMPC]:
        """Within the block, steps run in Python whatever the backend (the reference run
        of an export is the Python controller's). Reset the controller around it."""
        c, self._c = self._c, None
        try:
            yield self
        finally:
            self._c = c

    def _build_formulation(self, mode: str, vehicle: VehicleParams,
                           driver: DriverParams) -> QPFormulation:
        """The QP of ``mode`` (a subclass may build another one, same interface)."""
        return _shared_formulation(mode, vehicle, driver, self.settings)

    # -- export ------------------------------------------------------------------------
    def export_c(self, out_dir: str | Path, *, use_float: bool = False,
                 **options: Any) -> ExportInfo:
        """Write this controller's embeddable C solver into ``out_dir`` (docs/c-export.md).

        The export is of the controller as it was set up: its mode, QP, estimator and
        settings (the horizon included: ``MPCSettings(horizon=30)`` exports N = 30) and the
        lane width of its track. The recorded reference run that ``make check`` replays is
        run by this controller on its track, which is reset before and after.

        Parameters
        ----------
        out_dir : str or Path
            Folder to create (an earlier export in it is replaced; any other non-empty
            folder is refused; a failed export leaves nothing).
        use_float : bool
            Single precision (default double).
        **options
            The reference run and the progress report, as
            :func:`mpc_share.codegen.export_controller` takes them:
            ``reference_driver`` (the simulated driver; default the controller's driver
            model), ``reference_duration`` (s; default the whole track),
            ``reference_speed`` (m/s or ``(t, v)``; default a 10–30 m/s sweep),
            ``reference_dropouts``, ``reference_faults``, ``reference_clock_jump`` (the
            injected faults), ``progress`` (called with a message per phase) and
            ``cancelled`` (asked before each phase). Unknown names raise ``TypeError``.

        Returns
        -------
        ExportInfo
            What was written (folder, horizon, QP size, files, the reference run).

        Raises
        ------
        ValueError
            A bad folder or option, or a mode the C export does not cover (adaptive).
        """
        from mpc_share.codegen import export_controller

        return export_controller(self, out_dir, use_float=use_float, **options)

    def export_fmu(self, path: str | Path, *, use_float: bool = False,
                   **options: Any) -> FMUInfo:
        """Write this controller as an FMI 2.0 co-simulation FMU (docs/c-export.md).

        The C export of :meth:`export_c`, into a temporary folder, compiled and packed
        with the FMI interface into the ``.fmu`` file ``path`` (replaced atomically).

        Parameters
        ----------
        path : str or Path
            The ``.fmu`` file to write.
        use_float : bool
            Single precision (default double).
        **options
            The options of :meth:`export_c` (the reference run, progress, cancellation).

        Returns
        -------
        FMUInfo
            Path, GUID, variables (value reference order) and communication step, s.
        """
        import tempfile

        from mpc_share.codegen import controller_fmu

        with tempfile.TemporaryDirectory(prefix="mpc_share_export.") as folder:
            info = self.export_c(Path(folder) / "solver", use_float=use_float, **options)
            return controller_fmu(info.out_dir, path)

    # -- lifecycle ---------------------------------------------------------------------
    def reset(self) -> None:
        """Back to the state before the first step (solver set up again lazily)."""
        self.gamma_a = 0.0  # torque applied over the last period, N·m
        self.last: StepResult | None = None
        # The solver keeps its warm start (and OSQP its adapted rho and scaling): a reset
        # controller must not inherit them.
        self._solver.reset()
        if self._c is not None:
            self._c.reset()
        self._plan: np.ndarray | None = None  # torque plan of the last good QP, N·m
        self._plan_index = 0
        self._t_last: float | None = None  # time of the last accepted sample, s
        self._t_jump: float | None = None  # time of a sample rejected for its clock only, s
        self._est: np.ndarray | None = None
        self._v_model: float | None = None
        self._model_values = np.zeros(0)
        self._rho_preview = np.zeros(0)  # curvature previewed at the last step, 1/m

    @property
    def model_speed(self) -> float | None:
        """Speed of the current QP matrices, m/s (``None`` before the first step)."""
        return self._v_model

    @property
    def model_values(self) -> np.ndarray:
        """The current ``model`` vector (nonzeros of the discretised ``Ad, Bd``)."""
        if self._c is not None:  # the C step holds its own; this is the same Function's
            return (self._model_vector(self._v_model) if self._v_model is not None
                    else np.zeros(0))
        return self._model_values

    def set_speed(self, v: float) -> bool:
        """Re-discretise at ``v`` (m/s, clipped to ``v_min…v_max``) and update ``P``, ``A``.

        Called by :meth:`solve` when the speed moved more than ``speed_tolerance``; the
        first call sets OSQP up (DAQP is set up at the first solve). Returns ``False``
        (and forgets the model speed, so that the next step rebuilds) if the solver
        refused the new matrices.
        """
        st = self.settings
        v = min(max(v, st.v_min), st.v_max)
        self._model_values = self._model_vector(v)
        P_x, A_x = self._matrices(self._model_values)
        if not (np.all(np.isfinite(P_x)) and np.all(np.isfinite(A_x))):
            self._v_model = None
            return False
        if not self._solver.set_matrices(P_x, A_x):
            self._v_model = None
            return False
        self._v_model = v
        return True

    def _model_vector(self, v: float) -> np.ndarray:
        """The ``model`` vector at the (clipped) speed ``v``, m/s (a subclass may add
        more arguments of ``mpc_model``)."""
        return self._model(v)[0].copy()

    def _needs_model(self, v: float) -> bool:
        """Whether the QP matrices must be rebuilt before this step (speed ``v``, m/s)."""
        return needs_new_model(self._v_model, v, self.settings)

    def _update_state(self, meas: np.ndarray, h: float) -> np.ndarray:
        """Advance the estimator by ``h`` (s) to the accepted sample ``meas``; the DVR state."""
        est_next, x0 = self._estimate(self._est, meas, h)
        self._est = est_next.copy()
        return x0

    # -- Assist protocol -----------------------------------------------------------------
    def step(self, t: float, measurement: dict[str, float]) -> tuple[float, dict[str, float]]:
        """Assist torque (N·m) for this control instant and the log extras.

        ``measurement`` holds at least :data:`~mpc_share.mpc._estimator.MEASUREMENTS` and
        ``s`` (arc length, m). See :meth:`solve` for the details.

        A sample with a missing, non-finite or implausible value (:func:`check_sample`)
        or a time stamp that does not advance by ``0 < h ≤ MAX_SAMPLE_GAP`` is rejected:
        ``qp_status = NO_QP`` and the fallback torque (a value of ``None`` is a missing
        one).

        Raises
        ------
        TypeError
            ``t`` or a measurement is not a real number (text such as ``"20"``, a complex
            number, an array, a bool; ``t`` ``None``), or ``measurement`` is no mapping:
            a fault of the calling program, not of the sensors.
        """
        result = self.solve(t, measurement)
        return result.gamma_a, result.extras()

    def solve(self, t: float, measurement: dict[str, float]) -> StepResult:
        """One MPC step: validate, estimate, update the QP, solve, apply limits or fall back."""
        t = _real_scalar("t", t)
        if type(measurement) is not dict and not isinstance(measurement, Mapping):
            raise TypeError("SharedControlMPC: measurement must be a mapping of names to "
                            f"numbers, got {type(measurement).__name__}")
        values = list(map(measurement.get, _READ))
        if set(map(type, values)) != _FLOATS:  # the simulator's floats need no conversion
            values = [_real_scalar(name, value) for name, value in zip(_READ, values,
                                                                       strict=True)]
        s = values.pop()
        if self._c is not None:
            return self._solve_c(t, values, s)
        meas = np.array(values, dtype=float)
        # Rejected samples leave the estimator, the clock and the QP untouched.
        if check_sample(meas, s) is not None or not math.isfinite(t):
            return self._fallback(NO_QP, 0, 0.0)
        v = float(meas[_V])
        rho, theta_far = self.preview(s, v, float(meas[_Y_CG]), float(meas[_THETA_FAR]))
        if not _preview_ok(rho, theta_far):
            return self._fallback(NO_QP, 0, 0.0)
        h = self._clock(float(t))
        if h is None:
            return self._fallback(NO_QP, 0, 0.0)
        self._t_last, self._t_jump = float(t), None
        self._rho_preview = rho
        if self._est is None:
            self._est = self._estimate_init(meas)[0].copy()
        x0 = self._update_state(meas, h)
        if self._needs_model(v) and not self.set_speed(v):
            return self._fallback(QP_ERROR, 0, 0.0)
        q, l, u = self._vectors(x0, self.gamma_a, rho, theta_far, self.y_max,
                                self._model_values)
        # Infinite bounds clipped to the solvers' infinity (1e30 for both), then the
        # validation (l <= u) done here, plus finiteness, which neither solver checks: a
        # refused update must never leave the previous problem in place to be solved and
        # reported as solved.
        l, u = np.maximum(l, -OSQP_INFTY), np.minimum(u, OSQP_INFTY)
        if not (np.all(np.isfinite(q)) and np.all(np.isfinite(l)) and np.all(np.isfinite(u))
                and np.all(l <= u)):
            return self._fallback(QP_ERROR, 0, 0.0)
        result = self._solver.solve(q, l, u)
        if result is None:
            return self._fallback(QP_ERROR, 0, 0.0)
        status, iters, solve_us = result.status, result.iterations, result.solve_us
        if status != SOLVED or result.x is None:
            return self._fallback(status, iters, solve_us)
        plan = self.formulation.torque_plan(result.x)
        self._plan, self._plan_index = plan, 0
        gamma_a = self._limit(float(plan[0]))
        self.gamma_a = gamma_a
        self.last = StepResult(gamma_a, status, iters, FALLBACK["none"], solve_us, plan)
        return self.last

    def _solve_c(self, t: float, meas: list[float], s: float) -> StepResult:
        """:meth:`solve` by the compiled C step (the same validation, limits, fallback) of
        the sample ``meas`` (:data:`MEASUREMENTS` order) at arc length ``s`` (m)."""
        c = self._c
        if not c.computes_preview:
            c.rho[:], c.theta_far[:] = self.preview(s, meas[_V], meas[_Y_CG], meas[_THETA_FAR])
        gamma_a, status, iters, fallback, step_us, rebuilt = c.step(t, s, meas)
        if rebuilt:  # the C step re-discretised at this sample's (clipped) speed
            st, v = self.settings, meas[_V]
            self._v_model = None if status == QP_ERROR else min(max(v, st.v_min), st.v_max)
        self.gamma_a = gamma_a
        self.last = StepResult(gamma_a, int(status), int(iters), int(fallback), step_us,
                               _NO_PLAN)
        return self.last

    def native_step(self) -> NativeStep | None:
        """This controller's compiled C step as a function native code calls directly
        (the simulator's native loop), or ``None``: the Python step, a far preview the
        Python side computes (``far_preview = "linear"``), or a subclass whose step does
        more than the C step.

        The native caller fills the sample buffer as :meth:`solve` would (``t, s`` and
        the measurements), and hands the outputs back to ``commit`` and ``extras``: the
        controller's state and log are then those of the same steps through
        :meth:`step`.
        """
        c = self._c
        own = all(getattr(type(self), name) is getattr(SharedControlMPC, name)
                  for name in ("step", "solve", "_solve_c"))
        if c is None or not c.computes_preview or not own:
            return None
        return NativeStep(address=c.address, sample=c.sample, sample_names=("t", "s",
                                                                            *MEASUREMENTS),
                          rho=c.rho, far=c.theta_far, out=c.out, commit=self._commit_native,
                          extras=_native_extras, keep=(c,))

    def _commit_native(self, outs: np.ndarray, speeds: np.ndarray) -> None:
        """The state after the C steps whose outputs are ``outs`` (one row each, as
        :meth:`_solve_c` reads them) on samples of speeds ``speeds`` (m/s)."""
        rebuilt = np.flatnonzero(outs[:, 5])
        if rebuilt.size:  # the last re-discretisation sets the model speed
            j, st = int(rebuilt[-1]), self.settings
            self._v_model = None if outs[j, 1] == QP_ERROR else \
                min(max(float(speeds[j]), st.v_min), st.v_max)
        gamma_a, status, iters, fallback, step_us = (float(x) for x in outs[-1, :5])
        self.gamma_a = gamma_a
        self.last = StepResult(gamma_a, int(status), int(iters), int(fallback), step_us,
                               _NO_PLAN)

    def _clock(self, t: float) -> float | None:
        """Time since the last accepted sample (s) if the clock is plausible, else None.

        Accepted: ``0 < h ≤ MAX_SAMPLE_GAP``. A sample with plausible values that fails
        only the clock is remembered; when the next one follows it within the gap, the
        clock jumped for good and the controller resumes from it.
        """
        if self._t_last is None:
            return self.period
        h = t - self._t_last
        if 0.0 < h <= MAX_SAMPLE_GAP:
            return h
        if self._t_jump is not None and 0.0 < t - self._t_jump <= MAX_SAMPLE_GAP:
            return t - self._t_jump
        self._t_jump = t
        return None

    # -- limits and fallback -------------------------------------------------------------
    def _limit(self, target: float) -> float:
        """``target`` projected on the torque box and the rate box around the last torque."""
        st = self.settings
        step = min(max(target - self.gamma_a, -st.rate_step), st.rate_step)
        return min(max(self.gamma_a + step, -st.limits.gamma_a_max), st.limits.gamma_a_max)

    def _fallback(self, status: int, iters: int, solve_us: float) -> StepResult:
        """Next torque of the last good plan, else towards zero, within the limits."""
        self._plan_index += 1
        if self._plan is not None and self._plan_index < self._plan.size:
            target, kind = float(self._plan[self._plan_index]), FALLBACK["plan"]
        else:
            self._plan = None
            target, kind = 0.0, FALLBACK["zero"]
        self.gamma_a = self._limit(target)
        self.last = StepResult(self.gamma_a, status, iters, kind, solve_us)
        return self.last
