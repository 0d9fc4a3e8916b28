"""Controllers fed hostile measurement streams: the Python controller and the generated C
step validate every sample in the same way, stay within their torque limits, recover
from a single bad sample within a documented number of steps, and agree torque by torque.

The C tests export a small solver (N = 10, a 4 s reference run) once per module and
replay streams through its ``mpc_share_check`` program; the same program is run under
ASan + UBSan and under valgrind where those tools exist.
"""

from __future__ import annotations

import math
import os
import re
import shutil
import subprocess

import numpy as np
import pytest

pytest.importorskip("hypothesis")

from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

from mpc_share._compiled import c_compiler
from mpc_share.codegen import ReferenceRun, export_solver, write_reference
from mpc_share.codegen._reference import preview_of
from mpc_share.experiments import MeasurementRecorder
from mpc_share.mpc import MEASUREMENTS, MPCSettings, QPOptions, SharedControlMPC
from mpc_share.mpc._controller import (
    FALLBACK,
    MAX_SAMPLE_GAP,
    MEASUREMENT_LIMITS,
    NO_QP,
    QP_ERROR,
    RECOVERY_STEPS,
    RECOVERY_TOLERANCE,
    SOLVED,
    check_sample,
)
from mpc_share.params import load_driver, load_vehicle
from mpc_share.road import load_track
from mpc_share.sim import Distraction, simulate

VEHICLE = load_vehicle()
S4 = load_driver("paper:S4")
ARC = load_track("distraction")  # 200 m straight, then a left arc of R = 120 m
HAVE_MAKE = c_compiler() is not None and shutil.which("make") is not None
HAVE_GCC = shutil.which("gcc") is not None and HAVE_MAKE
needs_make = pytest.mark.skipif(not HAVE_MAKE, reason="needs a C compiler and make")

# Values a broken sensor or a hostile caller can send, per kind of fault.
ABSURD = [math.nan, math.inf, -math.inf, 1e300, -1e300, 1e-300, -1e-300, 0.0, -1.0, 1e6,
          -1e6, 5e3, 1e3, -1e3]


def _stream(start_s: float, count: int) -> list[dict]:
    recorder = MeasurementRecorder()
    simulate(ARC, VEHICLE, S4, 60 / 3.6, duration=30.0, assist=recorder,
             distractions=[Distraction(10.0, 3.0)])
    first = int(start_s / 0.04)
    return [dict(m) for m in recorder.measurements[first:first + count]]


@pytest.fixture(scope="module")
def clean():
    """80 control steps of S4 alone entering the arc, with a distraction (8–11.2 s)."""
    return _stream(8.0, 80)


@pytest.fixture(scope="module")
def controllers():
    """Two partner controllers (reset before each use): the tested one and the reference."""
    return [SharedControlMPC("partner", track=ARC, vehicle=VEHICLE, driver=S4)
            for _ in range(2)]


def _run(controller, stream):
    controller.reset()
    return [controller.solve(m["t"], m) for m in stream]


def _corrupt(sample: dict, field: str, value: float) -> dict:
    if field == "t":
        return {**sample, "t": sample["t"] + value}
    return {**sample, field: value}


FIELDS = [*MEASUREMENTS, "s", "t"]


def _rejected_fault(draw_field: str, value: float) -> tuple[str, float]:
    """A fault the validation layer must reject: map a field and value onto one."""
    if draw_field == "t":  # a clock jump beyond the gap, forward or backward
        return "t", math.copysign(MAX_SAMPLE_GAP + 1.0 + abs(value) % 1e6, value or 1.0)
    if draw_field == "s":
        return "s", math.nan if math.isfinite(value) else value
    lo, hi = MEASUREMENT_LIMITS[draw_field]
    if lo <= value <= hi:  # in range: push it out, keeping the flavour (huge/negative)
        value = hi * 10 + abs(value) if value >= 0 else lo * 10 - abs(value)
    return draw_field, value


def _check_limits(outputs, settings_: MPCSettings) -> None:
    previous = 0.0
    for out in outputs:
        assert math.isfinite(out.gamma_a)
        assert abs(out.gamma_a) <= settings_.limits.gamma_a_max + 1e-12
        assert abs(out.gamma_a - previous) <= settings_.rate_step + 1e-12
        if out.qp_status != SOLVED:  # rejected sample, refused update, unsolved QP
            assert out.fallback in (FALLBACK["plan"], FALLBACK["zero"])
        else:
            assert out.fallback == FALLBACK["none"]
        previous = out.gamma_a


def test_validation_layer_names_the_offending_value():
    meas = np.array([20.0, 0.01, 0.02, 0.1, 0.0, 1.0, 0.05, 1.0, 0.1, 0.0])
    assert check_sample(meas, 10.0) is None
    assert "theta_near" in check_sample(np.where(np.arange(10) == 1, 1e300, meas), 10.0)
    assert "v = 1e-300" in check_sample(np.where(np.arange(10) == 0, 1e-300, meas), 10.0)
    assert "v = 150" in check_sample(np.where(np.arange(10) == 0, 150.0, meas), 10.0)
    assert "gamma_d" in check_sample(np.where(np.arange(10) == 7, 1e6, meas), 10.0)
    assert "s = nan" in check_sample(meas, math.nan)
    # The thresholds are inside the documented ranges.
    assert MEASUREMENT_LIMITS["v"] == (0.1, 100.0)
    for name in ("theta_near", "theta_far", "delta", "psi_l"):
        lo, hi = MEASUREMENT_LIMITS[name]
        assert -1e3 < lo and hi < 1e3


@pytest.mark.parametrize("field,value", [
    ("theta_near", 1e300), ("theta_near", -1e300), ("v", 1e-300), ("t", 1000.0),
    ("t", -1000.0), ("gamma_d", 1e6), ("gamma_s", -1e9), ("delta", math.inf),
    ("y_cg", math.nan), ("s", math.inf), ("v", 150.0), ("r", 1e300),
])
def test_one_absurd_sample_is_rejected_and_forgotten(clean, controllers, field, value):
    tested, reference = controllers
    k = 30
    stream = list(clean)
    stream[k] = _corrupt(clean[k], field, value)
    truth = _run(reference, clean)
    out = _run(tested, stream)
    assert out[k].qp_status == NO_QP and out[k].fallback == FALLBACK["plan"]
    assert out[k + 1].qp_status == SOLVED and out[k + 1].fallback == FALLBACK["none"]
    assert out[k].gamma_a == pytest.approx(out[k - 1].plan[1])  # the plan's next torque
    diffs = [abs(a.gamma_a - b.gamma_a) for a, b in zip(out, truth, strict=True)]
    assert max(diffs[:k]) == 0.0
    assert max(diffs[k + RECOVERY_STEPS:]) <= RECOVERY_TOLERANCE
    _check_limits(out, tested.settings)


def test_lasting_clock_jump_resynchronises(clean, controllers):
    tested, reference = controllers
    jumped = [dict(m, t=m["t"] + (50.0 if i >= 30 else 0.0)) for i, m in enumerate(clean)]
    out = _run(tested, jumped)
    truth = _run(reference, clean)
    assert out[30].qp_status == NO_QP  # the first sample after the jump is doubted...
    assert all(o.qp_status == SOLVED for o in out[31:])  # ...the next confirms the jump
    diffs = [abs(a.gamma_a - b.gamma_a) for a, b in zip(out, truth, strict=True)]
    assert max(diffs[30 + RECOVERY_STEPS:]) <= RECOVERY_TOLERANCE


class _Refusing:
    """A solver object whose vector update is refused; everything else is the real one."""

    def __init__(self, native, method: str, code: int) -> None:
        self._native, self._method, self._code = native, method, code

    def __getattr__(self, name):
        if name == self._method:
            return lambda *args, **kwargs: self._code
        return getattr(self._native, name)


@pytest.mark.parametrize("qp_solver", ["daqp", "osqp"])
def test_refused_qp_update_is_reported_not_solved(clean, qp_solver, monkeypatch):
    """The solver refusing the vectors must give a fallback and qp_status = QP_ERROR,
    never the previous problem solved again and reported as solved."""
    tested = SharedControlMPC("partner", track=ARC, vehicle=VEHICLE, driver=S4,
                              settings=MPCSettings(qp=QPOptions(solver=qp_solver)))
    for m in clean[:5]:
        good = tested.solve(m["t"], m)
    assert good.qp_status == SOLVED
    backend = tested._solver
    if qp_solver == "osqp":  # OSQP's extension object: OSQP_DATA_VALIDATION_ERROR
        owner, attribute, method, code = backend.osqp, "_solver", "update_data_vec", 1
    else:  # daqp.Model.update: a negative exit flag
        owner, attribute, method, code = backend, "model", "update", -1
    native = getattr(owner, attribute)
    monkeypatch.setattr(owner, attribute, _Refusing(native, method, code))
    out = tested.solve(clean[5]["t"], clean[5])
    assert out.qp_status == QP_ERROR and out.fallback == FALLBACK["plan"]
    monkeypatch.setattr(owner, attribute, native)
    again = tested.solve(clean[6]["t"], clean[6])
    assert again.qp_status == SOLVED and again.fallback == FALLBACK["none"]


fault_lists = st.lists(
    st.tuples(st.integers(0, 79), st.sampled_from(FIELDS),
              st.one_of(st.sampled_from(ABSURD),
                        st.floats(allow_nan=True, allow_infinity=True))),
    min_size=0, max_size=12)


@settings(max_examples=40, deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(faults=fault_lists)
def test_random_faults_keep_torque_finite_and_within_limits(clean, controllers, faults):
    tested, _ = controllers
    stream = list(clean)
    for index, field, value in faults:
        stream[index] = _corrupt(stream[index], field, value)
    out = _run(tested, stream)
    _check_limits(out, tested.settings)


@settings(max_examples=40, deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(index=st.integers(1, 80 - RECOVERY_STEPS - 1), field=st.sampled_from(FIELDS),
       value=st.one_of(st.sampled_from(ABSURD), st.floats(allow_nan=True, allow_infinity=True)))
def test_any_single_rejected_sample_recovers_in_documented_steps(clean, controllers, index,
                                                                 field, value):
    tested, reference = controllers
    field, value = _rejected_fault(field, value)
    stream = list(clean)
    stream[index] = _corrupt(clean[index], field, value)
    out = _run(tested, stream)
    truth = _run(reference, clean)
    assert out[index].qp_status == NO_QP
    diffs = [abs(a.gamma_a - b.gamma_a) for a, b in zip(out, truth, strict=True)]
    assert max(diffs[index + RECOVERY_STEPS:]) <= RECOVERY_TOLERANCE
    _check_limits(out, tested.settings)


# -- C == Python ----------------------------------------------------------------------------
SMALL = MPCSettings(horizon=10, torque_moves=5)
# C against Python, N·m: the same arithmetic but for DAQP's sums, which the Python wheel
# (-O3 -fassociative-math, another gcc) rounds differently (measured: below 1e-13 N·m;
# OSQP exports agree exactly). Every step must still take the same branch, with the same
# QP status and iteration count.
C_EXACT = 1e-12


@pytest.fixture(scope="module")
def small_export(tmp_path_factory):
    """A small export (N = 10) with its check program built: ``(folder, controller)``."""
    if not HAVE_MAKE:
        pytest.skip("needs a C compiler and make")
    out = tmp_path_factory.mktemp("small") / "solver"
    export_solver(out, settings=SMALL, track_for_reference=ARC,
                  driver=S4, reference_duration=4.0, reference_speed=60 / 3.6)
    build = subprocess.run(["make", "-C", str(out), "-j2", "build/mpc_share_check"],
                           capture_output=True, text=True)
    assert build.returncode == 0, build.stderr[-2000:]
    controller = SharedControlMPC("partner", track=ARC, vehicle=VEHICLE, driver=S4,
                                  settings=SMALL)
    return out, controller


def _record(controller, stream) -> ReferenceRun:
    """What the controller did on ``stream`` (with the previews it computed), replayable."""
    controller.reset()
    rows = []
    for m in stream:
        rho, far = preview_of(controller, m)
        out = controller.solve(m["t"], m)
        rows.append((m["t"], m.get("s", math.nan), [m[n] for n in MEASUREMENTS], rho, far,
                     out.gamma_a, out.qp_status, out.qp_iter, out.fallback))
    cols = list(zip(*rows, strict=True))
    arrays = [np.array(c, dtype=float) for c in cols]
    return ReferenceRun(t=arrays[0], s=arrays[1], measurements=arrays[2], rho=arrays[3],
                        theta_far=arrays[4], gamma_a=arrays[5], qp_status=arrays[6],
                        qp_iter=arrays[7], fallback=arrays[8])


def _replay(folder, run: ReferenceRun, path, program="build/mpc_share_check", env=None,
            wrapper=()):
    write_reference(path, run, SMALL.horizon)
    return subprocess.run([*wrapper, str(folder / program), str(path)], capture_output=True,
                          text=True, env=env)


def _max_error(output: str) -> float:
    match = re.search(r"max \|gamma_a\(C\) - gamma_a\(Python\)\| = (\S+) N\.m", output)
    assert match, output
    return float(match.group(1))


@needs_make
@settings(max_examples=15, deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@pytest.mark.needs_cc
@given(faults=fault_lists)
def test_c_step_equals_python_on_hostile_streams(small_export, clean, tmp_path_factory,
                                                 faults):
    folder, controller = small_export
    stream = list(clean)
    for index, field, value in faults:
        stream[index] = _corrupt(stream[index], field, value)
    run = _record(controller, stream)
    result = _replay(folder, run, tmp_path_factory.mktemp("replay") / "stream.bin")
    assert result.returncode == 0, result.stdout + result.stderr
    assert _max_error(result.stdout) <= C_EXACT
    assert "differ from Python: 0 / 0 / 0" in result.stdout


def _adversarial(clean) -> list[dict]:
    stream = list(clean)
    for i, (field, value) in enumerate([("theta_near", 1e300), ("v", 1e-300), ("t", 1000.0),
                                        ("gamma_d", math.nan), ("t", -5.0), ("s", math.inf),
                                        ("delta", -math.inf), ("psi_l", 1e3)]):
        stream[5 + 8 * i] = _corrupt(stream[5 + 8 * i], field, value)
    return stream


@pytest.mark.slow
@pytest.mark.skipif(not HAVE_GCC, reason="needs gcc with sanitizers and make")
def test_c_check_clean_under_asan_and_ubsan(small_export, clean, tmp_path):
    folder, controller = small_export
    copy = tmp_path / "asan"
    shutil.copytree(folder, copy, ignore=shutil.ignore_patterns("build"))
    flags = ("-O1 -g -fno-omit-frame-pointer -fsanitize=address,undefined "
             "-fno-sanitize-recover=all -Wall -Wextra -Werror -ffp-contract=off")
    build = subprocess.run(["make", "-C", str(copy), "-j2", "build/mpc_share_check",
                            f"CFLAGS={flags}"], capture_output=True, text=True)
    if build.returncode != 0 and "sanitize" in build.stderr and "cannot find" in build.stderr:
        pytest.skip("sanitizer runtime libraries are not installed")
    assert build.returncode == 0, build.stderr[-2000:]
    binary = copy / "build" / "mpc_share_check"
    symbols = subprocess.run(["nm", str(binary)], capture_output=True, text=True).stdout
    assert "__asan" in symbols and "__ubsan" in symbols  # really instrumented
    env = {**os.environ, "ASAN_OPTIONS": "detect_leaks=1:abort_on_error=0",
           "UBSAN_OPTIONS": "halt_on_error=1:print_stacktrace=1"}
    for name, stream in (("clean", clean), ("hostile", _adversarial(clean))):
        run = _record(controller, stream)
        result = _replay(copy, run, tmp_path / f"{name}.bin", env=env)
        assert result.returncode == 0, result.stdout + result.stderr[-3000:]
        assert "runtime error" not in result.stderr and "ERROR: AddressSanitizer" \
            not in result.stderr
        assert _max_error(result.stdout) <= C_EXACT


@pytest.mark.skipif(shutil.which("valgrind") is None or not HAVE_MAKE,
                    reason="needs valgrind and make")
def test_c_check_clean_under_valgrind(small_export, clean, tmp_path):
    folder, controller = small_export
    run = _record(controller, _adversarial(clean))
    result = _replay(folder, run, tmp_path / "hostile.bin",
                     wrapper=("valgrind", "--error-exitcode=3", "--leak-check=full",
                              "--errors-for-leak-kinds=definite", "-q"))
    assert result.returncode == 0, result.stdout + result.stderr[-3000:]
    assert _max_error(result.stdout) <= C_EXACT
