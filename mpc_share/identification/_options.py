"""The options of an identification: one validated object for the function, the batch and
the command line (docs/identification.md)."""

from __future__ import annotations

import math
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, fields
from typing import Any

import numpy as np

from mpc_share._options import option
from mpc_share.identification._model import MODEL_PARAMS, NUISANCE
from mpc_share.identification._pem import METHODS
from mpc_share.identification._shooting import SOLVERS
from mpc_share.logs import FILL_MODES, MAX_RATE_HZ, MIN_RATE_HZ, read_log
from mpc_share.params import DRIVER_PARAMETERS, DriverParams, ParameterError, load_driver

__all__ = ["IdentifyOptions", "OUTPUT_MODES", "MAX_ITER_RANGE", "TIME_LIMIT_S"]

OUTPUT_MODES = {"both": ("gamma_d", "delta_sw"), "torque": ("gamma_d",)}
"""``outputs`` choices and the log columns each fits."""

MAX_ITER_RANGE = (1, 100_000)
"""Accepted solver iteration limits (per solve)."""

TIME_LIMIT_S = 40.0
"""Default CPU time (s, all threads) of a whole identification: a main fit not converged
by then refuses the log, later optional stages are skipped; several times what a clean
120 s log at 100 Hz needs (docs/identification.md)."""

_DRIVER_NAMES = tuple(DRIVER_PARAMETERS)
_NUISANCE_CHOICES = ("auto", "none")
_PROFILE_CHOICES = ("auto", "all")

Range = tuple[float, float]


def _names(value: str | Sequence[str], key: str) -> tuple[str, ...]:
    """A comma-separated string or a sequence of names as a tuple of names."""
    items = value.split(",") if isinstance(value, str) else list(value)
    if not all(isinstance(item, str) for item in items):
        raise ValueError(f"{option(key)} must name parameters as strings, got {value!r}")
    return tuple(item.strip() for item in items if item.strip())


def _pair(item: Any, key: str) -> Range:
    try:
        start, end = (float(v) for v in item)
    except (TypeError, ValueError):
        raise ValueError(f"{option(key)} must be a (start, end) pair of seconds or 'A:B', "
                         f"got {item!r}") from None
    if not (math.isfinite(start) and math.isfinite(end) and end > start):
        raise ValueError(f"{option(key)} {start:g}:{end:g} must be finite with END > START")
    return start, end


def _time_range(value: Any, key: str) -> str | Range | tuple[Range | None, ...] | None:
    """``None``, an ``"A:B"`` spec (seconds or marker names), one (start, end) pair or
    one pair per log."""
    if value is None:
        return None
    if isinstance(value, str):
        parts = [p.strip() for p in value.split(":")]
        if len(parts) != 2 or not all(parts):
            raise ValueError(f"{option(key)} {value!r} must be A:B (seconds or marker names)")
        try:
            numbers = [float(p) for p in parts]
        except ValueError:  # marker names: resolved against the track at the fit
            return value
        _pair(numbers, key)  # seconds: reversed or non-finite is refused now, not at the fit
        return value
    items = list(value)
    if len(items) == 2 and all(isinstance(v, int | float | np.number) for v in items):
        return _pair(items, key)
    return tuple(None if item is None else _pair(item, key) for item in items)


def _window(item: Any) -> tuple[float, ...]:
    """``(start, end)`` (every log) or ``(log index, start, end)``, s of log time."""
    items = list(item) if not isinstance(item, str) else [item]
    if len(items) not in (2, 3):
        raise ValueError(f"{option('exclude')} windows are (start, end) or (log index, start, "
                         f"end), got {item!r}")
    start, end = _pair(items[-2:], "exclude")
    if len(items) == 2:
        return start, end
    index = items[0]
    if isinstance(index, bool) or not isinstance(index, int | np.integer) or index < 0:
        raise ValueError(f"{option('exclude')}: the log index must be an integer >= 0, "
                         f"got {index!r}")
    return int(index), start, end


def _number(value: Any) -> float:
    """``value`` as a float, NaN when it is not a number."""
    if isinstance(value, bool):
        return math.nan
    try:
        return float(value)
    except (TypeError, ValueError):
        return math.nan


def _named_entries(value: Any, key: str, where: str, what: str) -> list[tuple[str, Any]]:
    """A mapping or a sequence of ``(name, entry)`` pairs (``None``: none) as pairs whose
    names are model parameters; ParameterError naming ``key`` otherwise."""
    value = () if value is None else value
    pairs = list(value.items()) if isinstance(value, Mapping) else list(value)
    entries = []
    for pair in pairs:
        if isinstance(pair, str) or not isinstance(pair, Sequence) or len(pair) != 2:
            raise ParameterError(f"{option(key, name='NAME', value='VALUE')}: each entry is "
                                 f"a name and {what}, got {pair!r}")
        name, entry = pair
        if name not in MODEL_PARAMS:
            raise ParameterError(f"unknown driver parameter {where}: {name} (expected "
                                 f"{', '.join(_DRIVER_NAMES)} or a nuisance term: "
                                 f"{', '.join(NUISANCE)})")
        entries.append((name, entry))
    return entries


@dataclass(frozen=True)
class IdentifyOptions:
    """Everything an identification can be told, besides the logs and the vehicle.

    One object for :func:`~mpc_share.identification.identify`, the batch
    (:class:`~mpc_share.identification.BatchOptions` holds one) and ``mpc-share
    identify``; the result's provenance records ``dataclasses.asdict(options)``, which
    ``IdentifyOptions(**recorded)`` turns back into the same options. Values are checked
    when the object is made (``ValueError`` naming the option); sequences are stored as
    tuples, mappings as ``(name, value)`` pairs.

    Attributes
    ----------
    outputs : {"both", "torque"}
        Default ``"both"``: fit ``gamma_d`` and ``delta_sw``; ``"torque"``: ``gamma_d``
        alone with ``delta_sw`` as an input. The column names (``("gamma_d",)``) are
        accepted too.
    fix : tuple of (str, float)
        Default none (``None`` is accepted, as for ``bounds``, ``exclude``, ``profile``
        and ``init``). Parameters held at a value (units of docs/model.md), driver
        parameters or nuisance terms; a mapping ``{"T_N": 0.12}`` is accepted.
    bounds : tuple of (str, (float, float))
        Default none. Search bounds overriding
        :data:`~mpc_share.identification.DEFAULT_BOUNDS` (and ``NUISANCE_BOUNDS``); a
        mapping ``{"Kp": (1, 6)}`` is accepted.
    init : DriverParams
        Default ``paper:default``. Initial guess, clipped into the bounds; a name or file
        for :func:`~mpc_share.params.load_driver`, or a mapping of its fields, is accepted.
    ident_range, valid_range : str, (float, float), tuple of pairs or None
        Default ``None``: the first half of each log for identification, the second half
        for validation (with only ``ident_range`` given, what follows it, if at least
        2 s). A pair of seconds of log time for every log, one pair per log, or an
        ``"A:B"`` spec whose bounds are seconds or marker names of ``track``.
    track : str or None
        Default ``None``. Track (name or TOML file) whose markers ``"A:B"`` ranges may name.
    exclude : tuple of (start, end) or (log index, start, end)
        Default none. Windows (s of log time) left out of the fit.
    auto_exclude : bool
        Default ``True``: find and leave out windows the model cannot explain (hands off,
        the assist holding the wheel), with a warning.
    sensor_check : bool
        Default ``True``: check the torque channel (lag, offset, friction) and compensate
        it before the fit.
    nuisance : "auto", "none" or tuple of str
        Default ``"auto"``: the offsets of ``delta_sw``, ``theta_near`` and ``theta_far``
        (and the column friction the sensor check finds), each kept where the data
        determine it. ``"none"``: no nuisance term. Else the terms named (of
        :data:`~mpc_share.identification.NUISANCE`; a comma-separated string is accepted).
    profile : "auto", "all" or tuple of str
        Default none. Parameters whose profile likelihood is computed: ``"auto"`` those at
        a bound or not determined, ``"all"`` every free one, or the names given (a
        comma-separated string is accepted; ``"none"`` is none). Its interval replaces
        the Wald one where they differ.
    method : {"oe", "pem"}
        Default ``"oe"``: output error. ``"pem"``: prediction error, refitted from the OE
        estimate (docs/identification.md).
    max_iter : int
        Default 200. Solver iteration limit per solve.
    solver : {"auto", "ipopt"}
        Default ``"auto"``: each solve of the multiple-shooting NLP by lifted Gauss–Newton
        (the nodes eliminated from each step, the parameters' bounds exact), and by IPOPT
        from the same start where that does not converge; ``"ipopt"``: IPOPT throughout
        (the same optimum, slower; docs/identification.md).
    rate : float or None
        Default ``None``. Resample the logs to this rate, Hz.
    mapping : str or None
        Default ``None``. Column-mapping TOML applied when a log is read from a file.
    fill : {"split", "interpolate", None}
        Default ``"split"``: dropouts (non-finite samples) split a range into segments;
        ``"interpolate"`` repairs gaps up to ``max_gap`` when a log is read from a file;
        ``None`` refuses a file with dropouts.
    max_gap : float
        Default 0.1. Longest gap ``fill="interpolate"`` repairs, s.
    data_checks : bool
        Default ``True``: check every channel before the fit (:func:`mpc_share.logs.
        check_data`): spikes are interpolated, held samples interpolated between updates,
        clipped samples left out (each with a warning); a flipped sign, wrong units or
        too little excitation (:func:`~mpc_share.identification.excitation_problem`)
        raise :class:`~mpc_share.logs.LogError`.
    robust : bool
        Default ``True``: leave out residual outliers (beyond 6 robust scales) and refit;
        they are listed under ``data['outliers']``.
    adequacy : bool
        Default ``True``: the model-adequacy checks, the residual–input correlation test,
        the score test of dynamics the model lacks (a time shift or a further lag of the
        outputs, which widens the intervals of the parameters it would move) and the
        driver re-estimated on parts of the log, whose spread widens the intervals
        it contradicts; poor fits and a validation gap are warned about.
    time_limit : float
        Default :data:`TIME_LIMIT_S`. CPU time, s (the process's, all threads), of the
        whole identification. A main fit that has not converged by then is refused with
        :class:`~mpc_share.logs.LogError` (the model cannot be fitted to it); the
        optional stages after a converged main fit (outlier refit, the driver-side
        friction fit, window refits, profiles) that the budget leaves no time for are
        skipped and named in a ``budget`` warning.
    """

    outputs: str = "both"
    fix: tuple[tuple[str, float], ...] = ()
    bounds: tuple[tuple[str, tuple[float, float]], ...] = ()
    init: DriverParams = field(default_factory=DriverParams)
    ident_range: str | Range | tuple[Range | None, ...] | None = None
    valid_range: str | Range | tuple[Range | None, ...] | None = None
    track: str | None = None
    exclude: tuple[tuple[float, ...], ...] = ()
    auto_exclude: bool = True
    sensor_check: bool = True
    nuisance: str | tuple[str, ...] = "auto"
    profile: str | tuple[str, ...] = ()
    method: str = "oe"
    max_iter: int = 200
    solver: str = "auto"
    rate: float | None = None
    mapping: str | None = None
    fill: str | None = "split"
    max_gap: float = 0.1
    data_checks: bool = True
    robust: bool = True
    adequacy: bool = True
    time_limit: float = TIME_LIMIT_S

    def __post_init__(self) -> None:
        def put(name: str, value: Any) -> None:
            object.__setattr__(self, name, value)

        put("outputs", self._checked_outputs(self.outputs))
        if self.method not in METHODS:
            raise ValueError(f"{option('method')} must be {' or '.join(METHODS)}, "
                             f"got {self.method!r}")
        put("fix", self._checked_fix(self.fix))
        put("bounds", self._checked_bounds(self.bounds))
        put("init", self._checked_init(self.init))
        put("ident_range", _time_range(self.ident_range, "ident_range"))
        put("valid_range", _time_range(self.valid_range, "valid_range"))
        if self.track is not None:
            put("track", os.fspath(self.track))
        put("exclude", tuple(_window(item) for item in self.exclude or ()))
        for name in ("auto_exclude", "sensor_check", "data_checks", "robust", "adequacy"):
            if not isinstance(getattr(self, name), bool | np.bool_):
                raise ValueError(f"{option(name)} must be True or False, "
                                 f"got {getattr(self, name)!r}")
            put(name, bool(getattr(self, name)))
        put("nuisance", self._checked_nuisance(self.nuisance))
        put("profile", self._checked_profile(self.profile))
        lo, hi = MAX_ITER_RANGE
        if isinstance(self.max_iter, bool) or not isinstance(self.max_iter, int | np.integer) \
                or not lo <= self.max_iter <= hi:
            raise ValueError(f"{option('max_iter')} must be an integer within {lo}–{hi}, "
                             f"got {self.max_iter!r}")
        put("max_iter", int(self.max_iter))
        if self.solver not in SOLVERS:
            raise ValueError(f"{option('solver')} must be {' or '.join(SOLVERS)}, "
                             f"got {self.solver!r}")
        if self.rate is not None:
            rate = float(self.rate)
            if not (math.isfinite(rate) and MIN_RATE_HZ <= rate <= MAX_RATE_HZ):
                raise ValueError(f"{option('rate')} must be within {MIN_RATE_HZ:g}–"
                                 f"{MAX_RATE_HZ:g} Hz, got {rate:g}")
            put("rate", rate)
        if self.mapping is not None:
            put("mapping", os.fspath(self.mapping))
        if self.fill not in FILL_MODES:
            raise ValueError(f"{option('fill', mode=str(self.fill))} is not one of "
                             f"{', '.join(map(str, FILL_MODES))}")
        if not (isinstance(self.max_gap, int | float) and math.isfinite(self.max_gap)
                and self.max_gap > 0):
            raise ValueError(f"{option('max_gap')} must be a positive number of seconds, "
                             f"got {self.max_gap!r}")
        put("max_gap", float(self.max_gap))
        if isinstance(self.time_limit, bool) or not isinstance(self.time_limit, int | float) \
                or not (math.isfinite(self.time_limit) and self.time_limit > 0):
            raise ValueError(f"{option('time_limit')} must be a positive number of CPU "
                             f"seconds, got {self.time_limit!r}")
        put("time_limit", float(self.time_limit))

    # ------------------------------------------------------------------ field checks

    @staticmethod
    def _checked_outputs(value: str | Sequence[str]) -> str:
        if isinstance(value, str):
            if value in OUTPUT_MODES:
                return value
        else:
            for mode, columns in OUTPUT_MODES.items():
                if tuple(value) == columns:
                    return mode
        raise ValueError(f"{option('outputs')} must be {' or '.join(OUTPUT_MODES)}, "
                         f"got {value!r}")

    @staticmethod
    def _checked_fix(value: Any) -> tuple[tuple[str, float], ...]:
        fixed: dict[str, float] = {}
        for name, entry in _named_entries(value, "fix", "to fix", "a number"):
            number = _number(entry)
            if not math.isfinite(number):
                raise ParameterError(f"{option('fix', name=name, value=str(entry))}: the value "
                                     "must be a finite number")
            fixed[name] = number
        # The driver's own rules (positive time constants, ...) with the message they give.
        DriverParams().replace(**{k: v for k, v in fixed.items() if k in _DRIVER_NAMES})
        if all(name in fixed for name in _DRIVER_NAMES):
            raise ParameterError("every parameter is fixed: nothing to identify")
        return tuple(fixed.items())

    @staticmethod
    def _checked_bounds(value: Any) -> tuple[tuple[str, tuple[float, float]], ...]:
        checked: dict[str, tuple[float, float]] = {}
        for name, entry in _named_entries(value, "bounds", "in bounds", "(LO, HI)"):
            pair = list(entry) if isinstance(entry, Sequence) and len(entry) == 2 else []
            lo, hi = (_number(v) for v in pair) if pair else (math.nan, math.nan)
            if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi):
                raise ParameterError(f"{option('bounds', name=name)}: must be two finite "
                                     f"numbers with LO < HI, got {entry!r}")
            # The table's positive parameters stay away from 0 (time constants divide).
            floor = 1e-3 if name in _DRIVER_NAMES \
                and DRIVER_PARAMETERS[name].sign == "positive" else 0.0
            if name in _DRIVER_NAMES and lo < floor:
                raise ParameterError(f"{option('bounds', name=name)}: the lower bound of "
                                     f"{name} must be >= {floor:g}, got {lo:g}")
            checked[name] = (lo, hi)
        return tuple(checked.items())

    @staticmethod
    def _checked_init(value: Any) -> DriverParams:
        if value is None:
            return DriverParams()
        if isinstance(value, DriverParams):
            return value
        if isinstance(value, Mapping):
            return DriverParams(**value)
        if isinstance(value, str | os.PathLike):
            return load_driver(value)
        raise ParameterError(f"{option('init')} must be DriverParams, a driver name or file, "
                         f"got {value!r}")

    @staticmethod
    def _checked_nuisance(value: Any) -> str | tuple[str, ...]:
        if isinstance(value, str) and value in _NUISANCE_CHOICES:
            return value
        names = _names(value, "nuisance")
        unknown = sorted(set(names) - set(NUISANCE))
        if unknown:
            raise ParameterError(f"{option('nuisance')}: unknown nuisance term(s) "
                             f"{', '.join(unknown)} (expected auto, none or some of "
                             f"{', '.join(NUISANCE)})")
        return names

    @staticmethod
    def _checked_profile(value: Any) -> str | tuple[str, ...]:
        if isinstance(value, str) and value in _PROFILE_CHOICES:
            return value
        if value is None or value == "none":
            return ()
        names = _names(value, "profile")
        unknown = sorted(set(names) - set(MODEL_PARAMS))
        if unknown:
            raise ParameterError(f"{option('profile')}: unknown parameter(s) {', '.join(unknown)} "
                             f"(expected auto, all, none or some of {', '.join(_DRIVER_NAMES)})")
        return names

    # ------------------------------------------------------------------ use

    def replace(self, **changes: Any) -> IdentifyOptions:
        """A copy with ``changes`` (checked again); an unknown name is a ``TypeError``."""
        unknown = sorted(set(changes) - {f.name for f in fields(self)})
        if unknown:
            raise TypeError(f"unknown identification option(s): {', '.join(unknown)} "
                            f"(expected {', '.join(f.name for f in fields(self))})")
        values = {f.name: getattr(self, f.name) for f in fields(self)}
        return IdentifyOptions(**{**values, **changes})

    def read_log(self, path: str | os.PathLike[str], vehicle: Any = None
                 ) -> dict[str, np.ndarray]:
        """Read a log file as the identification takes it: with :attr:`mapping`,
        :attr:`fill`, :attr:`max_gap` and :attr:`rate` (:func:`mpc_share.logs.read_log`;
        ``vehicle`` computes ``gamma_s`` from ``beta`` and ``r`` where the log has none).

        Raises
        ------
        LogError
            The file is unreadable or unusable (one line naming the problem).
        """
        return read_log(path, mapping=self.mapping, fill=self.fill, rate=self.rate,
                        vehicle=vehicle, max_gap_s=self.max_gap)
