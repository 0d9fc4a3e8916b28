"""DAQP in the C export: the vendored sources, their static arena and the data header.

The export compiles DAQP (https://github.com/darnstrom/daqp, MIT licence, version
:data:`DAQP_VERSION`; the C sources of its PyPI sdist, vendored as package data under
``mpc_share/codegen/daqp/`` with its ``LICENSE``) from the local copy: no network, no
library to install. The export copies them to ``daqp/`` and compiles each through a
wrapper translation unit in ``wrap/`` that redirects DAQP's ``malloc``/``calloc``/
``free`` to a bump allocator over one static array (``mpc_share_daqp_arena.c``): DAQP
allocates its workspace once, when it is set up (the first solve, or after a reset), and
never while it solves; the step objects reference no heap function (``make audit``).

``mpc_share_daqp.h`` holds what :class:`~mpc_share.mpc._solvers.DAQPSolver` builds in
Python: the gather tables of :func:`~mpc_share.mpc._solvers.daqp_layout`, the soft rows
and their weights, the options, the arena size.
"""

from __future__ import annotations

import shutil
from importlib import resources
from pathlib import Path

from mpc_share.mpc import DAQP_SOFT, DAQP_STATUS, MPCSettings, QPFormulation, daqp_layout

__all__ = ["DAQP_VERSION", "DAQP_DIAGNOSTICS", "STEP_TIME_MODEL", "copy_daqp",
           "daqp_wrapper", "daqp_header", "arena_bytes", "arena_header", "iteration_cap",
           "step_bound_us", "bound_text", "ARENA_SOURCE"]

DAQP_VERSION = "0.11.0"
# DAQP compiles warning-free under -Wall -Wextra -Werror: nothing is switched off.
DAQP_DIAGNOSTICS: tuple[tuple[str, str], ...] = ()
_SIZEOF = {"double": 8, "float": 4, "int": 4}

# The generated C step's time, per QP solver, as measured by ``benchmarks/qp_solvers.py``
# (default export, partner mode, N = 50, 10 torque moves; the C step replaying the
# closed-loop 10–30 m/s sweep, thread CPU time of the steps that rebuild the QP
# matrices): the largest CPU time of such a step with at most one DAQP (five OSQP)
# iterations — estimator, re-discretisation, matrices, vectors, the solver's update —
# µs, and the p99 cost of one solver iteration, µs (over the steps with at least 10
# iterations; on a loaded machine the spread of the rest inflates it, so it errs high).
# The step-time bound of the generated header is ``rest + cap × per_iteration``.
# Measured on the CPU named, normal scheduling, on a loaded 2-core machine (load average
# about 4): a quiet machine gives smaller values. Time that other processes hold the
# core is not part of it.
STEP_TIME_MODEL: dict[str, dict[str, float | str]] = {
    "daqp": {"rest_us": 369.5, "per_iteration_us": 2.29, "cpu": "Intel(R) Xeon(R) Processor"},
    "osqp": {"rest_us": 781.3, "per_iteration_us": 19.08, "cpu": "Intel(R) Xeon(R) Processor"},
}


def iteration_cap(st: MPCSettings) -> int:
    """The iteration cap of the solver ``st.qp.solver`` names."""
    return st.qp.iteration_cap


def step_bound_us(st: MPCSettings) -> float:
    """The measured bound on the C step time, µs (see :data:`STEP_TIME_MODEL`)."""
    model = STEP_TIME_MODEL[st.qp.solver]
    return float(model["rest_us"]) + iteration_cap(st) * float(model["per_iteration_us"])


def bound_text(st: MPCSettings) -> str:
    """The header's comment lines on the step-time bound."""
    model = STEP_TIME_MODEL[st.qp.solver]
    what = ("DAQP: one iteration adds or removes one constraint of the working set"
            if st.qp.solver == "daqp" else "OSQP: ADMM iterations")
    return "\n".join([
        f" * {what}.",
        f" * The bound is measured (benchmarks/qp_solvers.py, CPU {model['cpu']},",
        " * thread CPU time, normal scheduling on a loaded 2-core machine): at most "
        f"{float(model['rest_us']):.0f} us",
        " * for a step (matrix update included) apart from its solver iterations, at most",
        f" * {float(model['per_iteration_us']):.2f} us per iteration: "
        f"{float(model['rest_us']):.0f} + {iteration_cap(st)} x "
        f"{float(model['per_iteration_us']):.2f} = {step_bound_us(st):.0f} us. Time that other",
        " * processes hold the core comes on top (run the step at a real-time priority)."])


def _vendored() -> Path:
    return Path(str(resources.files("mpc_share.codegen").joinpath("daqp")))


def copy_daqp(out: Path) -> list[str]:
    """Copy DAQP's sources, headers and licence to ``out/daqp``; returns the ``.c`` files
    (paths relative to ``out``)."""
    source, target = _vendored(), out / "daqp"
    for sub in ("src", "include"):
        (target / sub).mkdir(parents=True, exist_ok=True)
        for path in sorted((source / sub).iterdir()):
            if path.suffix in (".c", ".h"):
                shutil.copyfile(path, target / sub / path.name)
    shutil.copyfile(source / "LICENSE", target / "LICENSE")
    return sorted(f"daqp/src/{p.name}" for p in (target / "src").glob("*.c"))


def daqp_wrapper(source: str) -> str:
    """The wrapper translation unit of one DAQP source: heap calls go to the arena."""
    return "\n".join([
        f"/* Compiles DAQP's {source} with its heap calls redirected to the static arena",
        " * of mpc_share_daqp_arena.c (DAQP allocates its workspace only when it is set up).",
        " * <stdlib.h> comes first, so that its declarations keep their names. */",
        "#include <stdlib.h>",
        '#include "../mpc_share_daqp_arena.h"',
        "#define malloc mpc_share_daqp_malloc",
        "#define calloc mpc_share_daqp_calloc",
        "#define free mpc_share_daqp_free",
        f'#include "../{source}"', ""])


def arena_bytes(f: QPFormulation, use_float: bool) -> int:
    """Bytes of DAQP's static arena for the QP ``f``: twice what its set-up allocates
    (workspace, LDP, soft weights, settings; counted from DAQP's allocation code with
    ``n + ns`` working-set rows, each block rounded up to 16 bytes), plus 4 KiB."""
    lay = daqp_layout(f)
    n, m, ms, ns = lay.n, lay.m, lay.ms, int(lay.soft.sum())
    real = _SIZEOF["float" if use_float else "double"]
    w = n + ns
    blocks = [(w + 1) * real] * 2 + [(w + 1) * 4] + [(w + 1) * real] * 3 \
        + [(w + 1) * (w + 2) // 2 * real, n * real, n * real, n * 4]  # workspace
    blocks += [m * real, n * (m - ms) * real, (m - ms) * real, m * real, m * real, m * 4,
               (n + 1) * n // 2 * real, n * real]  # LDP
    blocks += [4 * m * real, 256]  # soft weights, settings
    used = sum((b + 15) // 16 * 16 for b in blocks)
    return 2 * used + 4096


def _array(ctype: str, name: str, values) -> str:
    items = [str(v) for v in values]
    rows = [", ".join(items[i:i + 12]) for i in range(0, len(items), 12)]
    body = ",\n  ".join(rows) if rows else "0"
    return f"static const {ctype} mpc_share_daqp_{name}[{max(len(items), 1)}] = {{\n  {body}}};"


def daqp_header(f: QPFormulation, st: MPCSettings, use_float: bool) -> str:
    """``mpc_share_daqp.h``: DAQP's problem layout, options and arena size for ``f``."""
    from mpc_share.codegen._sources import c_number

    lay = daqp_layout(f)
    rho = 1.0 / (2.0 * st.limits.lane_penalty_quad) if st.limits.lane_penalty_quad > 0 else 0.0
    opts = st.qp.daqp
    lines = [
        "/* DAQP's form of the QP (gather tables into the CSC values of mpc_qp_matrices and",
        " * the rows of mpc_qp_vectors), its soft rows, options and arena (generated; do not",
        " * edit). See mpc_share.mpc._solvers.DAQPSolver: the Python controller builds the",
        " * same problem. */",
        "#ifndef MPC_SHARE_DAQP_H", "#define MPC_SHARE_DAQP_H", "",
        f"#define MPC_SHARE_DAQP_N {lay.n}  /* variables: the block torques */",
        f"#define MPC_SHARE_DAQP_M {lay.m}  /* rows: bounds, lane (soft), rate */",
        f"#define MPC_SHARE_DAQP_MS {lay.ms}  /* simple bounds (the torque rows) */",
        f"#define MPC_SHARE_DAQP_ITER_LIMIT {opts.iter_limit}",
        f"#define MPC_SHARE_DAQP_PRIMAL_TOL {c_number(opts.primal_tol)}",
        f"#define MPC_SHARE_DAQP_DUAL_TOL {c_number(opts.dual_tol)}",
        f"#define MPC_SHARE_DAQP_ZERO_TOL {c_number(opts.zero_tol)}",
        f"#define MPC_SHARE_DAQP_PIVOT_TOL {c_number(opts.pivot_tol)}",
        "",
        "/* H[i][j] = P_x[H_index] (row major, both triangles), A[r][j] = A_x[A_index]",
        " * (-1: a structural zero); bupper[k] = u[upper_row[k]], blower[k] = l[lower_row[k]]. */",
        _array("int", "H_index", lay.H_index.ravel()),
        _array("int", "A_index", lay.A_index.ravel()),
        _array("int", "upper_row", lay.upper_rows),
        _array("int", "lower_row", lay.lower_rows),
        "/* DAQP's sense flags (8: soft) and soft weights: penalty w*s + s*s/(2*rho) of a",
        " * violation s (lane_penalty, lane_penalty_quad). */",
        _array("int", "sense", [DAQP_SOFT if s else 0 for s in lay.soft]),
        _array("double", "rho", [c_number(rho if s else 0.0) for s in lay.soft]),
        _array("double", "w", [c_number(st.limits.lane_penalty if s else 0.0) for s in lay.soft]),
        "",
        "/* DAQP exit flag -> solver-neutral qp_status (see mpc_share_step.h). */",
        "static inline int mpc_share_daqp_status(int exitflag) {",
        "  switch (exitflag) {",
    ]
    lines += [f"    case {k}: return {v};" for k, v in sorted(DAQP_STATUS.items())]
    lines += ["    default: return 11;", "  }", "}", "", "#endif", ""]
    return "\n".join(lines)


def arena_header(f: QPFormulation, use_float: bool) -> str:
    """``mpc_share_daqp_arena.h``: the arena's interface and size (:func:`arena_bytes`)."""
    return _ARENA_HEADER.replace("@BYTES@", str(arena_bytes(f, use_float)))


_ARENA_HEADER = """/* A bump allocator over one static array for DAQP's set-up (generated). */
#ifndef MPC_SHARE_DAQP_ARENA_H
#define MPC_SHARE_DAQP_ARENA_H
#include <stddef.h>
#define MPC_SHARE_DAQP_ARENA_BYTES @BYTES@  /* twice what DAQP's set-up allocates, + 4 KiB */
void *mpc_share_daqp_malloc(size_t size);
void *mpc_share_daqp_calloc(size_t count, size_t size);
void mpc_share_daqp_free(void *block);
/* Release everything at once (before DAQP is set up again). */
void mpc_share_daqp_arena_reset(void);
/* Largest number of bytes in use so far, and the capacity. */
size_t mpc_share_daqp_arena_peak(void);
size_t mpc_share_daqp_arena_size(void);
#endif
"""

ARENA_SOURCE = """/* mpc_share_daqp_arena.c -- DAQP's memory: one static array, handed out in
 * 16-byte aligned blocks. DAQP allocates only when it is set up; free() releases nothing, the
 * whole arena is released by mpc_share_daqp_arena_reset() before the next set-up. A
 * request that does not fit returns NULL (never reached: the size has a factor 2 of
 * margin over what the set-up of this QP allocates; make check prints the peak). */
#include <string.h>
#include "mpc_share_daqp_arena.h"

static _Alignas(16) unsigned char arena[MPC_SHARE_DAQP_ARENA_BYTES];
static size_t used, peak;

void *mpc_share_daqp_malloc(size_t size) {
  size_t rounded = (size + 15u) & ~(size_t)15u;
  void *block;
  if (size == 0 || rounded < size || rounded > sizeof arena - used) return NULL;
  block = arena + used;
  used += rounded;
  if (used > peak) peak = used;
  return block;
}

void *mpc_share_daqp_calloc(size_t count, size_t size) {
  void *block;
  if (size != 0 && count > (size_t)-1 / size) return NULL;
  block = mpc_share_daqp_malloc(count * size);
  if (block) memset(block, 0, count * size);
  return block;
}

void mpc_share_daqp_free(void *block) { (void)block; }

void mpc_share_daqp_arena_reset(void) { used = 0; }

size_t mpc_share_daqp_arena_peak(void) { return peak; }

size_t mpc_share_daqp_arena_size(void) { return sizeof arena; }
"""
