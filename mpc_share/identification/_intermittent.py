"""The intermittent-command check: a driver who updates the command at a fixed rate.

The model's driver steers continuously. A driver who updates the command only every
``h`` seconds and holds it in between (intermittent control, a rate of a few hertz) is
fitted by the model as one who reacts later: in the mean, a hold of ``h`` is a delay of
``h/2``, which ``tau_p`` takes (a 6 Hz driver with 40 ms of processing delay is
identified at about 125 ms, with an interval of ±15 ms). Nothing else in the fit moves
much, so the residual tests and the window refits stay quiet.

What gives the hold away is what it leaves in the residual. Between updates the held
command lags the continuous one by the time since the last update, so the model's error
is the command's rate multiplied by a sawtooth of the update period: a signal at the
update rate whose amplitude follows the rate of the steering. Multiplied by that rate
(the derivative of the fitted output), the residual has a spectral *line* at the update
rate; without the multiplication it has none (the rate's own spectrum lies below 1 Hz,
so the product's power around the line is smeared). The check scans the band
:data:`RATE_BAND` for the largest ratio of the demodulated residual's power to its local
median (:data:`LOCAL_HZ` on either side, so that the residual's own colour does not
count), and reads it against the largest of that many independent exponential ratios:
its p-value. The line is the mark of a product: the squared rate has a mean, the rate
itself none. A line in the residual itself (a vibration, a sensor's interference) is
smeared in the product by the rate's spectrum, within a hertz of its own frequency; where
the residual's largest line within :data:`SIDE_HZ` of the product's is the stronger of
the two, the line is not a hold and is not reported as one.

When the check finds a hold at a rate ``f`` (p below :data:`INTERMITTENT_LEVEL`),
warning ``intermittent_command`` names ``tau_p`` and its interval is extended down by
the hold's mean delay ``1/(2f)``: the driver's processing delay lies that much below the
delay the continuous model needs. The check costs one FFT per log and a running median
over the band (some 30 ms on a 120 s log).

A hold too fast or a log too noisy leaves a line below what the scan can tell from noise,
and then the fit's ``tau_p`` holds the hold's mean delay with an interval as narrow as a
continuous driver's. The check therefore also asks, rate by rate, how strong the line of a
hold would be in *this* log: with the fitted driver, the hold's error is the delayed
command's rate ``ẇ`` times the sawtooth, through the reflex and internal-model gain
``k = Kr·v + Kt`` and the neuromuscular lag, so the line it leaves in the scanned product
has the amplitude ``½·(1/(πf))·|G_N(f)|·|Σ ŷ'·k·ẇ|`` (the sawtooth's fundamental,
``G_N`` the lag at ``f``, ``ŷ'`` the fitted torque's rate), against the noise the local
median measures there. Its noncentral χ² gives the probability that the scan finds a hold
at ``f``; the slowest rate at which that falls below :data:`POWER` is the *resolved* rate:
every slower hold would have been found, a faster one might not. A driver holding at that
rate has a processing delay ``1/(2f)`` below the fitted one, so ``tau_p``'s interval is
extended down by it (a note, not a warning: the data, not a defect, leave it open). On the
independent generator's drives (0.5 N·m of torque noise, 60 s) the resolved rate is
4.5–7 Hz, an extension of 70–110 ms; with the scan's band resolved up to its top the
extension is the top's half period (42 ms).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
from numpy.lib.stride_tricks import sliding_window_view

from mpc_share.dynamics import TAU_P_FLOOR, visual_command
from mpc_share.identification._nm_order import lagged_inputs
from mpc_share.identification._result import IdentWarning, ParamEstimate
from mpc_share.identification._shooting import Segment
from mpc_share.identification._statistics import ncx2_sf

__all__ = ["INTERMITTENT_LEVEL", "POWER", "IntermittentCheck", "intermittent_check",
           "intermittent_widened"]

RATE_BAND = (2.0, 12.0)
"""Update rates scanned, Hz: from a hold the model's delay would barely stand in for (a
half-second one) to where the neuromuscular lag leaves too little of the sawtooth."""
LOCAL_HZ = 0.5
"""Half-width of the window whose median power normalises each frequency's, Hz."""
SIDE_HZ = 1.0
"""Half-width of the window around the line searched for a line in the residual itself,
Hz: a vibration at ``f`` times a steering rate (below 1 Hz) makes lines within that of
``f`` in the product."""
INTERMITTENT_LEVEL = 1e-3
"""False-alarm level of the scan: one continuous driver's log in a thousand."""
_PAD = 4  # zero padding: four frequency points per independent one, so a line is not missed
# The largest ratio over the padded grid, each normalised by a sample median, is that of
# about 2.5 times as many independent exponential ones as the band holds (measured on white
# residuals of 60 s and 120 s: 2.4–3.0 from the median to the 99th percentile).
_EFFECTIVE = 2.5
_MIN_SPAN_S = 20.0  # shorter data hold too few update periods to tell a line from noise
POWER = 0.95
"""Probability of finding a hold below which the scan counts as blind to its rate."""
_RATE_SMOOTHING_S = 0.2  # moving average of the command before its rate: the sensor noise
# of the visual angles, amplified by the derivative, is not the slow rate the hold samples


@dataclass(frozen=True)
class IntermittentCheck:
    """The scan of the demodulated residual for a line at a command update rate.

    Attributes
    ----------
    output : str
        The output whose residual was scanned (the torque when it is an output).
    rate_hz : float
        The frequency of the strongest line, Hz.
    ratio : float
        Its power over the local median power.
    raw_ratio : float
        The largest such ratio in the residual's own spectrum within :data:`SIDE_HZ` of
        that frequency.
    p_value : float
        Probability that a continuous driver's log shows a ratio as large anywhere in
        the band.
    resolved_hz : float or None
        The slowest update rate at which the scan would find a hold with less than
        :data:`POWER` probability (the band's top when it finds every rate in it), Hz;
        None without the fitted driver to compute it.
    """

    output: str
    rate_hz: float
    ratio: float
    raw_ratio: float
    p_value: float
    resolved_hz: float | None = None

    @property
    def found(self) -> bool:
        """A hold: a significant line in the demodulated residual, sharper than any in
        the residual itself nearby."""
        return self.p_value < INTERMITTENT_LEVEL and self.raw_ratio < self.ratio

    def to_dict(self) -> dict:
        """``data.adequacy.intermittent`` of the result file."""
        return {"output": self.output, "rate_hz": round(self.rate_hz, 3),
                "ratio": round(self.ratio, 2), "raw_ratio": round(self.raw_ratio, 2),
                "p_value": float(f"{self.p_value:.4g}"), "level": INTERMITTENT_LEVEL,
                "found": self.found,
                "resolved_hz": None if self.resolved_hz is None else round(self.resolved_hz, 3),
                "power": POWER}


def intermittent_check(segments: Sequence[Segment], simulated: Sequence[np.ndarray],
                       outputs: Sequence[str], dt: float, *,
                       driver: Mapping[str, float] | None = None,
                       inputs: Sequence[str] | None = None) -> IntermittentCheck | None:
    """Scan the residual of the torque (else the first output) for an update rate.

    Parameters
    ----------
    segments : the fit's segments.   simulated : their fitted outputs (n_outputs, n).
    outputs : output names.   dt : sample period, s.
    driver : fitted driver parameter values (docs/model.md units), optional.
    inputs : the model's input names (the rows of ``segment.inputs``), optional; with
        ``driver``, the scan's power over the band gives ``resolved_hz``.

    Returns
    -------
    IntermittentCheck, or None when the data span less than 20 s or the sampling is too
    slow for the band (it is scanned up to 0.4 times the sampling rate).
    """
    o = list(outputs).index("gamma_d") if "gamma_d" in outputs else 0
    by_log: dict[int, list[tuple[Segment, np.ndarray]]] = {}
    for segment, y in zip(segments, simulated, strict=True):
        by_log.setdefault(segment.log_index, []).append((segment, y[o]))
    spans = [max(s.t[-1] for s, _ in parts) - min(s.t[0] for s, _ in parts)
             for parts in by_log.values()]
    top = min(RATE_BAND[1], 0.4 / dt)  # below the anti-alias filters' roll-off
    if sum(spans) < _MIN_SPAN_S or top <= RATE_BAND[0]:
        return None
    # The power needs the fitted driver, and a torque to predict the hold's line in.
    powered = driver is not None and inputs is not None and list(outputs)[o] == "gamma_d"
    n_fft = _PAD * (int(round(max(spans) / dt)) + 1)
    freqs = np.fft.rfftfreq(n_fft, dt)
    demodulated, raw = np.zeros(freqs.size), np.zeros(freqs.size)
    drive = []  # per log: |Σ ŷ'·k·ẇ|, N·m²/s² (what a hold's line grows with)
    for parts in by_log.values():
        t0 = min(s.t[0] for s, _ in parts)
        x, e = np.zeros(n_fft), np.zeros(n_fft)
        cross = 0.0
        for segment, y in parts:
            k = np.rint((segment.t - t0) / dt).astype(int)
            keep = slice(segment.scored_from, None)
            # The residual in the output's unit, samples left out of the fit at zero.
            r = (segment.measured[o] - y) * segment.output_weight()[o]
            rate = np.gradient(y, dt)
            product = r * rate  # the residual times the output's rate
            x[k[keep]] = product[keep] - product[keep].mean()
            e[k[keep]] = r[keep] - r[keep].mean()
            if powered:
                cross += float(rate[keep] @ _held_rate(segment, driver, inputs, dt)[keep])
        # Each log on its own clock: a hold's phase is the log's, so powers add.
        demodulated += np.abs(np.fft.rfft(x)) ** 2
        raw += np.abs(np.fft.rfft(e)) ** 2
        drive.append(abs(cross))
    band = np.flatnonzero((freqs >= RATE_BAND[0]) & (freqs <= top))
    ratio = _over_local_median(demodulated, freqs, band)
    best = int(np.argmax(ratio))
    near = np.flatnonzero(np.abs(freqs - freqs[band[best]]) <= SIDE_HZ)
    raw_ratio = float(np.max(_over_local_median(raw, freqs, near)))
    # Independent frequencies in the band: its width times the data's span (and the factor).
    n_independent = max(1.0, _EFFECTIVE * (top - RATE_BAND[0]) * sum(spans))
    p_value = _scan_p_value(float(ratio[best]), len(by_log), n_independent)
    resolved = None
    if powered:
        # The noise's mean power per log at each frequency, from the local median.
        noise = demodulated[band] / ratio / _gamma_median(len(by_log))
        f = freqs[band]
        gain = 1.0 / np.sqrt(1.0 + (2.0 * math.pi * f * driver["T_N"]) ** 2)
        line = (0.5 * gain / (math.pi * f)) ** 2 * float(np.sum(np.square(drive)))
        blind = np.flatnonzero(line / noise < _needed_noncentrality(len(by_log),
                                                                   n_independent))
        resolved = float(f[blind[0]]) if blind.size else float(top)
    return IntermittentCheck(list(outputs)[o], float(freqs[band[best]]), float(ratio[best]),
                             raw_ratio, p_value, resolved)


def _held_rate(segment: Segment, driver: Mapping[str, float], inputs: Sequence[str],
               dt: float) -> np.ndarray:
    """``k·ẇ(t − tau_p)`` over ``segment``, N·m/s: the rate of the delayed visual command
    the fitted driver would hold, through the reflex and internal-model gain."""
    names = list(inputs)
    signal = {name: segment.inputs[names.index(name)] for name in ("v", "theta_near",
                                                                  "theta_far")}
    x1 = lagged_inputs({"t": segment.t, "theta_near": signal["theta_near"]}, ["theta_near"],
                       driver["T_I"])["theta_near"]
    w = visual_command(x1, signal["theta_near"], signal["theta_far"], driver, signal["v"])
    width = max(1, int(round(_RATE_SMOOTHING_S / dt)))
    if w.size > width:
        w = np.convolve(np.pad(w, (width // 2, width - 1 - width // 2), mode="edge"),
                        np.full(width, 1.0 / width), mode="valid")
    held = (driver["Kr"] * signal["v"] + driver["Kt"]) * np.gradient(w, dt)
    return np.interp(segment.t - max(driver["tau_p"], TAU_P_FLOOR), segment.t, held)


def _needed_noncentrality(n_logs: int, n_independent: float) -> float:
    """The line power (in units of the noise's mean power per log) that the scan finds
    with probability :data:`POWER`: the power at which ``Gamma(n_logs)`` noise plus the
    line exceeds the ratio of p = :data:`INTERMITTENT_LEVEL` that often."""
    lo, hi = 0.0, 100.0
    for _ in range(40):  # the ratio at the level (to 1e-10): the p-value falls with it
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if _scan_p_value(mid, n_logs, n_independent) > \
            INTERMITTENT_LEVEL else (lo, mid)
    threshold = 2.0 * hi * _gamma_median(n_logs)  # as a χ²(2·n_logs) value
    lo, hi = 0.0, 10.0 * threshold + 100.0
    for _ in range(30):  # to 1e-6 of the bracket
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if ncx2_sf(threshold, 2 * n_logs, 2.0 * mid) < POWER else (lo, mid)
    return hi


def _over_local_median(power: np.ndarray, freqs: np.ndarray, at: np.ndarray) -> np.ndarray:
    """``power[at]`` (consecutive indices) over the median power within :data:`LOCAL_HZ`
    of each (the window cut at the spectrum's ends)."""
    half = max(1, int(round(LOCAL_HZ / (freqs[1] - freqs[0]))))
    if at[0] >= half and at[-1] + half < power.size:
        # Every window whole: all medians at once, on a view of the spectrum.
        windows = sliding_window_view(power[at[0] - half:at[-1] + half + 1], 2 * half + 1)
        return power[at] / np.maximum(np.median(windows, axis=1), 1e-300)
    return np.array([power[k] / max(np.median(power[max(0, k - half):k + half + 1]), 1e-300)
                     for k in at])


def _scan_p_value(ratio: float, n_logs: int, n_independent: float) -> float:
    """Probability that the largest of ``n_independent`` ratios exceeds ``ratio``.

    With ``n_logs`` logs a frequency's power is a sum of that many exponential powers,
    Gamma(n_logs); the ratio is to its median.
    """
    median = _gamma_median(n_logs)
    s = ratio * median
    # P(Gamma(n, 1) > s) = exp(−s)·Σ_{k<n} s^k/k!
    tail = math.exp(-s) * sum(s ** k / math.factorial(k) for k in range(n_logs))
    return float(-math.expm1(n_independent * math.log1p(-min(tail, 1.0 - 1e-16))))


def _gamma_median(n: int) -> float:
    """Median of Gamma(n, 1) (exact for n = 1; Wilson–Hilferty-accurate above)."""
    return math.log(2.0) if n == 1 else n * (1.0 - 1.0 / (9.0 * n)) ** 3


def intermittent_widened(check: IntermittentCheck | None,
                         estimates: dict[str, ParamEstimate],
                         bounds: Mapping[str, tuple[float, float]]
                         ) -> tuple[dict[str, ParamEstimate], list[IdentWarning]]:
    """``tau_p``'s interval extended down by a hold's mean delay: that of the hold found
    (warning ``intermittent_command``), else that of a hold at the resolved rate, the
    slowest the scan could miss (note ``hold_unresolved``, when it extends the interval).
    """
    if check is None or (not check.found and check.resolved_hz is None):
        return estimates, []
    rate = check.rate_hz if check.found else check.resolved_hz
    hold = 0.5 / rate
    out = dict(estimates)
    tau = out.get("tau_p")
    if tau is not None and tau.ci95 is not None and not tau.fixed:
        out["tau_p"] = tau.extended_to(tau.ci95[0] - hold, *bounds["tau_p"])
    if check.found:
        return out, [IdentWarning(
            "intermittent_command", f"the {check.output} residual carries a line at "
            f"{check.rate_hz:.2f} Hz that follows the rate of the steering (p = "
            f"{check.p_value:.2g}): the driver seems to update the command at that rate "
            f"and hold it in between, which the model reads as {1000 * hold:.0f} ms more "
            "processing delay; the interval of tau_p is extended down by that",
            ("tau_p",))]
    if out.get("tau_p") == tau:
        return out, []
    return out, [IdentWarning(
        "hold_unresolved", f"a driver who updates the command at {rate:.1f} Hz or faster "
        "and holds it in between would leave too faint a line in this log for the "
        f"intermittent check to find (p < {INTERMITTENT_LEVEL:g} with probability "
        f"{POWER:g}); its processing delay would be up to {1000 * hold:.0f} ms below the "
        "fitted tau_p, and the interval of tau_p reaches down by that", ("tau_p",))]
