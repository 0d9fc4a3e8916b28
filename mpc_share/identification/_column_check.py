"""The column cross-check: the driver fitted with and without the steering column's model.

The default fit reproduces both the driver torque and the steering-wheel angle, so the
column's model (inertia, damping, friction, the aligning torque, from the vehicle file)
is part of what the driver's parameters are fitted through. When that model is wrong —
friction of another law or level, damping, an unlogged torque on the column, a steering
sensor with dynamics of its own — the driver's parameters take up the difference, and
nothing in the fit looks wrong. The torque-only fit does not use the column: the logged
angle is an input, the torque the only output. Both estimate the same driver when the
column's model holds, the torque-only one less precisely. A driver parameter on which
they disagree far beyond the noise of their difference (a test of the Hausman kind)
rejects the column's model; the default fit is then not to be trusted wherever the two
disagree materially, and every parameter that moved beyond its share and one standard
error of the difference is named in a ``column_cross_fit`` warning, its interval
extended to hold the torque-only estimate's 95 % interval on that side.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

from mpc_share.identification._result import IdentWarning, ParamEstimate
from mpc_share.params import DriverParams

__all__ = ["ColumnCheck", "column_check", "column_widened", "COLUMN_Z", "COLUMN_Z_NAMED",
           "COLUMN_SHARE"]

DRIVER_NAMES = tuple(DriverParams.names())
# The column's model is rejected when one parameter moves beyond this many standard errors
# of the difference (each fit's own standard errors combined as if independent, which
# overstates the difference's: the torque-only fit uses the same torque samples; with
# eight parameters a correct model still passes 98 % of the time) ...
COLUMN_Z = 3.0
# ... and beyond this share of the estimate (tau_p: COLUMN_TAU_P_S), below which a move
# changes no conclusion drawn from the driver's parameters. Once rejected, the parameters
# named are those beyond the share and COLUMN_Z_NAMED standard errors.
COLUMN_SHARE = 0.08
COLUMN_TAU_P_S = 0.008
COLUMN_Z_NAMED = 1.0


@dataclass(frozen=True)
class ColumnCheck:
    """The two fits compared, per driver parameter that both estimated.

    Attributes
    ----------
    torque_only : dict of str to ParamEstimate
        The torque-only fit's estimates.
    z : dict of str to float
        Difference (torque-only minus default) over its standard error.
    moved : tuple of str
        The parameters the column's model moved: none unless one is beyond
        :data:`COLUMN_Z` and :data:`COLUMN_SHARE`; then those beyond
        :data:`COLUMN_Z_NAMED` and the share.
    """

    torque_only: dict[str, ParamEstimate]
    z: dict[str, float]
    moved: tuple[str, ...]

    def to_dict(self) -> dict:
        """``data.adequacy.column`` of the result file."""
        return {"torque_only": {n: e.value for n, e in self.torque_only.items()},
                "torque_only_std": {n: e.std for n, e in self.torque_only.items()},
                "z": {n: round(z, 3) for n, z in self.z.items()},
                "moved": list(self.moved), "z_level": COLUMN_Z, "z_named": COLUMN_Z_NAMED,
                "share": COLUMN_SHARE}


def _floor(name: str, value: float) -> float:
    return COLUMN_TAU_P_S if name == "tau_p" else COLUMN_SHARE * abs(value)


def column_check(default: Mapping[str, ParamEstimate],
                 torque_only: Mapping[str, ParamEstimate]) -> ColumnCheck:
    """Compare the default fit's driver estimates with the torque-only fit's."""
    z, material, kept = {}, [], {}
    for name in DRIVER_NAMES:
        a, b = default[name], torque_only.get(name)
        if b is None or a.fixed or b.fixed or a.std is None or b.std is None:
            continue
        kept[name] = b
        diff = b.value - a.value
        spread = math.hypot(a.std, b.std)
        z[name] = diff / spread if spread > 0 else math.inf
        if abs(diff) > _floor(name, a.value):
            material.append(name)
    rejected = any(abs(z[name]) > COLUMN_Z for name in material)
    moved = tuple(n for n in material if abs(z[n]) > COLUMN_Z_NAMED) if rejected else ()
    return ColumnCheck(kept, z, moved)


def column_widened(check: ColumnCheck, estimates: dict[str, ParamEstimate],
                   bounds: Mapping[str, tuple[float, float]]
                   ) -> tuple[dict[str, ParamEstimate], list[IdentWarning]]:
    """The moved parameters' intervals extended to the torque-only 95 % interval on the
    side it lies, and the ``column_cross_fit`` warning naming them (none if none moved)."""
    if not check.moved:
        return estimates, []
    out = dict(estimates)
    for name in check.moved:
        other = check.torque_only[name]
        lo, hi = other.ci95 if other.ci95 is not None else (other.value, other.value)
        target = hi if other.value > estimates[name].value else lo
        out[name] = estimates[name].extended_to(target, *bounds[name])
    moves = ", ".join(f"{n} {check.torque_only[n].value - estimates[n].value:+.3g} "
                      f"({abs(check.z[n]):.1f} SE)" for n in check.moved)
    return out, [IdentWarning(
        "column_cross_fit", "the driver fitted without the steering column's model (the "
        f"logged angle as an input, the torque alone) differs: {moves}; the column's model "
        "in the vehicle file (inertia, damping, friction) or the steering-angle sensor "
        "does not match the log, and those parameters took the difference: their "
        "intervals are extended to the torque-only fit's", check.moved)]
