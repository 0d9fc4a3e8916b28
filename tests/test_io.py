"""Tests of mpc_share.logs: log formats, validation, column mappings (docs/log-format.md)."""

from __future__ import annotations

import csv
import math
import re
import sys
import warnings
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

pytest.importorskip("hypothesis")

from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

import mpc_share.logs as io
from mpc_share.logs import LogError, LogWarning, _writers

RATE_HZ = 100.0


def make_log(n_samples: int = 500, rate_hz: float = RATE_HZ) -> dict[str, np.ndarray]:
    """A plausible log (docs/log-format.md): 5 s at 100 Hz, angles in rad, speed in m/s."""
    t = np.arange(n_samples) / rate_hz
    return {
        "t": t,
        "v": 20.0 + 0.5 * np.sin(0.3 * t),
        "theta_near": 0.02 * np.sin(t),
        "theta_far": 0.1 * np.cos(0.5 * t),
        "delta_sw": 0.3 * np.sin(0.7 * t),
        "gamma_s": 1.5 * np.sin(0.7 * t + 0.1),
        "gamma_d": 2.0 * np.cos(0.7 * t),
        "heading": 0.05 * t,
        "lap_marker": np.floor(t),
    }


def write_cells(path: Path, header: list[str], rows: list[list[object]]) -> Path:
    with path.open("w", newline="") as handle:
        writer = csv.writer(handle)
        writer.writerow(header)
        writer.writerows(rows)
    return path


def write_table(path: Path, log: dict[str, np.ndarray]) -> Path:
    """Write a CSV without the library, so malformed values reach the reader untouched."""
    rows = [[repr(float(value)) for value in row] for row in zip(*log.values(), strict=True)]
    return write_cells(path, list(log), rows)


def assert_same_log(actual: dict[str, np.ndarray], expected: dict[str, np.ndarray]) -> None:
    assert set(actual) == set(expected)
    for name, values in expected.items():
        assert actual[name].dtype == np.float64
        np.testing.assert_array_equal(actual[name], values, err_msg=name)


# --------------------------------------------------------------------------- formats


@pytest.mark.parametrize("suffix", [".csv", ".parquet"])
def test_write_read_round_trip_is_exact(tmp_path: Path, suffix: str) -> None:
    log = make_log()
    log["lap_marker"] = log["lap_marker"] + 1 / 3  # a value without a short decimal form
    path = tmp_path / f"log{suffix}"
    io.write_log(path, dict(reversed(log.items())))
    result = io.read_log(path)
    assert_same_log(result, log)
    assert list(result) == [*io.REQUIRED_COLUMNS, "heading", "lap_marker"]


@pytest.mark.parametrize("suffix", [".csv", ".parquet"])
def test_simulated_log_round_trip_is_exact(tmp_path: Path, suffix: str, s1_log) -> None:
    path = tmp_path / f"s1{suffix}"
    io.write_log(path, s1_log)
    assert_same_log(io.read_log(path), s1_log)


def test_written_csv_puts_spec_columns_first(tmp_path: Path) -> None:
    log = make_log()
    path = tmp_path / "log.csv"
    io.write_log(path, {"lap_marker": log["lap_marker"], "gamma_a": log["t"] * 0, **log})
    header = path.read_text().splitlines()[0].split(",")
    assert header == [*io.REQUIRED_COLUMNS, "gamma_a", "heading", "lap_marker"]


def test_mdf4_round_trip(tmp_path: Path) -> None:
    from asammdf import MDF, Signal

    log = make_log()
    path = tmp_path / "log.mf4"
    with MDF(version="4.10") as mdf:
        mdf.append([Signal(samples=values, timestamps=log["t"], name=name)
                    for name, values in log.items() if name != "t"])
        mdf.save(path, overwrite=True)
    assert_same_log(io.read_log(path), log)


def test_mdf_channels_on_different_time_bases_need_rate(tmp_path: Path) -> None:
    from asammdf import MDF, Signal

    log = make_log()
    slow_t = log["t"][::2]
    path = tmp_path / "log.mf4"
    with MDF(version="4.10") as mdf:
        mdf.append([Signal(samples=log[name], timestamps=log["t"], name=name)
                    for name in io.REQUIRED_COLUMNS if name not in ("t", "gamma_d")])
        mdf.append([Signal(samples=2.0 * slow_t, timestamps=slow_t, name="gamma_d")])
        mdf.save(path, overwrite=True)
    with pytest.raises(LogError, match="different time bases.*rate=HZ"):
        io.read_log(path)
    with pytest.warns(LogWarning, match="resampled"):
        result = io.read_log(path, rate=50.0)
    np.testing.assert_allclose(np.diff(result["t"]), 0.02, rtol=1e-9)
    # gamma_d = 2·t is linear, so linear interpolation reproduces it
    np.testing.assert_allclose(result["gamma_d"], 2.0 * result["t"], atol=1e-12)


def test_mat_round_trip_and_non_vector_variables(tmp_path: Path) -> None:
    import scipy.io

    log = make_log()
    path = tmp_path / "log.mat"
    scipy.io.savemat(path, {**log, "calibration": np.eye(3)})
    with pytest.warns(LogWarning, match="'calibration'.*dropped"):
        result = io.read_log(path)
    assert_same_log(result, log)

    scipy.io.savemat(path, {**log, "theta_far": np.ones((3, 3))})
    with pytest.raises(LogError, match="column 'theta_far': not a numeric vector"):
        io.read_log(path)


def test_mdf_without_asammdf_says_how_to_install(tmp_path: Path,
                                                 monkeypatch: pytest.MonkeyPatch) -> None:
    path = tmp_path / "log.mf4"
    path.write_bytes(b"not really mdf")
    monkeypatch.setitem(sys.modules, "asammdf", None)  # makes `import asammdf` fail
    with pytest.raises(LogError, match=r"pip install mpc-share\[mdf\]"):
        io.read_log(path)


@pytest.mark.parametrize("suffix", [".mf4", ".parquet", ".mat"])
def test_corrupt_binary_files(tmp_path: Path, suffix: str) -> None:
    path = tmp_path / f"log{suffix}"
    path.write_bytes(b"\x00garbage" * 10)
    with pytest.raises(LogError, match=str(path.name)):
        io.read_log(path)


# --------------------------------------------------------------------------- structure


def test_unknown_extension_and_missing_file(tmp_path: Path) -> None:
    path = tmp_path / "log.xlsx"
    path.write_text("t,v\n")
    with pytest.raises(LogError, match="unknown log format '.xlsx'"):
        io.read_log(path)
    with pytest.raises(LogError, match="no such file"):
        io.read_log(tmp_path / "absent.csv")


@pytest.mark.parametrize(("text", "problem"), [
    ("", "empty file"),
    ("t,v,theta_near\n", "header only"),
    ("t,v\n0,1\n0.01,2,3\n", "line 3 has 3 fields"),
    ("t,v,t\n0,1,2\n", "duplicated column name 't'"),
    ("t,,v\n0,1,2\n", "column 2 has an empty name"),
])
def test_malformed_csv_structure(tmp_path: Path, text: str, problem: str) -> None:
    path = tmp_path / "log.csv"
    path.write_text(text)
    with pytest.raises(LogError, match=problem) as error:
        io.read_log(path)
    assert "\n" not in str(error.value)


@pytest.mark.parametrize(("delimiter", "decimal"), [(";", "."), (";", ","), ("\t", ".")])
def test_semicolon_and_tab_separated_csv_with_decimal_commas(tmp_path: Path, delimiter: str,
                                                             decimal: str) -> None:
    log = make_log()
    lines = [delimiter.join(log)] + [
        delimiter.join(repr(float(x)).replace(".", decimal) for x in row)
        for row in zip(*log.values(), strict=True)]
    path = tmp_path / "log.csv"
    path.write_text("\n".join(lines) + "\n")
    assert_same_log(io.read_log(path), log)


def test_missing_required_columns_are_listed(tmp_path: Path) -> None:
    log = make_log()
    del log["gamma_s"], log["theta_far"]
    path = write_table(tmp_path / "log.csv", log)
    with pytest.raises(LogError, match="missing required column.*: theta_far, gamma_s$"):
        io.read_log(path)
    assert set(io.read_log(path, required=("t", "v"))) == set(log)


def test_non_numeric_cell_names_column_and_row(tmp_path: Path) -> None:
    log = make_log(50)
    rows = [[repr(float(value)) for value in row] for row in zip(*log.values(), strict=True)]
    rows[6][list(log).index("delta_sw")] = "12,5°"
    path = write_cells(tmp_path / "log.csv", list(log), rows)
    with pytest.raises(LogError, match=r"column 'delta_sw' row 7: non-numeric value '12,5°'"):
        io.read_log(path)


def test_non_numeric_extra_column_is_dropped(tmp_path: Path) -> None:
    log = make_log(50)
    rows = [[*(repr(float(v)) for v in row), "left"] for row in zip(*log.values(), strict=True)]
    path = write_cells(tmp_path / "log.csv", [*log, "comment"], rows)
    with pytest.warns(LogWarning, match="'comment' is not numeric"):
        result = io.read_log(path)
    assert "comment" not in result
    assert_same_log(result, log)


# --------------------------------------------------------------------------- values


@pytest.mark.parametrize(("bad", "kind"), [(math.nan, "NaN"), (math.inf, "infinite")])
def test_non_finite_value_names_column_and_first_row(tmp_path: Path, bad: float,
                                                     kind: str) -> None:
    log = make_log()
    log["gamma_d"][[40, 41, 300]] = bad
    path = write_table(tmp_path / "log.csv", log)
    with pytest.raises(LogError, match=f"column 'gamma_d' row 41: {kind} value"):
        io.read_log(path)


def test_empty_cell_is_a_gap_and_interpolation_fills_it_linearly(tmp_path: Path) -> None:
    log = make_log()
    rows = [[repr(float(value)) for value in row] for row in zip(*log.values(), strict=True)]
    column = list(log).index("theta_near")
    for row in range(100, 104):
        rows[row][column] = ""
    path = write_cells(tmp_path / "log.csv", list(log), rows)
    with pytest.raises(LogError, match="column 'theta_near' row 101: NaN"):
        io.read_log(path)
    with pytest.warns(LogWarning, match="'theta_near': interpolated 1 gap"):
        result = io.read_log(path, fill="interpolate")
    before, after = log["theta_near"][99], log["theta_near"][104]
    expected = before + (after - before) * np.arange(1, 5) / 5
    np.testing.assert_allclose(result["theta_near"][100:104], expected, rtol=0, atol=1e-15)
    np.testing.assert_array_equal(result["theta_near"][:100], log["theta_near"][:100])


def test_interpolation_refuses_long_and_edge_gaps(tmp_path: Path) -> None:
    log = make_log()
    log["v"][200:215] = np.nan
    path = write_table(tmp_path / "log.csv", log)
    with pytest.raises(LogError, match="column 'v' rows 201–215: gap of 15 samples"):
        io.read_log(path, fill="interpolate")
    with pytest.warns(LogWarning, match="15 sample"):
        assert io.read_log(path, fill="interpolate", max_gap=15)["v"].size == log["v"].size

    log = make_log()
    log["gamma_s"][-2:] = np.nan
    path = write_table(tmp_path / "log.csv", log)
    with pytest.raises(LogError, match="column 'gamma_s' row 499: .* end of the log"):
        io.read_log(path, fill="interpolate")


def test_gap_in_time_is_filled_by_sample_index(tmp_path: Path) -> None:
    log = make_log()
    log["t"][10] = np.nan
    path = write_table(tmp_path / "log.csv", log)
    with pytest.warns(LogWarning):
        result = io.read_log(path, fill="interpolate")
    assert result["t"][10] == pytest.approx(0.10, abs=1e-15)


def test_time_not_strictly_increasing_names_row(tmp_path: Path) -> None:
    log = make_log()
    log["t"][250] = log["t"][249]
    path = write_table(tmp_path / "log.csv", log)
    with pytest.raises(LogError, match=r"column 't' is not strictly increasing at row 251"):
        io.read_log(path)


def test_jittery_sampling_errors_or_is_resampled(tmp_path: Path) -> None:
    log = make_log()
    rng = np.random.default_rng(0)
    log["t"] = log["t"] + rng.uniform(-0.002, 0.002, log["t"].size)  # ±20 % of the period
    log["gamma_d"] = 3.0 * log["t"] - 1.0  # linear: interpolation must reproduce it
    path = write_table(tmp_path / "log.csv", log)
    with pytest.raises(LogError, match="non-uniform sampling.*rate=HZ"):
        io.read_log(path)
    with pytest.warns(LogWarning, match="resampled .* to 100 Hz"):
        result = io.read_log(path, rate=100.0)
    steps = np.diff(result["t"])
    np.testing.assert_allclose(steps, 0.01, rtol=1e-9)
    assert result["t"][0] == log["t"][0] and result["t"][-1] <= log["t"][-1]
    np.testing.assert_allclose(result["gamma_d"], 3.0 * result["t"] - 1.0, atol=1e-12)


def test_a_gap_in_the_logging_is_resampled_as_a_dropout(tmp_path: Path) -> None:
    log = make_log()
    log["gamma_d"] = 3.0 * log["t"] - 1.0
    lost = np.arange(101, 151)  # the logger lost 50 rows: 1.00 s is followed by 1.51 s
    kept = {name: np.delete(values, lost) for name, values in log.items()}
    path = write_table(tmp_path / "log.csv", kept)
    with pytest.raises(LogError, match=r"1 gap\(s\) in the logging, the longest 0.51 s "
                                       r"from t = 1 s; pass (--rate HZ|rate=HZ)"):
        io.read_log(path)
    with pytest.warns(LogWarning, match=r"1 gap\(s\) of more than 5 samples \(from t = "
                                        r"1.00 s\) left as dropouts"):
        result = io.read_log(path, rate=100.0)
    missing = np.isnan(result["gamma_d"])
    # Every grid point strictly inside the gap, and only those (half a step of margin).
    t = result["t"]
    np.testing.assert_array_equal(missing, (t > 1.005) & (t < 1.505))
    np.testing.assert_allclose(result["gamma_d"][~missing], 3.0 * t[~missing] - 1.0,
                               atol=1e-12)


@pytest.mark.parametrize(("factor", "unit", "fix"), [
    (1e3, "milliseconds", 'unit = "ms"'), (1e6, "microseconds", "scale = 1e-6"),
    (1e9, "nanoseconds", "scale = 1e-9")])
def test_time_stamps_in_another_unit_are_named_with_their_fix(tmp_path: Path, factor: float,
                                                              unit: str, fix: str) -> None:
    log = make_log()
    path = write_table(tmp_path / "log.csv", {**log, "t": log["t"] * factor})
    with pytest.raises(LogError, match=f"column 't' looks like {unit} \\(a 100 Hz log\\); "
                                       f"convert it or map it with {re.escape(fix)}"):
        io.read_log(path)
    # The fix it names works.
    mapping = tmp_path / "mapping.toml"
    mapping.write_text(f'[columns.t]\ncolumn = "t"\n{fix}\n')
    np.testing.assert_allclose(io.read_log(path, mapping=mapping)["t"], log["t"], rtol=1e-12)


@pytest.mark.parametrize("rate_hz", [5.0, 2000.0])
def test_sampling_rate_outside_10_to_1000_hz(tmp_path: Path, rate_hz: float) -> None:
    path = write_table(tmp_path / "log.csv", make_log(60, rate_hz))
    with pytest.raises(LogError, match=f"sampling rate {rate_hz:g} Hz is outside 10–1000 Hz"):
        io.read_log(path)
    with pytest.raises(LogError, match="rate 5 Hz is outside"):
        io.read_log(path, rate=5.0)


@pytest.mark.parametrize(("column", "amplitude_deg"), [
    ("theta_near", 5.0),
    ("theta_far", 10.0),
    ("psi_l", 3.0),
    ("delta_sw", 90.0),  # a bend taken with a quarter turn; the limit is two turns
])
def test_degrees_where_radians_are_expected(tmp_path: Path, column: str,
                                            amplitude_deg: float) -> None:
    log = make_log()
    log[column] = amplitude_deg * np.sin(log["t"])  # written in degrees, 5 s ≈ 0.8 period
    path = write_table(tmp_path / "log.csv", log)
    with pytest.raises(LogError, match=f"column '{column}' looks like degrees"):
        io.read_log(path)


@pytest.mark.parametrize("column", ["theta_near", "theta_far", "delta_sw"])
def test_isolated_glitches_over_the_limit_are_not_degrees(tmp_path: Path,
                                                          column: str) -> None:
    """A few isolated samples far past the plausibility limit (a logger's glitch, an
    invalid-signal value) are spikes for the data checks, not a unit; the same channel
    in degrees is still refused."""
    log = make_log()
    glitch = 40.0  # rad: past both the visual angles' 1.6 and the wheel's 4π
    for row in (120, 121, 300):
        log[column][row] = glitch
    assert io.read_log(write_table(tmp_path / "glitch.csv", log))[column][300] == glitch
    log[column] = np.degrees(make_log()[column]) * 5  # the same log, in degrees × 5
    log[column][300] = glitch
    with pytest.raises(LogError, match=f"column '{column}' looks like degrees"):
        io.read_log(write_table(tmp_path / "degrees.csv", log))


def test_heading_is_exempt_from_the_degree_check(tmp_path: Path) -> None:
    log = make_log()
    log["heading"] = np.linspace(0, 40, log["t"].size)  # several laps, unwrapped
    path = write_table(tmp_path / "log.csv", log)
    np.testing.assert_array_equal(io.read_log(path)["heading"], log["heading"])


def test_speed_in_kmh_and_negative_speed(tmp_path: Path) -> None:
    log = make_log()
    log["v"] = log["v"] * 3.6 + 20  # about 92 km/h
    path = write_table(tmp_path / "log.csv", log)
    with pytest.raises(LogError, match="column 'v' looks like km/h"):
        io.read_log(path)

    log = make_log()
    log["v"][123] = -0.5
    path = write_table(tmp_path / "log.csv", log)
    with pytest.raises(LogError, match="column 'v' row 124: negative speed -0.5"):
        io.read_log(path)


def test_bad_arguments() -> None:
    with pytest.raises(LogError, match="fill must be"):
        io.read_log("log.csv", fill="zero")


# --------------------------------------------------------------------------- ranges


def test_check_ranges() -> None:
    log = make_log(1001)  # t = 0 … 10 s
    io.check_ranges(log, [(0.0, 6.0), (6.0, 10.0)])
    with pytest.raises(LogError, match=r"range \[6, 12\] s is outside the log.*duration 10 s"):
        io.check_ranges(log, [(0.0, 6.0), (6.0, 12.0)])
    with pytest.raises(LogError, match=r"range \[3, 4.5\] s lasts 1.5 s; at least 2 s"):
        io.check_ranges(log, [(3.0, 4.5)])
    with pytest.raises(LogError, match=r"range \[5, 3\] s: end must be after start"):
        io.check_ranges(log, [(5.0, 3.0)])


# --------------------------------------------------------------------------- mappings


MAPPING_TOML = """
[columns.t]
column = "Time"
[columns.v]
column = "Speed_kmh"
unit = "km/h"
[columns.delta_sw]
column = "SWA_deg"
unit = "deg"
sign = -1
[columns.gamma_d]
column = "Torque_cNm"
scale = 0.01
"""


def test_mapping_converts_units_scales_and_flips_sign(tmp_path: Path) -> None:
    log = make_log()
    vendor = {
        "Time": log["t"],
        "Speed_kmh": log["v"] * 3.6,
        "theta_near": log["theta_near"],
        "theta_far": log["theta_far"],
        "SWA_deg": -np.degrees(log["delta_sw"]),
        "gamma_s": log["gamma_s"],
        "Torque_cNm": log["gamma_d"] * 100,
    }
    path = write_table(tmp_path / "vendor.csv", vendor)
    mapping_path = tmp_path / "mapping.toml"
    mapping_path.write_text(MAPPING_TOML)
    mapping = io.load_mapping(mapping_path)
    assert {entry.target: entry.factor for entry in mapping.columns} == pytest.approx(
        {"t": 1.0, "v": 1 / 3.6, "delta_sw": -math.pi / 180, "gamma_d": 0.01})

    for given_mapping in (mapping, mapping_path, str(mapping_path)):
        result = io.read_log(path, mapping=given_mapping)
        assert list(result) == list(io.REQUIRED_COLUMNS)
        for name in io.REQUIRED_COLUMNS:
            np.testing.assert_allclose(result[name], log[name], rtol=1e-12, atol=1e-15)


@pytest.mark.parametrize(("toml", "problem"), [
    ('[columns.v]\ncolumn = "S"\nunit = "furlong/fortnight"', "unknown unit 'furlong/fortnight'"),
    ('[columns.v]\ncolumn = "S"\nunit = "deg"', "unit 'deg' converts to rad but v is in m/s"),
    ('[columns.v]\ncolumn = "S"\noffset = 3', r"\[columns.v\]: unknown key\(s\) offset"),
    ('[columns.speed]\ncolumn = "S"', "unknown column 'speed'"),
    ('[columns.v]\ncolumn = "S"\nsign = 2', "'sign' must be 1 or -1"),
    ('[columns.v]\ncolumn = "S"\nscale = 0', "'scale' must not be 0"),
    ('[columns.v]\ncolumn = "S"\nscale = "x"', "'scale' must be a finite number"),
    ('[columns.v]\ncolumn = "S"\nscale = 2.0\nunit = "km/h"', "either 'scale' or 'unit'"),
    ('[columns.v]\nscale = 2.0', "'column' must be a non-empty string"),
    ('[channels.v]\ncolumn = "S"', "unknown top-level key.* channels"),
    ('[columns.v\ncolumn = "S"', "invalid TOML"),
])
def test_invalid_mapping(tmp_path: Path, toml: str, problem: str) -> None:
    path = tmp_path / "mapping.toml"
    path.write_text(toml)
    with pytest.raises(LogError, match=problem) as error:
        io.load_mapping(path)
    assert "\n" not in str(error.value)


def test_mapping_that_does_not_fit_the_file(tmp_path: Path) -> None:
    path = write_table(tmp_path / "log.csv", make_log(50))
    absent = io.ColumnMapping.from_dict({"columns": {"v": {"column": "Speed"}}})
    with pytest.raises(LogError, match="reads column 'Speed' for v, but the file has no such"):
        io.read_log(path, mapping=absent)
    collision = io.ColumnMapping.from_dict({"columns": {"t": {"column": "heading"}}})
    with pytest.raises(LogError, match="maps 'heading' to 't', but the file already has"):
        io.read_log(path, mapping=collision)
    with pytest.raises(LogError, match="cannot read mapping"):
        io.read_log(path, mapping=tmp_path / "absent.toml")


def test_mapped_column_non_numeric_names_file_column(tmp_path: Path) -> None:
    log = make_log(50)
    rows = [[repr(float(value)) for value in row] for row in zip(*log.values(), strict=True)]
    rows[2][list(log).index("lap_marker")] = "n/a"
    path = write_cells(tmp_path / "log.csv", list(log), rows)
    mapping = io.ColumnMapping.from_dict({"columns": {"gamma_a": {"column": "lap_marker"}}})
    with pytest.raises(LogError, match=r"'lap_marker' \(mapped to gamma_a\) row 3: non-numeric"):
        io.read_log(path, mapping=mapping)


# --------------------------------------------------------------------------- gamma_s

DEFAULT_STEERING = SimpleNamespace(mu=0.8, cf0=65000.0, eta_t=0.185, Km=0.13, Rs=16.0, lf=1.127)


def test_compute_gamma_s_matches_spec_formula() -> None:
    # T_sb = 2·0.13·(0.8·65000)·0.185/16 = 156.325 N·m/rad; angle 0.01 − 0.001 − 0.0028175 rad
    log = {"delta_sw": np.array([0.16, 0.0]), "v": np.array([20.0, 10.0]),
           "beta": np.array([0.001, 0.0]), "r": np.array([0.05, 0.0])}
    np.testing.assert_allclose(io.compute_gamma_s(log, DEFAULT_STEERING), [0.9664793125, 0.0],
                               rtol=1e-12)
    with pytest.raises(LogError, match="missing column.* beta"):
        io.compute_gamma_s({"delta_sw": log["delta_sw"], "v": log["v"], "r": log["r"]},
                           DEFAULT_STEERING)
    with pytest.raises(LogError, match="'v' row 2 is not > 0"):
        io.compute_gamma_s({**log, "v": np.array([1.0, 0.0])}, DEFAULT_STEERING)


def test_read_log_computes_missing_gamma_s_from_states(tmp_path: Path) -> None:
    log = make_log()
    del log["gamma_s"]
    log["beta"] = 0.002 * np.sin(log["t"])
    log["r"] = 0.04 * np.cos(log["t"])
    path = write_table(tmp_path / "log.csv", log)
    with pytest.raises(LogError, match="gamma_s can be computed from beta and r"):
        io.read_log(path)
    result = io.read_log(path, vehicle=DEFAULT_STEERING)
    np.testing.assert_allclose(result["gamma_s"], io.compute_gamma_s(log, DEFAULT_STEERING))


# --------------------------------------------------------------------------- writing


def test_write_is_atomic(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    log = make_log()
    target = tmp_path / "out.csv"

    def failing_writer(path: Path, columns: dict[str, np.ndarray]) -> None:
        path.write_text("t,v\n0.0,")
        raise OSError("disk full")

    monkeypatch.setitem(_writers._WRITERS, ".csv", failing_writer)
    with pytest.raises(OSError, match="disk full"):
        io.write_log(target, log)
    assert list(tmp_path.iterdir()) == []

    target.write_text("previous content")
    with pytest.raises(OSError, match="disk full"):
        io.write_log(target, log)
    assert list(tmp_path.iterdir()) == [target]
    assert target.read_text() == "previous content"


def test_write_rejects_bad_input_before_writing(tmp_path: Path) -> None:
    log = make_log()
    with pytest.raises(LogError, match="cannot write '.xlsx'"):
        io.write_log(tmp_path / "out.xlsx", log)
    with pytest.raises(LogError, match="columns differ in length"):
        io.write_log(tmp_path / "out.csv", {**log, "v": log["v"][:-1]})
    with pytest.raises(LogError, match="column 'v' is not 1-D"):
        io.write_log(tmp_path / "out.parquet", {**log, "v": np.ones((2, 2))})
    with pytest.raises(LogError, match="does not exist"):
        io.write_log(tmp_path / "missing" / "out.csv", log)
    assert list(tmp_path.iterdir()) == []


# --------------------------------------------------------------------------- inspection


def test_describe_clean_log() -> None:
    log = make_log()
    desc = io.describe_log(log)
    assert desc["usable_for_identification"] and desc["reasons"] == []
    assert desc["rate_hz"] == pytest.approx(100.0, rel=1e-9)
    assert desc["duration_s"] == pytest.approx(4.99, rel=1e-12)
    assert desc["jitter"] < 1e-6
    assert desc["stats"]["v"]["unit"] == "m/s"
    assert desc["stats"]["theta_far"]["max"] == pytest.approx(0.1, rel=1e-12)
    assert desc["gaps"] == []
    text = io.format_description(desc)
    assert "theta_near" in text and "usable for identification: yes" in text


def test_describe_reports_problems_instead_of_raising(tmp_path: Path) -> None:
    log = make_log()
    del log["gamma_d"]
    log["v"][10:13] = np.nan
    log["theta_near"] = np.degrees(log["theta_near"]) * 10
    path = write_table(tmp_path / "log.csv", log)
    desc = io.describe_log(io.read_log(path, validate=False))
    assert not desc["usable_for_identification"]
    assert desc["missing_required"] == ["gamma_d"]
    assert desc["gaps"] == [{"column": "v", "first_row": 11, "length": 3}]
    assert desc["stats"]["v"]["nonfinite"] == 3
    reasons = " | ".join(desc["reasons"])
    # A gap is listed, but identify splits at it: it is no reason on its own.
    assert "gamma_d" in reasons and "column 'v'" not in reasons
    assert "'theta_near' looks like degrees" in reasons
    text = io.format_description(desc)
    assert "v: rows 11–13 (3 samples)" in text and "usable for identification: no" in text


# --------------------------------------------------------------------------- property

_GOOD_CELLS = st.floats(min_value=-1.0, max_value=1.0, allow_nan=False).map(repr)
_BAD_CELLS = st.sampled_from(["nan", "", "inf", "-inf", "abc", "1,5", "1e999", "0x10", " "])


def rarely(one_in: int) -> st.SearchStrategy[bool]:
    """True about once in ``one_in`` draws (shrinking towards False)."""
    return st.sampled_from([False] * (one_in - 1) + [True])


@st.composite
def malformed_tables(draw: st.DrawFn) -> tuple[list[str], list[list[str]]]:
    """CSV cells of a log with random missing columns, bad cells and shuffled time."""
    names = [name for name in io.REQUIRED_COLUMNS if not draw(rarely(10))]
    names += draw(st.lists(st.sampled_from(["gamma_a", "heading", "extra"]), max_size=2,
                           unique=True))
    if draw(rarely(20)):
        names.append(draw(st.sampled_from(names or ["t"])))  # a duplicated name
    n_rows = draw(st.integers(0, 1) if draw(rarely(8)) else st.integers(2, 40))
    times = [repr(i / RATE_HZ) for i in range(n_rows)]
    if draw(rarely(4)):
        times = draw(st.permutations(times))
    bad_cell = draw(st.sampled_from([st.just(False), rarely(50), rarely(4)]))
    good = {"t": st.sampled_from(times or ["0.0"]), "v": st.floats(0.0, 40.0).map(repr)}
    rows = []
    for i in range(n_rows):
        cells = [draw(_BAD_CELLS) if draw(bad_cell)
                 else times[i] if name == "t" else draw(good.get(name, _GOOD_CELLS))
                 for name in names]
        rows.append(cells)
    return names, rows


@settings(max_examples=150, deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(table=malformed_tables(),
       fill=st.sampled_from([None, "interpolate"]),
       rate=st.sampled_from([None, 50.0]))
def test_read_log_returns_valid_arrays_or_raises_log_error(
        tmp_path: Path, table: tuple[list[str], list[list[str]]], fill: str | None,
        rate: float | None) -> None:
    names, rows = table
    path = write_cells(tmp_path / "random.csv", names, rows)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # a RuntimeWarning from numpy would be a bug too
        warnings.simplefilter("ignore", LogWarning)
        try:
            log = io.read_log(path, fill=fill, rate=rate)
        except LogError as error:
            assert "\n" not in str(error) and str(error)
            return
    assert set(io.REQUIRED_COLUMNS) <= set(log)
    sizes = {values.size for values in log.values()}
    assert len(sizes) == 1 and sizes.pop() >= 2
    for name, values in log.items():
        assert values.dtype == np.float64 and values.ndim == 1
        if name in io.SCHEMA:
            assert np.all(np.isfinite(values)), name
    assert np.all(np.diff(log["t"]) > 0)


_CSV_CASES = {
    "numbers": "t,a\n0,1\n0.1,2.5e-3\n",
    "crlf": "t,a\r\n0,1\r\n0.1,2\r\n",
    "blank lines": "t,a\n0,1\n\n0.1,2\n\n",
    "nan and inf": "t,a\n0,nan\n0.1,-Infinity\n",
    "empty cell": "t,a\n0,\n0.1,2\n",
    "spaces": "t, a\n0, 1\n0.1 ,2\n",
    "text": "t,a\n0,x\n0.1,2\n",
    "short row": "t,a\n0\n0.1,2\n",
    "header only": "t,a\n",
    "hash": "t,a\n0,1#2\n0.1,2\n",
    "quoted": 't,a\n0,"1"\n0.1,2\n',
    "byte-order mark": "\ufefft,a\n0,1\n0.1,2\n",
    "one column": "t\n0\n0.1\n",
    "duplicate names": "t,t\n0,1\n0.1,2\n",
    "semicolons": "t;a\n0;1,5\n0,1;2\n",
}


@pytest.mark.parametrize("text", list(_CSV_CASES.values()), ids=list(_CSV_CASES))
def test_numeric_csv_path_reads_what_the_cell_by_cell_reader_reads(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch, text: str) -> None:
    """A CSV of numbers goes through numpy's parser in one pass; whatever it reads, or
    refuses, must be what the cell-by-cell reader makes of the same file."""
    from mpc_share.logs import _readers

    path = tmp_path / "log.csv"
    path.write_text(text, encoding="utf-8", newline="")

    def columns() -> dict | str:
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", LogWarning)
                table = _readers._read_csv(path, None)
                return {name: _readers._to_float(cells, name, False)
                        for name, cells in table.columns.items()}
        except LogError as exc:
            return str(exc)

    fast = columns()
    with monkeypatch.context() as patched:
        patched.setattr(_readers, "_numeric_body", lambda handle, delimiter: None)
        slow = columns()
    if isinstance(slow, str):
        assert fast == slow
        return
    assert isinstance(fast, dict) and list(fast) == list(slow)
    for name, values in slow.items():
        if values is None:
            assert fast[name] is None
        else:
            np.testing.assert_array_equal(fast[name], values)
