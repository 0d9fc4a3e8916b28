"""Batch identification: per-log results, summary, failures skipped, reruns, Dask."""

import csv
import json

import pytest

from mpc_share.identification import BatchOptions, find_logs, identify_batch, result_path
from mpc_share.logs import write_log
from mpc_share.params import load_driver, load_vehicle


@pytest.mark.slow
def test_batch_writes_results_and_skips_failures(batch_logs, tmp_path):
    seen = []
    rows = identify_batch(find_logs(batch_logs), tmp_path, BatchOptions(), jobs=2,
                          progress=lambda done, total, row: seen.append((done, total)))
    assert [r["file"] for r in rows] == ["broken.csv", "driver_S1.csv", "driver_S3.csv",
                                         "driver_S5.csv"]
    broken = rows[0]
    assert broken["status"] == "failed" and "missing" in broken["error"]
    assert not result_path(tmp_path, batch_logs / "broken.csv").exists()
    for row, name in zip(rows[1:], ("S1", "S3", "S5"), strict=True):
        assert row["status"] == "ok"
        truth = load_driver(f"paper:{name}")
        assert row["Kt"] == pytest.approx(truth.Kt, rel=0.05)
        result = json.loads(result_path(tmp_path, batch_logs / row["file"]).read_text())
        assert result["params"]["Kt"]["value"] == pytest.approx(row["Kt"])
    assert seen[-1] == (4, 4)
    with open(tmp_path / "summary.csv") as handle:
        table = list(csv.DictReader(handle))
    assert [r["file"] for r in table] == [r["file"] for r in rows]
    # a rerun skips what is done and keeps the same table
    again = identify_batch(find_logs(batch_logs), tmp_path, BatchOptions(), jobs=1)
    assert [r["status"] for r in again[1:]] == ["ok (done before)"] * 3
    assert again[1]["Kt"] == pytest.approx(rows[1]["Kt"])


@pytest.mark.slow
def test_dask_local_cluster_gives_the_same_table(batch_logs, tmp_path):
    pytest.importorskip("distributed")
    paths = [p for p in find_logs(batch_logs) if p.name != "broken.csv"][:2]
    local = identify_batch(paths, tmp_path / "local", BatchOptions(), jobs=1)
    dask = identify_batch(paths, tmp_path / "dask", BatchOptions(), jobs=2, dask="local")
    for a, b in zip(local, dask, strict=True):
        assert a["file"] == b["file"]
        for name in ("Kp", "Kc", "T_I", "T_L", "tau_p", "Kr", "Kt", "T_N"):
            assert a[name] == pytest.approx(b[name], rel=1e-9, abs=1e-12)


def test_find_logs_errors(tmp_path):
    with pytest.raises(FileNotFoundError, match="no logs"):
        find_logs(tmp_path)
    (tmp_path / "a.parquet").write_bytes(b"")
    assert find_logs(str(tmp_path / "*.parquet"))[0].name == "a.parquet"


@pytest.mark.slow
def test_cli_per_log(batch_logs, tmp_path, capsys):
    from mpc_share.cli import main

    out = tmp_path / "results"
    code = main(["identify", str(batch_logs), "--per-log", "--jobs", "2", "--out", str(out),
                 "--quiet"])
    err = capsys.readouterr().err
    assert code == 0
    assert "broken.csv skipped" in err
    assert sorted(p.name for p in out.glob("*.json")) == ["driver_S1.json", "driver_S3.json",
                                                         "driver_S5.json"]
    assert (out / "summary.csv").exists()
    code = main(["identify", str(batch_logs / "broken.csv"), "--per-log", "--out", str(out / "b")])
    assert code == 2  # every log failed: bad input
    code = main(["identify", str(batch_logs), "--per-log", "--out", str(out / "r.json")])
    assert code == 2 and "--out DIR" in capsys.readouterr().err


@pytest.mark.slow
def test_same_log_in_every_format_gives_identical_results(batch_logs, tmp_path):
    pytest.importorskip("asammdf")
    from asammdf import MDF, Signal

    from mpc_share.identification import identify
    from mpc_share.logs import read_log

    log = read_log(batch_logs / "driver_S1.csv")
    write_log(tmp_path / "log.parquet", log)
    mdf = MDF(version="4.10")
    mdf.append([Signal(samples=log[name], timestamps=log["t"], name=name)
                for name in log if name != "t"])
    mdf.save(tmp_path / "log.mf4", overwrite=True)
    results = [identify(read_log(path), load_vehicle()).to_dict()
               for path in (batch_logs / "driver_S1.csv", tmp_path / "log.parquet",
                            tmp_path / "log.mf4")]
    for other in results[1:]:
        for name, est in results[0]["params"].items():
            assert other["params"][name]["value"] == pytest.approx(est["value"], rel=1e-9,
                                                                   abs=1e-12)


@pytest.mark.slow
def test_cli_per_log_honours_every_identification_option(batch_logs, tmp_path):
    from mpc_share.cli import main
    from mpc_share.identification import IdentifyOptions

    folder = tmp_path / "logs"
    folder.mkdir()
    (folder / "driver_S1.csv").write_bytes((batch_logs / "driver_S1.csv").read_bytes())
    runs = {"default": [], "chosen": ["--no-sensor-check", "--nuisance", "none",
                                      "--profile", "Kt"]}
    results = {}
    for name, flags in runs.items():
        code = main(["identify", str(folder), "--per-log", "--out-dir", str(tmp_path / name),
                     "--quiet", *flags])
        assert code == 0
        results[name] = json.loads((tmp_path / name / "driver_S1.json").read_text())
    default, chosen = results["default"], results["chosen"]
    # By default the check runs and the sensor offsets are fitted (and tested); the flags
    # turn both off.
    assert default["sensor_check"] is not None and chosen["sensor_check"] is None
    assert len(default["data"]["offset_test"]["offsets"]) == 3
    assert "offset_test" not in chosen["data"]
    assert all(n["value"] == 0.0 for n in chosen["nuisance"].values())
    assert default["profiles"] == {} and list(chosen["profiles"]) == ["Kt"]
    low, high = chosen["profiles"]["Kt"]["ci95"]
    assert low < chosen["params"]["Kt"]["value"] < high
    recorded = chosen["provenance"]["options"]
    assert recorded["sensor_check"] is False and recorded["nuisance"] == "none"
    assert recorded["profile"] == ["Kt"]
    # The record is the options themselves: they rebuild from it.
    assert IdentifyOptions(**recorded) == IdentifyOptions(
        sensor_check=False, nuisance="none", profile="Kt", track="meander")
