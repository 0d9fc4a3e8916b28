"""``identify`` and ``inspect`` on input that used to fail late or unclearly: a log
without time, a folder without ``--per-log``, the batch's own summary among the logs,
outputs that cannot be written, mappings that read one column twice, logs whose
``gamma_s`` comes from ``beta`` and ``r``, and logs that cannot be used."""

from __future__ import annotations

import csv
import errno
import json
import tempfile
from pathlib import Path

import numpy as np
import pytest

from mpc_share.cli import main
from mpc_share.identification import identify
from mpc_share.logs import (
    LogError,
    finite_stretches,
    load_mapping,
    no_stretch_problem,
    read_log,
    write_log,
)
from mpc_share.params import load_driver, load_vehicle
from mpc_share.road import load_track
from mpc_share.sim import simulate
from tests._cli import run_cli as run


@pytest.fixture(scope="module")
def short_log():
    """20 s of paper:S1 on meander at 40–80 km/h with noise (a fit takes seconds)."""
    t = np.arange(0.0, 26.0, 0.5)
    profile = (t, (60.0 + 20.0 * np.sin(2 * np.pi * t / 20.0)) / 3.6)
    return simulate(load_track("meander"), load_vehicle(), load_driver("paper:S1"), profile,
                    duration=20.0, motor_noise=0.3, measurement_noise=0.005, seed=4).log


@pytest.fixture
def log_file(short_log, tmp_path):
    path = tmp_path / "logs" / "drive.csv"
    path.parent.mkdir()
    write_log(path, short_log)
    return path


def _no_fit(*args, **kwargs):
    raise AssertionError("the fit started although the command had to stop before it")


def _unwritable_folder() -> Path:
    """A folder no file can be created in, even by root (sysfs refuses new files)."""
    folder = Path("/sys")
    try:
        with tempfile.TemporaryFile(dir=folder):
            pass
    except OSError:
        return folder
    pytest.skip("no folder here refuses new files")


def test_a_log_without_time_is_one_line_naming_t(capsys, tmp_path):
    path = tmp_path / "no_time.csv"
    path.write_text("v,theta_near\n1,0.01\n1,0.02\n1,0.03\n")
    code, out, err = run(capsys, "identify", path, "--out", tmp_path / "r.json")
    assert code == 2 and out == ""
    assert err.count("\n") == 1 and err.startswith("error:") and "column(s): t" in err
    assert not (tmp_path / "r.json").exists()


def test_a_folder_without_per_log_suggests_it(capsys, log_file, monkeypatch):
    monkeypatch.setattr("mpc_share.identification.identify", _no_fit)
    code, _, err = run(capsys, "identify", log_file.parent, "--out", log_file.parent / "r.json")
    assert code == 2 and err.count("\n") == 1
    assert "is a folder" in err and "--per-log" in err


def test_out_dir_equal_to_the_logs_folder_skips_its_own_summary(capsys, log_file):
    folder = log_file.parent
    for _ in range(2):
        code, _, err = run(capsys, "identify", folder, "--per-log", "--out-dir", folder, "-q")
        assert code == 0, err
        assert "skipped" not in err
    with open(folder / "summary.csv") as handle:
        rows = list(csv.DictReader(handle))
    assert [(r["file"], r["status"]) for r in rows] == [("drive.csv", "ok (done before)")]


def test_a_log_named_like_the_summary_is_never_overwritten(capsys, log_file, monkeypatch):
    monkeypatch.setattr("mpc_share.identification.identify", _no_fit)
    mine = log_file.parent / "summary.csv"
    mine.write_bytes(log_file.read_bytes())
    code, _, err = run(capsys, "identify", log_file.parent, "--per-log", "--out-dir",
                       log_file.parent)
    assert code == 2 and "--out-dir" in err and err.count("\n") == 1
    assert mine.read_bytes() == log_file.read_bytes()


def test_unwritable_outputs_fail_before_the_fit(capsys, log_file, tmp_path, monkeypatch):
    monkeypatch.setattr("mpc_share.identification.identify", _no_fit)
    folder = _unwritable_folder()
    for flags in (("--out", folder / "r.json"),
                  ("--out", tmp_path / "r.json", "--plots", folder / "plots")):
        code, _, err = run(capsys, "identify", log_file, *flags)
        assert code == 2 and err.count("\n") == 1 and "cannot" in err, err
    assert not (tmp_path / "r.json").exists()


def test_a_failed_write_leaves_no_plot_folder(capsys, log_file, tmp_path, monkeypatch):
    def full_disk(files):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr("mpc_share.cli._identify.write_files", full_disk)
    plots = tmp_path / "figures" / "fit"
    code, _, err = run(capsys, "identify", log_file, "--out", tmp_path / "r.json",
                       "--plots", plots)
    assert code == 1 and "No space left" in err
    assert not (tmp_path / "figures").exists() and not (tmp_path / "r.json").exists()


def test_a_mapping_reading_one_column_twice_is_refused(capsys, tmp_path, log_file):
    mapping = tmp_path / "twice.toml"
    mapping.write_text('[columns.gamma_s]\ncolumn = "torque"\n'
                       '[columns.gamma_d]\ncolumn = "torque"\n')
    with pytest.raises(LogError, match="gamma_s.*gamma_d.*both read file column 'torque'"):
        load_mapping(mapping)
    code, _, err = run(capsys, "inspect", log_file, "--map", mapping)
    assert code == 2 and err.count("\n") == 1 and "both read file column" in err


def test_inspect_and_identify_agree_on_gamma_s_from_beta_and_r(capsys, tmp_path, short_log):
    log = {k: v for k, v in short_log.items() if k != "gamma_s"}
    log["beta"] = 0.002 * np.sin(log["t"])
    log["r"] = log["v"] * log["rho"]
    path = tmp_path / "states.csv"
    write_log(path, log)
    code, out, err = run(capsys, "inspect", path, "--json")
    assert code == 0, err
    description = json.loads(out)
    assert description["usable_for_identification"] and description["reasons"] == []
    assert "gamma_s" in description["columns"]
    # identify reads the log the same way and accepts it.
    vehicle = load_vehicle()
    read = read_log(path, vehicle=vehicle, fill="split")
    from mpc_share.logs import compute_gamma_s

    np.testing.assert_allclose(read["gamma_s"], compute_gamma_s(log, vehicle), rtol=1e-9,
                               atol=1e-9)


def test_inspect_prints_no_sensor_check_for_an_unusable_log(capsys, tmp_path, short_log):
    path = tmp_path / "degrees.csv"
    write_log(path, {**short_log, "delta_sw": np.degrees(short_log["delta_sw"])})
    code, out, _ = run(capsys, "inspect", path)
    assert code == 3 and "usable for identification: no" in out
    assert "sensor check" not in out
    code, out, _ = run(capsys, "inspect", path, "--json")
    assert code == 3 and json.loads(out)["sensor_check"] is None


# -- inspect and identify agree on whether a log is usable --------------------------------
def _with_nan(log, column, *spans):
    out = {name: values.copy() for name, values in log.items()}
    for start, end in spans:
        out[column][(out["t"] >= start) & (out["t"] < end)] = np.nan
    return out


def _kinds(log):
    states = {name: values for name, values in log.items() if name != "gamma_s"}
    states["beta"] = 0.002 * np.sin(log["t"])
    states["r"] = log["v"] * log["rho"]
    return {
        # Two dropouts inside the identification range: identify splits at them.
        "dropouts": (_with_nan(log, "theta_near", (3.0, 3.4), (6.0, 6.5)), True),
        # Dropouts every 1.5 s over the first half: no stretch of 2 s to fit.
        "dropouts everywhere": (_with_nan(log, "gamma_d", *[(a, a + 0.2) for a in
                                                             np.arange(0.5, 10.5, 1.5)]),
                                False),
        "too short": ({name: values[:150] for name, values in log.items()}, False),
        "missing column": ({name: values for name, values in log.items()
                            if name != "theta_far"}, False),
        "beta and r instead of gamma_s": (states, True),
        # At a standstill for the first 3 s (a log as a car writes it): left out.
        "standstill start": (_with_speed(log, 0.0, 3.0, 0.0), True),
        # Creeping at 1 m/s over the whole identification range: nothing to fit.
        "creeping": (_with_speed(log, 0.0, 10.5, 1.0), False),
    }


def _with_speed(log, start, end, speed):
    out = {name: values.copy() for name, values in log.items()}
    out["v"][(out["t"] >= start) & (out["t"] < end)] = speed
    # The distance travelled with it (the speed's units are checked against it).
    step = np.diff(out["t"]) * 0.5 * (out["v"][1:] + out["v"][:-1])
    out["s"] = out["s"][0] + np.concatenate(([0.0], np.cumsum(step)))
    return out


@pytest.mark.parametrize("kind", ["dropouts", "dropouts everywhere", "too short",
                                  "missing column", "beta and r instead of gamma_s",
                                  "standstill start", "creeping"])
def test_inspect_and_identify_agree(kind, short_log, tmp_path, capsys):
    log, usable = _kinds(short_log)[kind]
    path = tmp_path / "drive.csv"
    write_log(path, log)
    code = main(["inspect", str(path), "--json"])
    out, _ = capsys.readouterr()
    description = json.loads(out)
    assert description["usable_for_identification"] is usable, description["reasons"]
    assert code == (0 if usable else 3)
    vehicle = load_vehicle()
    if usable:
        result = identify(str(path), vehicle, max_iter=30)
        assert np.isfinite(result.params["Kc"].value)
        slow = [w.message for w in result.warnings if w.code == "low_speed"]
        assert slow == (["log 1: 0.0–3.0 s left out: slower than 2 m/s, where no "
                         "lane-keeping driver model holds (standing, parking, creeping)"]
                        if kind == "standstill start" else [])
        assert result.data["identification_range"][0] == 0.0  # the default range, as given
    else:
        with pytest.raises(LogError) as caught:
            identify(str(path), vehicle, max_iter=30)
        # The same reason, word for word, where both name it.
        if kind == "creeping":
            assert "a speed of at least 2 m/s" in description["reasons"][0]
        if kind in ("dropouts everywhere", "creeping"):
            assert str(caught.value).endswith(description["reasons"][0])


def test_finite_stretches_against_counted_rows():
    t = np.arange(0.0, 10.0, 0.01)
    column = np.ones(t.size)
    column[300:320] = np.nan  # 2.99–3.2 s missing: 0–2.99 s and 3.2–9.99 s remain
    column[700] = np.inf
    stretches, dropped = finite_stretches({"t": t, "a": column}, ["a", "gamma_a"])
    assert stretches == [(0, 300), (320, 700), (701, 1000)]
    assert dropped == []
    stretches, dropped = finite_stretches({"t": t, "a": column}, ["a"], span=(2.0, 6.0))
    assert stretches == [(320, 601)]  # 3.2–6.0 s; 2.0–2.99 s is shorter than 2 s
    assert dropped == [(2.0, pytest.approx(2.99))]
    assert no_stretch_problem({"t": t, "a": column}, ["a"], span=(2.0, 4.0)) is not None
    assert no_stretch_problem({"t": t, "a": column}, ["a"]) is None
