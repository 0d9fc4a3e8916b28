"""The engagement detector's innovation level as a result file carries it, and the
controller's driver model read with it.

Light on purpose (no CasADi): a sweep plan reads its drivers' levels in the parent
process, which builds no model. The detector is :mod:`mpc_share.mpc._engagement`, the
measurement of the level :mod:`mpc_share.mpc._calibration`.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

from mpc_share.params import (
    DriverParams,
    ParameterError,
    load_driver,
    read_result,
    result_driver,
)

__all__ = ["InnovationCalibration", "controller_model", "load_calibration"]


@dataclass(frozen=True)
class InnovationCalibration:
    """The innovation level of an identified driver model on its own identification log.

    Attributes
    ----------
    rms : float
        RMS of the innovation over the samples that carry evidence (not blanked), N·m.
    peak : float
        Largest absolute innovation over those samples, N·m.
    samples : int
        Number of control instants it was measured over, -.
    period : float
        Control period of the replay, s.
    """

    rms: float
    peak: float
    samples: int = 0
    period: float = 0.04

    def __post_init__(self) -> None:
        for name in ("rms", "peak"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise ValueError(f"InnovationCalibration.{name} must be finite and >= 0, "
                                 f"got {value!r}")

    def to_dict(self) -> dict[str, float]:
        """``{"rms", "peak", "samples", "period"}`` (N·m, N·m, -, s): the result file's
        ``innovation`` block."""
        return {"rms": float(self.rms), "peak": float(self.peak),
                "samples": int(self.samples), "period": float(self.period)}

    @classmethod
    def from_dict(cls, data: dict) -> InnovationCalibration:
        """The inverse of :meth:`to_dict`; ``ValueError`` naming a missing or bad key."""
        try:
            return cls(rms=float(data["rms"]), peak=float(data["peak"]),
                       samples=int(data.get("samples", 0)),
                       period=float(data.get("period", 0.04)))
        except (KeyError, TypeError) as exc:
            raise ValueError(f"innovation calibration needs numbers rms and peak: {exc}"
                             ) from None


def _result_path(spec: object) -> Path | None:
    """The path of a driver file that may carry an ``innovation`` block (a result JSON),
    else ``None`` (a ``paper:`` set, a TOML file, a parameter set)."""
    if not isinstance(spec, str | Path) or str(spec).startswith("paper:"):
        return None
    path = Path(str(spec))
    return path if path.suffix.lower() == ".json" else None


def _level(data: object, path: Path) -> InnovationCalibration | None:
    """The ``innovation`` block of a parsed result, ``None`` without one."""
    block = data.get("innovation") if isinstance(data, dict) else None
    if block is None:
        return None
    try:
        return InnovationCalibration.from_dict(block)
    except ValueError as exc:
        raise ParameterError(f"{path}: innovation: {exc}") from None


def load_calibration(spec: object) -> InnovationCalibration | None:
    """The ``innovation`` block of an identification result JSON (the controller's
    driver file), or ``None`` for anything else (a ``paper:`` set, a TOML file, a
    parameter set, a result without the block, a file that cannot be read)."""
    path = _result_path(spec)
    if path is None or not path.is_file():
        return None
    try:
        data = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    return _level(data, path)


def controller_model(spec: str | Path | DriverParams
                     ) -> tuple[DriverParams, InnovationCalibration | None]:
    """A controller's driver model from ``spec`` (as :func:`~mpc_share.params.load_driver`
    takes it) and its engagement detector's level, from one read of the file: a result
    whose fit did not converge is refused (:class:`~mpc_share.params.ParameterError`),
    its ``innovation`` block is the level (``None`` for any other driver)."""
    path = _result_path(spec)
    if path is None:
        return load_driver(spec, controller=True), None
    data = read_result(path)
    return result_driver(data, path, str(spec), controller=True), _level(data, path)
