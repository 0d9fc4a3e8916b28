"""Running a sweep: every :class:`~mpc_share.sweep._plan.Run` of a plan on the shared
batch engine (:mod:`mpc_share._pool`: a process pool or Dask), resumable.

Each finished run is saved at once, by the worker that ran it, as
``OUT/runs/<run_id>.json`` (its metrics row, atomically), so an interrupted sweep loses
nothing: a rerun takes a saved row as done when
it parses and carries the same ``run_id`` (a hash of everything that determines the
result), and computes the others. The table ``OUT/sweep.parquet`` (one row per run, plan
order) is written from the saved rows at the end, and after an interruption for what was
done. A run that fails (a diverging closed loop) is a row with ``status`` ``failed`` and
its error, saved like the others (it would fail again).

The assisted runs of one driver form one task: a worker builds that driver's controller
QP once (:func:`mpc_share.mpc.build_formulation` is cached per process) and reuses it for
the driver's other events and modes, which is most of an assisted run's cost. Tasks go
out heaviest first, so that the cheap runs without assist fill the end of the sweep and
both workers finish together.
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from mpc_share._atomic import temporary_sibling, write_files
from mpc_share._options import option
from mpc_share._pool import SigintFlag, dask_client, task_runner
from mpc_share.sweep._plan import Run, SweepPlan

__all__ = ["run_one", "run_and_save", "run_sweep", "SweepInterrupted", "TABLE_NAME", "RUNS_DIR",
           "read_table"]

TABLE_NAME = "sweep.parquet"
RUNS_DIR = "runs"
LOGS_DIR = "logs"


class SweepInterrupted(KeyboardInterrupt):
    """The sweep was stopped by SIGINT; ``done`` runs are saved, a rerun does the rest."""

    def __init__(self, done: int, total: int) -> None:
        super().__init__(f"sweep interrupted after {done} of {total} run(s); the runs done "
                         "are saved, a rerun completes the rest")
        self.done, self.total = done, total


def _track_label(spec: str) -> str:
    """A track in the table: a TOML file by its stem, an OpenDRIVE file by its name (and
    road and lane), a built-in track by its name."""
    if spec.endswith(".toml"):
        return Path(spec).stem
    return Path(spec).name if ".xodr" in spec.lower() else spec


def run_one(run: Run, log_dir: str | None = None) -> dict[str, Any]:
    """Simulate one run; never raises for a diverging loop (the row says ``failed``).

    Returns the metrics row: the run's factors, the closed-loop metrics (docs/metrics.md),
    ``completed``, ``sim_s`` and ``wall_s`` (s), ``qp_failures`` (assisted runs),
    ``status`` and ``error``.
    """
    from mpc_share.mpc import MPCSettings, build_assist
    from mpc_share.params import load_vehicle
    from mpc_share.road import load_track
    from mpc_share.sim import (
        METRIC_NAMES,
        Distraction,
        Gust,
        HandsOff,
        SimulationOptions,
        default_speed,
        simulate,
    )

    started = time.perf_counter()
    row: dict[str, Any] = {
        "run": run.index, "run_id": run.run_id, "driver": run.driver_label,
        "track": _track_label(run.track),
        "speed_kmh": run.speed_kmh, "event": run.event.name, "mode": run.mode,
        **{f"driver_{k}": v for k, v in run.driver.as_dict().items()},
        "human": run.human_label,
    }
    event = run.event
    try:
        options = SimulationOptions(
            duration=run.duration,
            distractions=[Distraction(event.t0, event.duration)]
            if event.kind == "distraction" else (),
            gusts=[Gust(event.t0, event.duration, event.force)] if event.kind == "gust" else (),
            hands_off=[HandsOff(event.t0, event.duration)] if event.kind == "hands-off" else ())
        track, vehicle = load_track(run.track), load_vehicle()
        settings = MPCSettings.from_toml(run.mpc_settings) if run.mpc_settings \
            else MPCSettings()
        if run.assist_max is not None:
            settings = settings.replace(limits=settings.limits.replace(gamma_a_max=run.assist_max))
        # The controller models the simulated driver (an assist tuned to its driver).
        assist = build_assist(run.mode, track=track, vehicle=vehicle, driver=run.driver,
                              settings=settings, calibration=run.calibration)
        # The simulated human: the driver model itself, or a variant of it.
        speed = default_speed(track) if math.isnan(run.speed_kmh) else run.speed_kmh / 3.6
        result = simulate(track, vehicle, run.human or run.driver, speed,
                          options=options, assist=assist)
    except Exception as exc:  # noqa: BLE001 - one run's failure is its row, not the sweep's
        # A diverging loop or a vehicle thrown off the road (FloatingPointError), a
        # controller that cannot be built for a sampled driver: the other runs go on.
        return _failed(row, exc if isinstance(exc, FloatingPointError)
                       else f"{type(exc).__name__}: {exc}", started)
    bad = [k for k in METRIC_NAMES if not math.isfinite(result.metrics.get(k, math.nan))]
    if bad:
        return _failed(row, f"non-finite metric(s) {', '.join(bad)}", started)
    row.update(result.metrics)
    row["qp_failures"] = float(np.sum(result.log["qp_status"][np.isfinite(
        result.log["qp_status"])] != 1)) if "qp_status" in result.log else 0.0
    row.update(completed=bool(result.info["completed"]), sim_s=result.info["sim_s"],
               status="ok", error="")
    if log_dir is not None:
        from mpc_share.logs import write_log

        write_log(Path(log_dir) / f"{run.run_id}.parquet", result.log)
    row["wall_s"] = time.perf_counter() - started
    return row


def _failed(row: dict[str, Any], reason: object, started: float) -> dict[str, Any]:
    """``row`` as a failed run: ``status`` ``failed``, the reason on one line."""
    row.update(status="failed", error=" ".join(str(reason).split()) or "failed",
               wall_s=time.perf_counter() - started)
    return row


def run_and_save(runs: Sequence[Run], log_dir: str | None, runs_dir: str
                 ) -> list[dict[str, Any]]:
    """:func:`run_one` on each run in turn, each row saved as soon as it is known.

    Saved here, in the worker, so that a sweep stopped in the middle of a task keeps the
    runs the task had finished. Returns the rows, in the order of ``runs``.
    """
    rows = []
    for run in runs:
        row = run_one(run, log_dir)
        write_files({Path(runs_dir) / f"{run.run_id}.json": json.dumps(row)})
        rows.append(row)
    return rows


def _tasks(todo: Sequence[Run]) -> list[list[Run]]:
    """The runs as tasks: the assisted runs sharing a controller model (same driver,
    settings and torque limit) together, every run without assist alone; heaviest first."""
    assisted: dict[tuple, list[Run]] = {}
    alone: list[list[Run]] = []
    for run in todo:
        if run.mode == "none":
            alone.append([run])
        else:
            assisted.setdefault((run.driver, run.mpc_settings, run.assist_max), []).append(run)
    return sorted(assisted.values(), key=len, reverse=True) + alone


# What every saved row holds (the run's factors and its outcome); an ``ok`` row also
# holds every metric as a finite number. A file that parses but lacks one of these
# (damaged, or written by an older version) is recomputed.
_ROW_KEYS = ("run_id", "driver", "track", "speed_kmh", "event", "mode", "status", "error")


def _stored(path: Path, run: Run) -> dict[str, Any] | None:
    """The saved row of ``run``, or ``None`` (missing, unreadable, incomplete, with a
    non-finite metric, or another run's): then the run is computed again."""
    from mpc_share.sim import METRIC_NAMES

    try:
        row = json.loads(path.read_text())
    except (OSError, ValueError, UnicodeDecodeError):
        return None
    if not isinstance(row, dict) or row.get("run_id") != run.run_id:
        return None
    if any(key not in row for key in _ROW_KEYS) or row["status"] not in ("ok", "failed"):
        return None
    if row["status"] == "ok" and not all(
            isinstance(row.get(k), (int, float)) and not isinstance(row.get(k), bool)
            and math.isfinite(row[k]) for k in METRIC_NAMES):
        return None
    row["run"] = run.index  # the same run may sit elsewhere in an edited plan
    return row


def _write_table(out: Path, rows: Sequence[dict[str, Any]]) -> Path:
    """``OUT/sweep.parquet`` from the rows, in plan order (atomically)."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    rows = sorted(rows, key=lambda r: r["run"])
    columns: list[str] = []
    for row in rows:
        columns += [c for c in row if c not in columns]
    data = {c: [row.get(c) for row in rows] for c in columns}
    path = out / TABLE_NAME
    with temporary_sibling(path) as temp:
        pq.write_table(pa.table(data), temp)
    return path


def read_table(path: str | Path) -> dict[str, np.ndarray]:
    """A sweep table as columns (numpy arrays; text columns as object arrays)."""
    import pyarrow.parquet as pq

    table = pq.read_table(Path(path))
    return {name: table[name].to_numpy(zero_copy_only=False) for name in table.column_names}


def run_sweep(plan: SweepPlan, out_dir: str | Path, *, jobs: int = 1, dask: str | None = None,
              logs: bool | None = None,
              progress: Callable[[int, int, dict[str, Any]], None] | None = None
              ) -> tuple[list[dict[str, Any]], int]:
    """Run every run of ``plan`` not saved yet in ``out_dir``; write the table.

    Parameters
    ----------
    plan : the parsed plan (:func:`~mpc_share.sweep.load_plan`).
    out_dir : folder of ``runs/``, ``sweep.parquet`` (and ``logs/``).
    jobs : worker processes (local pool, or the size of a Dask ``local`` cluster).
    dask : ``None`` (local pool), ``"local"`` or a scheduler address.
    logs : write each run's log to ``OUT/logs/<run_id>.parquet`` (default: the plan's).
    progress : ``progress(done, total, row)`` after each run.

    Returns
    -------
    ``(rows, skipped)``: the table's rows in plan order and how many were done before.

    Raises
    ------
    SweepInterrupted : SIGINT; the saved runs and their table are kept.
    ValueError : ``out_dir`` is a file, or the Dask scheduler is unreachable.
    """
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise ValueError(f"{option('out')} {out} exists and is not a folder")
    runs = plan.runs()
    client, cluster = dask_client(dask, jobs) if dask else (None, None)
    runs_dir = out / RUNS_DIR
    runs_dir.mkdir(parents=True, exist_ok=True)
    log_dir = None
    if plan.logs if logs is None else logs:
        (out / LOGS_DIR).mkdir(exist_ok=True)
        log_dir = str((out / LOGS_DIR).resolve())
    rows: dict[int, dict[str, Any]] = {}
    todo: list[Run] = []
    for run in runs:
        stored = _stored(runs_dir / f"{run.run_id}.json", run)
        if stored is not None:
            rows[run.index] = stored
        else:
            todo.append(run)
    skipped = len(rows)
    for stray in runs_dir.glob(".*.json.*.tmp"):  # a worker stopped while saving a row
        stray.unlink(missing_ok=True)
    # Each worker runs one simulation at a time: no solver threads to share.
    runner = task_runner(jobs, client, cluster)
    results = runner(run_and_save, [(task, log_dir, str(runs_dir)) for task in _tasks(todo)])
    with SigintFlag() as sigint:
        try:
            for task_rows in results:
                for row in task_rows:
                    rows[row["run"]] = row
                    if progress is not None:
                        progress(len(rows), len(runs), row)
                if sigint.seen:
                    raise KeyboardInterrupt
            if sigint.seen:
                raise KeyboardInterrupt
        except KeyboardInterrupt:
            results.close()  # stops the workers now: what they saved is all there is
            for run in todo:  # rows the stopped tasks had saved
                stored = _stored(runs_dir / f"{run.run_id}.json", run)
                if stored is not None:
                    rows.setdefault(run.index, stored)
            if rows:
                _write_table(out, list(rows.values()))
            raise SweepInterrupted(len(rows), len(runs)) from None
        finally:
            results.close()  # stops the workers of an interrupted pool now
    _write_table(out, list(rows.values()))
    return [rows[i] for i in sorted(rows)], skipped
