"""Lane-risk authority of ``mpc-adaptive``: the automation takes authority near the margin.

The engagement schedule (:mod:`mpc_share.mpc._adaptive`) hands authority to the
automation when the driver stops steering like the model. An *engaged* driver's own line
can come close to the lane margin too (a driver who cuts the bend, or drifts out of it),
and the partner MPC, which shares the torque with that driver, follows it. The lane risk
is the other reason to take authority: the lateral offset of the centre of gravity
predicted ``preview`` seconds ahead at the current lateral speed (a time-to-lane-crossing
test, as in haptic shared control),

    y_p = y_cg + preview·v·(beta + psi_L)        (m; y_cg' = v·(beta + psi_L)),

and its distance to the lane margin ``d = margin − max(|y_cg|, |y_p|)`` (m) give the
risk level

    r(d) = S((onset − d)/(onset − full)),   S(x) = 3x² − 2x³ on [0, 1], 0 below, 1 above,

0 while the car is more than ``onset`` from the margin, 1 within ``full`` of it, smooth
in between (no kink for the QP data to follow). The MPC's sharing weight is then
``e·(1 − r)·w_share``: the driver's prediction is unchanged (an engaged driver still
reacts to the assist) but the sharing term that lets the driver's line prevail fades,
leaving lane keeping and the torque cost. The scheduled risk follows ``r`` at the rates
of the engagement schedule (authority taken within a fraction of a second, handed back
over seconds), and the torque stays within the same torque and rate limits (constraints
of the QP and of the final projection).
"""

from __future__ import annotations

import numpy as np

from mpc_share.dynamics import DVR_STATES
from mpc_share.mpc._follow import follow

__all__ = ["lane_risk", "predicted_offset", "LaneRiskSchedule"]

_BETA, _PSI_L, _Y_L = (DVR_STATES.slot(n) for n in ("beta", "psi_L", "y_L"))


def lane_risk(distance: float, onset: float, full: float) -> float:
    """Risk level (0…1, -) at ``distance`` (m) from the lane margin (module doc).

    Parameters
    ----------
    distance : float
        Distance of the (predicted) centre of gravity to the lane margin, m (negative
        beyond it).
    onset, full : float
        Distances at which the risk starts to rise and reaches 1, m (``onset > full``).

    Examples
    --------
    >>> [round(lane_risk(d, 0.3, 0.1), 12) for d in (0.5, 0.2, 0.05)]
    [0.0, 0.5, 1.0]
    """
    x = min(1.0, max(0.0, (onset - distance) / (onset - full)))
    return float(x * x * (3.0 - 2.0 * x))


def predicted_offset(x0: np.ndarray, v: float, l_s: float, preview: float) -> tuple[float, float]:
    """Current and predicted lateral offset of the centre of gravity, m.

    Parameters
    ----------
    x0 : DVR state (``beta`` rad, ``psi_L`` rad, ``y_L`` m, ...).
    v : speed, m/s.   l_s : look-ahead distance of the vehicle model, m.
    preview : how far ahead the offset is extrapolated at the current lateral speed, s.

    Returns
    -------
    (y_cg, y_p) : the offset now and ``preview`` s ahead, m.
    """
    psi_l = float(x0[_PSI_L])
    y_cg = float(x0[_Y_L]) - l_s * psi_l
    return y_cg, y_cg + preview * v * (float(x0[_BETA]) + psi_l)


class LaneRiskSchedule:
    """The rate-limited lane-risk level the MPC's sharing weight is scheduled with.

    Parameters
    ----------
    margin : float
        Lane margin, m: the largest ``|y_cg|`` with the vehicle inside its lane.
    l_s : float
        Look-ahead distance of the vehicle model, m.
    onset, full, preview : float
        ``AdaptiveSettings.risk_onset``, ``risk_full`` (m from the margin) and
        ``risk_preview`` (s); ``onset = 0`` disables the lane risk (always 0).
    rate_up, rate_down : float
        Largest rise and fall of the scheduled risk, 1/s.
    """

    def __init__(self, *, margin: float, l_s: float, onset: float, full: float,
                 preview: float, rate_up: float, rate_down: float) -> None:
        self.margin, self.l_s = margin, l_s
        self.onset, self.full, self.preview = onset, full, preview
        self.rate_up, self.rate_down = rate_up, rate_down
        self.reset()

    @property
    def enabled(self) -> bool:
        """Whether the lane risk can take authority at all (``onset > 0``)."""
        return self.onset > 0.0

    def reset(self) -> None:
        """No risk, no offset seen yet."""
        self.level = 0.0  # static risk r(d) of the last sample, -
        self.scheduled = 0.0  # rate-limited risk the QP uses, -
        self.distance = self.margin  # distance of the predicted offset to the margin, m

    def update(self, x0: np.ndarray, v: float, h: float) -> float:
        """Advance by ``h`` (s) to the estimated DVR state ``x0`` at speed ``v`` (m/s);
        return the scheduled risk (0…1, -)."""
        y_cg, y_p = predicted_offset(x0, v, self.l_s, self.preview)
        self.distance = self.margin - max(abs(y_cg), abs(y_p))
        if not self.enabled:
            return self.scheduled
        self.level = lane_risk(self.distance, self.onset, self.full)
        self.scheduled = follow(self.scheduled, self.level, self.rate_up, self.rate_down, h)
        return self.scheduled

    def extras(self) -> dict[str, float]:
        """Log columns: ``lane_risk`` (the scheduled risk, -), ``lane_risk_level`` (the
        static ``r(d)`` of this sample, -) and ``lane_risk_distance`` (distance of the
        predicted offset to the lane margin, m)."""
        return {"lane_risk": self.scheduled, "lane_risk_level": self.level,
                "lane_risk_distance": self.distance}
