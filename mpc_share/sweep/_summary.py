"""Population statistics of a sweep, per (event, mode) group, with confidence intervals.

- lane-exit rate: the share of runs with ``lane_exit_s > 0``, with the Wilson score 95 %
  interval (it stays inside 0–1 and is honest for rates near 0 or 1 and small groups);
- ``max_abs_y`` (m) and ``conflict_energy`` (N²·m²·s): median, mean and the Student-t
  95 % interval of the mean.

Failed runs (a diverged loop) are counted apart and left out of the statistics.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np

__all__ = ["group_statistics", "wilson_interval", "mean_interval", "format_statistics",
           "STAT_METRICS"]

STAT_METRICS = ("max_abs_y", "conflict_energy")
Z95 = 1.959963984540054


def wilson_interval(successes: int, n: int, z: float = Z95) -> tuple[float, float]:
    """Wilson score interval of a binomial proportion (``(nan, nan)`` for ``n = 0``)."""
    if n == 0:
        return math.nan, math.nan
    p = successes / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    # Exactly 0 (or 1) at a rate of 0 (or 1): the formula gives it only up to rounding.
    low = 0.0 if successes == 0 else max(0.0, centre - half)
    high = 1.0 if successes == n else min(1.0, centre + half)
    return low, high


def mean_interval(values: np.ndarray) -> tuple[float, float]:
    """Student-t 95 % interval of the mean (the mean twice for fewer than 2 values)."""
    values = np.asarray(values, dtype=float)
    mean = float(np.mean(values)) if values.size else math.nan
    if values.size < 2:
        return mean, mean
    from scipy.stats import t

    half = float(t.ppf(0.975, values.size - 1) * np.std(values, ddof=1) / math.sqrt(values.size))
    return mean - half, mean + half


def group_statistics(rows: Sequence[dict[str, Any]]) -> list[dict[str, Any]]:
    """One statistics row per (event, mode), in order of first appearance."""
    groups: dict[tuple[str, str], list[dict[str, Any]]] = {}
    for row in rows:
        groups.setdefault((row["event"], row["mode"]), []).append(row)
    out = []
    for (event, mode), members in groups.items():
        ok = [r for r in members if r.get("status") == "ok"]
        exits = sum(1 for r in ok if r["lane_exit_s"] > 0)
        stats: dict[str, Any] = {"event": event, "mode": mode, "runs": len(members),
                                 "failed": len(members) - len(ok),
                                 "lane_exit_rate": exits / len(ok) if ok else math.nan}
        stats["lane_exit_rate_lo"], stats["lane_exit_rate_hi"] = wilson_interval(exits, len(ok))
        for metric in STAT_METRICS:
            values = np.array([r[metric] for r in ok], dtype=float)
            stats[f"{metric}_median"] = float(np.median(values)) if values.size else math.nan
            stats[f"{metric}_mean"] = float(np.mean(values)) if values.size else math.nan
            stats[f"{metric}_mean_lo"], stats[f"{metric}_mean_hi"] = mean_interval(values)
        out.append(stats)
    return out


def format_statistics(stats: Sequence[dict[str, Any]]) -> str:
    """A plain-text table of :func:`group_statistics` (95 % intervals in brackets)."""
    header = (f"{'event':<14}{'mode':<17}{'runs':>5}{'failed':>7}  {'lane-exit rate':<22}"
              f"{'max |y| mean (m)':<24}{'conflict energy mean (N²·m²·s)':<30}")
    lines = [header]
    for s in stats:
        rate = (f"{s['lane_exit_rate']:.2f} [{s['lane_exit_rate_lo']:.2f}, "
                f"{s['lane_exit_rate_hi']:.2f}]")
        y = (f"{s['max_abs_y_mean']:.3f} [{s['max_abs_y_mean_lo']:.3f}, "
             f"{s['max_abs_y_mean_hi']:.3f}]")
        energy = (f"{s['conflict_energy_mean']:.1f} [{s['conflict_energy_mean_lo']:.1f}, "
                  f"{s['conflict_energy_mean_hi']:.1f}]")
        lines.append(f"{s['event']:<14}{s['mode']:<17}{s['runs']:>5}{s['failed']:>7}  "
                     f"{rate:<22}{y:<24}{energy:<30}")
    return "\n".join(lines) + "\n"
