"""Named signal layouts: which signal sits where in a state, input or output vector.

A :class:`SignalLayout` is the ordered tuple of a vector's signal names plus the means to
go between the vector and its named parts, for CasADi expressions and numpy arrays alike.
Every model vector of the package (vehicle, driver, DVR, simulator, identification,
estimator) is described by one layout, so code reads ``x["delta"]`` where it would
otherwise read ``x[4]``.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from typing import Any

import casadi as ca
import numpy as np

__all__ = ["SignalLayout"]

_SYMBOLIC = (ca.SX, ca.MX, ca.DM)


class SignalLayout(tuple):
    """Ordered signal names of one vector, with packing and unpacking.

    It is a ``tuple`` of the names (so ``layout.index(name)``, ``len(layout)`` and
    iteration work as on the plain tuple) with helpers that never expose an integer
    position to the caller. It is built from an iterable of the signal names in vector
    order, which must be distinct.

    Examples
    --------
    >>> import numpy as np
    >>> xy = SignalLayout(("x", "y"))
    >>> xy.unpack(np.array([1.0, 2.0]))["y"]
    np.float64(2.0)
    >>> xy.pack({"y": 4.0, "x": 3.0})
    array([3., 4.])
    >>> (xy + SignalLayout(("z",))).names
    ('x', 'y', 'z')
    """

    def __new__(cls, names: Iterable[str]) -> SignalLayout:
        names = tuple(names)
        if len(set(names)) != len(names):
            raise ValueError(f"signal names must be distinct, got {names}")
        return super().__new__(cls, names)

    @property
    def names(self) -> tuple[str, ...]:
        """The signal names as a plain tuple."""
        return tuple(self)

    @property
    def size(self) -> int:
        """Number of signals (length of the vector)."""
        return len(self)

    def __add__(self, other: Iterable[str]) -> SignalLayout:  # type: ignore[override]
        """The concatenated layout (this vector, then ``other``)."""
        return SignalLayout(tuple(self) + tuple(other))

    def __repr__(self) -> str:
        return f"SignalLayout({tuple(self)!r})"

    def sym(self, name: str, kind: type = ca.SX) -> ca.SX | ca.MX:
        """A symbolic column vector of this layout's size (``kind`` is ``SX`` or ``MX``)."""
        return kind.sym(name, len(self))

    def unpack(self, vector: Any) -> dict[str, Any]:
        """Name the entries of ``vector`` (CasADi column, 1-D array or 2-D array by rows).

        For a 2-D numpy array the values are the rows (views: assigning into them writes
        into the array), so one layout names the signals of a whole time series.
        """
        if isinstance(vector, _SYMBOLIC):
            if vector.numel() != len(self):
                raise ValueError(f"vector of {vector.numel()} entries for {len(self)} signals")
            return {name: vector[i] for i, name in enumerate(self)}
        array = np.asarray(vector)
        if array.shape[0] != len(self):
            raise ValueError(f"vector of {array.shape[0]} rows for {len(self)} signals")
        return {name: array[i] for i, name in enumerate(self)}

    def pack(self, values: Mapping[str, Any], default: Any = None) -> Any:
        """The vector of this layout from a mapping of (at least) its names.

        Returns a CasADi column (``vertcat``) when any value is symbolic, else a float
        numpy array. Names missing from ``values`` take ``default``; with ``default``
        ``None`` a missing name is an error naming it.
        """
        missing = [n for n in self if n not in values]
        if missing and default is None:
            raise KeyError(f"no value for signal(s) {', '.join(missing)}")
        entries = [values.get(n, default) for n in self]
        if any(isinstance(e, _SYMBOLIC) for e in entries):
            return ca.vertcat(*entries)
        return np.array(entries, dtype=float)

    def select(self, vector: Any, names: Iterable[str]) -> Any:
        """The entries of ``vector`` (in this layout) for ``names``, in that order.

        Returns a CasADi column for a symbolic vector, else a numpy array.
        """
        parts = self.unpack(vector)
        picked = [parts[n] for n in names]
        if isinstance(vector, _SYMBOLIC):
            return ca.vertcat(*picked)
        return np.array(picked)

    def slot(self, name: str) -> int:
        """Position of ``name`` in the vector, for code that must address a raw buffer
        (generated C, CSC patterns); everything else should use :meth:`unpack`."""
        try:
            return self.index(name)
        except ValueError:
            raise KeyError(f"no signal {name!r} in {tuple(self)}") from None
