"""Closed-loop metrics; definitions and formulas in docs/metrics.md."""

from __future__ import annotations

import numpy as np

__all__ = ["METRIC_NAMES", "closed_loop_metrics", "lane_half_margin"]

METRIC_NAMES = ("max_abs_y", "rms_y", "lane_exit_s", "sd_delta", "rms_gamma_d", "rms_gamma_a",
                "conflict_ratio", "conflict_energy")


def lane_half_margin(lane_width: float, vehicle_width: float) -> float:
    """Largest ``|y_cg|`` (m) that keeps the vehicle inside its lane: ``(lane − width)/2``."""
    return 0.5 * (lane_width - vehicle_width)


def closed_loop_metrics(log: dict[str, np.ndarray], lane_width: float,
                        vehicle_width: float, assist_deadband: float = 0.1) -> dict[str, float]:
    """Closed-loop metrics of a log (docs/metrics.md).

    Returns a dict with ``max_abs_y, rms_y`` (m), ``lane_exit_s`` (s), ``sd_delta`` (rad),
    ``rms_gamma_d, rms_gamma_a`` (N·m), ``conflict_ratio`` (–, share of time with
    ``gamma_a·gamma_d < 0`` while ``|gamma_a| > assist_deadband``) and ``conflict_energy``
    (∫ max(0, −gamma_a·gamma_d) dt, N²·m²·s).
    """
    t = np.asarray(log["t"], dtype=float)
    dt = np.diff(t, append=t[-1] + (t[-1] - t[-2] if t.size > 1 else 0.0))
    y = np.asarray(log["y_cg"], dtype=float)
    gamma_d = np.asarray(log["gamma_d"], dtype=float)
    gamma_a = np.asarray(log.get("gamma_a", np.zeros_like(t)), dtype=float)
    margin = lane_half_margin(lane_width, vehicle_width)
    opposing = (gamma_a * gamma_d < 0) & (np.abs(gamma_a) > assist_deadband)
    duration = float(np.sum(dt))
    return {
        "max_abs_y": float(np.max(np.abs(y))),
        "rms_y": float(np.sqrt(np.mean(y**2))),
        "lane_exit_s": float(np.sum(dt[np.abs(y) > margin])),
        "sd_delta": float(np.std(log["delta_sw"])),
        "rms_gamma_d": float(np.sqrt(np.mean(gamma_d**2))),
        "rms_gamma_a": float(np.sqrt(np.mean(gamma_a**2))),
        "conflict_ratio": float(np.sum(dt[opposing]) / duration) if duration > 0 else 0.0,
        "conflict_energy": float(np.sum(np.maximum(0.0, -gamma_a * gamma_d) * dt)),
    }
