"""A CasADi Function evaluated through its buffer interface: arguments and results live
in numpy arrays the Function reads and writes in place (no argument copies, no DM
conversion). For Functions called many times, where the per-call overhead, or the
conversion of a large result element by element, is what a call pays."""

from __future__ import annotations

import casadi as ca
import numpy as np

__all__ = ["Buffered"]


class Buffered:
    """``function`` with numpy buffers: ``self(*args)`` copies each argument into its
    buffer (column-major, as CasADi stores it), runs the Function and returns the result
    buffers (flat, column-major; overwritten by the next call)."""

    def __init__(self, function: ca.Function) -> None:
        self.args = [np.zeros(function.nnz_in(i)) for i in range(function.n_in())]
        self.res = [np.zeros(function.nnz_out(i)) for i in range(function.n_out())]
        self._buffer, self._trigger = function.buffer()
        for i, a in enumerate(self.args):
            self._buffer.set_arg(i, memoryview(a))
        for i, r in enumerate(self.res):
            self._buffer.set_res(i, memoryview(r))

    def trigger(self) -> None:
        """Run the Function on the argument buffers as they are (results in ``res``)."""
        self._trigger()

    def __call__(self, *args) -> list[np.ndarray]:
        for buf, value in zip(self.args, args, strict=True):
            buf[:] = value
        self._trigger()
        return self.res
