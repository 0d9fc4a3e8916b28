"""Batch identification of many logs, one driver each (issue: real logs and fleets).

Every log is identified on its own (:func:`mpc_share.identification._identify.identify`) in a worker
process — a local pool with ``jobs`` processes, or a Dask distributed cluster — and its
SPEC §8 result is written to ``OUT_DIR/<log name>.json`` as soon as it completes, so an
interrupted batch loses nothing and a rerun skips the logs already done. A log that
fails (bad data, solver failure) is reported in the summary and skipped; the others go
on. The summary table (CSV, one row per log: parameters, fits, status) is rewritten
after every completion.
"""

from __future__ import annotations

import csv
import glob
import json
import os
import time
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from mpc_share._atomic import temporary_sibling, write_files
from mpc_share.identification._model import THREADS_VARIABLE
from mpc_share.params import DriverParams, VehicleParams

__all__ = ["LOG_SUFFIXES", "BatchOptions", "find_logs", "identify_file", "identify_batch",
           "result_path", "SUMMARY_NAME"]

LOG_SUFFIXES = (".csv", ".parquet", ".mf4", ".mdf", ".mat")
SUMMARY_NAME = "summary.csv"


@dataclass(frozen=True)
class BatchOptions:
    """Everything a worker needs to identify one log (picklable).

    Attributes
    ----------
    vehicle : column parameters.     init : initial guess.
    outputs : ``"both"`` or ``"torque"``.   fix, bounds : as :func:`identify`.
    ident_range, valid_range : ``"A:B"`` specs (seconds or marker names), resolved per log.
    track : track name or file for marker names.   mapping : column-mapping TOML.
    fill : ``"interpolate"`` or None.   rate : resample rate, Hz.
    threads : threads of the solver's mapped model evaluation inside one worker.
    """

    vehicle: VehicleParams = field(default_factory=VehicleParams)
    init: DriverParams = field(default_factory=DriverParams)
    outputs: str = "both"
    fix: tuple[tuple[str, float], ...] = ()
    bounds: tuple[tuple[str, tuple[float, float]], ...] = ()
    ident_range: str | None = None
    valid_range: str | None = None
    track: str | None = None
    mapping: str | None = None
    fill: str | None = None
    rate: float | None = None
    threads: int = 1


def find_logs(spec: str | os.PathLike[str]) -> list[Path]:
    """Logs named by a folder (every log file in it) or a glob pattern, sorted."""
    path = Path(spec)
    if path.is_dir():
        found = [p for p in sorted(path.iterdir())
                 if p.suffix.lower() in LOG_SUFFIXES and p.is_file()]
    else:
        found = [Path(p) for p in sorted(glob.glob(str(spec)))
                 if Path(p).suffix.lower() in LOG_SUFFIXES]
    if not found:
        raise FileNotFoundError(f"no logs ({', '.join(LOG_SUFFIXES)}) match {spec}")
    return found


def result_path(out_dir: Path, log: Path) -> Path:
    """Where the result of ``log`` is written: ``OUT_DIR/<stem>.json``."""
    return Path(out_dir) / f"{Path(log).stem}.json"


def identify_file(log_path: str | os.PathLike[str], out_dir: str | os.PathLike[str],
                  options: BatchOptions) -> dict[str, Any]:
    """Identify one log and write its SPEC §8 JSON; never raises for a bad log.

    Returns the summary row: ``file``, ``status`` (``ok`` | ``failed``), ``error``,
    parameter values, fits and solver information.
    """
    from mpc_share.identification._identify import identify, resolve_range
    from mpc_share.logs._io import read_log
    from mpc_share.road._track import load_track

    # Several workers share the cores: the solver's own threads would only compete.
    os.environ[THREADS_VARIABLE] = str(options.threads)
    log_path = Path(log_path)
    row: dict[str, Any] = {"file": log_path.name, "status": "failed", "error": ""}
    started = time.perf_counter()
    try:
        log = read_log(log_path, mapping=options.mapping, fill=options.fill,
                       rate=options.rate, vehicle=options.vehicle)
        track = load_track(options.track) if options.track else None
        ident = (resolve_range(options.ident_range, log, track, "--ident-range")
                 if options.ident_range else None)
        valid = (resolve_range(options.valid_range, log, track, "--valid-range")
                 if options.valid_range else None)
        result = identify(log, options.vehicle, outputs=options.outputs, fix=dict(options.fix),
                          bounds=dict(options.bounds), init=options.init, ident_range=ident,
                          valid_range=valid, files=[log_path.name])
    except Exception as exc:  # noqa: BLE001 - a failing log is reported, never fatal
        row["error"] = " ".join(f"{type(exc).__name__}: {exc}".split())
        row["wall_s"] = time.perf_counter() - started
        return row
    from mpc_share._provenance import provenance

    data = json.loads(result.to_json())
    data["provenance"] = provenance([log_path], _options_record(options))
    write_files({result_path(Path(out_dir), log_path): json.dumps(data, indent=2)})
    row.update(_summary_fields(result.to_dict()))
    # The same warnings a single run prints (the CLI prints them per log and counts them).
    row["warnings"] = [str(w) for w in result.warnings]
    row["status"] = "ok"
    row["wall_s"] = time.perf_counter() - started
    return row


def _options_record(options: BatchOptions) -> dict[str, Any]:
    """The options of a batch result, as the ``provenance`` object records them."""
    return {"vehicle": options.vehicle.name, "init": options.init.name,
            "outputs": options.outputs, "fix": [f"{k}={v:g}" for k, v in options.fix],
            "bounds": [f"{k}={lo:g}:{hi:g}" for k, (lo, hi) in options.bounds],
            "ident_range": options.ident_range, "valid_range": options.valid_range,
            "track": options.track, "map": options.mapping, "fill": options.fill,
            "rate": options.rate}


def _summary_fields(data: dict[str, Any]) -> dict[str, Any]:
    fields: dict[str, Any] = {}
    for name, est in data["params"].items():
        fields[name] = est["value"]
        fields[f"{name}_std"] = est["std"]
    for segment in ("identification", "validation"):
        for output, metrics in data["fit"].get(segment, {}).items():
            fields[f"{segment}_{output}_fit_percent"] = metrics.get("fit_percent")
    fields["solver_status"] = data["solver"]["status"]
    fields["unidentifiable"] = ";".join("/".join(g) for g in
                                        data["identifiability"]["unidentifiable"])
    return fields


def _row_from_result(path: Path, log: Path) -> dict[str, Any]:
    data = json.loads(path.read_text())
    warnings = [w.get("message", "") if isinstance(w, dict) else str(w)
                for w in data.get("warnings", [])]
    return {"file": log.name, "status": "ok", "error": "", **_summary_fields(data),
            "wall_s": data["solver"].get("wall_s"), "warnings": warnings}


def _write_summary(out_dir: Path, rows: Iterable[dict[str, Any]]) -> Path:
    rows = sorted(rows, key=lambda r: r["file"])
    columns: list[str] = []
    for row in rows:
        columns += [c for c in row if c not in columns]
    path = out_dir / SUMMARY_NAME
    with temporary_sibling(path) as temp, open(temp, "w", newline="") as handle:
        writer = csv.DictWriter(handle, fieldnames=columns, restval="")
        writer.writeheader()
        # List cells (a log's warnings) as one "; "-separated cell.
        writer.writerows({k: "; ".join(v) if isinstance(v, list) else v for k, v in r.items()}
                         for r in rows)
    return path


def _local_runner(jobs: int) -> Callable[..., Iterator[dict[str, Any]]]:
    def run(paths: list[Path], out_dir: Path, options: BatchOptions):
        if jobs <= 1:
            for path in paths:
                yield identify_file(path, out_dir, options)
            return
        with ProcessPoolExecutor(max_workers=jobs) as pool:
            pending: set[Future] = {pool.submit(identify_file, p, out_dir, options)
                                    for p in paths}
            while pending:
                done, pending = wait(pending, return_when=FIRST_COMPLETED)
                for future in done:
                    yield future.result()
    return run


def _dask_runner(address: str, jobs: int) -> Callable[..., Iterator[dict[str, Any]]]:
    def run(paths: list[Path], out_dir: Path, options: BatchOptions):
        try:
            from distributed import Client, LocalCluster, as_completed
        except ImportError:
            raise ValueError("--dask needs the optional extra: pip install "
                             "'mpc-share[dask]'") from None
        cluster = None
        if address == "local":
            cluster = LocalCluster(n_workers=max(jobs, 1), threads_per_worker=1,
                                   processes=True, dashboard_address=None)
            client = Client(cluster)
        else:
            client = Client(address, timeout="10s")
        try:
            futures = client.map(identify_file, [str(p) for p in paths],
                                 out_dir=str(out_dir), options=options, pure=False)
            for future in as_completed(futures):
                yield future.result()
        finally:
            client.close()
            if cluster is not None:
                cluster.close()
    return run


def identify_batch(
    logs: Iterable[str | os.PathLike[str]],
    out_dir: str | os.PathLike[str],
    options: BatchOptions | None = None,
    *,
    jobs: int = 1,
    dask: str | None = None,
    rerun: bool = False,
    progress: Callable[[int, int, dict[str, Any]], None] | None = None,
) -> list[dict[str, Any]]:
    """Identify every log on its own, writing results as they complete.

    Parameters
    ----------
    logs : log files.   out_dir : folder of the per-log JSON and ``summary.csv``.
    options : what :func:`identify_file` needs.
    jobs : worker processes (local pool, or Dask ``local`` cluster size).
    dask : ``None`` (local pool), ``"local"`` (a ``LocalCluster``) or a scheduler address.
    rerun : identify again logs whose result already exists (default: skip them).
    progress : ``progress(done, total, row)`` after each log.

    Returns
    -------
    The summary rows, sorted by file name (also written to ``OUT_DIR/summary.csv``).
    """
    options = options or BatchOptions()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = [Path(p) for p in logs]
    rows: dict[str, dict[str, Any]] = {}
    todo = []
    for path in paths:
        done = result_path(out, path)
        if done.exists() and not rerun:
            rows[path.name] = {**_row_from_result(done, path), "status": "ok (done before)"}
        else:
            todo.append(path)
    runner = _dask_runner(dask, jobs) if dask else _local_runner(jobs)
    finished = len(rows)
    if rows:
        _write_summary(out, rows.values())
    for row in runner(todo, out, options):
        rows[row["file"]] = row
        finished += 1
        _write_summary(out, rows.values())
        if progress is not None:
            progress(finished, len(paths), row)
    _write_summary(out, rows.values())
    return sorted(rows.values(), key=lambda r: r["file"])
