"""What a log holds and whether identification can use it (``mpc-share inspect``)."""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from typing import Any

import numpy as np

from mpc_share.logs._data_checks import check_data
from mpc_share.logs._schema import _KNOWN_COLUMNS, MIN_RANGE_S, REQUIRED_COLUMNS
from mpc_share.logs._stretches import no_stretch_problem
from mpc_share.logs._validation import (
    _missing_columns,
    _nonfinite_problems,
    _nonfinite_runs,
    _sampling,
    _sampling_problems,
    _time_problem,
    _unit_problems,
)

__all__ = ["describe_log", "format_description"]

# --------------------------------------------------------------------------- inspection


def describe_log(log: Mapping[str, np.ndarray],
                 required: Iterable[str] = REQUIRED_COLUMNS) -> dict[str, Any]:
    """Summarise a log and say whether identification can use it.

    Meant for a log read with ``read_log(path, validate=False)``; it runs the checks of
    :func:`read_log` and reports their findings instead of raising.

    Parameters
    ----------
    log : mapping of str to numpy.ndarray
        Columns as 1-D float arrays.
    required : iterable of str
        Columns identification needs.

    Returns
    -------
    dict
        JSON-serialisable: ``columns`` (names), ``n_samples``, ``rate_hz`` (Hz, from the
        median step), ``duration_s`` (s), ``jitter`` (max |dt − median dt| / median dt),
        ``stats`` (per column ``min``, ``max``, ``mean`` over finite values, ``unit``,
        ``nonfinite`` count), ``gaps`` (runs of NaN/inf: ``column``, ``first_row``
        counted from 1, ``length`` in samples), ``missing_required``,
        ``usable_for_identification`` and ``reasons`` (why not; empty when usable),
        judged as ``identify`` judges a log by default: gaps split its ranges, and the
        log is usable when its identification range (the first half) holds a finite
        stretch of at least ``MIN_RANGE_S`` seconds
        (:func:`~mpc_share.logs.no_stretch_problem`);
        ``data_checks`` (the findings of :func:`~mpc_share.logs.check_data` as dicts).
        Unknown quantities are None.
    """
    log = {name: np.asarray(values, dtype=np.float64) for name, values in log.items()}
    required = tuple(required)
    n_samples = len(next(iter(log.values()))) if log else 0
    missing = [name for name in dict.fromkeys(("t", *required)) if name not in log]
    missing_problem = _missing_columns(log, required)
    reasons = [missing_problem] if missing_problem else []
    # Dropouts in a column are what identify splits its ranges at (its default): only a
    # non-finite time, or no finite stretch long enough to fit, makes the log unusable.
    if "t" in log:
        reasons += _nonfinite_problems({"t": log["t"]})
    rate_hz = duration = jitter = None
    if "t" in log and n_samples >= 2:
        time = log["t"]
        if time_problem := _time_problem(time):
            reasons.append(time_problem)
        finite_time = time[np.isfinite(time)]
        if finite_time.size >= 2:
            duration = float(finite_time[-1] - finite_time[0])
            rate_hz, jitter = _sampling(finite_time)
            reasons += _sampling_problems(rate_hz, jitter, finite_time)
            if duration < MIN_RANGE_S:
                reasons.append(f"duration {duration:g} s is shorter than {MIN_RANGE_S:g} s")
    elif "t" in log:
        reasons.append(f"only {n_samples} sample; a log needs at least 2")
    findings = []
    if "t" in log and n_samples >= 2 and _time_problem(log["t"]) is None:
        if not missing and duration is not None and duration >= MIN_RANGE_S:
            columns = [name for name in (*required, "gamma_a") if name != "t"]
            if problem := no_stretch_problem(log, columns):
                reasons.append(problem)
        # Units, signs, spikes, clipping, held samples (units judged after the spikes).
        findings = check_data(log)
        reasons += [f.message for f in findings if f.fatal]
    else:
        reasons += _unit_problems(log)
    stats = {}
    for name, values in log.items():
        finite = values[np.isfinite(values)]
        spec = _KNOWN_COLUMNS.get(name)
        stats[name] = {
            "min": float(finite.min()) if finite.size else None,
            "max": float(finite.max()) if finite.size else None,
            "mean": float(finite.mean()) if finite.size else None,
            "unit": spec.unit if spec else None,
            "nonfinite": int(values.size - finite.size),
        }
    gaps = [{"column": name, "first_row": start + 1, "length": stop - start}
            for name, values in log.items() for start, stop in _nonfinite_runs(values)]
    return {
        "columns": list(log),
        "n_samples": n_samples,
        "rate_hz": _finite_or_none(rate_hz),
        "duration_s": duration,
        "jitter": _finite_or_none(jitter),
        "stats": stats,
        "gaps": gaps,
        "missing_required": missing,
        "data_checks": [f.to_dict(log.get("t")) for f in findings],
        "usable_for_identification": not reasons,
        "reasons": reasons,
    }


def _finite_or_none(value: float | None) -> float | None:
    return value if value is not None and math.isfinite(value) else None


def _fmt(value: float | None) -> str:
    return "–" if value is None else f"{value:.6g}"


def format_description(desc: Mapping[str, Any]) -> str:
    """Render :func:`describe_log` output as a plain-text report.

    Parameters
    ----------
    desc : mapping
        Output of :func:`describe_log`.

    Returns
    -------
    str
        Multi-line text: a summary, a table of per-column statistics, the gaps and the
        verdict on identification with its reasons.
    """
    lines = [
        f"samples: {desc['n_samples']}   rate: {_fmt(desc['rate_hz'])} Hz   "
        f"duration: {_fmt(desc['duration_s'])} s   "
        f"jitter: {_fmt(None if desc['jitter'] is None else 100 * desc['jitter'])} %",
        "",
    ]
    header = ("column", "unit", "min", "max", "mean", "non-finite")
    rows = [header] + [
        (name, stat["unit"] or "", _fmt(stat["min"]), _fmt(stat["max"]), _fmt(stat["mean"]),
         str(stat["nonfinite"]))
        for name, stat in desc["stats"].items()
    ]
    widths = [max(len(row[i]) for row in rows) for i in range(len(header))]
    for row in rows:
        cells = [row[0].ljust(widths[0]), row[1].ljust(widths[1])]
        cells += [cell.rjust(width) for cell, width in zip(row[2:], widths[2:], strict=True)]
        lines.append("  ".join(cells).rstrip())
    if desc["gaps"]:
        lines += ["", "gaps (NaN/inf runs):"]
        lines += [f"  {gap['column']}: rows {gap['first_row']}–"
                  f"{gap['first_row'] + gap['length'] - 1} ({gap['length']} samples)"
                  for gap in desc["gaps"]]
    repairs = [c for c in desc.get("data_checks", [])
               if c["code"] not in ("still", "sign", "units")]
    if repairs:
        lines += ["", "data checks (repaired by identify):"]
        lines += [f"  - {c['message']}" for c in repairs]
    lines.append("")
    if desc["usable_for_identification"]:
        lines.append("usable for identification: yes")
    else:
        lines.append("usable for identification: no")
        lines += [f"  - {reason}" for reason in desc["reasons"]]
    return "\n".join(lines)
