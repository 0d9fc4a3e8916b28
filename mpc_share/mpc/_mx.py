"""Matrix products for the MX Functions of the MPC that keep CasADi's work memory small."""

from __future__ import annotations

import casadi as ca

__all__ = ["Products"]


class Products:
    """``x @ y`` for MX, sharing one zero accumulator per result pattern.

    ``casadi.mtimes`` on MX is ``mac(x, y, zeros)`` with a new zero constant each call;
    constants keep their slot in the work vector for the whole call, so a loop of
    products grows the work memory (and the static ``w`` array of the generated C) with
    every iteration. One shared zero per pattern (the structural pattern of the product,
    as ``mtimes`` gives it) keeps it at a few matrices.
    """

    def __init__(self) -> None:
        self._zeros: dict[tuple, ca.MX] = {}

    def __call__(self, x, y):
        """``x @ y`` (``mtimes`` for anything that is not MX)."""
        if not isinstance(x, ca.MX) and not isinstance(y, ca.MX):
            return ca.mtimes(x, y)
        pattern = ca.mtimes(ca.DM(x.sparsity(), 1.0), ca.DM(y.sparsity(), 1.0)).sparsity()
        key = (pattern.size1(), pattern.size2(), tuple(pattern.colind()), tuple(pattern.row()))
        if key not in self._zeros:
            self._zeros[key] = ca.MX(ca.DM(pattern, 0.0))
        return ca.mac(x, y, self._zeros[key])
