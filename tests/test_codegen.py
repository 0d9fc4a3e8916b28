"""C export: the generated step reproduces the Python controller, torque by torque.

The module fixture exports the default solver (partner, N = 50, double) once and builds it
with ``make -j2 check``; the replay compares every torque of a recorded 10–30 m/s
closed-loop run with the Python controller's (bound 1e-6 N·m). Building takes about a
minute on two cores; the single-precision build is marked ``slow``.
"""

import json
import re
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from mpc_share._compiled import c_compiler
from mpc_share.cli import main
from mpc_share.codegen import (
    DOUBLE_TOLERANCE,
    FLOAT_TOLERANCE,
    CodegenError,
    check_no_error_directive,
    export_solver,
    read_reference,
)
from mpc_share.codegen import _export as codegen
from mpc_share.codegen._reference import REFERENCE_CLOCK_JUMP, REFERENCE_FAULTS
from tests import _tiers as tiers

pytestmark = pytest.mark.needs_cc

HAVE_CC = c_compiler() is not None and shutil.which("make") is not None
needs_cc = tiers.needs_cc(not HAVE_CC, "needs a C compiler and make")
FORBIDDEN = ("malloc", "calloc", "realloc", "free", "printf", "fprintf", "puts", "vprintf")


def _make(folder, *targets):
    return subprocess.run(["make", "-C", str(folder), "-j2", *targets], capture_output=True,
                          text=True)


def _max_error(output: str) -> float:
    match = re.search(r"max \|gamma_a\(C\) - gamma_a\(Python\)\| = (\S+) N\.m", output)
    assert match, output
    return float(match.group(1))


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    """The default export, built and checked once: ``(info, make check result)``."""
    out = tmp_path_factory.mktemp("export") / "solver"
    info = export_solver(out)
    result = _make(out, "check") if HAVE_CC else None
    return info, result


def test_reference_run_exercises_speed_changes_and_fallbacks(exported):
    info, _ = exported
    ref = read_reference(info.out_dir / "reference.bin")
    # The file holds exactly what the Python controller saw and returned.
    np.testing.assert_array_equal(ref.gamma_a, info.reference.gamma_a)
    np.testing.assert_array_equal(ref.measurements, info.reference.measurements)
    v = ref.measurements[:, 0]
    assert np.nanmin(v) < 10.5 and np.nanmax(v) > 29.5
    assert np.sum(ref.fallback == 1) >= 1 and np.sum(ref.fallback == 2) >= 1
    assert np.all(np.abs(ref.gamma_a) <= 5.0 + 1e-12)
    assert (info.out_dir / "README.md").read_text().count("-Wparentheses") == 1
    # The absurd samples and the clock jumps are in the run, each rejected alone: the
    # step after each is solved again (the controller is not disabled by one sample).
    faulty = sorted([*REFERENCE_FAULTS, REFERENCE_CLOCK_JUMP[0]])
    np.testing.assert_array_equal(ref.qp_status[faulty], 0)
    np.testing.assert_array_equal(ref.qp_status[[k + 1 for k in faulty]], 1)
    assert ref.measurements[300, 1] == 1e300 and ref.measurements[420, 0] == 1e-300
    assert ref.t[540] - ref.t[539] == pytest.approx(1000.04)


@needs_cc
def test_make_check_matches_python_controller(exported):
    info, result = exported
    assert result.returncode == 0, result.stdout[-3000:] + result.stderr[-3000:]
    assert "CHECK PASSED" in result.stdout
    assert _max_error(result.stdout) <= DOUBLE_TOLERANCE
    updates = int(re.search(r"(\d+) matrix updates", result.stdout).group(1))
    assert updates > 100  # the speed sweep rebuilt the QP matrices many times
    assert "differ from Python: 0 / 0 / 0" in result.stdout


def test_default_export_runs_daqp_with_a_stated_cap_and_bound(exported):
    """DAQP (the default): its sources and licence are in the folder, the header states
    the iteration cap and the step-time bound, and the C step is told to use it."""
    from mpc_share.codegen._daqp import step_bound_us
    from mpc_share.mpc import MPCSettings

    info, _ = exported
    out = info.out_dir
    assert (out / "daqp" / "LICENSE").read_text().startswith("MIT License")
    assert sorted(p.name for p in (out / "daqp" / "src").glob("*.c"))
    config = (out / "mpc_share_config.h").read_text()
    assert "#define MPC_SHARE_SOLVER_DAQP 1" in config
    assert f"#define MPC_SHARE_QP_ITER_CAP {MPCSettings().qp.daqp.iter_limit}" in config
    bound = float(re.search(r"#define MPC_SHARE_STEP_BOUND_US (\S+)", config).group(1))
    assert bound == pytest.approx(step_bound_us(MPCSettings())) and bound > 0
    header = (out / "mpc_share_step.h").read_text()
    assert "QP solver: DAQP" in header and "MPC_SHARE_QP_ITERATION_CAP = 7" in header
    meta = json.loads((out / "export.json").read_text())
    assert meta["qp"]["solver"] == "daqp" and meta["reference"]["iteration_cap_hits"] == 0


@needs_cc
def test_check_fails_on_a_wrong_torque(exported, tmp_path):
    info, result = exported
    assert result.returncode == 0
    data = np.fromfile(info.out_dir / "reference.bin", dtype="<f8")
    steps, width = int(data[2]), int(data[3])
    records = data[4:].reshape(steps, width)
    records[steps // 2, -4] += 1e-5  # gamma_a of one step: 10x the bound
    corrupted = tmp_path / "corrupted.bin"
    data.tofile(corrupted)
    run = subprocess.run([str(info.out_dir / "build" / "mpc_share_check"), str(corrupted)],
                         capture_output=True, text=True)
    assert run.returncode == 1
    assert 9e-6 < _max_error(run.stdout) < 1.1e-5


@needs_cc
def test_step_objects_use_no_heap_and_no_stdio(exported):
    info, result = exported
    assert result.returncode == 0
    objects = sorted((info.out_dir / "build").glob("*.o"))
    assert len(objects) > 10
    nm = subprocess.run(["nm", "-u", *map(str, objects)], capture_output=True, text=True,
                        check=True)
    undefined = set(re.findall(r"\bU\s+(\S+)", nm.stdout))
    assert not undefined & set(FORBIDDEN), undefined & set(FORBIDDEN)
    audit = _make(info.out_dir, "audit")
    assert audit.returncode == 0 and "audit passed" in audit.stdout


@needs_cc
@pytest.mark.slow
def test_float_export_matches_within_its_bound(tmp_path):
    out = tmp_path / "solver_float"
    export_solver(out, use_float=True)
    result = _make(out, "check")
    assert result.returncode == 0, result.stdout[-3000:] + result.stderr[-3000:]
    assert _max_error(result.stdout) <= FLOAT_TOLERANCE
    assert "#define MPC_SHARE_FLOAT 1" in (out / "mpc_share_config.h").read_text()


@needs_cc
@pytest.mark.slow
def test_iteration_cap_fallbacks_match(tmp_path):
    from mpc_share.mpc import MPCSettings, OSQPOptions, QPOptions

    # The OSQP export (the solver that remains selectable), with a cap it hits.
    out = tmp_path / "solver_capped"
    info = export_solver(out, settings=MPCSettings(qp=QPOptions(
                             solver="osqp", osqp=OSQPOptions(max_iter=10))),
                         reference_duration=60.0)
    assert "#define MPC_SHARE_SOLVER_DAQP 0" in (out / "mpc_share_config.h").read_text()
    capped = info.reference.qp_status == 7  # OSQP: iteration cap
    assert capped.sum() >= 10 and np.all(info.reference.fallback[capped] > 0)
    result = _make(out, "check")
    assert result.returncode == 0, result.stdout[-3000:] + result.stderr[-3000:]
    assert _max_error(result.stdout) <= DOUBLE_TOLERANCE
    assert "differ from Python: 0 / 0 / 0" in result.stdout


def test_error_directive_is_detected(tmp_path):
    (tmp_path / "sub").mkdir()
    (tmp_path / "sub" / "fine.c").write_text("int error_count;  /* #error in a comment */\n")
    check_no_error_directive(tmp_path)
    (tmp_path / "sub" / "plugin.c").write_text("#include <x.h>\n  #  error not supported\n")
    with pytest.raises(CodegenError, match=r"sub/plugin\.c.*#error"):
        check_no_error_directive(tmp_path)


def test_export_fails_loudly_and_leaves_nothing(tmp_path, monkeypatch):
    real = codegen.generate_casadi

    def broken(functions, folder, real_type):
        names = real(functions, folder, real_type)
        (folder / names[0]).write_text("#error code generation not supported\n")
        return names

    monkeypatch.setattr(codegen, "generate_casadi", broken)
    out = tmp_path / "build" / "nested" / "solver"  # missing parents are created...
    with pytest.raises(CodegenError, match="#error"):
        export_solver(out, reference_duration=2.0)
    assert list(tmp_path.iterdir()) == []  # ...and removed again on failure


def _exported_horizon(folder: Path) -> tuple[int, int, int]:
    """N as the export records it: ``export.json``, ``mpc_share_config.h``, the settings."""
    meta = json.loads((folder / "export.json").read_text())
    config = (folder / "mpc_share_config.h").read_text()
    match = re.search(r"#define MPC_SHARE_HORIZON (\d+)", config)
    assert match, config[:400]
    return meta["horizon"], int(match.group(1)), meta["settings"]["horizon"]


def test_export_is_of_the_controller_as_set_up(tmp_path):
    """A controller set up with N = 30 exports N = 30 (the settings own the horizon)."""
    from mpc_share.mpc import Limits, MPCSettings, SharedControlMPC
    from mpc_share.params import load_driver, load_vehicle
    from mpc_share.road import load_track

    settings = MPCSettings(horizon=30, torque_moves=6, limits=Limits(gamma_a_max=4.0))
    controller = SharedControlMPC("disturbance", track=load_track("bend150"),
                                  vehicle=load_vehicle(), driver=load_driver("paper:S2"),
                                  settings=settings)
    info = controller.export_c(tmp_path / "solver", reference_duration=2.0)
    assert info.horizon == 30 and info.mode == "disturbance"
    assert _exported_horizon(info.out_dir) == (30, 30, 30)
    meta = json.loads((info.out_dir / "export.json").read_text())
    assert MPCSettings.from_mapping(meta["settings"]) == settings
    assert (meta["driver"], meta["track"], meta["mode"]) == ("S2", "bend150", "disturbance")
    assert meta["lane_width_m"] == controller.track.lane_width
    assert (info.n_variables, info.n_constraints) == (controller.formulation.n,
                                                      controller.formulation.m)
    config = (info.out_dir / "mpc_share_config.h").read_text()
    assert re.search(r"#define MPC_SHARE_GAMMA_A_MAX 4(\.0*)?\b", config), config[:2000]
    # The reference run is 30-step previews of this controller, which is left reset.
    assert info.reference.rho.shape[1] == 30 and controller.last is None
    # The one-call wrapper exports the same set-up.
    again = export_solver(tmp_path / "again", mode="disturbance", driver="paper:S2",
                          settings=settings, track_for_reference="bend150",
                          reference_duration=2.0)
    assert _exported_horizon(again.out_dir) == (30, 30, 30)
    np.testing.assert_array_equal(again.reference.gamma_a, info.reference.gamma_a)


def test_export_refuses_the_adaptive_mode(tmp_path):
    from mpc_share.mpc import AdaptiveSharedControlMPC
    from mpc_share.params import load_driver, load_vehicle
    from mpc_share.road import load_track

    controller = AdaptiveSharedControlMPC(track=load_track("bend150"), vehicle=load_vehicle(),
                                          driver=load_driver("paper:S1"))
    with pytest.raises(ValueError, match="not 'adaptive'"):
        controller.export_c(tmp_path / "solver", reference_duration=1.0)
    assert list(tmp_path.iterdir()) == []


def test_export_cli_horizon_overrides_the_settings_file_only_when_given(capsys, tmp_path):
    settings = tmp_path / "mpc.toml"
    settings.write_text("horizon = 14\ntorque_moves = 4\n")
    common = ["--track", "bend150", "--mpc-settings", str(settings), "--quiet"]
    code, _, err = _cli(capsys, "export", "--out", str(tmp_path / "file"), *common)
    assert code == 0, err
    assert _exported_horizon(tmp_path / "file") == (14, 14, 14)
    code, _, err = _cli(capsys, "export", "--out", str(tmp_path / "flag"), "--horizon", "12",
                        *common)
    assert code == 0, err
    assert _exported_horizon(tmp_path / "flag") == (12, 12, 12)


def _cli(capsys, *args):
    code = main(list(args))
    out, err = capsys.readouterr()
    return code, out, err


@pytest.mark.parametrize("args,message", [
    (["--horizon", "0"], "--horizon"),
    (["--mode", "bogus"], "--mode"),
    (["--driver", "no_such_driver.toml"], "no_such_driver"),
])
def test_export_cli_bad_input(capsys, tmp_path, args, message):
    out = tmp_path / "solver"
    code, _, err = _cli(capsys, "export", "--out", str(out), *args)
    assert code == 2
    assert err.startswith("error:") and message in err and len(err.strip().splitlines()) == 1
    assert not out.exists() and list(tmp_path.iterdir()) == []


def test_export_cli_refuses_foreign_folders(capsys, tmp_path):
    (tmp_path / "notes.txt").write_text("mine\n")
    code, _, err = _cli(capsys, "export", "--out", str(tmp_path / "notes.txt"))
    assert code == 2 and "not a folder" in err
    foreign = tmp_path / "foreign"
    foreign.mkdir()
    (foreign / "keep.txt").write_text("mine\n")
    code, _, err = _cli(capsys, "export", "--out", str(foreign))
    assert code == 2 and "not an earlier export" in err
    assert (foreign / "keep.txt").read_text() == "mine\n"
    code, _, err = _cli(capsys, "export", "--out", str(tmp_path / "notes.txt" / "solver"))
    assert code == 2 and "not a folder" in err


@pytest.mark.parametrize("args", [["--steps", "3"], ["--peer-every", "0"],
                                  ["--horizon", "500"], ["--plot", "times.jpg"]])
def test_bench_cli_bad_input(capsys, args):
    code, out, err = _cli(capsys, "bench", *args)
    assert code == 2 and out == ""
    assert err.startswith("error:") and len(err.strip().splitlines()) == 1


@needs_cc
@pytest.mark.slow
def test_bench_json_times_all_three_on_one_run(capsys, tmp_path):
    """``mpc-share bench --json`` on a short run: C equals Python, every part is timed."""
    plot = tmp_path / "times.png"
    code, out, err = _cli(capsys, "bench", "--steps", "60", "--peer-every", "20",
                          "--no-sweep", "--json", "--plot", str(plot))
    assert code == 0, err
    assert "warning" not in err.lower(), err  # the peers' libraries print nothing of theirs
    report = json.loads(out)
    assert report["c_matches_python"]["passed"] and report["c_matches_python"][
        "max_abs_diff_Nm"] <= DOUBLE_TOLERANCE
    assert report["horizon"] == 50 and report["run"]["steps"] == 60
    # Python's first step (OSQP set-up) is reported apart; C and Python time the same steps.
    assert report["python"]["steps"] == 59 and report["c"]["steps"] == 60
    assert report["python_setup_step_us"] > 0
    # do-mpc's first make_step is reported apart; IPOPT's solves are all timed.
    assert report["peer"]["name"] == "do-mpc" and report["peer"]["steps"] == 2
    assert report["peer"]["not_solved"] == 0 and report["peer"]["first_step_us"] > 0
    assert report["peer_ipopt"]["steps"] == 3 and report["peer_vs_osqp"]["ipopt_not_solved"] == 0
    assert report["solver"]["name"] == "daqp" and report["solver"]["cap_hits"] == {
        "python": 0, "c": 0}
    for name in ("python", "c", "peer", "peer_ipopt"):
        s = report[name]
        assert 0 < s["median_us"] <= s["p90_us"] <= s["p99_us"] <= s["max_us"]
    ratio = report["peer"]["median_us"] / report["c"]["median_us"]
    assert report["ratios"]["peer_over_c_median"] == pytest.approx(ratio)
    assert report["settings"]["osqp"]["check_termination"] == report["settings"]["mpc"][
        "qp"]["osqp"]["check_interval"]
    assert plot.stat().st_size > 0


@needs_cc
def test_the_documented_c_program_compiles_and_never_falls_back(exported, tmp_path):
    """The complete program of docs/c-export.md, as a user copies it: it fills every field
    of the generated measurement struct, builds warning-free and steps 200 times on
    QP torques (it exits non-zero on any fallback)."""
    from pathlib import Path

    info, result = exported
    assert result.returncode == 0
    page = (Path(__file__).resolve().parent.parent / "docs" / "c-export.md").read_text()
    programs = [block for block in re.findall(r"```c\n(.*?)```", page, re.S)
                if "int main" in block]
    assert len(programs) == 1
    program = programs[0]
    header = (info.out_dir / "mpc_share_step.h").read_text()
    struct = re.search(r"typedef struct \{(.*?)\} mpc_share_measurement;", header, re.S)
    fields = re.findall(r"double (\w+);", struct.group(1))
    assert fields[0] == "t" and len(fields) == 11
    assert sorted(re.findall(r"\.(\w+) =", program)) == sorted(fields)
    source = tmp_path / "demo.c"
    source.write_text(program)
    build = subprocess.run([c_compiler(), "-Wall", "-Wextra", "-Werror", f"-I{info.out_dir}",
                            str(source), str(info.out_dir / "build" / "libmpc_share.a"),
                            "-lm", "-o", str(tmp_path / "demo")],
                           capture_output=True, text=True)
    assert build.returncode == 0, build.stderr
    run = subprocess.run([str(tmp_path / "demo")], capture_output=True, text=True)
    assert run.returncode == 0, run.stdout + run.stderr
    assert "0 fallbacks" in run.stdout
    torque = float(re.search(r"torque after 200 steps: (\S+) N\.m", run.stdout).group(1))
    assert abs(torque) <= 5.0  # within the default torque limit


needs_arm = pytest.mark.skipif(shutil.which("arm-none-eabi-gcc") is None
                               or shutil.which("make") is None,
                               reason="needs arm-none-eabi-gcc (gcc-arm-none-eabi) and make")


@needs_arm
def test_float_export_cross_compiles_links_bare_metal_and_replays_on_a_cortex_m4(tmp_path):
    """The single-precision export on its target: the export measured flash and RAM with
    the cross compiler, ``make mcu`` links warning-free, and (with qemu) every step of
    the reference run on an emulated Cortex-M4 gives the Python torque within the float
    bound."""
    out = tmp_path / "solver"
    export_solver(out, use_float=True, reference_duration=20.0)
    meta = json.loads((out / "export.json").read_text())["mcu"]
    assert meta["flags"].startswith("-mcpu=cortex-m4")
    assert meta["flash_bytes"] == meta["text_bytes"] + meta["data_bytes"]
    assert meta["ram_bytes"] == meta["data_bytes"] + meta["bss_bytes"]
    # Lower bound: the static arrays the step must keep (QP matrices, plan, workspace).
    assert 20_000 < meta["ram_bytes"] < 192 * 1024 and 50_000 < meta["flash_bytes"] < 1 << 20
    assert f"flash {meta['flash_bytes'] / 1024:.1f} KiB" in (out / "README.md").read_text()
    assert not (out / "build").exists()
    done = _make(out, "mcu")
    assert done.returncode == 0, done.stderr[-2000:]
    sizes = re.search(r"mcu: flash (\d+) bytes .* RAM (\d+) bytes", done.stdout)
    assert (int(sizes.group(1)), int(sizes.group(2))) == (meta["flash_bytes"],
                                                          meta["ram_bytes"])
    elf = (out / "build" / "mcu" / "mpc_share_mcu.elf").read_bytes()
    assert elf[:4] == b"\x7fELF" and elf[18] == 40  # e_machine EM_ARM
    if shutil.which("qemu-system-arm") is None:
        return
    replay = subprocess.run(["make", "-C", str(out), "mcu-replay"], capture_output=True,
                            text=True, timeout=600)
    assert replay.returncode == 0, replay.stdout[-2000:] + replay.stderr[-2000:]
    printed = replay.stdout + replay.stderr  # qemu prints semihosting output on stderr
    steps = re.findall(r"^step (\d+) (\d+) (-?\d+) ([01])$", printed, re.M)
    assert len(steps) == read_reference(out / "reference.bin").steps
    assert "steps beyond the tolerance: 0" in printed
