"""Failures found by the adversarial audit (benchmarks/audit.py), one test each: a wrong
type or a value out of range is refused where it enters the library, with a TypeError or
ValueError naming the argument, instead of an AttributeError deep inside the run or a
result made of a meaningless input."""

from __future__ import annotations

import math

import pytest

import mpc_share as ms
from mpc_share.cli import main


@pytest.fixture(scope="module")
def parts():
    return ms.load_track("meander"), ms.load_vehicle("default"), ms.load_driver("paper:S1")


@pytest.mark.parametrize(("which", "value"), [("track", "meander"), ("vehicle", None),
                                              ("driver", "S1")])
def test_simulate_names_an_argument_of_the_wrong_type(parts, which, value):
    arguments = dict(zip(("track", "vehicle", "driver"), parts, strict=True))
    arguments[which] = value
    with pytest.raises(TypeError, match=f"simulate: {which} must be a"):
        ms.simulate(arguments["track"], arguments["vehicle"], arguments["driver"], 16.0,
                    duration=1.0)


@pytest.mark.parametrize(("keyword", "value", "words"), [
    ("options", 5, "options must be a SimulationOptions"),
    ("assist", "mpc", "assist must have a period and a step"),
])
def test_simulate_refuses_options_and_assists_that_are_not_ones(parts, keyword, value, words):
    with pytest.raises(TypeError, match=words):
        ms.simulate(*parts, 16.0, **{keyword: value})


@pytest.mark.parametrize("speed", ["fast", True])
def test_simulate_refuses_a_speed_that_is_not_a_number(parts, speed):
    with pytest.raises(TypeError, match="speed must be a number"):
        ms.simulate(*parts, speed, duration=1.0)


@pytest.mark.parametrize(("profile", "words"), [
    (([1.0, 0.0], [10.0, 10.0]), "strictly increasing"),
    (([0.0, 1.0, 1.0], [10.0, 10.0, 10.0]), "strictly increasing"),
    (([0.0, 1.0], [10.0]), "one length"),
    ((["a", "b"], [10.0, 10.0]), "pair"),
])
def test_simulate_refuses_a_speed_profile_whose_times_do_not_increase(parts, profile, words):
    with pytest.raises(ValueError, match=words):
        ms.simulate(*parts, profile, duration=1.0)


def test_a_good_speed_profile_still_runs(parts):
    result = ms.simulate(*parts, ([0.0, 2.0], [15.0, 17.0]), duration=1.0)
    assert result.log["t"][-1] == pytest.approx(1.0, abs=0.011)
    assert result.log["v"][-1] == pytest.approx(16.0, abs=0.06)  # halfway up the ramp


@pytest.mark.parametrize("field", ["duration", "dt", "motor_noise"])
def test_simulation_options_refuse_numbers_written_as_strings(field):
    with pytest.raises(ValueError, match="must be a number"):
        ms.SimulationOptions(**{field: "0.001"})


@pytest.mark.parametrize(("changes", "words"), [
    ({"f_max": math.inf}, "f_max must be within"),
    ({"f_min": math.nan}, "f_min must be within"),
    ({"f_min": 5.0, "f_max": 1.0}, "f_min < f_max"),
    ({"points": 1}, "points must be a whole number"),
    ({"points": 2.5}, "points must be a whole number"),
])
def test_library_analyze_refuses_a_bode_range_it_cannot_compute(parts, changes, words):
    _, vehicle, driver = parts
    with pytest.raises(ValueError, match=words):
        ms.analyze(vehicle, driver, 20.0, **changes)


def test_cli_analyze_names_its_flag_for_the_same_check(capsys):
    assert main(["analyze", "--points", "1"]) == 2
    out, err = capsys.readouterr()
    assert out == "" and err.strip().splitlines() == [
        "error: --points must be a whole number within 2–10000, got 1"]


@pytest.mark.parametrize(("key", "spec"), [("ident_range", "5:1"),
                                           ("valid_range", "nan:3"),
                                           ("ident_range", "0:inf")])
def test_identify_options_refuse_reversed_or_non_finite_seconds(key, spec):
    with pytest.raises(ValueError, match="END > START"):
        ms.IdentifyOptions(**{key: spec})


def test_identify_options_keep_marker_names_for_the_fit():
    assert ms.IdentifyOptions(ident_range="start:bend1").ident_range == "start:bend1"


@pytest.mark.parametrize(("keyword", "words"), [("options", "options must be an IdentifyOptions"),
                                                ("vehicle", "vehicle must be a VehicleParams")])
def test_identify_names_an_argument_of_the_wrong_type(keyword, words):
    with pytest.raises(TypeError, match=words):
        ms.identify("log.csv", **{keyword: "x"})


def _limited_run(folder, *args: str, limit: int):
    """``mpc-share ARGS`` in ``folder`` under ``ulimit -f LIMIT`` (bytes; EFBIG, no kill)."""
    import os
    import resource
    import signal
    import subprocess
    import sys

    def file_size_limit() -> None:
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)

    env = {**os.environ, "PYTHONPATH": os.pathsep.join(sys.path)}
    return subprocess.run([sys.executable, "-m", "mpc_share", *args], cwd=folder, env=env,
                          capture_output=True, text=True, preexec_fn=file_size_limit,
                          timeout=300, check=False)


@pytest.mark.parametrize(("name", "limit"), [("o.csv", 0), ("o.parquet", 0), ("o.csv", 4096)])
def test_a_refused_log_write_leaves_no_file_and_names_it(tmp_path, name, limit):
    # The header refused (limit 0) used to move an empty file into place; a refusal at
    # the last flush left the temporary file.
    run = _limited_run(tmp_path, "simulate", "--duration", "20", "-o", name, limit=limit)
    lines = run.stderr.strip().splitlines()
    assert run.returncode == 1, run.stderr
    assert len(lines) == 1 and lines[0].startswith("error: ") and f"({name})" in lines[0]
    assert "File too large" in lines[0]
    assert list(tmp_path.iterdir()) == []


def test_a_refused_fmu_build_file_names_the_fmu(tmp_path):
    # The driver FMU's temporary sources failed with a bare "File too large".
    run = _limited_run(tmp_path, "export", "--driver-fmu", "d.fmu", limit=4096)
    lines = run.stderr.strip().splitlines()
    assert run.returncode == 1, run.stderr
    assert lines[-1] == "error: File too large (d.fmu)"
    assert list(tmp_path.iterdir()) == []


def test_a_refused_sweep_table_names_it(tmp_path):
    (tmp_path / "plan.toml").write_text('drivers = ["paper:S1"]\ntracks = ["meander"]\n'
                                        'speeds_kmh = [60]\nmodes = ["none"]\n'
                                        'duration = 1.0\n')
    run = _limited_run(tmp_path, "sweep", "plan.toml", "-o", "sw", "--no-plot", limit=4096)
    assert run.returncode == 1, run.stderr
    last = run.stderr.strip().splitlines()[-1]
    assert last.startswith("error: ") and "File too large (sw/sweep.parquet)" in last
    assert not (tmp_path / "sw" / "sweep.parquet").exists()
    assert [p.name for p in (tmp_path / "sw").iterdir()] == ["runs"]  # kept to resume


# /sys refuses new files even to root, whom permission bits do not stop.
@pytest.mark.skipif(not __import__("pathlib").Path("/sys").is_dir(), reason="needs /sys")
@pytest.mark.parametrize(("args", "option"), [
    (["export", "--driver-fmu", "/sys/o.fmu"], "--driver-fmu /sys/o.fmu"),
    (["export", "--horizon", "5", "-o", "{tmp}/ex", "--fmu", "/sys/o.fmu"], "--fmu /sys/o.fmu"),
    (["export", "-o", "/sys/ex"], "--out-dir /sys/ex"),
    (["sweep", "{tmp}/plan.toml", "-o", "/sys/sw"], "--out /sys/sw"),
    (["analyze", "--plots", "/sys/figures"], "--plots /sys/figures"),
    (["simulate", "--duration", "1", "-o", "/sys/o.csv"], "--out /sys/o.csv"),
    (["demo", "-o", "/sys/demo"], "--out-dir /sys/demo"),
])
def test_a_read_only_output_place_is_refused_before_any_work(tmp_path, capsys, args, option):
    # These ran the whole export or sweep first, then failed on the write.
    (tmp_path / "plan.toml").write_text('drivers = ["paper:S1"]\ntracks = ["meander"]\n'
                                        'speeds_kmh = [60]\nmodes = ["none"]\n')
    assert main([a.format(tmp=tmp_path) for a in args]) == 2
    out, err = capsys.readouterr()
    assert err.strip().splitlines() == [f"error: {option}: cannot write in /sys"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["plan.toml"]
