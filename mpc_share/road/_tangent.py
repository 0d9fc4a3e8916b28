"""The tangent-point far-angle table of a track, computed by a small native kernel.

``Track._tangent_angles`` states the definition (docs/model.md) in numpy: for every arc
length and lateral offset, the extreme bearing of the inside lane edge over 240 points
ahead — hundreds of millions of bearings for a 20 km track, tens of seconds. This module
computes the same table in C, compiled once for every track (the kernel holds no
geometry; it is cached like the simulator's step, :mod:`mpc_share._compiled`):

- only the inside edge can give a non-zero angle (the side the road turns to within the
  window), and none on a straight;
- the edge ahead turns one way only within the window (the window ends where the road
  curves the other way), so the bearing seen from the vehicle falls to the tangent point
  and rises after it: its extreme is found by descending from the previous row's tangent
  point (a few bearings; the window's two ends confirm it), else among every 8th point
  refined around the best (45 bearings instead of 240);
- bearings are compared as pseudo-angles (monotone in the angle, no ``atan2``); the
  angle of the winning point is computed like the definition's.

The tests compare it with the numpy definition on the built-in tracks and on random ones.
"""

from __future__ import annotations

import ctypes
import math

import numpy as np

__all__ = ["tangent_table", "KERNEL_SOURCE"]

KERNEL_SOURCE = r"""
#include <math.h>

/* Pseudo-angle of (c, d) = (cos-like, sin-like): monotone in atan2(d, c) over (-pi, pi]. */
static double pseudo(double c, double d) {
    double p = d / (fabs(c) + fabs(d) + 1e-300);
    if (c < 0) p = (d >= 0) ? 2.0 - p : -2.0 - p;
    return p;
}

/* Far angle table angle[j * n_off + o]: row j at centre-grid point j * ratio of the edge
   grid; edge grid point m at arc length m * step (clipped), `beyond` marks m past the
   end. side arrays: index 0 left (+1), 1 right (-1). */
void far_table(long n_rows, long ratio, long n_ahead, long coarse,
               const double *cx, const double *cy, const double *ch, const double *eh,
               const double *ek, const double *beyond,
               const double *lx, const double *ly, const double *rx, const double *ry,
               long n_off, const double *offsets, long *previous, double *angle) {
    for (long i = 0; i < 2 * n_off; ++i) previous[i] = -1;
    for (long j = 0; j < n_rows; ++j) {
        long base = j * ratio;
        double h0 = ch[base], c0 = cos(h0), s0 = sin(h0);
        for (long o = 0; o < n_off; ++o) angle[j * n_off + o] = 0.0;
        for (int side = 0; side < 2; ++side) {
            double sign = side == 0 ? 1.0 : -1.0;
            const double *ex = side == 0 ? lx : rx, *ey = side == 0 ? ly : ry;
            long first = n_ahead;
            for (long i = 0; i < n_ahead; ++i) {
                long m = base + 1 + i;
                if (sign * ek[m] < -1e-9 || beyond[m] > 0.5) { first = i; break; }
            }
            double h_stop = first > 0 ? eh[base + first] : h0;
            double turn = h_stop - h0;
            /* The other side's extreme drops out of max(left, 0) + min(right, 0). */
            if (sign * turn <= 0.0 || first == 0) {
                for (long o = 0; o < n_off; ++o) previous[side * n_off + o] = -1;
                continue;
            }
            for (long o = 0; o < n_off; ++o) {
                double px = cx[base] - offsets[o] * s0, py = cy[base] + offsets[o] * c0;
#define PSEUDO(i) (sign * pseudo((ex[base + 1 + (i)] - px) * c0 + (ey[base + 1 + (i)] - py) * s0, \
                                 (ey[base + 1 + (i)] - py) * c0 - (ex[base + 1 + (i)] - px) * s0))
                long best = -1;
                double best_p = INFINITY;
                long *start = &previous[side * n_off + o];
                if (*start >= 0) {
                    /* Warm start: the previous row's tangent point, one row further on.
                       Descend to the local minimum; unimodal, it is the minimum, which the
                       window's ends confirm (else the full search below). */
                    long i = *start - ratio;
                    if (i < 0) i = 0;
                    if (i > first - 1) i = first - 1;
                    double p = PSEUDO(i);
                    for (;;) {
                        double left = i > 0 ? PSEUDO(i - 1) : INFINITY;
                        double right = i < first - 1 ? PSEUDO(i + 1) : INFINITY;
                        if (left < p && left <= right) { --i; p = left; }
                        else if (right < p) { ++i; p = right; }
                        else break;
                    }
                    if (PSEUDO(0) >= p && PSEUDO(first - 1) >= p) { best = i; best_p = p; }
                }
                if (best < 0) {
                    /* Coarse pass: every `coarse`-th visible point and the last one, then
                       the points around the best. */
                    for (long i = 0;; i += coarse) {
                        if (i > first - 1) i = first - 1;
                        double p = PSEUDO(i);
                        if (p < best_p) { best_p = p; best = i; }
                        if (i == first - 1) break;
                    }
                    long lo = best - coarse + 1, hi = best + coarse - 1;
                    if (lo < 0) lo = 0;
                    if (hi > first - 1) hi = first - 1;
                    for (long i = lo; i <= hi; ++i) {
                        double p = PSEUDO(i);
                        if (p < best_p) { best_p = p; best = i; }
                    }
                }
                *start = best;
#undef PSEUDO
                long m = base + 1 + best;
                double bearing = atan2(ey[m] - py, ex[m] - px) - h0;
                bearing = bearing + M_PI;
                bearing = bearing - 2.0 * M_PI * floor(bearing / (2.0 * M_PI)) - M_PI;
                double b = sign * bearing;
                double value = sign * (b < sign * turn ? b : sign * turn);
                double *out = &angle[j * n_off + o];
                if (side == 0) { if (value > 0) *out += value; }
                else if (value < 0) *out += value;
            }
        }
    }
}
"""

_kernel: list = []


def _load_kernel():
    """The compiled kernel's function, or ``None`` without a C compiler."""
    if not _kernel:
        from mpc_share._compiled import compiled_c_library

        # -O2, not the step's -march=native: no faster here.
        library = compiled_c_library("far_table", KERNEL_SOURCE)
        function = None
        if library is not None:
            function = ctypes.CDLL(str(library)).far_table
            function.restype = None
            function.argtypes = [ctypes.c_long] * 4 + [ctypes.c_void_p] * 10 + [
                ctypes.c_long, ctypes.c_void_p, ctypes.c_void_p, ctypes.c_void_p]
        _kernel.append(function)
    return _kernel[0]


def tangent_table(track, offsets: np.ndarray, s_step: float, search: float,
                  step: float = 0.25) -> tuple[np.ndarray, np.ndarray] | None:
    """Tangent far angle on rows every ``s_step`` m and ``offsets`` (m), by the kernel.

    Returns ``(s_grid, angle[s, offset])`` (m, rad), or ``None`` when there is no C
    compiler (the caller then uses the numpy definition). ``s_step`` must be a whole
    multiple of ``step`` (m); the rows run from 0 to the first multiple of ``s_step`` at
    or past the track's end.
    """
    ratio = int(round(s_step / step))
    if ratio < 1 or abs(ratio * step - s_step) > 1e-12:
        return None
    function = _load_kernel()
    if function is None:
        return None
    n_ahead = int(round(search / step))
    n_rows = int(math.ceil(track.length / s_step - 1e-9)) + 1
    m = np.arange((n_rows - 1) * ratio + n_ahead + 1)
    s_edge = m * step
    x, y, h, k = track.evaluate(np.minimum(s_edge, track.length))
    half = 0.5 * track.lane_width
    sin_h, cos_h = np.sin(h), np.cos(h)
    arrays = [np.ascontiguousarray(a, dtype=float) for a in (
        x, y, h, h, k, (s_edge > track.length).astype(float),
        x - half * sin_h, y + half * cos_h, x + half * sin_h, y - half * cos_h)]
    offsets = np.ascontiguousarray(offsets, dtype=float)
    angle = np.zeros((n_rows, offsets.size))
    previous = np.zeros(2 * offsets.size, dtype=np.int64)  # per side and offset: warm start
    function(n_rows, ratio, n_ahead, 8, *(a.ctypes.data for a in arrays), offsets.size,
             offsets.ctypes.data, previous.ctypes.data, angle.ctypes.data)
    return np.arange(n_rows) * s_step, angle
