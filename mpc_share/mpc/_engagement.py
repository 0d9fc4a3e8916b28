"""Driver engagement from the steering torque: the innovation of the driver model.

The driver model says which torque an attentive driver applies given what the driver sees:
the neuromuscular system (docs/model.md)

    T_N·gamma_d' = −gamma_d + (Kr·v + Kt)·delta_ref − Kt·delta − gamma_s + gamma_a

driven by the desired wheel angle ``delta_ref = 2·x2 − w`` that the state estimator
(:class:`~mpc_share.mpc.DriverStateEstimator`) reconstructs from the *measured* visual
angles. :class:`EngagementDetector` runs that lag on the measured steering state (exact
discretisation for a held input over each control period) and compares it with the
measured driver torque. The innovation

    nu_k = gamma_d,k − gamma_hat,k      (N·m)

is small while the driver steers like the model; it grows when the driver stops
responding to the road: eyes off the road (the torque no longer follows the far and near
angles), hands off (the torque drops to zero while the model asks for one).

The model torque is advanced exactly for a first-order hold of the neuromuscular input
(the visual and steering signals vary smoothly between samples) and a zero-order hold of
the assist torque (held over each control period), so that for the model's own driver
the innovation is a few hundredths of a N·m (but at a jump of the tangent point, below).

Detection rule (a one-sided CUSUM on the normalised innovation magnitude): with
``z_k = |nu_k| / (s_k + c_rel·|gamma_hat,k|)``, where ``s_k`` is the innovation level
of this driver and model, the RMS of the innovation over the samples that carry no
evidence (``z < kappa``, not flagged), between ``sigma_floor`` and ``sigma_0`` — so that a
parameter mismatch, which raises the innovation slowly, raises the scale with it, while a
distraction or the hands leaving the wheel raise the innovation within a second —

    g_k = min(g_max, max(0, g_{k−1} + (z_k − kappa)·h_k/dt_ref)),

the flag is raised when ``g_k ≥ threshold`` and cleared when ``g_k`` falls below
``threshold·release``; the engagement estimate is ``1 − g_k/threshold`` clipped to
``[0, 1]``: 1 for a driver the model explains, 0 once the detector has flagged. A
normalised innovation below ``kappa`` drains the statistic, so that an engaged driver's
occasional large error does not accumulate; ``g_max`` bounds the recovery time once the
driver is back.

The scale is a mean square from start-up, ``sigma_0`` weighing ``scale_prior`` seconds
of samples (``s² = (scale_prior·sigma_0² + Σ nu²·h)/(scale_prior + T)`` after ``T``
seconds learnt), until ``scale_prior + T`` reaches ``scale_time``; from then on a running
mean square over ``scale_time``. A running mean square from ``sigma_0`` alone learns the
driver too slowly: ten seconds into a run it still reflects the prior rather than this
driver's small innovation, and a distraction then is flagged late (docs/mpc.md has the
measured detection times).

When the far angle jumps between two samples (the tangent point moves to the other side
of the road as a bend changes direction) the 25 Hz model cannot follow what the driver
saw: the evidence is ignored for ``blank_time`` after such a jump, a step over
``far_jump``, or a change of the step over ``far_jerk`` from one sample to the next (the
jump came late in the period and the step is still small; the far angle of a smooth road
kinks by a few thousandths of a rad at most). Measured on the nominal meander and highway
(``benchmarks/assist_comparison.py``, the model the driver's): the innovation reaches
0.645 N·m only on the blanked samples; on the others, 0.23 N·m at the first sample of a
late jump without the kink rule, 0.02 N·m with it (the largest statistic 0 instead of 57
% of the threshold). Without any blanking, up to six false alarms on the nominal meander.
With the controller modelling S1 while S4 drives the innovation reaches 1.0 N·m (meander)
and the learnt scale follows it: no statistic. The distraction arc (S4 modelled exactly,
view frozen at t = 10 s on the straight before the arc) is flagged after 0.48 s, 0.40 s
to the first evidence (``z > kappa``); the hands-off bend after 0.04 s.

A human the model does not explain (a second neuromuscular lag, a preview far point, an
exact delay: docs/robust-shared-control.md) has an innovation level of its own, often
above ``sigma_0``, and correlated with the road and the assist: the scale, capped at
``sigma_0``, would turn that mismatch into evidence and the controller would take over an
attentive driver. The detector therefore also keeps the *mismatch level*, the running RMS
of the innovation over every sample that is neither flagged nor blanked (uncapped, the
same time constant), and its *peak level*, the largest innovation of those samples,
forgotten over ``scale_time``. While the mismatch level exceeds ``sigma_0`` the
innovation is *unreliable*: the log says so (``innovation_unreliable``) and the innovation
is normalised by the larger of the mismatch level and ``peak/kappa`` instead, so that a
burst no larger than this driver's attentive ones is no evidence, and only an innovation
well beyond them (the hands leaving the wheel, a torque that stops following the road)
is. The state clears when the level falls below ``reliable_ratio·sigma_0``.

That running peak learns from the very samples it judges: an innovation that grows
smoothly (a frozen view as the road turns away from it) raises the peak with it and never
counts as evidence. A controller built on an identification result knows the level of
this driver's innovation before the first bend: the result's ``innovation`` block
(:class:`~mpc_share.mpc.InnovationCalibration`, the detector replayed on the identified
log with the identified model). With such a calibration the levels are fixed by it — the
mismatch level never falls below the calibrated RMS, and the normalisation is by the
larger of the learnt scale, the mismatch level and ``peak/kappa`` with the *calibrated*
peak, which the run does not raise — so that an innovation as large as the attentive
driver's largest one in the identification log is no evidence from the first bend on,
while one that grows beyond it is, however smoothly. The flag keeps its hysteresis (it
clears below ``release·threshold``), and ``g_max`` bounds its duration once the
innovation is back within the calibrated level.

Everything here is a handful of multiply-adds per step (C-friendly).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from mpc_share.dynamics import DVR_STATES, visual_command
from mpc_share.mpc._innovation import InnovationCalibration
from mpc_share.params import DriverParams

__all__ = ["EngagementSettings", "EngagementDetector", "InnovationCalibration"]

_X1, _X2, _DELTA, _GAMMA_D = (DVR_STATES.slot(n) for n in ("x1", "x2", "delta", "gamma_d"))


@dataclass(frozen=True)
class EngagementSettings:
    """Tuning of the engagement detector (see the module doc for the rule).

    Attributes
    ----------
    sigma_0 : float
        Innovation scale at start-up and its largest value, N·m.
    sigma_floor : float
        Smallest innovation scale, N·m.
    scale_time : float
        Time constant of the running RMS that learns the innovation scale, s.
    scale_prior : float
        Weight of ``sigma_0`` in the scale at start-up, s of evidence-free samples: until
        ``scale_prior`` plus the learnt time reaches ``scale_time`` the scale is the mean
        square of the learnt innovations and of ``sigma_0`` over ``scale_prior``.
    c_rel : float
        Relative part of the innovation scale, per N·m of predicted torque, -.
    far_jump : float
        A far-angle change larger than this between two samples (rad) is a jump of the
        tangent point, not something the driver's torque could follow.
    far_jerk : float
        A change of the far-angle step larger than this from one sample to the next (rad)
        is the start of such a jump (the tangent point jumped late in the period, the
        step is still below ``far_jump``).
    blank_time : float
        The evidence is ignored for this long after such a jump, s.
    kappa : float
        CUSUM drift (allowance): normalised innovations below it drain the statistic, -.
    threshold : float
        CUSUM level at which the driver is flagged disengaged, - (normalised·steps).
    release : float
        The flag clears when the statistic falls below ``release·threshold``, -.
    g_max : float
        Cap of the statistic, -, bounds the time to recover once the driver is back.
    dt_ref : float
        Step the statistic is accumulated per (s): the increments are scaled by
        ``h/dt_ref`` so that the rule does not depend on the control period.
    reliable_ratio : float
        The innovation is reliable again when the mismatch level falls below
        ``reliable_ratio·sigma_0`` (hysteresis), -.
    """

    sigma_0: float = 0.3
    sigma_floor: float = 0.05
    scale_time: float = 10.0
    scale_prior: float = 0.5
    c_rel: float = 0.05
    far_jump: float = 0.02
    far_jerk: float = 0.01
    blank_time: float = 0.4
    kappa: float = 2.0
    threshold: float = 1.0
    release: float = 0.5
    g_max: float = 1.5
    dt_ref: float = 0.04
    reliable_ratio: float = 0.8

    def __post_init__(self) -> None:
        for name in ("sigma_0", "scale_time", "scale_prior", "kappa", "threshold", "dt_ref"):
            if not getattr(self, name) > 0:
                raise ValueError(f"EngagementSettings.{name} must be > 0")
        if not 0 <= self.release < 1:
            raise ValueError("EngagementSettings.release must be in [0, 1)")
        if not self.g_max >= self.threshold:
            raise ValueError("EngagementSettings.g_max must be at least threshold")
        if not 0 < self.reliable_ratio <= 1:
            raise ValueError("EngagementSettings.reliable_ratio must be in (0, 1]")


class EngagementDetector:
    """Online engagement estimate of the driver from the innovation of the driver model.

    Parameters
    ----------
    driver : DriverParams
        The driver model (its visual gains and neuromuscular parameters); change it with
        :meth:`set_driver` (online identification).
    settings : EngagementSettings, optional
    calibration : InnovationCalibration, optional
        The innovation level of this driver model measured on its identification log
        (module doc); ``None``: learnt during the run only.

    Examples
    --------
    >>> import numpy as np
    >>> det = EngagementDetector(DriverParams())
    >>> x0 = np.zeros(9)
    >>> det.update(x0, v=20.0, theta_near=0.0, theta_far=0.0, gamma_s=0.0, gamma_a=0.0, h=0.04)
    1.0
    """

    def __init__(self, driver: DriverParams, settings: EngagementSettings | None = None,
                 calibration: InnovationCalibration | None = None) -> None:
        self.settings = settings or EngagementSettings()
        self.calibration = calibration
        self.set_driver(driver)
        self.reset()

    def set_driver(self, driver: DriverParams) -> None:
        """Use another driver model from the next update (e.g. an online estimate)."""
        self.driver = driver
        self._pd = driver.as_dict()

    def reset(self) -> None:
        """Back to an engaged driver and no model torque yet."""
        self.gamma_hat: float | None = None  # model torque, N·m
        self.innovation = 0.0  # N·m
        self.normalised = 0.0  # z, -
        self.scale = self.settings.sigma_0  # innovation scale, N·m
        self._u_prev = 0.0
        self._far_prev: float | None = None
        self._far_step = 0.0  # far-angle change over the last period, rad
        self._learnt = 0.0  # s of evidence-free samples the scale has learnt from
        self._blank = 0.0  # s of evidence still blanked after a far-angle jump
        self.statistic = 0.0  # CUSUM g, -
        self.flag = False
        self.engagement = 1.0
        self.mismatch = self.settings.sigma_0  # RMS innovation of the driver, N·m
        self.peak = 0.0  # decaying largest |innovation| of the driver, N·m
        self._mismatch_learnt = 0.0  # s of samples the mismatch level has learnt from
        self.unreliable = False
        self.blanked = False  # the last sample carried no evidence (a far-angle jump)
        cal = self.calibration
        if cal is not None:
            # The identification measured this driver's level: start from it.
            self.mismatch = max(self.mismatch, cal.rms)
            self.unreliable = self.mismatch > self.settings.sigma_0

    def update(self, x0: np.ndarray, *, v: float, theta_near: float, theta_far: float,
               gamma_s: float, gamma_a: float, h: float) -> float:
        """Advance by ``h`` (s) to the estimated DVR state ``x0``; return the engagement.

        ``x0`` is the estimator's DVR state (its ``x1, x2`` from the measured angles, its
        ``delta, gamma_d`` measured); ``v`` m/s, angles rad, ``gamma_s`` the measured
        aligning torque and ``gamma_a`` the assist torque applied over the last period
        (N·m).
        """
        pd, st = self._pd, self.settings
        gamma_d = float(x0[_GAMMA_D])
        w = visual_command(float(x0[_X1]), theta_near, theta_far, pd, v)
        delta_ref = 2.0 * float(x0[_X2]) - w
        # The neuromuscular input but the assist: smooth between samples (first-order
        # hold); the assist is held over the period (zero-order hold).
        u = (pd["Kr"] * v + pd["Kt"]) * delta_ref - pd["Kt"] * float(x0[_DELTA]) - gamma_s
        if self.gamma_hat is None:
            self.gamma_hat = gamma_d  # start where the driver is
        else:
            decay = math.exp(-h / pd["T_N"])
            self.gamma_hat = (decay * self.gamma_hat + (1.0 - decay) * self._u_prev
                              + (u - self._u_prev) * (1.0 - pd["T_N"] * (1.0 - decay) / h)
                              + (1.0 - decay) * gamma_a)
        self._u_prev = u
        self.innovation = gamma_d - self.gamma_hat
        cal = self.calibration
        if cal is not None:
            # The calibrated peak, not the run's: a smooth growth stays evidence.
            scale = max(self.scale, self.mismatch if self.unreliable else 0.0,
                        cal.peak / st.kappa)
        elif self.unreliable:
            scale = max(self.scale, self.mismatch, self.peak / st.kappa)
        else:
            scale = self.scale
        z = abs(self.innovation) / (scale + st.c_rel * abs(self.gamma_hat))
        if self._far_prev is not None:
            step = theta_far - self._far_prev
            if abs(step) > st.far_jump or abs(step - self._far_step) > st.far_jerk:
                # The tangent point jumped (a bend changes direction): between two samples
                # the model cannot follow what the driver saw; no evidence for a few lags
                # T_N. A jump late in the period shows first as a kink of the far angle.
                self._blank = st.blank_time
            self._far_step = step
        self._far_prev = theta_far
        self.blanked = self._blank > 0
        if self._blank > 0:
            self._blank -= h
            z = 0.0
        elif not self.flag:
            # The mismatch level: every sample that may carry evidence, uncapped.
            self._mismatch_learnt += h
            blend = min(1.0, h / min(st.scale_time, st.scale_prior + self._mismatch_learnt))
            self.mismatch = math.sqrt(self.mismatch**2
                                      + blend * (self.innovation**2 - self.mismatch**2))
            if cal is not None:
                self.mismatch = max(self.mismatch, cal.rms)
            # The largest innovation of the last scale_time or so: the model's errors
            # under mismatch come in bursts (at the bends) far above their RMS.
            self.peak = max(abs(self.innovation), self.peak * math.exp(-h / st.scale_time))
            if self.mismatch > st.sigma_0:
                self.unreliable = True
            elif self.mismatch < st.reliable_ratio * st.sigma_0:
                self.unreliable = False
        self.normalised = z
        if z < st.kappa and not self.flag:
            # The innovation level of this driver and model, learnt from the samples that
            # carry no evidence: a parameter mismatch raises it slowly, a distraction or
            # the hands leaving the wheel raise the innovation within a second.
            # A mean square until scale_prior + learnt time reaches scale_time (sigma_0
            # weighs scale_prior s), then a running one over scale_time.
            self._learnt += h
            blend = min(1.0, h / min(st.scale_time, st.scale_prior + self._learnt))
            var = self.scale**2 + blend * (self.innovation**2 - self.scale**2)
            self.scale = min(st.sigma_0, max(st.sigma_floor, math.sqrt(var)))
        g = self.statistic + (z - st.kappa) * h / st.dt_ref
        self.statistic = min(st.g_max, max(0.0, g))
        if self.statistic >= st.threshold:
            self.flag = True
        elif self.statistic < st.release * st.threshold:
            self.flag = False
        self.engagement = min(1.0, max(0.0, 1.0 - self.statistic / st.threshold))
        return self.engagement

    def extras(self) -> dict[str, float]:
        """Log columns: ``driver_engagement`` (-, 0…1), ``engagement_flag`` (1 = flagged
        disengaged), ``engagement_statistic`` (CUSUM, -), ``torque_innovation`` (N·m) and
        ``innovation_z`` (normalised innovation, -), ``innovation_mismatch`` (the
        driver's RMS innovation, N·m) and ``innovation_unreliable`` (1 while it exceeds
        ``sigma_0``: the model does not explain this driver's torque well enough for small
        innovations to mean anything)."""
        return {"driver_engagement": self.engagement,
                "innovation_mismatch": self.mismatch,
                "innovation_unreliable": float(self.unreliable),
                "engagement_flag": float(self.flag),
                "engagement_statistic": self.statistic,
                "torque_innovation": self.innovation,
                "innovation_z": self.normalised}
