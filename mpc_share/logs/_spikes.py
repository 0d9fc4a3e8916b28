"""Spikes in a channel: samples that stand out of a running median by many times the
channel's robust noise scale and by a share of its spread. The data checks repair them;
the unit check does not count them as a unit (a logger's glitch is not degrees)."""

from __future__ import annotations

import numpy as np

__all__ = ["SPIKE_SPREAD", "SPIKE_WINDOW", "SPIKE_Z", "spike_rows"]

SPIKE_WINDOW = 9  # samples of the running median: wider than a spike of a few samples
SPIKE_Z = 10.0  # robust noise scales a sample must stand out by ...
SPIKE_SPREAD = 0.25  # ... and this share of the channel's robust spread


def _robust_std(x: np.ndarray) -> float:
    return 1.4826 * float(np.median(np.abs(x - np.median(x)))) if x.size else 0.0


def _running_median(x: np.ndarray, width: int) -> np.ndarray:
    half = width // 2
    padded = np.concatenate([np.full(half, x[0]), x, np.full(half, x[-1])])
    windows = np.lib.stride_tricks.sliding_window_view(padded, width)
    return np.median(windows, axis=1)


def spike_rows(x: np.ndarray) -> np.ndarray:
    """Indices of the spike samples of a finite channel ``x`` (any unit)."""
    if x.size < 4 * SPIKE_WINDOW:
        return np.zeros(0, dtype=int)
    deviation = x - _running_median(x, SPIKE_WINDOW)
    q75, q25 = np.percentile(x, [75, 25])
    spread = (q75 - q25) / 1.349
    limit = max(SPIKE_Z * _robust_std(deviation), SPIKE_SPREAD * spread)
    if not limit > 0:
        return np.zeros(0, dtype=int)
    return np.flatnonzero(np.abs(deviation) > limit)
