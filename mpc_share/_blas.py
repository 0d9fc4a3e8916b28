"""One BLAS thread for the length of a block: :func:`single_blas_thread`.

NumPy and CasADi's IPOPT each load their own OpenBLAS, which starts a thread per core
and hands every vector operation of more than a few thousand entries to them. The
identification's linear algebra is long dot products, small dense matrices and the
small frontal matrices of MUMPS: split over threads it gains nothing, and on a machine
whose other cores are busy every split waits until each thread gets a time slice, so
that a loop of long dot products (the sensor check's lag scan) mostly waits. Within
:func:`single_blas_thread` every OpenBLAS loaded in the process runs on the calling
thread; the previous thread counts come back on exit.

The libraries are found among the shared objects the process has mapped (Linux
``/proc/self/maps``); elsewhere, or for a BLAS other than OpenBLAS, the block runs
unchanged. Libraries loaded inside the block (CasADi loads IPOPT's on its first solve)
are limited by the next :func:`single_blas_thread` that starts after them.
"""

from __future__ import annotations

import contextlib
import ctypes
import threading
from collections.abc import Iterator
from pathlib import Path

__all__ = ["single_blas_thread", "openblas_libraries"]

# (setter, getter) symbol names: NumPy's wheels prefix OpenBLAS's with scipy_ and
# suffix 64_ (64-bit integers); CasADi's keeps the plain names.
_SYMBOLS = (("scipy_openblas_set_num_threads64_", "scipy_openblas_get_num_threads64_"),
            ("openblas_set_num_threads64_", "openblas_get_num_threads64_"),
            ("scipy_openblas_set_num_threads", "scipy_openblas_get_num_threads"),
            ("openblas_set_num_threads", "openblas_get_num_threads"))
_MAPS = Path("/proc/self/maps")
_found: dict[str, tuple] = {}  # library path -> (setter, getter), or () if none
_lock = threading.Lock()
_depth = 0  # single_blas_thread blocks running (of any thread)
_restore: list[tuple] = []  # (setter, thread count) to restore when the last block ends


def _controls(path: str) -> tuple:
    if path not in _found:
        controls: tuple = ()
        try:
            library = ctypes.CDLL(path)  # already mapped: no code runs, the handle is shared
        except OSError:
            library = None
        for setter, getter in _SYMBOLS if library is not None else ():
            if hasattr(library, setter) and hasattr(library, getter):
                set_threads, get_threads = getattr(library, setter), getattr(library, getter)
                set_threads.argtypes, set_threads.restype = [ctypes.c_int], None
                get_threads.argtypes, get_threads.restype = [], ctypes.c_int
                controls = (set_threads, get_threads)
                break
        _found[path] = controls
    return _found[path]


def openblas_libraries() -> list[str]:
    """Paths of the OpenBLAS libraries this process has loaded (empty where the mapped
    libraries cannot be listed)."""
    try:
        text = _MAPS.read_text()
    except OSError:
        return []
    paths = []
    for line in text.splitlines():
        if "openblas" not in line.lower():  # most of the thousands of lines
            continue
        fields = line.split(maxsplit=5)
        path = fields[5] if len(fields) == 6 else ""
        name = path.rsplit("/", 1)[-1].lower()
        if "openblas" in name and ".so" in name and path not in paths:
            paths.append(path)
    return paths


@contextlib.contextmanager
def single_blas_thread() -> Iterator[None]:
    """Run the block with every loaded OpenBLAS on one thread (module docstring).

    Usable as a decorator too (``@single_blas_thread()``). Blocks nest (and may run on
    several threads at once): when the last one ends, every library gets back the thread
    count it had before the first limited it.
    """
    global _depth
    with _lock:
        _depth += 1
        for path in openblas_libraries():
            controls = _controls(path)
            if controls:
                set_threads, get_threads = controls
                count = get_threads()
                if count != 1:
                    _restore.append((set_threads, count))
                    set_threads(1)
    try:
        yield
    finally:
        with _lock:
            _depth -= 1
            if _depth == 0:
                for set_threads, count in _restore:
                    set_threads(count)
                _restore.clear()
