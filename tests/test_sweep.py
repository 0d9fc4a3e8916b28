"""Sweeps: plans, the same table on one or two workers and on Dask, resume, bad input."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from mpc_share.cli import main
from mpc_share.params import DriverParams
from mpc_share.sweep import (
    PlanError,
    group_statistics,
    load_plan,
    read_table,
    run_sweep,
    sample_drivers,
    wilson_interval,
)

PLAN = """\
drivers = ["paper:S1"]
tracks = ["distraction"]
speeds_kmh = [50, 70]
modes = ["none"]
duration = 4.0

[sample]
n = 2
seed = 3

[[events]]
name = "look-away"
kind = "distraction"
t0 = 1.0
duration = 1.5

[[events]]
name = "wind"
kind = "gust"
t0 = 1.0
duration = 1.0
force = 1500.0
"""
METRICS = ("max_abs_y", "rms_y", "lane_exit_s", "sd_delta", "rms_gamma_d", "conflict_energy")


@pytest.fixture
def plan(tmp_path):
    path = tmp_path / "plan.toml"
    path.write_text(PLAN)
    return path


def _metrics(table):
    return np.column_stack([table[m].astype(float) for m in METRICS])


def test_plan_is_the_product_in_order(plan):
    parsed = load_plan(plan)
    runs = parsed.runs()
    assert parsed.factors == {"drivers": 3, "tracks": 1, "speeds": 2, "events": 2,
                              "modes": 1, "runs": 12}
    assert [r.index for r in runs] == list(range(12))
    assert (runs[0].driver_label, runs[0].speed_kmh, runs[0].event.name) == \
        ("paper:S1", 50.0, "look-away")
    assert runs[-1].driver_label == "sample-001" and runs[-1].event.kind == "gust"
    assert len({r.run_id for r in runs}) == 12
    assert [r.run_id for r in load_plan(plan).runs()] == [r.run_id for r in runs]


def test_sampled_drivers_are_reproducible_and_plausible():
    mean = DriverParams().to_vector()
    std = np.abs(mean) * 0.5 + 0.01
    a, b = sample_drivers(30, mean, std, seed=7), sample_drivers(30, mean, std, seed=7)
    assert [d.to_vector().tolist() for d in a] == [d.to_vector().tolist() for d in b]
    values = np.array([d.to_vector() for d in a])
    assert np.all(values.std(axis=0) > 0)  # a spread, not one driver
    for name, column in zip(DriverParams.names(), values.T, strict=True):
        lo, hi = DriverParams.PLAUSIBLE[name]
        assert np.all((column >= lo) & (column <= hi)), name


def test_sample_from_a_batch_summary(tmp_path):
    names = DriverParams.names()
    rows = ["file,status," + ",".join(names)]
    for i, status in enumerate(("ok", "ok", "ok (done before)", "failed")):
        rows.append(f"d{i}.csv,{status}," + ",".join(
            str(v * (1 + 0.05 * i)) for v in DriverParams().to_vector()))
    (tmp_path / "summary.csv").write_text("\n".join(rows) + "\n")
    (tmp_path / "plan.toml").write_text('[sample]\nn = 4\nfrom = "summary.csv"\n')
    drivers = [d for _, d in load_plan(tmp_path / "plan.toml").drivers]
    assert len(drivers) == 4 and drivers[0].name == "sample-000"


def test_jobs_dask_and_resume_give_the_same_table(plan, tmp_path):
    parsed = load_plan(plan)
    rows1, skipped = run_sweep(parsed, tmp_path / "one", jobs=1)
    assert skipped == 0 and all(r["status"] == "ok" for r in rows1)
    rows2, _ = run_sweep(parsed, tmp_path / "two", jobs=2)
    one, two = read_table(tmp_path / "one" / "sweep.parquet"), \
        read_table(tmp_path / "two" / "sweep.parquet")
    assert list(one["run_id"]) == list(two["run_id"])
    np.testing.assert_array_equal(_metrics(one), _metrics(two))
    assert np.all(one["lane_exit_s"][one["event"] == "look-away"] >= 0)

    # A rerun computes nothing and rewrites no saved run; a damaged run is redone alone.
    runs = sorted((tmp_path / "one" / "runs").glob("*.json"))
    stamps = {p: p.stat().st_mtime_ns for p in runs}
    _, skipped = run_sweep(parsed, tmp_path / "one", jobs=1)
    assert skipped == 12 and {p: p.stat().st_mtime_ns for p in runs} == stamps
    runs[0].write_text("{not json")
    seen = []
    _, skipped = run_sweep(parsed, tmp_path / "one", jobs=1,
                           progress=lambda done, total, row: seen.append(row["run_id"]))
    assert skipped == 11 and seen == [runs[0].stem]
    again = read_table(tmp_path / "one" / "sweep.parquet")
    np.testing.assert_array_equal(_metrics(again), _metrics(one))


@pytest.mark.slow
def test_dask_local_gives_the_same_table(plan, tmp_path):
    pytest.importorskip("distributed")
    text = PLAN.replace("speeds_kmh = [50, 70]", "speeds_kmh = [50]").replace("n = 2", "n = 1")
    plan.write_text(text)
    parsed = load_plan(plan)
    run_sweep(parsed, tmp_path / "local", jobs=1)
    run_sweep(parsed, tmp_path / "dask", jobs=2, dask="local")
    a, b = (read_table(tmp_path / d / "sweep.parquet") for d in ("local", "dask"))
    assert list(a["run_id"]) == list(b["run_id"])
    np.testing.assert_allclose(_metrics(a), _metrics(b), rtol=0, atol=1e-9)


def test_cli_sweep_writes_table_statistics_and_figure(plan, tmp_path, capsys):
    plan.write_text(PLAN.replace("n = 2", "n = 1").replace("speeds_kmh = [50, 70]",
                                                           "speeds_kmh = [60]"))
    out = tmp_path / "out"
    assert main(["sweep", str(plan), "--out", str(out), "--json", "--logs"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["runs"] == 4 and summary["computed"] == 4 and summary["failed"] == 0
    assert {s["event"] for s in summary["statistics"]} == {"look-away", "wind"}
    for name in ("sweep.parquet", "summary.csv", "sweep.png"):
        assert (out / name).is_file()
    assert len(list((out / "logs").glob("*.parquet"))) == 4


@pytest.mark.parametrize(("text", "problem"), [
    ('modes = ["autopilot"]\ndrivers = ["paper:S1"]\n', "modes: unknown autopilot"),
    ('drivers = ["paper:S9"]\n', "unknown driver"),
    ('drivers = ["paper:S1"]\nspeeds_kmh = [0]\n', "within 5–300"),
    ('drivers = ["paper:S1"]\n[[events]]\nkind = "hands-on"\n', "'kind' must be one of"),
    ('drivers = ["paper:S1"]\ncolour = 1\n', "unknown field(s) colour"),
    ('tracks = ["meander"]\n', "no drivers"),
    ('drivers = ["paper:S1"]\n[sample]\nn = 0\n', "'n' must be a number within 1"),
    ('drivers = ["paper:S1"]\n[sample]\nn = 2.5\n', "'n' must be a whole number"),
    ('drivers = ["paper:S1", "paper:S1"]\n', "'drivers' lists 'paper:S1' twice"),
    ('drivers = ["paper:S1"]\nspeeds_kmh = [60, 60.0]\n', "'speeds_kmh' lists 60.0 twice"),
    ('drivers = ["paper:S1"]\nmodes = ["none", "none"]\n', "'modes' lists 'none' twice"),
    ('drivers = ["paper:S1"]\ntracks = ["meander", "meander"]\n', "'tracks' lists"),
    ('drivers = ["paper:S1"]\nassist_max = 1e9\n', "'assist_max' must be a number within "
     "0.01–100"),
])
def test_bad_plan_is_one_line_exit_2_and_no_output(tmp_path, capsys, text, problem):
    path = tmp_path / "plan.toml"
    path.write_text(text)
    with pytest.raises(PlanError, match=problem.replace("(", r"\(").replace(")", r"\)")):
        load_plan(path)
    out = tmp_path / "out"
    assert main(["sweep", str(path), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error:") and problem.split(":")[0] in err[0]
    assert not out.exists()


def test_statistics_and_wilson_interval():
    lo, hi = wilson_interval(0, 50)
    assert lo == 0.0 and hi == pytest.approx(0.0713, abs=1e-4)
    lo, hi = wilson_interval(25, 50)
    assert lo < 0.5 < hi and lo == pytest.approx(1 - hi)
    assert all(math.isnan(v) for v in wilson_interval(0, 0))
    rows = [{"event": "e", "mode": "none", "status": "ok", "lane_exit_s": float(i % 2),
             "max_abs_y": 0.5 + i, "conflict_energy": 0.0} for i in range(4)]
    rows.append({"event": "e", "mode": "none", "status": "failed"})
    (stats,) = group_statistics(rows)
    assert stats["runs"] == 5 and stats["failed"] == 1 and stats["lane_exit_rate"] == 0.5
    assert stats["max_abs_y_mean"] == 2.0 and stats["max_abs_y_mean_lo"] < 2.0


ASSISTED_PLAN = """\
tracks = ["distraction"]
speeds_kmh = [60]
modes = ["none", "mpc-partner"]
duration = 2.0

[sample]
n = 2
seed = 4

[[events]]
name = "look-away"
kind = "distraction"
t0 = 0.5
duration = 1.0

[[events]]
name = "wind"
kind = "gust"
t0 = 0.5
duration = 1.0
force = 1500.0
"""


def test_assisted_runs_of_one_driver_are_one_task_heaviest_first(tmp_path):
    from mpc_share.sweep._run import _tasks

    path = tmp_path / "plan.toml"
    path.write_text(ASSISTED_PLAN)
    runs = load_plan(path).runs()
    tasks = _tasks(runs)
    assert [len(t) for t in tasks] == [2, 2, 1, 1, 1, 1]
    for task in tasks[:2]:
        assert {r.mode for r in task} == {"mpc-partner"}
        assert len({r.driver for r in task}) == 1 and len({r.event.name for r in task}) == 2
    assert tasks[0][0].driver != tasks[1][0].driver
    assert all(t[0].mode == "none" for t in tasks[2:])
    assert sorted(r.index for t in tasks for r in t) == [r.index for r in runs]


def test_controllers_of_one_model_share_their_qp():
    from mpc_share.mpc import SharedControlMPC, build_assist
    from mpc_share.params import load_driver, load_vehicle
    from mpc_share.road import load_track

    track, vehicle = load_track("meander"), load_vehicle()
    a, b, c = (SharedControlMPC("partner", track=track, vehicle=vehicle,
                                driver=load_driver(d)) for d in ("paper:S1", "paper:S1",
                                                                 "paper:S2"))
    assert a.formulation is b.formulation and a.formulation is not c.formulation
    d, e = (build_assist("mpc-adaptive", track=track, vehicle=vehicle,
                         driver=load_driver("paper:S1")) for _ in range(2))
    assert d.formulation is e.formulation and d.formulation is not a.formulation


def test_a_stopped_task_keeps_the_runs_it_finished(tmp_path, monkeypatch):
    from mpc_share.sweep import _run

    path = tmp_path / "plan.toml"
    path.write_text(PLAN)
    runs = load_plan(path).runs()[:3]
    real = _run.run_one

    def stopped_at_the_second(run, log_dir=None):
        if run is runs[1]:
            raise KeyboardInterrupt  # what the parent's SIGTERM does to a worker, in effect
        return real(run, log_dir)

    monkeypatch.setattr(_run, "run_one", stopped_at_the_second)
    with pytest.raises(KeyboardInterrupt):
        _run.run_and_save(runs, None, str(tmp_path))
    saved = sorted(p.stem for p in tmp_path.glob("*.json"))
    assert saved == [runs[0].run_id]
    row = _run._stored(tmp_path / f"{runs[0].run_id}.json", runs[0])
    assert row is not None and row["status"] == "ok" and math.isfinite(row["max_abs_y"])


@pytest.mark.slow
def test_assisted_sweep_same_table_on_two_workers(tmp_path):
    path = tmp_path / "plan.toml"
    path.write_text(ASSISTED_PLAN)
    parsed = load_plan(path)
    run_sweep(parsed, tmp_path / "one", jobs=1)
    run_sweep(parsed, tmp_path / "two", jobs=2)
    one, two = (read_table(tmp_path / d / "sweep.parquet") for d in ("one", "two"))
    assert list(one["run_id"]) == list(two["run_id"])
    assert list(one["run"]) == list(range(8))
    np.testing.assert_array_equal(_metrics(one), _metrics(two))
    pushed = (one["mode"] == "mpc-partner") & (one["event"] == "wind")
    assert np.all(one["rms_gamma_a"][pushed] > 0.1)
    assert np.all(one["max_abs_y"][pushed] < one["max_abs_y"][(one["mode"] == "none")
                                                               & (one["event"] == "wind")])
    assert np.all(one["rms_gamma_a"][one["mode"] == "none"] == 0)


# A gust of the plan's largest force at a high speed: the vehicle is thrown off the road
# (the simulator stops it), beside a run that completes.
DIVERGING_PLAN = """\
drivers = ["paper:S1"]
speeds_kmh = [60, 250]
modes = ["none"]
duration = 12.0

[[events]]
name = "storm"
kind = "gust"
t0 = 2.0
duration = 3.0
force = 20000.0
"""


def test_a_failing_run_is_a_row_and_the_sweep_finishes(tmp_path, capsys):
    path = tmp_path / "plan.toml"
    path.write_text(DIVERGING_PLAN)
    out = tmp_path / "out"
    assert main(["sweep", str(path), "--out", str(out), "--no-plot"]) == 0
    err = capsys.readouterr().err
    assert "internal error" not in err and "warning: 1 of 2 run(s) failed" in err
    table = read_table(out / "sweep.parquet")
    assert list(table["status"]) == ["ok", "failed"]
    assert table["error"][0] == "" and "geometry" in table["error"][1]
    assert (out / "summary.csv").read_text().splitlines()[1].startswith("storm,none,2,1,")
    # The failed run is saved as done: a rerun computes nothing and gives the same table.
    capsys.readouterr()
    assert main(["sweep", str(path), "--out", str(out), "--no-plot", "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["computed"] == 0 and summary["failed"] == 1


@pytest.mark.parametrize("damage", ["missing_event", "nan_metric", "bad_status", "bool_metric"])
def test_a_damaged_run_file_is_recomputed(tmp_path, damage):
    path = tmp_path / "plan.toml"
    path.write_text(DIVERGING_PLAN.replace("speeds_kmh = [60, 250]", "speeds_kmh = [60]"))
    out = tmp_path / "out"
    rows, _ = run_sweep(load_plan(path), out)
    (saved,) = (out / "runs").glob("*.json")
    good = json.loads(saved.read_text())
    assert good["status"] == "ok" and math.isfinite(good["max_abs_y"])
    damaged = dict(good)
    if damage == "missing_event":
        del damaged["event"]
    elif damage == "nan_metric":
        damaged["max_abs_y"] = math.nan  # json writes NaN, and reads it back
    elif damage == "bad_status":
        damaged["status"] = "maybe"
    else:
        damaged["rms_y"] = True
    saved.write_text(json.dumps(damaged))
    rows, skipped = run_sweep(load_plan(path), out)
    assert skipped == 0 and rows[0]["status"] == "ok"
    assert rows[0]["max_abs_y"] == good["max_abs_y"] and rows[0]["event"] == "storm"
    assert json.loads(saved.read_text())["max_abs_y"] == good["max_abs_y"]
    rows, skipped = run_sweep(load_plan(path), out)  # and now it is taken as done
    assert skipped == 1


def test_a_run_with_a_non_finite_metric_is_failed(tmp_path, monkeypatch):
    import mpc_share.sim as sim
    from mpc_share.sweep import _run

    path = tmp_path / "plan.toml"
    path.write_text(DIVERGING_PLAN.replace("speeds_kmh = [60, 250]", "speeds_kmh = [60]"))
    (run,) = load_plan(path).runs()
    real = sim.simulate

    def nan_metric(*args, **kwargs):
        result = real(*args, **kwargs)
        result.metrics["conflict_energy"] = math.nan
        return result

    monkeypatch.setattr(sim, "simulate", nan_metric)
    row = _run.run_one(run)
    assert row["status"] == "failed" and "conflict_energy" in row["error"]


def test_a_vehicle_thrown_off_the_road_is_a_divergence_not_an_internal_error():
    from mpc_share.params import load_driver, load_vehicle
    from mpc_share.road import load_track
    from mpc_share.sim import Gust, simulate

    with pytest.raises(FloatingPointError, match="left the road geometry"):
        simulate(load_track("meander"), load_vehicle(), load_driver("paper:S1"), 250 / 3.6,
                 duration=12.0, gusts=(Gust(2.0, 3.0, 20000.0),))


def test_an_adaptive_run_starts_from_its_drivers_identified_level(tmp_path):
    from mpc_share.logs import read_log
    from mpc_share.mpc import InnovationCalibration
    from mpc_share.params import load_driver
    from mpc_share.sweep import load_plan
    from mpc_share.sweep._run import run_one

    driver = load_driver("paper:S3")
    level = {"rms": 0.8, "peak": 2.5, "samples": 1000, "period": 0.04}
    (tmp_path / "S3.result.json").write_text(json.dumps({
        "params": {n: {"value": v} for n, v in zip(driver.names(), driver.to_vector(),
                                                  strict=True)},
        "solver": {"status": "Solve_Succeeded"}, "innovation": level}))
    (tmp_path / "plan.toml").write_text(
        'drivers = ["S3.result.json", "paper:S3"]\nmodes = ["mpc-partner", "mpc-adaptive"]\n'
        'tracks = ["meander"]\nduration = 3\n')
    runs = load_plan(tmp_path / "plan.toml").runs()
    by = {(r.driver_label, r.mode): r for r in runs}
    calibration = InnovationCalibration.from_dict(level)
    assert by[("S3.result.json", "mpc-adaptive")].calibration == calibration
    # Only the adaptive mode has a detector; a paper driver has no result to take it from.
    assert by[("S3.result.json", "mpc-partner")].calibration is None
    assert by[("paper:S3", "mpc-adaptive")].calibration is None
    assert by[("S3.result.json", "mpc-adaptive")].run_id != by[("paper:S3", "mpc-adaptive")].run_id
    row = run_one(by[("S3.result.json", "mpc-adaptive")], log_dir=str(tmp_path))
    assert row["status"] == "ok", row["error"]
    log = read_log(tmp_path / f"{by[('S3.result.json', 'mpc-adaptive')].run_id}.parquet",
                   required=("innovation_mismatch",))
    assert np.nanmin(log["innovation_mismatch"]) >= level["rms"] * (1 - 1e-9)
