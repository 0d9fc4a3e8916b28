"""Is the log excited enough to determine the driver? A check from the samples alone,
before the fit (docs/identification.md, "Excitation check").

The driver model maps the visual angles to the torque. On a near-straight road the far
angle hardly moves and the torque is mostly the driver's noise: the fit then wanders
over a flat objective until its budget runs out. Two numbers tell such a log apart at the
cost of a few moving averages:

* the RMS of the far angle's slow part (its moving average over :data:`SLOW_S`, the
  band where lane keeping happens, mean removed): how much the road turns the driver's
  main input, in rad;
* the driver torque's signal-to-noise ratio: the RMS of its slow part over the RMS of
  what is left (the torque's noise floor, sensor and motor noise above the driving band).

The log is refused when either is below its threshold (:data:`FAR_RMS_MIN`,
:data:`TORQUE_SNR_MIN`); a log that passes may still leave single parameters
undetermined, which the identifiability analysis reports after the fit. With
:data:`FIXED_ENOUGH` driver parameters fixed the check is not made.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from mpc_share._options import option

__all__ = ["FAR_RMS_MIN", "FIXED_ENOUGH", "SLOW_S", "TORQUE_SNR_MIN", "Excitation", "excitation",
           "excitation_problem"]

SLOW_S = 0.5
"""Window of the moving average that keeps the driving band, s (first zero at 2 Hz)."""

FAR_RMS_MIN = 0.02
"""rad: below this slow far-angle RMS the road does not excite the driver (calibration in
docs/identification.md)."""

TORQUE_SNR_MIN = 1.0
"""Below this ratio of the torque's slow RMS to its noise floor the driver's response is
buried in noise."""

FIXED_ENOUGH = 4
"""Driver parameters fixed from which the check is not made (the rest may be determined)."""


@dataclass(frozen=True)
class Excitation:
    """The excitation of the identification data.

    Attributes
    ----------
    far_rms : float
        RMS of the far angle's slow part about its mean, rad.
    torque_snr : float
        RMS of the driver torque's slow part (mean removed) over the RMS of the rest.
    samples : int
        Samples the numbers were computed on.
    """

    far_rms: float
    torque_snr: float
    samples: int

    def to_dict(self) -> dict[str, float | int]:
        return {"far_rms_rad": float(f"{self.far_rms:.4g}"),
                "torque_snr": float(f"{self.torque_snr:.4g}"), "samples": self.samples,
                "far_rms_min_rad": FAR_RMS_MIN, "torque_snr_min": TORQUE_SNR_MIN}


def _slow(x: np.ndarray, width: int) -> np.ndarray:
    """Centred moving average of ``width`` samples (edges: the valid part only)."""
    kernel = np.ones(width) / width
    return np.convolve(x, kernel, mode="valid")


def _parts(x: np.ndarray, width: int) -> tuple[np.ndarray, np.ndarray]:
    """The slow part (mean removed) and the fast rest of the finite stretches of ``x``."""
    slow, fast = [], []
    finite = np.isfinite(x)
    edges = np.flatnonzero(np.diff(np.concatenate([[0], finite.astype(int), [0]])))
    for a, b in zip(edges[::2], edges[1::2], strict=True):
        if b - a <= 2 * width:
            continue  # too short to tell slow from fast
        piece = x[a:b]
        smooth = _slow(piece, width)
        half = (width - 1) // 2
        slow.append(smooth)
        fast.append(piece[half:half + smooth.size] - smooth)
    if not slow:
        return np.zeros(0), np.zeros(0)
    return np.concatenate(slow), np.concatenate(fast)


def excitation(logs: Sequence[Mapping[str, np.ndarray]], dt: float,
               ranges: Sequence[tuple[float, float] | None] | None = None
               ) -> Excitation | None:
    """The excitation of ``logs`` (``theta_far`` rad, ``gamma_d`` N·m, sampled every
    ``dt`` s), each within its range (s of log time; ``None``: the whole log).

    Returns ``None`` when there are too few finite samples to tell.
    """
    width = max(3, int(round(SLOW_S / dt)))
    far_slow, torque_slow, torque_fast = [], [], []
    for k, log in enumerate(logs):
        t = np.asarray(log["t"], dtype=float)
        keep = np.ones(t.size, dtype=bool)
        span = None if ranges is None else ranges[k]
        if span is not None:
            keep = (t >= span[0]) & (t <= span[1])
        slow, _ = _parts(np.asarray(log["theta_far"], dtype=float)[keep], width)
        far_slow.append(slow - slow.mean() if slow.size else slow)
        slow, fast = _parts(np.asarray(log["gamma_d"], dtype=float)[keep], width)
        torque_slow.append(slow - slow.mean() if slow.size else slow)
        torque_fast.append(fast)
    far, slow, fast = (np.concatenate(x) for x in (far_slow, torque_slow, torque_fast))
    if far.size < 10 * width or slow.size < 10 * width:
        return None
    noise = math.sqrt(float(np.mean(fast ** 2)))
    snr = math.sqrt(float(np.mean(slow ** 2))) / noise if noise > 0 else math.inf
    return Excitation(math.sqrt(float(np.mean(far ** 2))), snr, int(far.size))


def excitation_problem(found: Excitation | None) -> str | None:
    """One line saying why the data cannot determine the driver, or ``None``."""
    if found is None:
        return None
    if found.far_rms < FAR_RMS_MIN:
        why = (f"the far angle hardly moves (slow RMS {found.far_rms:.3g} rad, below "
               f"{FAR_RMS_MIN:g}: a near-straight road)")
    elif found.torque_snr < TORQUE_SNR_MIN:
        why = (f"the driver torque is mostly noise (signal-to-noise {found.torque_snr:.2g}, "
               f"below {TORQUE_SNR_MIN:g})")
    else:
        return None
    return (f"too little excitation to determine the driver: {why}; use a stretch with "
            f"bends, or fix at least {FIXED_ENOUGH} of the 8 driver parameters "
            f"({option('fix', name='NAME', value='VALUE')})")
