"""Batch identification of many logs, one driver each.

Every log is identified on its own (:func:`mpc_share.identification._identify.identify`),
in a local pool of ``jobs`` worker processes or on a Dask distributed cluster, and its
result (the ``identify --out`` JSON) is written to ``OUT_DIR/<name>.json`` as soon as it
completes, so an interrupted batch loses nothing and a rerun skips the logs already done.
The summary table (CSV, one row per log: parameters, fits, status) is rewritten after
every completion.

One result-integrity rule (:func:`check_result`) decides what counts as done:

- a fit whose solver did not succeed (iteration cap, an exception, an interruption) is
  never written as a result nor counted ``ok``: its row is ``failed`` with the solver
  status, and a rerun retries it;
- a file in ``OUT_DIR`` is taken as the result of a log only if it is a result JSON of a
  successful fit of *that* log (its ``data.files`` names the log); anything else (corrupt
  JSON, another program's file, a failed fit) is named in a warning and recomputed;
- result names are unique: ``<stem>.json`` when no other log of the batch has the same
  stem, else the log's path relative to the logs' common folder with ``.json`` added,
  folders kept (``A/run.csv.json`` for ``A/run.csv``), so two logs never share a result
  file.

Interruptions: Ctrl-C (SIGINT) stops the batch for any ``jobs`` — the fits run in worker
processes of the shared engine (:mod:`mpc_share._pool`) that ignore SIGINT and are
terminated by the parent — after the summary of what was done has been written;
:class:`BatchInterrupted` (a ``KeyboardInterrupt``) is then raised. Workers exit within
:data:`ORPHAN_POLL_S` seconds when their parent dies, so none is left behind.
"""

from __future__ import annotations

import contextlib
import csv
import glob
import json
import math
import os
import time
import warnings
from collections.abc import Callable, Iterable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from mpc_share._atomic import temporary_sibling, write_files
from mpc_share._options import option
from mpc_share._pool import ORPHAN_POLL_S, SigintFlag, dask_client, task_runner
from mpc_share.identification._model import set_solver_threads
from mpc_share.identification._options import IdentifyOptions
from mpc_share.params import FIT_SUCCESS_STATUSES, VehicleParams

__all__ = ["LOG_SUFFIXES", "SUCCESS_STATUSES", "ORPHAN_POLL_S", "BatchInterrupted",
           "BatchOptions", "find_logs", "identify_file", "identify_batch", "result_names",
           "result_path", "result_targets", "check_result", "check_options", "SUMMARY_NAME"]

LOG_SUFFIXES = (".csv", ".parquet", ".mf4", ".mdf", ".mat")
SUMMARY_NAME = "summary.csv"
# IPOPT statuses of a fit whose estimates are an optimum (casadi's ``success``).
SUCCESS_STATUSES = FIT_SUCCESS_STATUSES


class BatchInterrupted(KeyboardInterrupt):
    """The batch was stopped by SIGINT; ``done`` logs are saved, the rest can be rerun."""

    def __init__(self, done: int, total: int) -> None:
        super().__init__(f"batch interrupted after {done} of {total} log(s); the results "
                         "written so far are kept, a rerun completes the rest")
        self.done, self.total = done, total


@dataclass(frozen=True)
class BatchOptions:
    """Everything a worker needs to identify one log (picklable).

    Attributes
    ----------
    identify : IdentifyOptions
        Default ``IdentifyOptions()``. The options of every log's identification, as
        :func:`~mpc_share.identification.identify` takes them (also how each file is
        read); ``"A:B"`` ranges are resolved per log.
    vehicle : VehicleParams
        Default vehicle. Column parameters.
    threads : int
        Default 1. Threads of the solver's mapped model evaluation inside one worker.
    """

    identify: IdentifyOptions = field(default_factory=IdentifyOptions)
    vehicle: VehicleParams = field(default_factory=VehicleParams)
    threads: int = 1

    def __post_init__(self) -> None:
        if not isinstance(self.identify, IdentifyOptions):
            raise TypeError(f"identify must be IdentifyOptions, got {type(self.identify).__name__}")
        if isinstance(self.threads, bool) or not isinstance(self.threads, int) \
                or not 1 <= self.threads <= 64:
            raise ValueError(f"threads must be an integer within 1–64, got {self.threads!r}")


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


def result_names(logs: Iterable[str | os.PathLike[str]]) -> dict[Path, str]:
    """The unique key of every log: its path relative to the logs' common folder.

    Returns ``{log: key}``; keys use ``/`` and keep the suffix (``A/run.csv``).
    """
    paths = [Path(p) for p in logs]
    if not paths:
        return {}
    absolute = [p.resolve() for p in paths]
    root = Path(os.path.commonpath([str(a.parent) for a in absolute]))
    return {p: a.relative_to(root).as_posix() for p, a in zip(paths, absolute, strict=True)}


def result_path(out_dir: str | os.PathLike[str], log: str | os.PathLike[str],
                key: str | None = None, stems: Iterable[str] = ()) -> Path:
    """Where the result of ``log`` is written.

    ``OUT_DIR/<stem>.json``, unless another log of the batch (``stems``: the stems of all
    its logs, with repetitions) has the same stem, ignoring case: then the log's relative
    ``key`` (a path, unique in the batch) with ``.json`` added, keeping its folders
    (``OUT_DIR/A/run.csv.json`` for ``A/run.csv``).
    """
    stem = Path(log).stem
    if key is not None and [s.casefold() for s in stems].count(stem.casefold()) > 1:
        *folders, name = key.split("/")
        return Path(out_dir).joinpath(*folders, name + ".json")
    return Path(out_dir) / f"{stem}.json"


def result_targets(out_dir: str | os.PathLike[str], logs: Iterable[str | os.PathLike[str]]
                   ) -> tuple[dict[Path, str], dict[Path, Path]]:
    """The key (:func:`result_names`) and the result file (:func:`result_path`) of every
    log of a batch: ``({log: key}, {log: result file})``.

    Raises
    ------
    ValueError
        Two logs would still share a result file (names that differ only in case, or a
        log folder named like another log's result): the message names both.
    """
    paths = [Path(p) for p in logs]
    keys = result_names(paths)
    stems = [p.stem for p in paths]
    targets = {p: result_path(out_dir, p, keys[p], stems) for p in paths}
    # Case-insensitive file systems fold names, and a result's folder cannot also be
    # another log's result file.
    files = {p: t.relative_to(out_dir).as_posix().casefold() for p, t in targets.items()}
    owner: dict[str, Path] = {}
    for path, name in files.items():
        if name in owner:
            _shared_name(owner[name], path, targets[path], out_dir)
        owner[name] = path
    for path, name in files.items():
        folders = name.split("/")[:-1]
        for depth in range(1, len(folders) + 1):
            if (folder := "/".join(folders[:depth])) in owner:
                _shared_name(owner[folder], path, targets[owner[folder]], out_dir)
    return keys, targets


def _shared_name(first: Path, second: Path, target: Path, out_dir: str | os.PathLike[str]
                 ) -> None:
    raise ValueError(f"{first} and {second} would share the result name "
                     f"{target.relative_to(out_dir)}: rename one of them")


def check_result(data: Any, key: str) -> str | None:
    """Why ``data`` (a parsed result file) is not a valid result of the log ``key``.

    Returns ``None`` for a result of a successful fit of that log, else a short reason.
    """
    if not isinstance(data, dict) or not isinstance(data.get("params"), dict) \
            or not isinstance(data.get("solver"), dict) or not isinstance(data.get("data"), dict):
        return "not an identification result"
    status = data["solver"].get("status")
    if status not in SUCCESS_STATUSES:
        return f"its fit did not succeed (solver status {status})"
    if data["data"].get("files") != [key]:
        return f"it is the result of {data['data'].get('files')}, not of {key}"
    for name, entry in data["params"].items():
        value = entry.get("value") if isinstance(entry, dict) else None
        if not isinstance(value, (int, float)) or not math.isfinite(value):
            return f"parameter {name} has no finite value"
    if not isinstance(data.get("identifiability"), dict) or not isinstance(data.get("fit"), dict):
        return "not an identification result"
    return None


def check_options(options: BatchOptions) -> None:
    """Check what every log would use (the mapping file, the track) once, before any work;
    the option values themselves are checked when the options are made.

    Raises ``ValueError`` (or a subclass) naming the option.
    """
    from mpc_share.logs import load_mapping
    from mpc_share.road import load_track

    if options.identify.mapping is not None:
        load_mapping(options.identify.mapping)
    if options.identify.track is not None:
        load_track(options.identify.track)


def fit_log(log_path: str | os.PathLike[str], options: BatchOptions,
            key: str | None = None) -> tuple[dict[str, Any], str | None]:
    """Identify one log; never raises for a bad log or a failed fit.

    Returns ``(row, result_json)``: the summary row (``file``, ``status`` ``ok`` |
    ``failed``, ``error``, ``solver_status``, parameter values, fits) and the result JSON
    text, ``None`` unless the fit succeeded.
    """
    from mpc_share.identification import identify

    # Several workers share the cores: the solver's own threads would only compete.
    set_solver_threads(options.threads)
    log_path = Path(log_path)
    key = key or log_path.name
    row: dict[str, Any] = {"file": key, "status": "failed", "error": ""}
    started = time.perf_counter()
    try:
        log = options.identify.read_log(log_path, options.vehicle)
        result = identify(log, options.vehicle, options=options.identify, files=[key])
    except Exception as exc:  # noqa: BLE001 - a failing log is reported, never fatal
        row["error"] = " ".join(f"{type(exc).__name__}: {exc}".split())
        row["wall_s"] = time.perf_counter() - started
        return row, None
    row.update(_summary_fields(result.to_dict()))
    # The same warnings a single run prints (the CLI prints them per log and counts them).
    row["warnings"] = [str(w) for w in result.warnings]
    row["wall_s"] = time.perf_counter() - started
    if not result.solver["success"]:
        row["error"] = (f"the fit did not converge (solver status {result.solver['status']}); "
                        "not written, a rerun retries it")
        return row, None
    row["status"] = "ok"
    from mpc_share._provenance import provenance

    data = json.loads(result.to_json())
    data["provenance"] = provenance([log_path], asdict(options.identify))
    return row, json.dumps(data, indent=2)


def identify_file(log_path: str | os.PathLike[str], out_dir: str | os.PathLike[str],
                  options: BatchOptions, key: str | None = None,
                  target: str | os.PathLike[str] | None = None) -> dict[str, Any]:
    """Identify one log and write its result JSON (only if the fit succeeded).

    ``target`` is the result file (default :func:`result_path`). Returns the summary row;
    a result that cannot be written (full disk) makes the row ``failed``.
    """
    row, text = fit_log(log_path, options, key)
    if text is not None:
        path = Path(target) if target is not None else result_path(Path(out_dir), log_path)
        _save(path, text, row)
    return row


def _save(path: Path, text: str, row: dict[str, Any]) -> None:
    # A nested result name's folders, made here and removed again if the write fails.
    created = [p for p in (path.parent, *path.parent.parents) if not p.exists()]
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        write_files({path: text})
    except OSError as exc:
        for folder in created:
            with contextlib.suppress(OSError):
                folder.rmdir()
        row["status"] = "failed"
        row["error"] = f"could not write {path.name}: {exc.strerror or exc}"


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


def _stored_row(path: Path, key: str) -> tuple[dict[str, Any] | None, str | None]:
    """``(row, None)`` for a valid stored result, ``(None, reason)`` for an invalid file,
    ``(None, None)`` when there is none."""
    if not path.exists():
        return None, None
    try:
        data = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, ValueError) as exc:
        return None, f"unreadable ({type(exc).__name__})"
    reason = check_result(data, key)
    if reason is not None:
        return None, reason
    try:
        fields = _summary_fields(data)
    except (KeyError, TypeError, AttributeError):
        return None, "not an identification result"
    warnings = [w.get("message", "") if isinstance(w, dict) else str(w)
                for w in data.get("warnings", [])]
    return {"file": key, "status": "ok (done before)", "error": "", **fields,
            "wall_s": data["solver"].get("wall_s"), "warnings": warnings}, None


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


def _without_own_summary(paths: list[Path], out: Path) -> list[Path]:
    """``paths`` without the batch's own ``summary.csv`` (an earlier run's, when the logs'
    folder is also ``out``).

    Raises ``ValueError`` when a log there is not a summary: writing one would destroy it.
    """
    summary = (out / SUMMARY_NAME).resolve()
    kept = []
    for path in paths:
        if path.resolve() != summary:
            kept.append(path)
            continue
        try:
            with open(path, newline="") as handle:
                header = next(csv.reader(handle), [])
        except (OSError, UnicodeDecodeError, csv.Error):
            header = []
        if header[:2] != ["file", "status"]:
            raise ValueError(f"the log {path} is where the batch writes its summary: give "
                             f"another {option('out_dir')}")
    return kept


def identify_batch(
    logs: Iterable[str | os.PathLike[str]],
    out_dir: str | os.PathLike[str],
    options: BatchOptions | None = None,
    *,
    jobs: int = 1,
    dask: str | None = None,
    rerun: bool = False,
    progress: Callable[[int, int, dict[str, Any]], None] | None = None,
    warn: Callable[[str], None] | None = None,
) -> list[dict[str, Any]]:
    """Identify every log on its own, writing results as they complete.

    Parameters
    ----------
    logs : log files (two with the same path are one).
    out_dir : folder of the per-log JSON and ``summary.csv`` (created after the options
        have been validated).
    options : what :func:`fit_log` needs; validated once (:func:`check_options`).
    jobs : worker processes (local pool, or Dask ``local`` cluster size).
    dask : ``None`` (local pool), ``"local"`` (a ``LocalCluster``) or a scheduler address.
    rerun : identify again logs whose result already exists (default: skip them).
    progress : ``progress(done, total, row)`` after each log.
    warn : receives one sentence per file of ``out_dir`` that is not a valid result of its
        log (it is recomputed); default :func:`warnings.warn`.

    Returns
    -------
    The summary rows, sorted by log key (also written to ``OUT_DIR/summary.csv``).

    Raises
    ------
    ValueError : bad options, ``out_dir`` not a folder, unreachable Dask scheduler.
    BatchInterrupted : SIGINT; the summary of what was done has been written.
    OSError : the summary could not be written (e.g. a full disk); the message says how
        many results were written.
    """
    options = options or BatchOptions()
    warn = warn or (lambda message: warnings.warn(message, RuntimeWarning, stacklevel=3))
    check_options(options)
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise ValueError(f"{option('out')} {out} exists and is not a folder (the batch writes one "
                         "result per log and summary.csv into a folder)")
    paths = _without_own_summary(list(dict.fromkeys(Path(p) for p in logs)), out)
    keys, targets = result_targets(out, paths)
    client, cluster = dask_client(dask, jobs) if dask else (None, None)
    out.mkdir(parents=True, exist_ok=True)
    rows: dict[str, dict[str, Any]] = {}
    todo: list[tuple[Path, str]] = []  # (log, key)
    for path in paths:
        stored, reason = (None, None) if rerun else _stored_row(targets[path], keys[path])
        if stored is not None:
            rows[keys[path]] = stored
            continue
        if reason is not None:
            warn(f"{targets[path]} is not a valid result of {keys[path]} ({reason}): "
                 "identifying it again")
        todo.append((path, keys[path]))
    by_key = {keys[p]: p for p in paths}
    runner = task_runner(jobs, client, cluster)
    summary_error: OSError | None = None

    def save_summary() -> None:
        nonlocal summary_error
        try:
            _write_summary(out, rows.values())
            summary_error = None
        except OSError as exc:  # a full disk must not stop the fits that are running
            summary_error = exc

    finished = len(rows)
    if rows:
        save_summary()
    # Dask workers get paths as text (they may run elsewhere).
    results = runner(fit_log, [(str(p) if client is not None else p, options, k)
                               for p, k in todo])
    with SigintFlag() as sigint:
        try:
            for row, text in results:
                if sigint.seen:
                    raise KeyboardInterrupt
                if text is not None:
                    _save(targets[by_key[row["file"]]], text, row)
                rows[row["file"]] = row
                finished += 1
                save_summary()
                if progress is not None:
                    progress(finished, len(paths), row)
            if sigint.seen:
                raise KeyboardInterrupt
        except KeyboardInterrupt:
            save_summary()
            raise BatchInterrupted(sum(r["status"].startswith("ok") for r in rows.values()),
                                   len(paths)) from None
        finally:
            results.close()  # stops the workers of an interrupted pool now, not at exit
    save_summary()
    if summary_error is not None:
        written = sum(r["status"] == "ok" for r in rows.values())
        raise OSError(summary_error.errno, f"{written} result(s) written, but "
                      f"{out / SUMMARY_NAME} could not be: {summary_error.strerror}")
    return sorted(rows.values(), key=lambda r: r["file"])
