"""The track as data for the compiled simulator step: padded tables and moving windows.

The compiled step (:mod:`mpc_share.sim._step`) is the same native code for every track:
the geometry reaches it as three inputs, read through pointers without a copy
(:meth:`casadi.Function.buffer`):

``geo``
    The scalars of :data:`GEO`: track length, and for each table the arc length of its
    first row in the window and its row spacing (m), plus the first lateral offset of the
    tangent-point table and its spacing (m).
``centre``
    :data:`CENTRE_ROWS` rows of the centre line, ``x, y, heading, curvature`` each
    (m, m, rad, 1/m), a row every ``Track.table`` step (≤ 0.1 m).
``far``
    :data:`FAR_ROWS` rows of the tangent-point far angle (rad), :data:`FAR_OFFSETS`
    lateral offsets each (``Track.far_angle_table``, a row every ≤ 0.25 m).

A window is a contiguous slice of the whole track's tables starting a little behind the
vehicle, so moving it along the track costs nothing; the simulator cuts its chunks so that
the vehicle stays inside the window (:meth:`TrackData.window`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from mpc_share.dynamics import SignalLayout
from mpc_share.road import Track

__all__ = ["GEO", "CENTRE_ROWS", "FAR_ROWS", "FAR_OFFSETS", "CENTRE_COLUMNS", "TrackData",
           "track_data"]

GEO = SignalLayout(("length", "s0_centre", "ds_centre", "s0_far", "ds_far", "offset0",
                    "d_offset"))
CENTRE_COLUMNS = ("x", "y", "heading", "curvature")
# Window sizes: 4096 centre rows are ≥ 409 m at 0.1 m, 1024 far rows ≥ 256 m at 0.25 m (a
# short track has finer rows, so fewer metres); a 1 s chunk at 100 m/s needs 100 m.
CENTRE_ROWS = 4096
FAR_ROWS = 1024
FAR_OFFSETS = 27  # the lateral offsets of Track.far_angle_table
# How far behind the vehicle a window starts, m: the projection's Newton step never goes
# back more than a few centimetres per step.
WINDOW_BACK = 5.0


@dataclass(frozen=True)
class TrackData:
    """A track's tables laid out for the compiled step (see the module docstring).

    Attributes
    ----------
    length : float
        Track length, m.
    centre : numpy.ndarray
        Centre-line rows, flat, ``CENTRE_COLUMNS`` per row, padded by a window's rows.
    s_centre : float
        Row spacing of ``centre``, m.
    n_centre : int
        Number of real (unpadded) centre rows.
    far : numpy.ndarray
        Far-angle rows, flat, ``FAR_OFFSETS`` per row (rad), padded likewise.
    s_far : float
        Row spacing of ``far``, m.
    n_far : int
        Number of real far rows.
    offset0, d_offset : float
        First lateral offset of the far table and the offset spacing, m.
    """

    length: float
    centre: np.ndarray
    s_centre: float
    n_centre: int
    far: np.ndarray
    s_far: float
    n_far: int
    offset0: float
    d_offset: float

    def window(self, s: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
        """The window for a vehicle at arc length ``s`` (m).

        Returns ``(geo, centre, far, s_last)``: the :data:`GEO` scalars, views of the two
        tables (no copy) and the largest arc length (m) both windows still cover
        (infinite when they reach the end of the track).
        """
        i0 = _first_row(s, self.s_centre, self.n_centre, CENTRE_ROWS)
        j0 = _first_row(s, self.s_far, self.n_far, FAR_ROWS)
        geo = GEO.pack({"length": self.length, "s0_centre": i0 * self.s_centre,
                        "ds_centre": self.s_centre, "s0_far": j0 * self.s_far,
                        "ds_far": self.s_far, "offset0": self.offset0,
                        "d_offset": self.d_offset})
        width = len(CENTRE_COLUMNS)
        centre = self.centre[i0 * width:(i0 + CENTRE_ROWS) * width]
        far = self.far[j0 * FAR_OFFSETS:(j0 + FAR_ROWS) * FAR_OFFSETS]
        # A window holding a table's last row covers the rest of the track.
        s_last = min(math.inf if i0 + CENTRE_ROWS >= self.n_centre
                     else (i0 + CENTRE_ROWS - 1) * self.s_centre,
                     math.inf if j0 + FAR_ROWS >= self.n_far
                     else (j0 + FAR_ROWS - 1) * self.s_far)
        return np.asarray(geo, dtype=float), centre, far, s_last


def _first_row(s: float, spacing: float, n_rows: int, window_rows: int) -> int:
    """First table row of a window starting ``WINDOW_BACK`` m behind ``s``."""
    first = int(math.floor(max(s - WINDOW_BACK, 0.0) / spacing))
    return max(0, min(first, n_rows - window_rows))


def _padded(rows: np.ndarray, window_rows: int) -> np.ndarray:
    """``rows`` (2-D) with the last row repeated ``window_rows`` times, flattened."""
    padded = np.empty((rows.shape[0] + window_rows, rows.shape[1]))
    padded[:rows.shape[0]] = rows
    padded[rows.shape[0]:] = rows[-1]
    return padded.ravel()


def track_data(track: Track) -> TrackData:
    """The :class:`TrackData` of ``track`` (computed once per track object)."""
    cached = _CACHE.get(id(track))
    if cached is not None and cached[0] is track:
        return cached[1]
    tab = track.table
    n = tab["s"].size
    centre = np.column_stack([tab[name] for name in CENTRE_COLUMNS])
    s_far, offsets, angle = track.far_angle_table()
    if offsets.size != FAR_OFFSETS:
        raise ValueError(f"far-angle table has {offsets.size} offsets, not {FAR_OFFSETS}")
    # The centre table is a numpy.linspace grid: row i at i·L/(rows − 1); the far table has
    # a row every 0.25 m.
    data = TrackData(
        length=track.length, centre=_padded(centre, CENTRE_ROWS),
        s_centre=track.length / (n - 1), n_centre=n,
        far=_padded(angle, FAR_ROWS), s_far=float(s_far[1] - s_far[0]),
        n_far=s_far.size, offset0=float(offsets[0]),
        d_offset=float(offsets[-1] - offsets[0]) / (offsets.size - 1))
    if len(_CACHE) >= 16:
        _CACHE.pop(next(iter(_CACHE)))
    _CACHE[id(track)] = (track, data)
    return data


# id(track) -> (track, data): tracks hash by identity; the track is kept to make the id safe.
_CACHE: dict[int, tuple[Track, TrackData]] = {}
