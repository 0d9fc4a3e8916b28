"""Hostile input, interruptions and failing disks: every bad input exits 2 with one line
naming the problem and its range, no partial output; Ctrl-C exits 130 with one line;
JSON output is strict JSON; a failed write leaves no temporary file; the compiled cache
loads only what it wrote."""

from __future__ import annotations

import errno
import json
import math
import os
import signal
import subprocess
import sys
import time
import tomllib
from pathlib import Path

import casadi as ca
import numpy as np
import pytest
import tomli_w

from mpc_share import _atomic, _compiled
from mpc_share.cli import main
from mpc_share.cli._common import finite_json
from mpc_share.logs import write_log
from mpc_share.params import data_path, load_driver, load_vehicle
from mpc_share.road import load_track
from mpc_share.sim import simulate
from tests import _tiers as tiers

ROOT = Path(__file__).resolve().parents[1]


def _toml(path: Path, data: dict) -> str:
    path.write_text(tomli_w.dumps(data))
    return str(path)


@pytest.fixture(scope="module")
def inputs(tmp_path_factory):
    """Bad (and a few good) input files, built once: name → path."""
    folder = tmp_path_factory.mktemp("inputs")
    driver = tomllib.loads(data_path("drivers", "default").read_text())
    vehicle = tomllib.loads(data_path("vehicles", "default").read_text())
    files = {
        "T_N": _toml(folder / "tn.toml", {**driver, "T_N": 1e-12}),
        "Kp": _toml(folder / "kp.toml", {**driver, "Kp": 1e300}),
        # every value plausible on its own, the loop unstable (linear poles at +0.5 rad/s)
        "unstable": _toml(folder / "unstable.toml", {**driver, "Kc": 40.0}),
        "Kc_negative": _toml(folder / "kc.toml", {**driver, "Kc": -3.0}),
        "M": _toml(folder / "m.toml", {**vehicle, "M": 1e-9}),
        "Rs": _toml(folder / "rs.toml", {**vehicle, "Rs": 1e9}),
        "segment": str(folder / "seg.toml"),
        "lane": str(folder / "lane.toml"),
        "deep_json": str(folder / "deep.json"),
        "deep_params": str(folder / "deep_params.json"),
        "deep_toml": str(folder / "deep.toml"),
        "horizon": _toml(folder / "horizon.toml", {"horizon": 100000}),
        "settings_ok": _toml(folder / "settings.toml", {"horizon": 20}),
        "existing": str(folder / "existing_file"),
        "mapping_bad": str(folder / "mapping.toml"),
    }
    Path(files["segment"]).write_text('[[segment]]\nkind = "straight"\nlength = 1e9\n')
    Path(files["lane"]).write_text('lane_width = 1e9\n[[segment]]\nkind = "straight"\n'
                                   'length = 100.0\n')
    Path(files["deep_json"]).write_text("[" * 100_000 + "]" * 100_000)
    Path(files["deep_params"]).write_text('{"params": ' + '{"a": ' * 100_000 + "1"
                                          + "}" * 100_000 + "}")
    Path(files["deep_toml"]).write_text("a = " + "[" * 100_000 + "]" * 100_000 + "\n")
    Path(files["existing"]).write_text("keep me\n")
    Path(files["mapping_bad"]).write_text("this is = = not toml\n")
    # Logs: one clean, one with the speed in km/h (median 60 and, slower, median 36).
    logs = folder / "logs"
    logs.mkdir()
    track, veh = load_track("meander"), load_vehicle()
    for name, speed in (("clean", 60 / 3.6), ("kmh", 60 / 3.6), ("kmh_slow", 36 / 3.6)):
        log = simulate(track, veh, load_driver("paper:S1"), speed, duration=12.0).log
        if name.startswith("kmh"):
            log = {**log, "v": log["v"] * 3.6}
        write_log(logs / f"{name}.csv", log)
    files["logs"] = str(logs)
    files["clean_log"] = str(logs / "clean.csv")
    files["kmh_log"] = str(logs / "kmh.csv")
    files["kmh_slow_log"] = str(logs / "kmh_slow.csv")
    return files


# (arguments, text the one-line message must contain); {name} is a file of ``inputs``.
# Every case names the problem; those with a range name the range too.
BAD_INPUTS = [
    # simulate: duration
    (["simulate", "--duration", "0"], "--duration must be > 0 and at most 3600 s"),
    (["simulate", "--duration", "1e9"], "at most 3600 s"),
    (["simulate", "--duration", "inf"], "at most 3600 s"),
    (["simulate", "--duration", "-1"], "--duration must be > 0"),
    (["simulate", "--duration", "nan"], "--duration"),
    # simulate: other ranges
    (["simulate", "--speed", "1e300"], "0.5–80 m/s"),
    (["simulate", "--speed-kmh", "nan"], "0.5–80 m/s"),
    (["simulate", "--dt", "0"], "1e-05–0.01 s"),
    (["simulate", "--dt", "1e-300"], "1e-05–0.01 s"),
    (["simulate", "--log-rate", "1e9"], "1–1000 Hz"),
    (["simulate", "--motor-noise", "-1"], ">= 0"),
    (["simulate", "--far-filter", "nan"], ">= 0"),
    (["simulate", "--gust", "1:2:1e300"], "20000 N"),
    (["simulate", "--gust", "1:nan:100"], "T0:DURATION:FORCE"),
    (["simulate", "--distraction", "-5:2"], "T0 must be >= 0"),
    (["simulate", "--distraction", "1:1e9", "--duration", "5"], "distraction duration"),
    # simulate: parameter files
    (["simulate", "--driver", "{T_N}"], "T_N = 1e-12 is outside its plausible range 0.01–2"),
    (["simulate", "--driver", "{Kp}"], "plausible range 0–20"),
    (["simulate", "--driver", "{unstable}"], "make the closed loop unstable at 16.7 m/s"),
    (["export"], "give --out-dir DIR"),
    (["export", "--fmu", "{out}/controller.zip"], "must end in .fmu"),
    (["export", "--driver-fmu", "{out}/missing/driver.fmu"], "does not exist"),
    (["simulate", "--driver", "{Kc_negative}"], "Kc"),
    (["simulate", "--vehicle", "{M}"], "plausible range 100–50000"),
    (["simulate", "--vehicle", "{Rs}"], "Rs"),
    (["simulate", "--driver", "{deep_json}"], "nested too deeply"),
    (["simulate", "--driver", "{deep_params}"], "nested too deeply"),
    (["simulate", "--driver", "{deep_toml}"], "nested too deeply"),
    (["simulate", "--track", "{segment}"], "at most 100000 m"),
    (["simulate", "--track", "{lane}"], "lane_width must be within 1–20 m"),
    # simulate: the assist
    (["simulate", "--assist", "mpc-partner", "--mpc-settings", "{horizon}"],
     "horizon must be within 2–200"),
    (["simulate", "--mpc-settings", "{settings_ok}"], "needs --assist"),
    (["simulate", "--assist-max", "3"], "needs --assist"),
    (["simulate", "--controller-driver", "paper:S1"], "needs --assist"),
    (["simulate", "--assist", "mpc-partner", "--assist-max", "-1"], "within 0.01–100 N·m"),
    # existing cases
    (["simulate", "--driver", "paper:S9"], "unknown driver"),
    (["simulate", "--track", "nowhere.toml"], "track file not found"),
    (["simulate", "--speed", "10", "--speed-kmh", "36"], "not both"),
    (["simulate", "--far-point", "middle"], "tangent or linear"),
    (["simulate", "--assist", "autopilot"], "--assist"),
    (["simulate", "--nope"], "No such option"),
    (["analyze", "--speed", "fast"], "--speed"),
    (["analyze", "--vehicle", "bus"], "unknown vehicle"),
    # identify
    (["identify", "{kmh_log}"], "km/h"),
    (["identify", "{kmh_slow_log}"], "km/h"),
    (["identify", "{logs}", "--per-log", "--out", "{existing}"], "not a folder"),
    (["identify", "{logs}", "--per-log", "--out", "{out}/res", "--dask",
      "tcp://127.0.0.1:9"], "cannot reach a Dask scheduler"),
    (["identify", "{logs}", "--per-log", "--out", "{out}/res", "--map", "{mapping_bad}"],
     "mapping"),
    (["identify", "{logs}", "--per-log", "--out", "{out}/res", "--rate", "0"], "10–1000 Hz"),
    (["identify", "{logs}", "--per-log", "--out", "{out}/res", "--rate", "nan"], "--rate"),
    (["identify", "{logs}", "--per-log", "--out", "{out}/res", "--track", "nowhere.toml",
      "--ident-range", "P1:P2"], "track file not found"),
    (["identify", "{logs}", "--per-log", "--out", "{out}/res", "--jobs", "0"], "1–64"),
    (["identify", "{clean_log}", "--rate", "-5"], "--rate"),
    # export
    (["export", "--out", "{out}/c", "--horizon", "0"], "2–200"),
    (["export", "--out", "{out}/c", "--horizon", "100000"], "2–200"),
    (["export", "--out", "{out}/c", "--mpc-settings", "{horizon}"], "2–200"),
    (["export", "--out", "{existing}"], "not a folder"),
]


def _expand(args, inputs, out):
    return [a.format(out=out, **inputs) for a in args]


def _snapshot(*folders):
    return {str(p): p.stat().st_size for f in folders for p in Path(f).rglob("*")}


@pytest.mark.parametrize("args,message", BAD_INPUTS, ids=[" ".join(a)[:60] for a, _ in BAD_INPUTS])
def test_bad_input_table(capsys, tmp_path, inputs, args, message):
    argv = _expand(args, inputs, tmp_path)
    if argv[0] == "simulate":
        argv += ["--out", str(tmp_path / "never.csv")]
    before = _snapshot(tmp_path, inputs["logs"], Path(inputs["existing"]).parent)
    code = main(argv)
    out, err = capsys.readouterr()
    assert code == 2, err
    assert err.count("\n") == 1 and err.startswith("error: "), err
    assert message.lower() in err.lower(), err
    assert "Traceback" not in err and "internal error" not in err
    assert _snapshot(tmp_path, inputs["logs"], Path(inputs["existing"]).parent) == before
    assert Path(inputs["existing"]).read_text() == "keep me\n"


def test_json_output_is_strict_json(capsys):
    assert finite_json({"a": math.nan, "b": [math.inf, 1.0, np.float64(-math.inf)],
                        "c": np.array([1.0, math.nan]), "d": True, "e": np.int64(3)}) == \
        {"a": None, "b": [None, 1.0, None], "c": [1.0, None], "d": True, "e": 3}
    code = main(["simulate", "--duration", "3", "--json"])
    out, _ = capsys.readouterr()
    assert code == 0

    def refuse(constant):
        raise AssertionError(f"{constant} in JSON output")

    summary = json.loads(out, parse_constant=refuse)
    assert summary["max_abs_y"] is not None


def test_diverging_simulation_is_bad_input_not_a_crash():
    """A closed loop that blows up (here through an absurd assist) is detected before the
    numbers overflow, as a FloatingPointError naming the time (the CLI exits 2 on it)."""

    class Absurd:
        period = 0.04

        def step(self, t, measurement):
            return 1e9, {}

    with pytest.raises(FloatingPointError, match="diverged at t ="):
        simulate(load_track("meander"), load_vehicle(), load_driver(), 20.0, duration=10.0,
                 assist=Absurd())


# -- interruptions --------------------------------------------------------------------------
def cpu_seconds(pid: int) -> float:
    """CPU time a process has used, s (Linux /proc; 0 where it cannot be read)."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return 0.0
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def _interrupt(args, cpu, tmp_path, timeout=300.0):
    """Run the CLI, send SIGINT once it used ``cpu`` s of CPU (past its imports, however
    loaded the machine is); ``(returncode, stderr)``."""
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    process = subprocess.Popen([sys.executable, "-m", "mpc_share.cli", *args], cwd=tmp_path,
                               stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                               env=env)
    deadline = time.monotonic() + timeout
    while cpu_seconds(process.pid) < cpu and process.poll() is None \
            and time.monotonic() < deadline:
        time.sleep(0.05)
    assert process.poll() is None, "the command ended before it could be interrupted"
    process.send_signal(signal.SIGINT)
    _, err = process.communicate(timeout=60)
    return process.returncode, err


def test_ctrl_c_inside_an_exec_still_exits_130_under_python_m(tmp_path):
    """A Ctrl-C that lands in an exec() of a string (a dataclass created by an import, say)
    used to end ``python -m mpc_share.cli`` by SIGINT (-2) after its one-line message."""
    (tmp_path / "runner.py").write_text(
        "from mpc_share import cli\n"
        "cli._register_commands = lambda: exec('raise KeyboardInterrupt')\n"
        "cli.main(None)\n")
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    result = subprocess.run([sys.executable, "-m", "runner", "simulate"], cwd=tmp_path,
                            capture_output=True, text=True, env=env, timeout=120)
    assert result.returncode == 130, result.stderr
    assert result.stderr.strip() == "error: interrupted"


@pytest.mark.slow
def test_ctrl_c_during_export_exits_130_and_leaves_nothing(tmp_path):
    out = tmp_path / "solver"
    # With the longest horizon the export takes several times the 1.3 CPU s at which it
    # is interrupted (the imports take about 0.6 s): the interruption lands in the
    # recording of the reference run, however fast the machine.
    code, err = _interrupt(["export", "--out", str(out), "--horizon", "200", "--quiet"], 1.3,
                           tmp_path)
    assert code == 130, err
    assert err.strip().splitlines()[-1].startswith("error: interrupted")
    assert len([line for line in err.splitlines() if line.startswith("error")]) == 1
    assert "Traceback" not in err and "internal error" not in err
    assert not out.exists()
    assert [p.name for p in tmp_path.iterdir()] == []  # no temporary sibling either


@pytest.mark.slow
def test_ctrl_c_during_simulate_exits_130_without_output(tmp_path):
    out = tmp_path / "run.csv"
    # A 35 km road at 30 km/h: over an hour of driving, several CPU s even at a thousand
    # times real time; interrupted after 1.5 s, past the imports.
    road = tmp_path / "long.toml"
    bend = ('[[segment]]\nkind = "straight"\nlength = 500.0\n'
            '[[segment]]\nkind = "clothoid"\nlength = 60.0\ncurvature_start = 0.0\n'
            'curvature_end = 0.00166667\n'
            '[[segment]]\nkind = "arc"\nlength = 245.0\nradius = 600.0\n'
            '[[segment]]\nkind = "clothoid"\nlength = 60.0\ncurvature_start = 0.00166667\n'
            'curvature_end = 0.0\n')
    road.write_text('name = "long"\nlane_width = 3.75\n' + bend * 40)
    code, err = _interrupt(["simulate", "--track", str(road), "--assist", "mpc-partner",
                            "--speed-kmh", "30", "--out", str(out), "--quiet"], 1.5, tmp_path)
    assert code == 130, err
    assert err.strip().startswith("error: interrupted") and err.count("\n") == 1, err
    assert not out.exists()


# -- atomic writes --------------------------------------------------------------------------
class _FullDisk:
    """``os`` as seen by ``_atomic``, whose files take ``room`` bytes, then ENOSPC."""

    def __init__(self, room: int) -> None:
        self.room = room

    def __getattr__(self, name):
        return getattr(os, name)

    def fdopen(self, handle, mode="r", *args, **kwargs):
        stream = os.fdopen(handle, mode, *args, **kwargs)
        disk = self

        class Stream:
            def __enter__(self):
                return self

            def __exit__(self, *exc):
                stream.close()

            def write(self, data):
                stream.write(data[:disk.room])
                stream.flush()
                if len(data) > disk.room:
                    raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
                return len(data)

        return Stream()


def test_failed_write_leaves_no_temporary_file(tmp_path, monkeypatch):
    (tmp_path / "b.txt").write_text("old")
    monkeypatch.setattr(_atomic, "os", _FullDisk(room=10))
    with pytest.raises(OSError, match="No space left"):
        _atomic.write_files({tmp_path / "a.txt": "x" * 5, tmp_path / "b.txt": "y" * 100})
    assert sorted(p.name for p in tmp_path.iterdir()) == ["b.txt"]
    assert (tmp_path / "b.txt").read_text() == "old"


# -- compiled cache --------------------------------------------------------------------------
def _square() -> ca.Function:
    x = ca.SX.sym("x")
    return ca.Function("rel_square", [x], [x * x + 1])


needs_cc = tiers.needs_cc(_compiled.c_compiler() is None, "needs a C compiler")


@needs_cc
def test_compiled_cache_refuses_what_it_did_not_write(tmp_path, monkeypatch):
    monkeypatch.setenv("MPC_SHARE_CACHE", str(tmp_path))
    monkeypatch.delenv("MPC_SHARE_NO_COMPILE", raising=False)
    function = _compiled.compiled_cached("rel_square", "t1", _square)
    assert float(function(3.0)) == 10.0
    library = tmp_path / "compiled" / "rel_square_kt1.so"
    record = library.with_name(library.name + ".sha256")
    assert _compiled.trusted_library(library) and record.exists()
    assert (library.stat().st_mode & 0o077) == 0 and (record.stat().st_mode & 0o077) == 0

    # Another library planted under the same name (here: a function computing x³) is
    # refused and replaced by a fresh compilation.
    def cube() -> ca.Function:
        x = ca.SX.sym("x")
        return ca.Function("rel_square", [x], [x * x * x])

    planted = _compiled.compile_function(cube(), library=tmp_path / "planted.so")
    assert float(planted(3.0)) == 27.0
    os.replace(tmp_path / "planted.so", library)
    assert not _compiled.trusted_library(library)
    assert float(_compiled.compiled_cached("rel_square", "t1", _square)(3.0)) == 10.0
    assert _compiled.trusted_library(library)

    # No record, a record that does not match, a library others may write: all refused.
    record.unlink()
    assert not _compiled.trusted_library(library)
    _compiled.compiled_cached("rel_square", "t1", _square)
    record.write_text("0" * 64 + "\n")
    assert not _compiled.trusted_library(library)
    _compiled.compiled_cached("rel_square", "t1", _square)
    os.chmod(library, 0o666)
    assert not _compiled.trusted_library(library)
    link = library.with_name("rel_link.so")
    _compiled.compiled_cached("rel_square", "t1", _square)
    link.symlink_to(library)
    link.with_name(link.name + ".sha256").write_text(record.read_text())
    assert not _compiled.trusted_library(link)


@needs_cc
def test_shared_cache_folder_is_not_used(tmp_path, monkeypatch):
    shared = tmp_path / "shared"
    (shared / "compiled").mkdir(parents=True)
    os.chmod(shared / "compiled", 0o777)
    monkeypatch.setenv("MPC_SHARE_CACHE", str(shared))
    monkeypatch.setattr(_compiled, "_private_dir", None)
    with pytest.warns(RuntimeWarning, match="writable by others"):
        folder = _compiled.cache_dir()
    assert folder != shared / "compiled" and (folder.stat().st_mode & 0o077) == 0
    assert float(_compiled.compiled_cached("rel_square", "t2", _square)(2.0)) == 5.0
    assert list((shared / "compiled").iterdir()) == []


def test_ctrl_c_during_the_first_imports_exits_130_with_one_line(monkeypatch, capsys):
    """A KeyboardInterrupt raised while the command line is being imported."""
    import importlib.abc

    from mpc_share import _entry

    class Interrupting(importlib.abc.MetaPathFinder):
        def find_spec(self, name, path=None, target=None):
            if name == "mpc_share.cli":
                raise KeyboardInterrupt
            return None

    monkeypatch.delitem(sys.modules, "mpc_share.cli", raising=False)
    monkeypatch.setattr(sys, "meta_path", [Interrupting(), *sys.meta_path])
    with pytest.raises(SystemExit) as exit_info:
        _entry.main()
    assert exit_info.value.code == 130
    assert capsys.readouterr().err.strip() == "error: interrupted"
