"""The identification result: estimates, fits, warnings, and its JSON form."""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from mpc_share.identification._statistics import Identifiability
from mpc_share.params import DriverParams

__all__ = ["IdentWarning", "ParamEstimate", "SegmentFit", "IdentResult"]


@dataclass(frozen=True)
class IdentWarning:
    """Something the user should know about an identification result.

    Attributes
    ----------
    code : str
        Stable machine-readable kind, e.g. ``"unidentifiable"``, ``"at_bound"``,
        ``"torque_lag"``, ``"excluded_window"`` (docs/identification.md lists them).
    message : str
        One sentence for a person: what was seen, what it may hide, what to try.
    params : tuple of str
        Parameters (driver or nuisance) the warning is about; may be empty.
    """

    code: str
    message: str
    params: tuple[str, ...] = ()

    def __str__(self) -> str:
        return self.message

    def __contains__(self, text: str) -> bool:
        # Reads like the sentence it is: ``"tau_p" in warning``.
        return text in self.message

    def to_dict(self) -> dict[str, Any]:
        """``{"code", "message", "params"}`` as in the result file."""
        return {"code": self.code, "message": self.message, "params": list(self.params)}


@dataclass(frozen=True)
class ParamEstimate:
    """One identified parameter (an entry of the result's ``params``).

    Attributes
    ----------
    value : float
        Estimate in docs/model.md units.
    std : float or None
        Standard error (same unit); None when the data do not determine it.
    ci95 : (float, float) or None
        95 % confidence interval; one-sided ``[bound, bound ± 1.96·std]`` at a bound.
    fixed : bool
        Held at its given value.
    at_bound : bool
        The estimate sits on a search bound.
    std_gauss_newton : float or None
        Plain Gauss–Newton standard error (white-residual assumption), for comparison.
    """

    value: float
    std: float | None
    ci95: tuple[float, float] | None
    fixed: bool
    at_bound: bool
    std_gauss_newton: float | None = None

    def extended_to(self, target: float, lower: float, upper: float) -> ParamEstimate:
        """This estimate with its interval extended to hold ``target`` (clipped to the
        bounds ``lower``…``upper``), its standard error grown with the interval's width;
        itself when the interval already holds it or there is none."""
        if self.ci95 is None or self.fixed:
            return self
        lo, hi = self.ci95
        wide = (max(min(lo, target), lower), min(max(hi, target), upper))
        if wide == (lo, hi):
            return self
        half = max(0.5 * (hi - lo), 1e-300)
        return replace(self, ci95=wide, std=None if self.std is None
                       else self.std * 0.5 * (wide[1] - wide[0]) / half)

    def to_dict(self) -> dict[str, Any]:
        """The result-file entry ``{"value", "std", "ci95", "fixed", "at_bound"}``."""
        return {"value": self.value, "std": self.std,
                "ci95": None if self.ci95 is None else [self.ci95[0], self.ci95[1]],
                "fixed": self.fixed, "at_bound": self.at_bound}


@dataclass
class SegmentFit:
    """Measured and simulated outputs over one segment of one log.

    Attributes
    ----------
    kind : str
        ``"identification"`` or ``"validation"``.
    log_index : int
        Which input log.
    t : numpy.ndarray
        Time, s.
    measured, simulated : dict of str to numpy.ndarray
        Output columns (docs/log-format.md units).
    inputs : dict of str to numpy.ndarray
        The model inputs over the segment (for residual–input correlations).
    """

    kind: str
    log_index: int
    t: np.ndarray
    measured: dict[str, np.ndarray]
    simulated: dict[str, np.ndarray]
    inputs: dict[str, np.ndarray]


@dataclass
class IdentResult:
    """Outcome of :func:`identify`.

    Attributes
    ----------
    driver : DriverParams
        The identified parameter set (name ``"identified"``).
    params : dict of str to ParamEstimate
        Per parameter, in ``DriverParams.names()`` order.
    fit : dict
        ``{"identification": {output: metrics}, "validation": {output: metrics}}`` with the
        metrics of :func:`mpc_share.identification._fit.fit_metrics`, over all logs together.
    identifiability : Identifiability
        Numerical rank, groups the data cannot separate, correlation matrix.
    solver : dict
        ``status``, ``iterations``, ``wall_s`` (whole :func:`identify` call), ``success``.
    data : dict
        ``files``, ``rate_hz``, ``identification_range``, ``validation_range`` (s);
        ``offsets_alike``: groups of sensor offsets the data cannot tell apart from one
        another (their common effect is determined, its split set by their prior);
        ``offset_test``: the joint Wald test of the sensor offsets (``offsets``,
        ``statistic``, ``dof``, ``p_value``, ``level``, ``kept``); ``excitation``: the
        check before the fit (``far_rms_rad``, ``torque_snr``, their thresholds);
        ``budget``: ``time_limit_cpu_s``, ``cpu_s`` (spent), the optional stages
        ``skipped`` for want of time and ``cross_checked`` (``False`` when any was).
    vehicle : str
        Name of the vehicle parameter set.
    outputs : tuple of str
        Fitted log columns.
    segments : list of SegmentFit
        Traces for plots.
    warnings : list of IdentWarning
        What the user should know (identifiability, bounds, sensors, segments).
    nuisance : dict of str to ParamEstimate
        The nuisance terms estimated or held beside the driver parameters (sensor offsets,
        column friction; see :data:`~mpc_share.identification.NUISANCE`).
    sensor_check : SensorCheck or None
        What the check of the torque channel found before the fit (lag, offset, friction).
    excluded : list of (int, float, float)
        Windows left out of the fit: (log index, start s, end s).
    profiles : dict of str to Profile
        Profile likelihoods computed on request (``profile=``), per parameter.
    innovation : dict or None
        The engagement detector's innovation level with the identified model on these
        logs (:class:`~mpc_share.mpc.InnovationCalibration` as a dict: ``rms``, ``peak``
        N·m, ``samples``, ``period`` s); ``None`` when the logs lack a column it needs.
    """

    driver: DriverParams
    params: dict[str, ParamEstimate]
    fit: dict[str, dict[str, dict[str, float]]]
    identifiability: Identifiability
    solver: dict[str, Any]
    data: dict[str, Any]
    vehicle: str
    outputs: tuple[str, ...]
    segments: list[SegmentFit] = field(default_factory=list)
    warnings: list[IdentWarning] = field(default_factory=list)
    nuisance: dict[str, ParamEstimate] = field(default_factory=dict)
    sensor_check: Any = None
    excluded: list[tuple[int, float, float]] = field(default_factory=list)
    profiles: dict[str, Any] = field(default_factory=dict)
    innovation: dict[str, float] | None = None

    def __repr__(self) -> str:
        # Two lines instead of the dataclass repr, which prints every trace of every segment
        # (hundreds of thousands of characters for one log).
        values = ", ".join(f"{name}={est.value:.4g}" for name, est in self.params.items())
        fits = []
        for kind in ("identification", "validation"):
            per_output = self.fit.get(kind) or {}
            parts = [f"{out} {m['fit_percent']:.1f} %" for out, m in per_output.items()
                     if isinstance(m, dict) and "fit_percent" in m]
            if parts:
                fits.append(f"{kind}: " + ", ".join(parts))
        status = self.solver.get("status", "?")
        return (f"IdentResult({status}, {values})\n"
                f"  fit {'; '.join(fits) or 'n/a'}; {len(self.warnings)} warning(s)")

    def to_dict(self) -> dict[str, Any]:
        """The result-file object (docs/result-format.md; also a valid driver file)."""
        ident = self.identifiability
        correlation = {a: {b: float(ident.correlation[i, j]) for j, b in enumerate(ident.names)}
                       for i, a in enumerate(ident.names)}
        return {
            "params": {name: est.to_dict() for name, est in self.params.items()},
            "fit": self.fit,
            "identifiability": {"rank_deficient": ident.rank_deficient,
                                "unidentifiable": [list(g) for g in ident.groups],
                                "correlation": correlation,
                                "rank": ident.rank},
            "solver": {"status": self.solver["status"],
                       "iterations": self.solver["iterations"],
                       "wall_s": self.solver["wall_s"],
                       "method": self.solver.get("method", "oe"),
                       **({"algorithm": self.solver["algorithm"]}
                          if "algorithm" in self.solver else {}),
                       **({"noise": self.solver["noise"]} if "noise" in self.solver
                          else {})},
            "data": self.data,
            "vehicle": self.vehicle,
            "warnings": [w.to_dict() for w in self.warnings],
            "nuisance": {name: est.to_dict() for name, est in self.nuisance.items()},
            "sensor_check": None if self.sensor_check is None else self.sensor_check.to_dict(),
            "excluded": [{"log": i, "range": [a, b]} for i, a, b in self.excluded],
            "profiles": {name: prof.to_dict() for name, prof in self.profiles.items()},
            **({"innovation": dict(self.innovation)} if self.innovation is not None else {}),
        }

    def to_json(self, indent: int | None = 2) -> str:
        """:meth:`to_dict` as JSON text (non-finite numbers become ``null``)."""
        import json

        return json.dumps(_finite(self.to_dict()), indent=indent)


def _finite(value: Any) -> Any:
    if isinstance(value, dict):
        return {k: _finite(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_finite(v) for v in value]
    if isinstance(value, float | np.floating):
        return float(value) if math.isfinite(value) else None
    if isinstance(value, np.integer):
        return int(value)
    return value
