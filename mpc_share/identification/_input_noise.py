"""Noise in the visual angles, the model's inputs: how far it moves the estimates.

The identification takes the logged near and far angles as the inputs the driver saw.
A camera's noise in them is not what the driver saw: the model, driven by the noisy
angles, predicts steering the data do not have, and the fit quiets that part of its
response at the expense of the dynamics (an errors-in-variables bias): tau_p shorter,
T_N longer, with Wald intervals that exclude the truth, while the fit and the residual
checks see nothing, for the outputs are explained as well as ever.

The check measures the noise of each angle from its second differences (the angles are
smooth vehicle states sampled far faster than they move, so at 100 Hz the second
difference of the signal is orders of magnitude below that of a white noise; a robust
scale, so that a few spikes do not count). When it exceeds :data:`NOISE_LEVEL` of the
angle's RMS (and the log is sampled at :data:`MIN_RATE_HZ` or more), the driver is fitted
once more with as much noise again added to the angles: the log's own noise (what a
zero-phase low-pass at :data:`SIGNAL_HZ` leaves) in random order, so that a heavy-tailed
noise is added as heavy-tailed (one realisation, seeded: the same log gives the same
result). The move of each estimate, ``b``, is the bias that the log's own noise causes,
to first order (the bias grows with the noise's variance, which the added noise
doubles: the extrapolation step of SIMEX, Cook & Stefanski 1994). Each interval is
extended to hold ``θ − 2b``, twice the correction (as a one-step shift is extended for
missing dynamics), and a warning
``input_noise`` names the parameters whose ``|b|`` exceeds their standard error. The
estimates themselves are kept: one noise realisation is too rough a correction to
report as the estimate.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np

from mpc_share.identification._model import MODEL_PARAMS
from mpc_share.identification._result import IdentWarning, ParamEstimate
from mpc_share.identification._shooting import MultipleShooting, Segment, refit_parts
from mpc_share.params import DriverParams

__all__ = ["NOISE_LEVEL", "InputNoiseCheck", "angle_noise", "input_noise_check",
           "input_noise_warning"]

NOISE_LEVEL = 0.015  # of the angle's RMS: the noise level from which the refit runs
ANGLES = ("theta_near", "theta_far")
BIAS_FACTOR = 2.0  # an interval is extended to hold θ − BIAS_FACTOR·b
REFIT_MAX_ITER = 60
SIGNAL_HZ = 5.0  # Hz: the angles move slower than this (the driver's and the car's band)
MIN_RATE_HZ = 40.0  # Hz: below this the angles' noise and motion share the band: no check
_SEED = 20111  # the added noise's seed: a log always gives the same result
_DRIVER = DriverParams.names()


def angle_noise(x: np.ndarray) -> float:
    """The white-noise standard deviation of a smooth signal sampled densely, from its
    second differences (``var(Δ²e) = 6σ²`` for white ``e``; median absolute deviation,
    robust to a few spikes), in the signal's units."""
    x = np.asarray(x, dtype=float)
    x = x[np.isfinite(x)]
    if x.size < 10:
        return 0.0
    d2 = np.diff(x, 2)
    return float(1.4826 * np.median(np.abs(d2 - np.median(d2))) / math.sqrt(6.0))


@dataclass(frozen=True)
class InputNoiseCheck:
    """The visual angles' noise and, where it was large enough, its effect.

    Attributes
    ----------
    sigma : dict of angle name to its noise standard deviation, rad.
    relative : dict of angle name to that noise over the angle's RMS, -.
    bias : dict of driver parameter to the move ``b`` of its estimate when as much noise
        again is added (its units); empty when the noise is below :data:`NOISE_LEVEL`.
    std : dict of driver parameter to its standard error before the check.
    held : driver parameters the fit left on a bound, where the refit cannot show how
        far the noise moves them.
    """

    sigma: dict[str, float]
    relative: dict[str, float]
    bias: dict[str, float]
    std: dict[str, float]
    held: tuple[str, ...] = ()

    @property
    def refitted(self) -> bool:
        """Whether the noise called for the refit."""
        return bool(self.bias)

    @property
    def moved(self) -> list[str]:
        """The parameters the noise moves by more than their standard error."""
        return [n for n, b in self.bias.items() if n in self.std and abs(b) > self.std[n]]

    @property
    def warned(self) -> list[str]:
        """Those moved and, when any is, those on a bound (a bound hides the move)."""
        moved = self.moved
        return moved + [n for n in self.held if n not in moved] if moved else []

    def to_dict(self) -> dict:
        """Plain form for the result file."""
        return {"sigma_rad": {k: float(f"{v:.4g}") for k, v in self.sigma.items()},
                "relative": {k: float(f"{v:.4g}") for k, v in self.relative.items()},
                "level": NOISE_LEVEL,
                "bias": {k: float(f"{v:.4g}") for k, v in self.bias.items()}}


def _noise_of(x: np.ndarray, dt: float) -> np.ndarray:
    """The noise of a densely sampled smooth signal: what a zero-phase low-pass at
    :data:`SIGNAL_HZ` leaves, scaled up to the whole band (for a white noise). Its samples
    in random order are a noise with the same distribution (heavy tails included)."""
    from scipy.signal import butter, sosfiltfilt  # only for a noisy log

    if x.size <= 30:  # too short to filter
        return np.zeros_like(x)
    nyquist = 0.5 / dt
    cut = min(SIGNAL_HZ, 0.5 * nyquist)
    rest = x - sosfiltfilt(butter(4, cut / nyquist, output="sos"), x)
    return rest / math.sqrt(1.0 - cut / nyquist)


def _pooled(segments: Sequence[Segment], row: int) -> tuple[float, float]:
    """The noise and RMS of input ``row`` over ``segments`` (samples weighted)."""
    sizes = np.array([s.t.size for s in segments], dtype=float)
    sigma = float(np.sqrt(np.average([angle_noise(s.inputs[row]) ** 2 for s in segments],
                                     weights=sizes)))
    values = np.concatenate([s.inputs[row] for s in segments])
    return sigma, float(np.sqrt(np.mean(values[np.isfinite(values)] ** 2)))


def input_noise_check(problem: MultipleShooting, estimate: np.ndarray, free: Sequence[int],
                      estimates: dict[str, ParamEstimate],
                      bounds: tuple[np.ndarray, np.ndarray, np.ndarray],
                      deadline: float | None, nodes: np.ndarray | None = None
                      ) -> tuple[InputNoiseCheck, dict[str, ParamEstimate]]:
    """Measure the angles' noise; where it is large, refit with it doubled and extend the
    intervals (module docstring).

    Parameters
    ----------
    problem : MultipleShooting
        The whole-log fit's problem (its identification segments).
    estimate : numpy.ndarray
        Its solution, all model parameters (``MODEL_PARAMS`` order).
    free : sequence of int
        The estimated parameters (indices into ``MODEL_PARAMS``).
    estimates : dict of str to ParamEstimate
        The estimates with their intervals.
    bounds : (lower, search_lower, upper)
        The user's bounds and the search's lower ones (``MODEL_PARAMS`` order).
    deadline : float, optional
        :func:`time.process_time` by which the refit must end.
    nodes : numpy.ndarray, optional
        The fit's node states, which warm-start the refit.

    Returns
    -------
    (check, estimates) : the check and the estimates with the extended intervals.
    """
    model = problem.model
    rows = {name: model.inputs.index(name) for name in ANGLES if name in model.inputs}
    sigma, relative = {}, {}
    for name, row in rows.items():
        sigma[name], rms = _pooled(problem.segments, row)
        relative[name] = sigma[name] / rms if rms > 0 else 0.0
    names = [MODEL_PARAMS[i] for i in free if MODEL_PARAMS[i] in _DRIVER]
    std = {n: float(estimates[n].std) for n in names
           if estimates[n].std is not None and not estimates[n].fixed}
    if 1.0 / problem.dt < MIN_RATE_HZ or not any(r > NOISE_LEVEL for r in relative.values()):
        return InputNoiseCheck(sigma, relative, {}, std), estimates
    rng = np.random.default_rng(_SEED)
    noisy = []
    for segment in problem.segments:
        inputs = segment.inputs.copy()
        for row in rows.values():
            inputs[row] += rng.permutation(_noise_of(inputs[row], problem.dt))
        noisy.append(replace(segment, inputs=inputs))
    lower, search_lower, upper = bounds
    (again,) = refit_parts(problem, [noisy], free, estimate, nodes, (search_lower, upper),
                           REFIT_MAX_ITER, deadline)
    bias = {n: float(again[MODEL_PARAMS.index(n)] - estimate[MODEL_PARAMS.index(n)])
            for n in names}
    out = dict(estimates)
    for n, b in bias.items():
        i = MODEL_PARAMS.index(n)
        out[n] = estimates[n].extended_to(estimates[n].value - BIAS_FACTOR * b,
                                          float(lower[i]), float(upper[i]))
    held = tuple(n for n in names if estimates[n].at_bound)
    return InputNoiseCheck(sigma, relative, bias, std, held), out


def input_noise_warning(check: InputNoiseCheck | None) -> list[IdentWarning]:
    """The ``input_noise`` warning, when the angles' noise moves estimates beyond their
    standard errors."""
    if check is None or not check.warned:
        return []
    levels = ", ".join(f"{k} {100 * v:.1f} %" for k, v in check.relative.items())
    moves = ", ".join(f"{n} {check.bias[n]:+.3g}" for n in check.moved)
    held = [n for n in check.warned if n not in check.moved]
    on_bound = (f"; {', '.join(held)} on a bound, where the move cannot be seen"
                if held else "")
    return [IdentWarning(
        "input_noise", f"the visual angles are noisy ({levels} of their RMS): the model "
        "takes them for what the driver saw, which biases the estimates; as much noise "
        f"again moves {moves}, so their intervals are extended to twice that "
        f"correction{on_bound} (log the angles less noisily, or smooth them where they "
        "are measured)", tuple(check.warned))]
