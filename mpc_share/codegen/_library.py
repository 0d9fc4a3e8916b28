"""The generated C step as a shared library the Python controller calls (``backend="c"``).

:func:`step_library` writes the sources of ``mpc_share_step()`` for a controller (the same
files :func:`~mpc_share.codegen.export_controller` ships), adds :data:`GLUE_SOURCE` (the
road preview of :class:`~mpc_share.mpc.TrackPreview` and the call of the step, so that one
controller step is one foreign call), and compiles them into the package's
compiled-function cache. The cache key is the hash of every generated source and of the
flags: the mode, settings, driver and vehicle parameters, horizon and precision all end up
in the generated C, so a change of any of them compiles a new library, and nothing else
does (the track is not compiled in: its tables are handed over at run time).

The step keeps its state in static storage, one controller per loaded image. A
:class:`CStep` therefore loads a private copy of the cached library (a new file, so the
dynamic loader maps a new image with its own statics, linked ``-Bsymbolic`` so that it
calls only its own functions); the images of controllers that were garbage-collected are
reset and reused by the next controller of the same library instead of loading more.
"""

from __future__ import annotations

import ctypes
import functools
import hashlib
import os
import shutil
import struct
import tempfile
import threading
import weakref
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from mpc_share._compiled import build_library, c_compiler, cache_dir, trusted_library
from mpc_share.codegen._export import write_step_sources
from mpc_share.mpc import MEASUREMENTS

if TYPE_CHECKING:
    from mpc_share.mpc import SharedControlMPC

__all__ = ["GLUE_SOURCE", "LIBRARY_FLAGS", "CStep", "step_library"]

# -O2 as the exported Makefile; no contraction into fused multiply-adds, so that the
# arithmetic stays that of the Python controller (as `make check` requires).
LIBRARY_FLAGS = ("-O2", "-fPIC", "-shared", "-ffp-contract=off", "-Wl,-Bsymbolic")

# Far-angle preview modes of the glue (settings.far_preview): the tangent-point table, the
# measured angle held, or both previews computed by the caller ("linear").
_FAR_MODES = {"tangent": 0, "held": 1, "linear": 2}

GLUE_SOURCE = r"""
/* One controller step for the Python controller's C backend: the road preview of
 * mpc_share.mpc.TrackPreview (same arithmetic: np.interp of the curvature, bilinear
 * look-up of the tangent-point table), then mpc_share_step(). */
#include <math.h>
#include <string.h>
#include <time.h>

#include "mpc_share_step.h"

_Static_assert(sizeof(mpc_share_measurement) == (1 + MPC_SHARE_N_MEAS) * sizeof(double),
               "the measurement struct is t followed by the measurements, all double");

static int tab_n, far_ns, far_no, far_mode, hint;
static const double *tab_s, *tab_rho, *far_tab, *ahead;
static double far_s0, far_ds, far_o0, far_do;

void mpc_share_py_tables(int n, const double *s, const double *rho, int ns, int no,
                         double s0, double ds, double o0, double d_o, const double *far,
                         const double *ahead_, int mode) {
  tab_n = n; tab_s = s; tab_rho = rho;
  far_ns = ns; far_no = no; far_s0 = s0; far_ds = ds; far_o0 = o0; far_do = d_o;
  far_tab = far; ahead = ahead_; far_mode = mode; hint = 0;
}

/* np.interp(x, tab_s, tab_rho), with its rules at and beyond the ends. */
static double interp(double x) {
  int j = hint, lo, hi;
  if (isnan(x)) return x;
  if (x < tab_s[0]) return tab_rho[0];
  if (x > tab_s[tab_n - 1]) return tab_rho[tab_n - 1];
  if (!(j >= 0 && j < tab_n - 1 && tab_s[j] <= x && x < tab_s[j + 1])) {
    lo = 0; hi = tab_n - 1;  /* tab_s[lo] <= x < tab_s[hi] unless x is the last point */
    if (x == tab_s[hi]) return tab_rho[hi];
    while (hi - lo > 1) {
      int mid = lo + (hi - lo) / 2;
      if (tab_s[mid] <= x) lo = mid; else hi = mid;
    }
    j = lo;
  }
  hint = j;
  if (tab_s[j] == x) return tab_rho[j];
  {
    double slope = (tab_rho[j + 1] - tab_rho[j]) / (tab_s[j + 1] - tab_s[j]);
    double r = slope * (x - tab_s[j]) + tab_rho[j];
    if (isnan(r)) {
      r = slope * (x - tab_s[j + 1]) + tab_rho[j + 1];
      if (isnan(r) && tab_rho[j] == tab_rho[j + 1]) r = tab_rho[j];
    }
    return r;
  }
}

static double clampd(double x, double lo, double hi) {
  return x < lo ? lo : (x > hi ? hi : x);
}

/* TrackPreview._far_angle at arc length s and lateral offset (y_cg). */
static double far_angle(double s, double offset) {
  double fs = clampd((s - far_s0) / far_ds, 0, (double)(far_ns - 1) - 1e-9);
  double fo = clampd((offset - far_o0) / far_do, 0, (double)(far_no - 1) - 1e-9);
  int i = (int)fs, j = (int)fo;
  double a = fs - i, b = fo - j;
  const double *r0 = far_tab + (long)i * far_no, *r1 = r0 + far_no;
  return (1 - a) * ((1 - b) * r0[j] + b * r0[j + 1]) + a * ((1 - b) * r1[j] + b * r1[j + 1]);
}

/* sample: t, s, then the measurements (MEASUREMENTS order). rho, far: the preview (in,
 * for the "linear" far preview; else written here). out: gamma_a, qp_status, qp_iter,
 * fallback, step time in us, matrices_updated. */
void mpc_share_py_step(const double *sample, double *rho, double *far, double *out) {
  mpc_share_measurement m;
  mpc_share_status status;
  struct timespec t0, t1;
  double gamma_a = 0.0, s = sample[1], v = sample[2], y_cg = 0.0, theta_far = 0.0;
  int k, ok;
  m.t = sample[0];
  memcpy((double *)&m + 1, sample + 2, MPC_SHARE_N_MEAS * sizeof(double));
  y_cg = sample[2 + Y_CG_SLOT];
  theta_far = sample[2 + THETA_FAR_SLOT];
  clock_gettime(CLOCK_MONOTONIC, &t0);
  /* An implausible s or speed (which the step rejects) must not index the tables. */
  ok = isfinite(s) && isfinite(v) && isfinite(y_cg);
  if (far_mode != 2 || !ok) {
    for (k = 0; k < MPC_SHARE_HORIZON; k++) {
      double sp = s + v * ahead[k];
      rho[k] = ok ? interp(sp) : NAN;
      far[k] = !ok ? NAN : (far_mode == 1 ? theta_far : far_angle(sp, y_cg));
    }
  }
  mpc_share_step(&m, rho, far, &gamma_a, &status);
  clock_gettime(CLOCK_MONOTONIC, &t1);
  out[0] = gamma_a;
  out[1] = status.qp_status;
  out[2] = status.qp_iter;
  out[3] = status.fallback;
  out[4] = 1e6 * (double)(t1.tv_sec - t0.tv_sec) + 1e-3 * (double)(t1.tv_nsec - t0.tv_nsec);
  out[5] = status.matrices_updated;
}
"""


def _glue() -> str:
    slots = (f"#define Y_CG_SLOT {MEASUREMENTS.index('y_cg')}\n"
             f"#define THETA_FAR_SLOT {MEASUREMENTS.index('theta_far')}\n")
    return slots + GLUE_SOURCE


def step_library(controller: SharedControlMPC, *, use_float: bool = False,
                 compile: bool = True) -> Path | None:
    """The cached shared library of ``controller``'s C step, compiled if needed.

    Parameters
    ----------
    controller : a ``partner`` or ``disturbance`` controller (its mode, QP, estimator and
        settings are what is compiled).
    use_float : single precision.
    compile : compile the library when the cache does not have it (default); ``False``
        only looks it up.

    Returns
    -------
    Path or None
        The library in the cache, or ``None`` without a C compiler, with
        ``MPC_SHARE_NO_COMPILE`` set, when compiling failed, or (``compile=False``) when
        it is not in the cache.

    Raises
    ------
    ValueError
        A controller of a mode the C export does not cover (adaptive).
    """
    from mpc_share._modes import MPC_MODES

    mode = controller.formulation.mode
    if mode not in MPC_MODES:
        raise ValueError(f"the C step covers the {' and '.join(MPC_MODES)} modes, not {mode!r}")
    compiler = c_compiler()
    if compiler is None or os.environ.get("MPC_SHARE_NO_COMPILE"):
        return None
    st = controller.settings
    with tempfile.TemporaryDirectory(prefix="mpc_share_cstep.") as tmp:
        folder = Path(tmp)
        # The lane width is set at run time (mpc_share_set_lane_width): a fixed value here
        # keeps the library independent of the track.
        write_step_sources(controller, folder, use_float=use_float,
                           osqp_speed=0.5 * (st.v_min + st.v_max), lane_width=3.5)
        (folder / "mpc_share_py_step.c").write_text(_glue())
        units = [*sorted(str(p.relative_to(folder)) for p in (folder / "wrap").glob("*.c")),
                 "mpc_share_step.c", "mpc_share_py_step.c"]
        daqp = st.qp.solver == "daqp"
        if daqp:
            units.append("mpc_share_daqp_arena.c")
            includes = ["-Idaqp/include", *(["-DDAQP_SINGLE_PRECISION"] if use_float else [])]
        else:
            includes = ["-Iosqp", "-Iosqp/inc/public", "-Iosqp/inc/private"]
        command = [*LIBRARY_FLAGS, "-I.", "-Icasadi", *includes]
        digest = hashlib.sha256(" ".join(command).encode())
        for path in sorted(p for p in folder.rglob("*") if p.is_file()):
            digest.update(str(path.relative_to(folder)).encode() + b"\0" + path.read_bytes())
        library = cache_dir() / f"mpc_share_step_{digest.hexdigest()[:20]}.so"
        if trusted_library(library):
            return library
        if not compile or not build_library(library, [*command, *units], "the C step",
                             f"compiling the C step ({mode}, N = {st.horizon}, {compiler} "
                             "-O2; cached for later runs)", cwd=folder):
            return None
    return library


# Loaded images no controller uses any more, by library path (see the module docstring).
_free_images: dict[str, list[ctypes.CDLL]] = {}
_images_lock = threading.Lock()


def _load_private(library: Path) -> ctypes.CDLL:
    """A loaded image of ``library`` no live controller uses (a reused or a new one)."""
    with _images_lock:
        free = _free_images.get(str(library))
        if free:
            return free.pop()
    folder = tempfile.mkdtemp(prefix="mpc_share_cstep_")
    copy = Path(folder) / library.name
    try:
        shutil.copyfile(library, copy)
        image = ctypes.CDLL(str(copy))
    finally:  # the mapping stays valid once the file is gone
        shutil.rmtree(folder, ignore_errors=True)
    return image


def _release(library: str, image: ctypes.CDLL) -> None:
    with _images_lock:
        _free_images.setdefault(library, []).append(image)


class CStep:
    """One controller's private instance of the compiled C step.

    Parameters
    ----------
    library : the cached library (:func:`step_library`).
    controller : the controller it steps for (its track's tables, lane width and
        ``settings.far_preview`` are handed to the C side; kept alive by this object).

    Raises
    ------
    ValueError
        The track's lane leaves no room for the lane constraint.
    """

    def __init__(self, library: Path, controller: SharedControlMPC) -> None:
        image = _load_private(library)
        self._image = image
        weakref.finalize(self, _release, str(library), image)
        st, preview = controller.settings, controller.preview
        tables = preview.tables()
        self._keep = tables  # the C side points into these arrays
        s, rho, far_s, far_off, far, ahead = tables
        image.mpc_share_reset()
        image.mpc_share_py_tables.argtypes = [
            ctypes.c_int, ctypes.c_void_p, ctypes.c_void_p, ctypes.c_int, ctypes.c_int,
            ctypes.c_double, ctypes.c_double, ctypes.c_double, ctypes.c_double,
            ctypes.c_void_p, ctypes.c_void_p, ctypes.c_int]
        image.mpc_share_py_tables(
            s.size, s.ctypes.data, rho.ctypes.data, far_s.size, far_off.size,
            float(far_s[0]), float(far_s[1] - far_s[0]), float(far_off[0]),
            float(far_off[1] - far_off[0]), far.ctypes.data, ahead.ctypes.data,
            _FAR_MODES[st.far_preview])
        image.mpc_share_set_lane_width.argtypes = [ctypes.c_double]
        if image.mpc_share_set_lane_width(float(controller.track.lane_width)) != 0:
            raise ValueError(f"lane width {controller.track.lane_width:g} m leaves no room "
                             "for the lane constraint")
        self.sample = np.zeros(2 + len(MEASUREMENTS))
        self.rho = np.zeros(st.horizon)
        self.theta_far = np.zeros(st.horizon)
        self.out = np.zeros(6)
        self.computes_preview = st.far_preview != "linear"
        step = image.mpc_share_py_step
        step.argtypes = [ctypes.c_void_p] * 4
        step.restype = None
        # The step's address, for native code that calls it on the buffers itself.
        self.address = ctypes.cast(step, ctypes.c_void_p).value
        self._call = functools.partial(
            step, self.sample.ctypes.data, self.rho.ctypes.data, self.theta_far.ctypes.data,
            self.out.ctypes.data)
        self._sample = struct.Struct(f"{self.sample.size}d")
        self._out = struct.Struct(f"{self.out.size}d")

    def reset(self) -> None:
        """Forget all state of the C step (``mpc_share_reset``)."""
        self._image.mpc_share_reset()

    def __call__(self) -> np.ndarray:
        """Step on :attr:`sample` (and the preview in :attr:`rho`, :attr:`theta_far` when
        the caller computes it); returns :attr:`out`."""
        self._call()
        return self.out

    def step(self, t: float, s: float, measurements: Sequence[float]) -> tuple[float, ...]:
        """Step on the sample at time ``t`` (s) and arc length ``s`` (m) with
        ``measurements`` (``MEASUREMENTS`` order, SI), written into :attr:`sample` (and on
        the preview in :attr:`rho`, :attr:`theta_far` when the caller computes it).

        Returns
        -------
        tuple of float
            :attr:`out`: ``gamma_a`` (N·m), ``qp_status``, ``qp_iter``, ``fallback``, the
            step time (us), ``matrices_updated``.
        """
        self._sample.pack_into(self.sample, 0, t, s, *measurements)
        self._call()
        return self._out.unpack_from(self.out)
