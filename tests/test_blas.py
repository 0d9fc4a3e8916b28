"""single_blas_thread: every OpenBLAS the process has loaded runs on one thread inside the
block, and gets its thread count back after it (read through OpenBLAS's own getter)."""

import ctypes

import numpy as np
import pytest

from mpc_share._blas import openblas_libraries, single_blas_thread

_GETTERS = ("scipy_openblas_get_num_threads64_", "openblas_get_num_threads64_",
            "scipy_openblas_get_num_threads", "openblas_get_num_threads")


def _counts() -> dict[str, int]:
    counts = {}
    for path in openblas_libraries():
        library = ctypes.CDLL(path)
        getter = next((getattr(library, g) for g in _GETTERS if hasattr(library, g)), None)
        if getter is not None:
            getter.restype = ctypes.c_int
            counts[path] = getter()
    return counts


def test_one_thread_inside_and_the_old_counts_after():
    np.ones(3) @ np.ones(3)  # NumPy's BLAS is loaded
    before = _counts()
    if not before:
        pytest.skip("no OpenBLAS among the loaded libraries")
    with single_blas_thread():
        assert set(_counts().values()) == {1}
        with single_blas_thread():  # nested: still one, and the outer block restores
            pass
        assert set(_counts().values()) == {1}
        x = np.arange(20000.0)
        assert x @ x == pytest.approx(float(np.sum(x * x)))  # BLAS still computes
    assert _counts() == before


def test_as_a_decorator_it_restores_after_an_exception():
    np.ones(3) @ np.ones(3)
    before = _counts()

    @single_blas_thread()
    def fails() -> None:
        raise RuntimeError("inside")

    with pytest.raises(RuntimeError, match="inside"):
        fails()
    assert _counts() == before
