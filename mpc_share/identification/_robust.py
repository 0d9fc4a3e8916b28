"""Outliers of the fit's residuals: found against a robust scale, left out, refitted.

Least squares lets a few wild samples move the estimate: a spike of ten residual
standard deviations weighs as much as a hundred ordinary samples. After the fit, each
output's residual is compared with its robust scale (1.4826 × the median absolute
deviation, which a few outliers do not inflate); samples beyond :data:`OUTLIER_Z` scales,
and their immediate neighbours, are marked in the log's ``excluded:NAME`` column and the
fit is solved again without them (a hard-rejection step of iteratively reweighted least
squares, whose weights are 0 or 1). Clean residuals stay far from the threshold, so on a
clean log nothing is marked and no refit is made.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from mpc_share.identification._result import IdentWarning
from mpc_share.identification._shooting import Segment
from mpc_share.logs import EXCLUDED_PREFIX, DataFinding
from mpc_share.params import DriverParams

__all__ = ["OUTLIER_Z", "Outliers", "data_warnings", "find_outliers"]

OUTLIER_Z = 6.0  # robust scales beyond which a residual sample is an outlier
OUTLIER_PAD = 1  # samples on each side left out with it


class Outliers:
    """Outlying residual samples per log and output: ``rows[(log_index, output)]`` are
    indices into the log, ``times[(log_index, output)]`` their times, s."""

    def __init__(self) -> None:
        self.rows: dict[tuple[int, str], np.ndarray] = {}
        self.times: dict[tuple[int, str], np.ndarray] = {}

    @property
    def count(self) -> int:
        """Number of samples left out."""
        return int(sum(r.size for r in self.rows.values()))

    def marked(self, data: list[dict[str, np.ndarray]]) -> list[dict[str, np.ndarray]]:
        """The logs with these samples added to their ``excluded:NAME`` columns."""
        out = [dict(log) for log in data]
        for (index, name), rows in self.rows.items():
            key = EXCLUDED_PREFIX + name
            mask = np.asarray(out[index].get(key, np.zeros(out[index]["t"].size, dtype=bool)),
                              dtype=bool).copy()
            mask[rows] = True
            out[index][key] = mask
        return out

    def to_dict(self, files: Sequence[str]) -> list[dict]:
        """Plain form for the result file: file, column, count and times (s, first 50)."""
        return [{"file": files[index], "column": name, "samples": int(rows.size),
                 "times_s": [round(float(t), 3) for t in self.times[(index, name)][:50]]}
                for (index, name), rows in sorted(self.rows.items())]


def find_outliers(data: list[dict[str, np.ndarray]], segments: Sequence[Segment],
                  residuals: Sequence[np.ndarray], outputs: Sequence[str]) -> Outliers:
    """Residual samples beyond :data:`OUTLIER_Z` robust scales of their output.

    Parameters
    ----------
    data : the logs the segments were cut from.
    segments : identification segments.   residuals : weighted residuals (n, ny) of each.
    outputs : output names (the model's order).
    """
    found = Outliers()
    for o, name in enumerate(outputs):
        counted = [s.output_weight()[o] > 0 for s in segments]
        pooled = np.concatenate([r[c, o] for r, c in zip(residuals, counted, strict=True)])
        if pooled.size < 20:
            continue
        scale = 1.4826 * float(np.median(np.abs(pooled - np.median(pooled))))
        if not scale > 0:
            continue
        for segment, r, c in zip(segments, residuals, counted, strict=True):
            bad = np.flatnonzero(c & (np.abs(r[:, o] - np.median(pooled)) > OUTLIER_Z * scale))
            if not bad.size:
                continue
            t_log = data[segment.log_index]["t"]
            rows = np.searchsorted(t_log, segment.t[bad] - 1e-9)
            rows = np.unique(np.clip(rows[:, None] + np.arange(-OUTLIER_PAD, OUTLIER_PAD + 1),
                                     0, t_log.size - 1))
            key = (segment.log_index, name)
            found.rows[key] = np.union1d(found.rows.get(key, np.zeros(0, dtype=int)), rows)
            found.times[key] = t_log[found.rows[key]]
    return found


OUTLIER_WARN_SHARE = 0.002  # outliers above this share of the fitted samples: a warning
# The parameters a repaired or left-out channel can still bias: a hold's interpolation
# cannot restore a camera's latency (a delay, tau_p) nor what the slower sensor never saw
# (the fast part of the angles, which decides the neuromuscular lag T_N); clipping takes
# away the largest excursions, which carry most of the information on every gain.
_HELD_PARAMS = ("tau_p", "T_N")
_CLIPPED_PARAMS = tuple(DriverParams.names())


def data_warnings(findings: Sequence[Sequence[DataFinding]], outliers: Outliers,
                  samples: int, n_logs: int) -> list[IdentWarning]:
    """Warnings on the data checks' repairs and on many outliers.

    Parameters
    ----------
    findings : the non-fatal findings of :func:`~mpc_share.logs.check_data`, per log.
    outliers : what :func:`find_outliers` left out.   samples : fitted samples.
    n_logs : number of logs (a log is named when there are several).
    """
    found = []
    for index, log_findings in enumerate(findings):
        where = f"log {index + 1}: " if n_logs > 1 else ""
        frozen = [f for f in log_findings if f.code == "frozen"]
        if frozen:  # a logger's dropout freezes every channel at once: one warning
            columns = ", ".join(f"{f.column} ({f.rows.size})" for f in frozen)
            found.append(IdentWarning(
                "frozen_samples", f"{where}frozen stretches (identical values ended by a "
                f"jump: dropouts written as values) in {columns} samples; treated as "
                "dropouts (times under data.data_checks)", ()))
        for f in log_findings:
            if f.code == "frozen":
                continue
            params = {"held": _HELD_PARAMS, "clipped": _CLIPPED_PARAMS}.get(f.code, ())
            code = {"held": "held_samples", "clipped": "clipped", "spikes": "spikes"}[f.code]
            found.append(IdentWarning(code, where + f.message, params))
    if outliers.count > OUTLIER_WARN_SHARE * max(samples, 1):
        where = ", ".join(f"{name} ({rows.size})" for (_, name), rows in
                          sorted(outliers.rows.items()))
        found.append(IdentWarning(
            "outliers", f"{outliers.count} residual samples lie beyond {OUTLIER_Z:g} robust "
            f"scales of the fit ({where}) and were left out (times under data.outliers): "
            "spikes or events the model does not describe", ()))
    return found
