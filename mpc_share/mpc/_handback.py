"""Hand-back of authority after a lapse of ``mpc-adaptive``: at the end of the bend.

The engagement schedule (:mod:`mpc_share.mpc._adaptive`) hands the authority it took
during a lapse back over 5 s once the driver steers like the model again. A driver who
comes back in the middle of a bend takes up their own line in it, and the partner MPC,
which shares the torque with that line, lets the car drift back towards it while the
bend lasts: on the distraction arc the car is at 0.24 m from the lane centre while the
automation has the authority and back at 0.52 m (S4's own line in the arc) 6 s after
the lapse. The hand-back rule here hands back only part of the authority while the bend the lapse
happened in lasts, and the rest where the road no longer turns that way, as a transition
of control is better completed in a steady situation than during a manoeuvre:

* a *lapse* is the detector's flag (:mod:`mpc_share.mpc._engagement`); its bend is the
  direction ``sign(rho)`` of the sharpest curvature previewed over the horizon while the
  driver is flagged, if it is at least ``curvature`` (1/m) — a lapse on a straight road
  with no bend in sight holds nothing;
* while the previewed road still holds curvature of that direction of at least
  ``curvature``, the sharing factor is capped by a *ceiling* that goes to ``share_max``
  (``handback_share``: the part of the authority handed back within the bend);
* once it does not (the bend is over: a straight, or the next bend the other way), the
  ceiling rises to 1 and the hold ends.

The ceiling moves at the rates of the engagement schedule (down within a fraction of a
second, up over 5 s), so that the QP data never jump. The sharing factor of the QP is
``min(e·(1 − r), ceiling)``; the driver's prediction keeps the scheduled engagement
``e`` (a driver who is back reacts to the assist). A run without a lapse never holds
(the ceiling stays 1), so an engaged driver's runs are those of the schedule alone.

Measured on the distraction arc (S4 back from the lapse 17 s before the end of the
arc): with ``share_max`` 0 the automation keeps the car at the lane centre against the
driver's 5.7 N·m RMS (2.8 N·m RMS of assist); 0.5 leaves 0.34 m at 4.3 N·m and
1.4 N·m; 0.75 lets the driver's line reach 0.45 m.
"""

from __future__ import annotations

import numpy as np

from mpc_share.mpc._follow import follow

__all__ = ["BendHandback"]


class BendHandback:
    """The ceiling of the sharing factor after a lapse (module doc).

    Parameters
    ----------
    curvature : float
        ``AdaptiveSettings.handback_curvature``: the smallest previewed curvature that counts
        as a bend, 1/m; 0 disables the hold (the ceiling stays 1).
    share_max : float
        ``AdaptiveSettings.handback_share``: the largest sharing factor while the bend of a
        lapse lasts, -.
    rate_up, rate_down : float
        Largest rise and fall of the ceiling, 1/s.
    """

    def __init__(self, *, curvature: float, share_max: float, rate_up: float,
                 rate_down: float) -> None:
        self.curvature, self.share_max = curvature, share_max
        self.rate_up, self.rate_down = rate_up, rate_down
        self.reset()

    @property
    def enabled(self) -> bool:
        """Whether a lapse can hold the authority at all (``curvature > 0``)."""
        return self.curvature > 0.0

    def reset(self) -> None:
        """No lapse, no hold."""
        self.direction = 0.0  # sign of the lapse's bend (+1 left, -1 right), 0: none
        self.ceiling = 1.0  # largest sharing factor allowed, -
        self.holding = False

    def update(self, flagged: bool, rho: np.ndarray, share: float, h: float) -> float:
        """Advance by ``h`` (s); return the sharing factor (-) the QP uses.

        Parameters
        ----------
        flagged : bool
            The engagement detector's flag (the driver is disengaged).
        rho : numpy.ndarray
            Road curvature previewed over the horizon, 1/m (> 0 left).
        share : float
            The sharing factor of the schedule and the lane risk, ``e·(1 − r)``, -.
        h : float
            Time since the last update, s.
        """
        if not self.enabled:
            return share
        rho = np.asarray(rho, dtype=float)
        if flagged and self.direction == 0.0 and rho.size:
            sharpest = float(rho[np.argmax(np.abs(rho))])
            if abs(sharpest) >= self.curvature:
                self.direction = float(np.sign(sharpest))
        self.holding = bool(self.direction != 0.0
                            and np.any(self.direction * rho >= self.curvature))
        if not self.holding:
            self.direction = 0.0
        target = self.share_max if self.holding else 1.0
        self.ceiling = follow(self.ceiling, target, self.rate_up, self.rate_down, h)
        return min(share, self.ceiling)

    def extras(self) -> dict[str, float]:
        """Log columns: ``handback_hold`` (1 while a lapse holds the authority, -) and
        ``authority_ceiling`` (the ceiling of the sharing factor, -)."""
        return {"handback_hold": float(self.holding), "authority_ceiling": self.ceiling}
