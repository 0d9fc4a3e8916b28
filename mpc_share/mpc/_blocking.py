"""Move blocking of the MPC's torque plan.

Move blocking (``settings.torque_moves`` = ``n_b``, default 10): the torque is free at
the first step of each of ``n_b`` blocks and held over the block
(:func:`block_starts`: blocks of 1, 1, 2, 2, 4, … steps, geometrically longer towards
the end of the horizon). The cost and the lane constraint still run over all ``N``
prediction steps; only the plan has fewer degrees of freedom, so the closed-loop
metrics barely move while the QP shrinks (fewer iterations, each cheaper; the
measurements are in docs/benchmarks.md). ``torque_moves = 0`` frees the torque at every
step.
"""

from __future__ import annotations

import numpy as np

__all__ = ["block_map", "block_starts"]


def block_starts(horizon: int, moves: int) -> np.ndarray:
    """First prediction step of each torque block (move blocking), ``moves`` blocks.

    The first blocks are one step long; the lengths then grow geometrically towards the
    end of the horizon, where only the trend of the plan matters (the controller applies
    the first torque only): 1, 1, 2, 2, 4, 4, 5, 8, 10, 13 steps for 10 moves over 50.
    ``moves`` of 0 or at least ``horizon`` gives one block per step (no blocking).
    """
    if moves <= 0 or moves >= horizon:
        return np.arange(horizon)
    if moves == 1:
        return np.zeros(1, dtype=np.int64)
    # Ratio r of the geometric lengths 1, r, r², … summing to the horizon (bisection).
    low, high = 1.0, 2.0
    while sum(high**i for i in range(moves)) < horizon:
        high *= 2.0
    for _ in range(100):
        r = 0.5 * (low + high)
        low, high = (r, high) if sum(r**i for i in range(moves)) < horizon else (low, r)
    ends = np.cumsum([high**i for i in range(moves)])
    starts = [0]
    for b in range(1, moves):
        # At least one step per block, and room left for the blocks still to come.
        starts.append(int(min(max(round(ends[b - 1]), starts[-1] + 1), horizon - (moves - b))))
    return np.array(starts, dtype=np.int64)


def block_map(horizon: int, moves: int) -> np.ndarray:
    """Index of the torque variable applied at each prediction step ``k = 0…N−1``."""
    starts = block_starts(horizon, moves)
    return np.searchsorted(starts, np.arange(horizon), side="right") - 1
