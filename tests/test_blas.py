"""single_blas_thread: every OpenBLAS the process has loaded — NumPy's and CasADi's, whose
file name threadpoolctl does not know by itself — runs on one thread inside the block, and
gets its thread count back after it."""

from pathlib import Path

import casadi
import numpy as np
import pytest
from threadpoolctl import threadpool_info

from mpc_share._blas import single_blas_thread


def _counts() -> dict[str, int]:
    return {i["filepath"]: i["num_threads"] for i in threadpool_info()
            if i["internal_api"] == "openblas"}


def _load_blas() -> None:
    np.ones(3) @ np.ones(3)  # NumPy's BLAS
    x = casadi.SX.sym("x", 2)  # IPOPT's (CasADi loads it on the first solve)
    solver = casadi.nlpsol("s", "ipopt", {"x": x, "f": casadi.sumsqr(x - 1)},
                           {"print_time": False, "ipopt.print_level": 0,
                            "ipopt.sb": "yes"})
    solver(x0=[0.0, 0.0])


def test_one_thread_inside_and_the_old_counts_after():
    _load_blas()
    before = _counts()
    if not before:
        pytest.skip("no OpenBLAS among the loaded libraries")
    maps_file = Path("/proc/self/maps")
    if not maps_file.exists():
        pytest.skip("no /proc/self/maps to list the loaded libraries")
    with maps_file.open() as maps:
        casadi_blas = any("libcasadi-tp-openblas" in line for line in maps)
    assert casadi_blas == any("libcasadi-tp-openblas" in path for path in before)
    with single_blas_thread():
        assert set(_counts().values()) == {1}
        with single_blas_thread():  # nested: still one, and the outer block restores
            pass
        assert set(_counts().values()) == {1}
        x = np.arange(20000.0)
        assert x @ x == pytest.approx(float(np.sum(x * x)))  # BLAS still computes
    assert _counts() == before


def test_as_a_decorator_it_restores_after_an_exception():
    _load_blas()
    before = _counts()

    @single_blas_thread()
    def fails() -> None:
        assert set(_counts().values()) <= {1}
        raise RuntimeError("inside")

    with pytest.raises(RuntimeError, match="inside"):
        fails()
    assert _counts() == before
