"""Batch identification under faults: failed fits, name collisions, foreign result files,
a full disk, Ctrl-C and SIGKILL midway (then a rerun), and workers whose parent died.

The logs are short (20 s) so that a fit takes about two seconds; the interruption tests run
the real command line in a subprocess.
"""

from __future__ import annotations

import csv
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from mpc_share.identification import BatchOptions, IdentifyOptions, identify_batch
from mpc_share.identification import _batch as batch
from mpc_share.identification._batch import SUCCESS_STATUSES, check_result, result_names
from mpc_share.logs import write_log
from mpc_share.params import load_driver, load_vehicle
from mpc_share.road import load_track
from mpc_share.sim import simulate, sinusoidal_profile
from tests.test_reliability import _FullDisk, cpu_seconds

ROOT = Path(__file__).resolve().parents[1]
DRIVERS = ("S1", "S3", "S5")


def _log(name: str, seed: int):
    profile = sinusoidal_profile(40 / 3.6, 80 / 3.6, 20.0, 25.0)
    return simulate(load_track("meander"), load_vehicle(), load_driver(f"paper:{name}"),
                    profile, duration=20.0, motor_noise=0.3, measurement_noise=0.005,
                    seed=seed).log


@pytest.fixture(scope="module")
def logs(tmp_path_factory):
    folder = tmp_path_factory.mktemp("fault_logs")
    for i, name in enumerate(DRIVERS):
        write_log(folder / f"{name}.csv", _log(name, i + 1))
    return folder


@pytest.fixture(scope="module")
def truth(logs, tmp_path_factory):
    """Results of an uninterrupted batch (in this process): key → parameter values."""
    out = tmp_path_factory.mktemp("truth")
    rows = identify_batch(sorted(logs.glob("*.csv")), out, BatchOptions(threads=2), jobs=2)
    assert all(r["status"] == "ok" for r in rows), rows
    return {r["file"]: _params(out / f"{Path(r['file']).stem}.json") for r in rows}


def _params(path: Path) -> dict[str, float]:
    data = json.loads(path.read_text())
    assert data["solver"]["status"] in SUCCESS_STATUSES
    return {name: entry["value"] for name, entry in data["params"].items()}


def test_failed_fit_is_never_ok_never_written_and_retried(logs, tmp_path):
    one = [logs / "S1.csv"]
    rows = identify_batch(one, tmp_path, BatchOptions(IdentifyOptions(max_iter=2)))
    assert rows[0]["status"] == "failed"
    assert rows[0]["solver_status"] == "Maximum_Iterations_Exceeded"
    assert "did not converge" in rows[0]["error"]
    assert not (tmp_path / "S1.json").exists()
    with open(tmp_path / "summary.csv") as handle:
        assert [r["status"] for r in csv.DictReader(handle)] == ["failed"]
    again = identify_batch(one, tmp_path, BatchOptions())  # retried, not "done before"
    assert again[0]["status"] == "ok"
    assert check_result(json.loads((tmp_path / "S1.json").read_text()), "S1.csv") is None


@pytest.mark.slow
def test_logs_with_the_same_stem_never_overwrite_each_other(logs, tmp_path, truth):
    (tmp_path / "A").mkdir()
    (tmp_path / "B").mkdir()
    a, b = tmp_path / "A" / "run.csv", tmp_path / "B" / "run.parquet"
    c = tmp_path / "B" / "run.csv"
    for source, target in ((logs / "S1.csv", a), (logs / "S3.csv", c)):
        target.write_bytes(source.read_bytes())
    write_log(b, _log("S5", 3))
    assert result_names([a, b, c]) == {a: "A/run.csv", b: "B/run.parquet", c: "B/run.csv"}
    out = tmp_path / "res"
    rows = identify_batch([a, b, c], out, BatchOptions(threads=2), jobs=2)
    assert [r["file"] for r in rows] == ["A/run.csv", "B/run.csv", "B/run.parquet"]
    assert all(r["status"] == "ok" for r in rows)
    files = sorted(p.relative_to(out).as_posix() for p in out.rglob("*.json"))
    assert files == ["A/run.csv.json", "B/run.csv.json", "B/run.parquet.json"]
    assert _params(out / "A" / "run.csv.json") == truth["S1.csv"]
    assert _params(out / "B" / "run.csv.json") == truth["S3.csv"]


@pytest.mark.slow
def test_a_folder_and_a_name_with_its_separator_keep_apart(logs, tmp_path, truth):
    # Flattened with "__", A/run.csv and A__run.csv (once both need their path) were one
    # result file: each run overwrote the other's and the summary called both ok.
    sources = {"A/run.csv": "S1.csv", "B/run.csv": "S3.csv", "A__run.csv": "S5.csv",
               "C/A__run.csv": "S3.csv"}
    paths = []
    for key, source in sources.items():
        (tmp_path / key).parent.mkdir(exist_ok=True)
        (tmp_path / key).write_bytes((logs / source).read_bytes())
        paths.append(tmp_path / key)
    out = tmp_path / "res"
    rows = identify_batch(paths, out, BatchOptions(threads=2), jobs=2)
    assert [r["status"] for r in rows] == ["ok"] * 4
    keys, targets = batch.result_targets(out, paths)
    assert len(set(targets.values())) == 4
    for path in paths:
        assert json.loads(targets[path].read_text())["data"]["files"] == [keys[path]]
        assert _params(targets[path]) == truth[sources[keys[path]]]
    again = identify_batch(paths, out, BatchOptions(threads=2), jobs=2)
    assert [r["status"] for r in again] == ["ok (done before)"] * 4
    with open(out / "summary.csv") as handle:
        assert sorted(r["file"] for r in csv.DictReader(handle)) == sorted(sources)


def test_result_names_that_would_still_meet_are_refused(tmp_path):
    # Names equal but for case share a file on macOS and Windows; a log folder named like
    # another log's result cannot be both.
    for group in (("Run.csv", "run.csv"), ("x.json/run.csv", "run.csv", "x.csv")):
        paths = [tmp_path / name for name in group]
        with pytest.raises(ValueError, match="would share the result name"):
            batch.result_targets(tmp_path / "out", paths)


@pytest.mark.slow
def test_corrupt_or_foreign_results_are_named_and_recomputed(logs, tmp_path, truth):
    paths = sorted(logs.glob("*.csv"))
    identify_batch(paths, tmp_path, BatchOptions(threads=2), jobs=2)
    good = json.loads((tmp_path / "S1.json").read_text())
    (tmp_path / "S1.json").write_text("{not json")
    (tmp_path / "S3.json").write_text(json.dumps({**good, "data": {**good["data"],
                                                                   "files": ["S1.csv"]}}))
    failed = {**good, "solver": {**good["solver"], "status": "NonIpopt_Exception_Thrown"}}
    failed["data"] = {**good["data"], "files": ["S5.csv"]}
    (tmp_path / "S5.json").write_text(json.dumps(failed))
    notes: list[str] = []
    rows = identify_batch(paths, tmp_path, BatchOptions(threads=2), jobs=2, warn=notes.append)
    assert len(notes) == 3
    for name, reason in (("S1", "unreadable"), ("S3", "not of S3.csv"),
                         ("S5", "did not succeed")):
        assert any(f"{name}.json" in n and reason in n for n in notes), notes
    assert [r["status"] for r in rows] == ["ok"] * 3
    for row in rows:
        assert _params(tmp_path / f"{Path(row['file']).stem}.json") == truth[row["file"]]


def test_options_are_checked_once_before_any_work(logs, tmp_path):
    out = tmp_path / "never"
    bad = tmp_path / "mapping.toml"
    bad.write_text("= broken\n")
    for options, match in ((IdentifyOptions(mapping=str(bad)), "mapping"),
                           (IdentifyOptions(track="nowhere.toml"), "not found")):
        with pytest.raises(ValueError, match=match):
            identify_batch(sorted(logs.glob("*.csv")), out, BatchOptions(options))
        assert not out.exists()
    with pytest.raises(ValueError, match="rate=HZ must be within 10–1000 Hz"):
        IdentifyOptions(rate=0.0)


def test_full_disk_leaves_no_temporary_file_and_fails_clearly(logs, tmp_path, monkeypatch):
    from mpc_share import _atomic

    monkeypatch.setattr(_atomic, "os", _FullDisk(room=0))

    def no_room(*args, **kwargs):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(batch, "open", no_room, raising=False)
    with pytest.raises(OSError, match="0 result\\(s\\) written, but .*summary.csv could not be"):
        identify_batch([logs / "S1.csv"], tmp_path, BatchOptions())
    assert list(tmp_path.iterdir()) == []  # no result, no summary, no .tmp


# -- interruptions of the command line ---------------------------------------------------------
def _children(pid: int) -> list[int]:
    found = []
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                stat = (entry / "stat").read_text().rsplit(")", 1)[1].split()
            except OSError:
                continue
            if int(stat[1]) == pid:
                found.append(int(entry.name))
    return found


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"  # a zombie has exited; only its parent's wait is missing


def _start(logs, out, jobs):
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    return subprocess.Popen(
        [sys.executable, "-m", "mpc_share.cli", "identify", str(logs), "--per-log", "--out",
         str(out), "--jobs", str(jobs), "--quiet"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)


def _wait_first_result(process, out, timeout=300.0):
    deadline = time.monotonic() + timeout
    while not list(out.glob("*.json")) and process.poll() is None \
            and time.monotonic() < deadline:
        time.sleep(0.05)
    assert process.poll() is None, "the batch ended before it could be interrupted"


def _check_resumed(logs, out, truth, jobs):
    """Rerun; the results must equal the uninterrupted batch's, and only valid results
    may ever be in the folder."""
    for path in out.glob("*.json"):  # what the interrupted run left: only good fits
        data = json.loads(path.read_text())
        assert check_result(data, data["data"]["files"][0]) is None
    process = _start(logs, out, jobs)
    _, err = process.communicate(timeout=600)
    assert process.returncode == 0, err
    for key, expected in truth.items():
        assert _params(out / f"{Path(key).stem}.json") == pytest.approx(expected, rel=1e-9)
    with open(out / "summary.csv") as handle:
        rows = list(csv.DictReader(handle))
    assert sorted(r["file"] for r in rows) == sorted(truth)
    assert all(r["status"].startswith("ok") for r in rows)
    assert not [p for p in out.iterdir() if p.name.endswith(".tmp")]


@pytest.mark.slow
@pytest.mark.parametrize("jobs", [1, 2])
def test_ctrl_c_midway_stops_the_batch_and_the_rerun_completes(logs, truth, tmp_path, jobs):
    out = tmp_path / "res"
    process = _start(logs, out, jobs)
    _wait_first_result(process, out)
    workers = _children(process.pid)
    process.send_signal(signal.SIGINT)
    _, err = process.communicate(timeout=120)
    assert process.returncode == 130, err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: interrupted: batch interrupted"), err
    deadline = time.monotonic() + 5.0
    while any(_alive(w) for w in workers) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert not any(_alive(w) for w in workers), "a worker outlived the interrupted batch"
    with open(out / "summary.csv") as handle:
        done = [r for r in csv.DictReader(handle)]
    assert all(r["status"] == "ok" for r in done)  # an interrupted fit is never listed ok
    assert len(done) < len(DRIVERS)
    _check_resumed(logs, out, truth, jobs)


@pytest.mark.slow
@pytest.mark.parametrize("jobs", [1, 2])
def test_sigkill_of_the_parent_leaves_no_worker_and_the_rerun_completes(logs, truth,
                                                                        tmp_path, jobs):
    out = tmp_path / "res"
    process = _start(logs, out, jobs)
    _wait_first_result(process, out)
    workers = _children(process.pid)
    assert workers and all(cpu_seconds(w) >= 0 for w in workers)
    process.kill()  # SIGKILL: no handler, no clean-up in the parent
    process.communicate(timeout=60)
    deadline = time.monotonic() + 5.0
    while any(_alive(w) for w in workers) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert not any(_alive(w) for w in workers), "orphan worker still running after 5 s"
    _check_resumed(logs, out, truth, jobs)
