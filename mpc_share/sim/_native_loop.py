"""The assisted closed loop run in native code: sensors, controller step and integration.

An assisted run calls three native functions every control period — what the sensors
read (:data:`~mpc_share.sim._step.SimFunctions`'s ``perceive``), the controller's
compiled step and the integration of the period's log samples — and Python between them
costs more than the controller step itself. When the controller offers its step as a
native function (:class:`NativeStep`, the generated C step of
:class:`~mpc_share.mpc.SharedControlMPC`) and the simulator's functions are compiled, a
small hand-written C loop makes the same calls on the same buffers for a run of regular
control periods, and hands back to Python at everything else: a period that needs the
track window moved or ends at a distraction's start, a progress report or a batch of log
rows due, the end of the run, a check that failed (Python then raises exactly as it would
have). The numbers are those of the Python loop to the last bit: the same functions
called on the same values in the same order.
"""

from __future__ import annotations

import ctypes
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from mpc_share._compiled import NATIVE_FLAGS, compiled_c_library

__all__ = ["NativeStep", "NativeLoop", "native_loop_library", "OUT_WIDTH"]

# Values a controller's native step writes per call: ``gamma_a`` (N·m) first, then
# whatever its ``commit`` and ``extras`` read (at most this many in all).
OUT_WIDTH = 8
# Where a sample value comes from, besides an index into the state row followed by the
# perceived signals.
FROM_T, FROM_V = -1, -2

# Why the loop handed back (status codes of the C function).
ALL_DONE, NEEDS_PYTHON, CHECK_FAILED, REACHED_END, NATIVE_ERROR = range(5)


@dataclass
class NativeStep:
    """A controller step that native code can call directly.

    Attributes
    ----------
    address : int
        Address of ``void step(const double *sample, double *rho, double *far,
        double *out)``: one control step on ``sample``, writing ``out``.
    sample : numpy.ndarray
        The sample buffer, one value per name of ``sample_names``.
    sample_names : tuple of str
        What each slot of ``sample`` holds: ``t`` (s) or a measurement of the
        :class:`~mpc_share.sim.Assist` protocol.
    rho, far : numpy.ndarray
        The step's other buffers (passed through).
    out : numpy.ndarray
        The step's output buffer: ``out[0]`` is the assist torque (N·m).
    commit : callable
        ``commit(outs, speeds)`` after a run of native steps: ``outs`` one row of ``out``
        per step (in order), ``speeds`` the sample speeds (m/s); brings the controller
        to the state the same steps through its Python ``step`` would have left.
    extras : callable
        ``extras(outs) -> (names, values)``: the log extras of those steps, ``values``
        one row per step (what its ``step`` returns as the dict).
    """

    address: int
    sample: np.ndarray
    sample_names: tuple[str, ...]
    rho: np.ndarray
    far: np.ndarray
    out: np.ndarray
    commit: Callable[[np.ndarray, np.ndarray], None]
    extras: Callable[[np.ndarray], tuple[tuple[str, ...], np.ndarray]]
    keep: tuple = field(default=(), repr=False)  # what the addresses point into


SOURCE = r"""
#include <math.h>
#include <string.h>

typedef long long casadi_int;
typedef int (*casadi_fn)(const double **arg, double **res, casadi_int *iw, double *w,
                         int mem);
typedef void (*step_fn)(const double *sample, double *rho, double *far, double *out);

typedef struct {
  casadi_fn fn;
  const double **arg;
  double **res;
  casadi_int *iw;
  double *w;
  int samples;
} native_call;

typedef struct {
  native_call perceive;
  native_call integrate[3]; /* by samples per call, increasing */
  step_fn step;
  double *sample, *rho, *far, *out;
  int n_sample;
  const int *sample_from; /* -1: t, -2: v, else an index into state row ++ signals */
  double *Z, *S, *inputs, *signals, *line, *line_out, *outs;
  const double *t, *travelled;
  int nz, ns, ni, n_line, n_out;
  int slot_s, slot_v, slot_gamma_a, signal_s, signal_y;
  int period;
  double s_placed, s_keep, s_first, s_last, s_end, off_road, divergence;
} loop;

static int inside(double x, double lo, double hi) { return x >= lo && x <= hi; }

/* Periods a0, a0 + period, ... (n of them); returns how many were run, *why the status. */
int mpc_share_native_periods(loop *L, int a0, int n, int *why) {
  int p, j, k;
  for (p = 0; p < n; p++) {
    int a = a0 + p * L->period, b = a + L->period;
    double *z = L->Z + (long)a * L->nz, *zb, gamma_a;
    double s_here = z[L->slot_s];
    /* The window must serve the period as it is (else Python moves it). */
    if (!(L->s_placed <= s_here && s_here <= L->s_keep)) { *why = 1; return p; }
    if (isfinite(L->s_last)
        && !(L->travelled[b] <= L->travelled[a] + 0.5 * (L->s_last - s_here))) {
      *why = 1;
      return p;
    }
    L->perceive.arg[0] = z;
    L->perceive.arg[1] = L->inputs + (long)a * L->ni + L->slot_v;
    L->perceive.res[0] = L->signals;
    if (L->perceive.fn(L->perceive.arg, L->perceive.res, L->perceive.iw, L->perceive.w, 0)) {
      *why = 4;
      return p;
    }
    for (j = 0; j < L->n_sample; j++) {
      int from = L->sample_from[j];
      L->sample[j] = from == -1 ? L->t[a]
                   : from == -2 ? L->inputs[(long)a * L->ni + L->slot_v]
                   : from < L->nz ? z[from] : L->signals[from - L->nz];
    }
    L->step(L->sample, L->rho, L->far, L->out);
    gamma_a = L->out[0];
    memcpy(L->outs + (long)p * L->n_out, L->out, L->n_out * sizeof(double));
    for (k = a; k < b; k++) L->inputs[(long)k * L->ni + L->slot_gamma_a] = gamma_a;
    k = a;
    while (k < b) {
      native_call *c = &L->integrate[2];
      while (c->samples > b - k) c--;
      c->arg[0] = L->Z + (long)k * L->nz;
      c->arg[1] = L->line;
      c->arg[2] = L->inputs + (long)k * L->ni;
      c->res[0] = L->Z + (long)(k + 1) * L->nz;
      c->res[1] = L->line_out;
      c->res[2] = L->S + (long)k * L->ns;
      if (c->fn(c->arg, c->res, c->iw, c->w, 0)) { *why = 4; return p + 1; }
      memcpy(L->line, L->line_out, L->n_line * sizeof(double));
      k += c->samples;
    }
    for (k = a; k < b; k++) {
      const double *row = L->S + (long)k * L->ns;
      if (!inside(row[L->signal_s], L->s_first, L->s_last)
          || !inside(row[L->signal_y], -L->off_road, L->off_road)) {
        *why = 2;
        return p + 1;
      }
    }
    zb = L->Z + (long)b * L->nz;
    for (j = 0; j < L->nz; j++) {
      if (!inside(zb[j], -L->divergence, L->divergence)) { *why = 2; return p + 1; }
    }
    if (zb[L->slot_s] >= L->s_end) { *why = 3; return p + 1; }
  }
  *why = 0;
  return n;
}
"""


class _NativeCall(ctypes.Structure):
    _fields_ = [("fn", ctypes.c_void_p), ("arg", ctypes.c_void_p), ("res", ctypes.c_void_p),
                ("iw", ctypes.c_void_p), ("w", ctypes.c_void_p), ("samples", ctypes.c_int)]


_DOUBLE_POINTERS = ("sample", "rho", "far", "out")
_ARRAYS = ("Z", "S", "inputs", "signals", "line", "line_out", "outs")
_INTS = ("nz", "ns", "ni", "n_line", "n_out", "slot_s", "slot_v", "slot_gamma_a", "signal_s",
         "signal_y", "period")
_WINDOW = ("s_placed", "s_keep", "s_first", "s_last")


class _Loop(ctypes.Structure):
    _fields_ = [("perceive", _NativeCall), ("integrate", _NativeCall * 3),
                ("step", ctypes.c_void_p),
                *((name, ctypes.c_void_p) for name in _DOUBLE_POINTERS),
                ("n_sample", ctypes.c_int), ("sample_from", ctypes.c_void_p),
                *((name, ctypes.c_void_p) for name in _ARRAYS),
                ("t", ctypes.c_void_p), ("travelled", ctypes.c_void_p),
                *((name, ctypes.c_int) for name in _INTS),
                *((name, ctypes.c_double) for name in (*_WINDOW, "s_end", "off_road",
                                                       "divergence"))]


def native_loop_library() -> ctypes.CDLL | None:
    """The compiled loop (cached), or ``None`` where nothing can be compiled."""
    global _library
    if _library is None:
        path = compiled_c_library("sim_native_loop", SOURCE, NATIVE_FLAGS)
        if path is None:
            return None
        library = ctypes.CDLL(str(path))
        library.mpc_share_native_periods.argtypes = [
            ctypes.POINTER(_Loop), ctypes.c_int, ctypes.c_int, ctypes.POINTER(ctypes.c_int)]
        library.mpc_share_native_periods.restype = ctypes.c_int
        _library = library
    return _library


_library: ctypes.CDLL | None = None


class _Call:
    """One compiled CasADi function called from the loop: its symbol and work arrays."""

    def __init__(self, function, library: Path, fixed: dict[int, np.ndarray], samples: int):
        image = ctypes.CDLL(str(library))  # the image CasADi loaded already
        self.address = ctypes.cast(getattr(image, function.name()), ctypes.c_void_p).value
        self.arg = (ctypes.c_void_p * max(function.sz_arg(), 1))()
        self.res = (ctypes.c_void_p * max(function.sz_res(), 1))()
        self.iw = np.zeros(max(function.sz_iw(), 1), dtype=np.int64)
        self.w = np.zeros(max(function.sz_w(), 1))
        self.fixed = fixed
        self.samples = samples
        for i, array in fixed.items():
            self.arg[i] = array.ctypes.data

    def fill(self, call: _NativeCall) -> None:
        call.fn, call.samples = self.address, self.samples
        call.arg = ctypes.cast(self.arg, ctypes.c_void_p).value
        call.res = ctypes.cast(self.res, ctypes.c_void_p).value
        call.iw, call.w = self.iw.ctypes.data, self.w.ctypes.data

    def point_geometry(self, first: int, window: tuple[np.ndarray, ...]) -> None:
        for i, array in enumerate(window):
            self.arg[first + i] = array.ctypes.data


class NativeLoop:
    """The native loop over one run's buffers (built by the simulator, which keeps the
    arrays it is given alive and unmoved for the run).

    Parameters
    ----------
    runner : the simulator's runner (its functions' libraries, parameters, delay line
        and track window).
    native : the controller's step.
    arrays : ``Z, S, inputs, t, travelled`` of the run (C-contiguous float64).
    slots : the state, input and signal slots the loop reads (see :data:`_INTS`).
    limits : ``s_end, off_road, divergence``.
    picks : where each sample value comes from (:data:`FROM_T`, :data:`FROM_V` or an
        index into the state row followed by the signals).
    regular : for each chunk of the run (by index), whether the loop may run it: a
        whole control period that starts no event Python handles.
    most : the most periods one call runs.
    """

    def __init__(self, library: ctypes.CDLL, runner, native: NativeStep, arrays: dict,
                 slots: dict[str, int], limits: dict[str, float], picks: list[int],
                 regular: np.ndarray, most: int = 256):
        self._run = library.mpc_share_native_periods
        self.step = native
        for name, array in arrays.items():
            if array.dtype != np.float64 or not array.flags.c_contiguous:
                raise ValueError(f"the native loop needs {name} as C-contiguous float64")
        self.regular = np.asarray(regular, dtype=bool)
        # For each chunk, the first chunk from it on that is not regular.
        irregular = np.flatnonzero(~self.regular)
        following = np.searchsorted(irregular, np.arange(self.regular.size))
        self._next_irregular = np.append(irregular, self.regular.size)[following]
        loop = _Loop()
        functions, libraries = runner.functions, runner.functions.libraries
        p_v, p_d, p_h, far_tc = runner.parameters
        self._perceive = _Call(functions.perceive, libraries["perceive"],
                               {2: p_v, 3: p_h, 4: far_tc}, 0)
        fixed = {3: p_v, 4: p_d, 5: p_h, 6: far_tc}
        self._integrate = [_Call(getattr(functions, name), libraries[name], fixed, samples)
                           for name, samples in runner.integration_calls]
        self._perceive.fill(loop.perceive)
        for i, call in enumerate(self._integrate):
            call.fill(loop.integrate[i])
        loop.step = native.address
        for name in _DOUBLE_POINTERS:
            setattr(loop, name, getattr(native, name).ctypes.data)
        self._sample_from = np.asarray(picks, dtype=np.int32)
        loop.n_sample, loop.sample_from = len(picks), self._sample_from.ctypes.data
        self.outs = np.zeros((most, native.out.size))
        self._signals = np.zeros(runner.n_signals)
        self._keep = (arrays, runner)
        for name, array in (*arrays.items(), ("signals", self._signals),
                            ("line", runner.line), ("line_out", runner.line_out),
                            ("outs", self.outs)):
            setattr(loop, name, array.ctypes.data)
        for name, value in slots.items():
            setattr(loop, name, int(value))
        loop.n_out, loop.n_line = native.out.size, runner.line.size
        for name, value in limits.items():
            setattr(loop, name, float(value))
        self._loop, self._pointer = loop, ctypes.pointer(loop)
        self._why = ctypes.c_int(0)
        self._window_version = -1
        self.runner = runner
        self.most = most

    def periods_from(self, chunk: int) -> int:
        """How many regular chunks follow from ``chunk`` on (itself included)."""
        return int(self._next_irregular[chunk]) - chunk

    def run(self, a: int, n: int) -> tuple[int, int]:
        """Up to ``n`` (≤ ``most``) regular periods from sample ``a``: how many ran and
        why the loop stopped (``ALL_DONE``, ``NEEDS_PYTHON`` — that period not started —,
        ``CHECK_FAILED``, ``REACHED_END`` or ``NATIVE_ERROR``, the last period run).
        ``outs[:ran]`` holds each step's output (the caller commits them)."""
        runner, loop = self.runner, self._loop
        if runner.window_version == 0:  # no window placed yet: Python places it
            return 0, NEEDS_PYTHON
        if runner.window_version != self._window_version:
            self._window_version = runner.window_version
            self._perceive.point_geometry(5, runner.window)
            for call in self._integrate:
                call.point_geometry(7, runner.window)
            loop.s_placed, loop.s_keep, loop.s_first, loop.s_last = runner.window_span
        ran = self._run(self._pointer, a, min(n, self.most), ctypes.byref(self._why))
        return ran, self._why.value
