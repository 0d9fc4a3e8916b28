"""One BLAS thread for the length of a block: :func:`single_blas_thread`.

NumPy and CasADi's IPOPT each load their own OpenBLAS, which starts a thread per core
and hands every vector operation of more than a few thousand entries to them. The
identification's linear algebra is long dot products, small dense matrices and the
small frontal matrices of MUMPS: split over threads it gains nothing, and on a machine
whose other cores are busy every split waits until each thread gets a time slice, so
that a loop of long dot products (the sensor check's lag scan) mostly waits. Within
:func:`single_blas_thread` every OpenBLAS loaded in the process runs on the calling
thread, through threadpoolctl; the previous thread counts come back on exit.

CasADi's wheels bundle OpenBLAS under a file name threadpoolctl does not know
(``libcasadi-tp-openblas``): :class:`_CasadiOpenBLAS` teaches it that name. Libraries
loaded inside a block (CasADi loads IPOPT's on its first solve) are limited by the next
:func:`single_blas_thread` that starts after them.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator

from threadpoolctl import OpenBLASController, register, threadpool_limits

__all__ = ["single_blas_thread"]


class _CasadiOpenBLAS(OpenBLASController):
    """The OpenBLAS that CasADi's wheels ship (the same library, under its own name)."""

    filename_prefixes = ("libcasadi-tp-openblas",)


register(_CasadiOpenBLAS)


@contextlib.contextmanager
def single_blas_thread() -> Iterator[None]:
    """Run the block with every loaded OpenBLAS on one thread (module docstring).

    A context manager; ``@single_blas_thread()`` decorates a function the same way (the
    limit is set at each call, not when the function is defined). Blocks nest: each gives
    back, on exit, the thread counts it found on entry.
    """
    with threadpool_limits(limits=1, user_api="blas"):
        yield
