"""Vehicle and driver parameter sets (docs/model.md) as frozen, validated dataclasses.

Parameter sets are addressable by name (``paper:S1``, ``default``) or by file path
(``.toml`` for both kinds, the identification result ``.json`` for drivers, docs/result-format.md).
"""

from __future__ import annotations

import json
import math
import tomllib
from dataclasses import dataclass, fields
from functools import lru_cache
from importlib import resources
from pathlib import Path
from typing import Any, ClassVar

import numpy as np

__all__ = [
    "ParameterError",
    "ParamSpec",
    "DRIVER_PARAMETERS",
    "DRIVER_UNITS",
    "VehicleParams",
    "DriverParams",
    "HumanVariant",
    "HUMAN_KEYS",
    "load_vehicle",
    "load_driver",
    "load_human",
    "list_builtin",
    "data_path",
    "read_toml",
]


class ParameterError(ValueError):
    """A parameter set is invalid: unknown name, missing field, bad value."""


@lru_cache(maxsize=1)
def _data_root() -> Path:
    # The built-in TOML sets live inside the package (``mpc_share/data``); the repository's
    # ``models/`` folder is a symbolic link to it.
    return Path(str(resources.files("mpc_share.data")))


def data_path(kind: str, name: str) -> Path:
    """Path of a built-in data file ``models/<kind>/<name>.toml`` shipped with the package."""
    return _data_root() / kind / f"{name}.toml"


def list_builtin(kind: str) -> list[str]:
    """Names of the built-in data files of a kind (``drivers``, ``vehicles``, ``tracks``)."""
    return sorted(p.stem for p in (_data_root() / kind).glob("*.toml"))


class _Params:
    """Shared machinery: validation, vector conversion and TOML round trip."""

    _positive: ClassVar[tuple[str, ...]] = ()
    _nonnegative: ClassVar[tuple[str, ...]] = ()
    # Plausibility range of each value (inclusive, the parameter's unit): a value outside
    # is a typo or a unit error, and would make the models diverge or overflow.
    PLAUSIBLE: ClassVar[dict[str, tuple[float, float]]] = {}

    def __post_init__(self) -> None:
        for f in fields(self):  # type: ignore[arg-type]
            if f.name == "name":
                continue
            value = getattr(self, f.name)
            if isinstance(value, bool) or not isinstance(value, (int, float, np.floating)):
                raise ParameterError(
                    f"{type(self).__name__}.{f.name} must be a number, got {value!r}"
                )
            value = float(value)
            object.__setattr__(self, f.name, value)
            if not math.isfinite(value):
                raise ParameterError(f"{type(self).__name__}.{f.name} must be finite, got {value}")
            if f.name in self._positive and value <= 0:
                raise ParameterError(f"{type(self).__name__}.{f.name} must be > 0, got {value}")
            if f.name in self._nonnegative and value < 0:
                raise ParameterError(f"{type(self).__name__}.{f.name} must be >= 0, got {value}")
            lo, hi = self.PLAUSIBLE.get(f.name, (-math.inf, math.inf))
            if not lo <= value <= hi:
                raise ParameterError(f"{type(self).__name__}.{f.name} = {value:g} is outside "
                                     f"its plausible range {lo:g}–{hi:g}")

    @classmethod
    def names(cls) -> list[str]:
        """Names of the numeric parameters, in vector order."""
        return [f.name for f in fields(cls) if f.name != "name"]  # type: ignore[arg-type]

    def as_dict(self) -> dict[str, float]:
        """The numeric parameters by name (what the model functions take)."""
        return {n: getattr(self, n) for n in self.names()}

    def to_vector(self) -> np.ndarray:
        """The numeric parameters as a float64 vector in :meth:`names` order."""
        return np.array([getattr(self, n) for n in self.names()], dtype=float)

    @classmethod
    def from_vector(cls, vector: Any, name: str = "custom") -> Any:
        """Build from a vector in :meth:`names` order."""
        vector = np.asarray(vector, dtype=float).ravel()
        if vector.size != len(cls.names()):
            raise ParameterError(
                f"{cls.__name__} needs {len(cls.names())} values, got {vector.size}"
            )
        return cls(name=name, **dict(zip(cls.names(), vector.tolist(), strict=True)))

    @classmethod
    def from_mapping(cls, data: dict[str, Any], name: str | None = None, source: str = "") -> Any:
        """Build from a mapping of names to values; unknown or missing names are errors."""
        where = f" in {source}" if source else ""
        data = dict(data)
        label = str(data.pop("name", name or "custom"))
        extra = sorted(set(data) - set(cls.names()) - set(cls._ignored_keys()))
        if extra:
            raise ParameterError(
                f"unknown {cls._kind()} parameter(s){where}: {', '.join(extra)}"
                f" (expected {', '.join(cls.names())})"
            )
        missing = [n for n in cls.names() if n not in data]
        if missing:
            raise ParameterError(
                f"missing {cls._kind()} parameter(s){where}: {', '.join(missing)}"
            )
        return cls(name=label, **{n: data[n] for n in cls.names()})

    @classmethod
    def _ignored_keys(cls) -> tuple[str, ...]:
        return ()

    @classmethod
    def _kind(cls) -> str:
        return "parameter"

    def replace(self, **changes: float) -> Any:
        """A copy with some values changed (validated again)."""
        unknown = sorted(set(changes) - set(self.names()) - {"name"})
        if unknown:
            raise ParameterError(f"unknown {self._kind()} parameter(s): {', '.join(unknown)}")
        values = {n: getattr(self, n) for n in self.names()}
        values.update({k: v for k, v in changes.items() if k != "name"})
        return type(self)(name=str(changes.get("name", self.name)), **values)  # type: ignore[attr-defined]

    def to_toml(self, path: str | Path) -> None:
        """Write as a TOML file (``name`` plus one ``key = value`` a parameter)."""
        import tomli_w

        data = {"name": self.name, **{n: getattr(self, n) for n in self.names()}}  # type: ignore[attr-defined]
        Path(path).write_text(tomli_w.dumps(data))


@dataclass(frozen=True)
class VehicleParams(_Params):
    """Linear single-track vehicle with steering column (docs/model.md).

    Attributes
    ----------
    mu : road adhesion, -.        M : mass, kg.            J : yaw inertia, kg·m².
    lf, lr : CoG to front/rear axle, m.                    lw : wind force arm, m.
    cf0, cr0 : cornering stiffness per tyre, N/rad.        eta_t : pneumatic trail, m.
    Km : manual steering gain, -. Rs : steering ratio, -.  Is : column inertia, kg·m².
    Bs : column damping, N·m·s/rad.  l_s : near-point distance, m.
    D_far : far-point constant of the linear far angle, m.  width : vehicle width, m.
    """

    name: str = "default"
    mu: float = 0.8
    M: float = 1476.0
    J: float = 1810.0
    lf: float = 1.127
    lr: float = 1.485
    lw: float = 0.4
    cf0: float = 65000.0
    cr0: float = 57000.0
    eta_t: float = 0.185
    Km: float = 0.13
    Rs: float = 16.0
    Is: float = 0.05
    Bs: float = 5.7
    l_s: float = 5.0
    D_far: float = 15.0
    width: float = 1.8

    _positive: ClassVar[tuple[str, ...]] = (
        "mu", "M", "J", "lf", "lr", "cf0", "cr0", "eta_t", "Km", "Rs", "Is", "l_s", "D_far",
        "width",
    )
    _nonnegative: ClassVar[tuple[str, ...]] = ("Bs",)
    PLAUSIBLE: ClassVar[dict[str, tuple[float, float]]] = {
        "mu": (0.05, 1.5), "M": (100.0, 50_000.0), "J": (10.0, 1e6), "lf": (0.1, 10.0),
        "lr": (0.1, 10.0), "lw": (-10.0, 10.0), "cf0": (1e3, 1e6), "cr0": (1e3, 1e6),
        "eta_t": (0.001, 1.0), "Km": (0.001, 10.0), "Rs": (1.0, 100.0), "Is": (0.001, 10.0),
        "Bs": (0.0, 1000.0), "l_s": (0.5, 100.0), "D_far": (1.0, 500.0), "width": (0.5, 5.0),
    }

    @classmethod
    def _kind(cls) -> str:
        return "vehicle"

    @property
    def cf(self) -> float:
        """Front cornering stiffness per tyre on this road, N/rad (``mu·cf0``)."""
        return self.mu * self.cf0

    @property
    def cr(self) -> float:
        """Rear cornering stiffness per tyre on this road, N/rad (``mu·cr0``)."""
        return self.mu * self.cr0

    @property
    def T_sb(self) -> float:
        """Self-aligning torque gain at the wheel, N·m/rad (``2·Km·cf·eta_t/Rs``)."""
        from mpc_share.dynamics import aligning_gain

        return float(aligning_gain(self.as_dict()))


@dataclass(frozen=True)
class ParamSpec:
    """What is known of one driver parameter, besides its value.

    The one description of a parameter: validation, identification (bounds, scaling),
    reports, the parameter table of docs/model.md and the driver FMU's
    ``modelDescription.xml`` all read it.

    Attributes
    ----------
    name : str
        The parameter's name (its key in :data:`DRIVER_PARAMETERS`, a field of
        :class:`DriverParams`).
    unit : str
        SI unit, for reports (``-`` for a pure number).
    bounds : (float, float)
        Default search bounds of identification, in ``unit``.
    plausible : (float, float)
        Plausibility range of a value, inclusive, in ``unit``: a value outside is a typo or
        a unit error (and would make the models diverge), refused when a parameter set is
        built.
    scale : float
        Typical magnitude, in ``unit``: identification works with ``value / scale``.
    sign : str
        ``positive`` (``> 0``) or ``nonnegative`` (``>= 0``): what a parameter set must
        satisfy.
    description : str
        What the parameter is, in a few words.
    """

    name: str
    unit: str
    bounds: tuple[float, float]
    plausible: tuple[float, float]
    scale: float
    sign: str
    description: str


def _table(*specs: ParamSpec) -> dict[str, ParamSpec]:
    return {spec.name: spec for spec in specs}


DRIVER_PARAMETERS: dict[str, ParamSpec] = _table(
    ParamSpec("Kp", "-", (0.0, 10.0), (0.0, 20.0), 1.0, "nonnegative",
              "visual anticipation gain on the far angle"),
    ParamSpec("Kc", "m/s", (0.0, 60.0), (0.0, 200.0), 10.0, "nonnegative",
              "compensation gain on the near angle (divided by the speed)"),
    ParamSpec("T_I", "s", (0.05, 5.0), (0.01, 20.0), 1.0, "positive",
              "lag time constant of the compensation"),
    ParamSpec("T_L", "s", (0.0, 10.0), (0.0, 20.0), 1.0, "nonnegative",
              "lead time constant of the compensation"),
    ParamSpec("tau_p", "s", (0.0, 0.3), (0.0, 1.0), 0.1, "nonnegative",
              "processing delay (first-order Padé), 0 allowed"),
    ParamSpec("Kr", "N·s/rad", (0.0, 5.0), (0.0, 20.0), 1.0, "nonnegative",
              "internal-model gain of the column stiffness (times the speed)"),
    ParamSpec("Kt", "N·m/rad", (0.0, 50.0), (0.0, 200.0), 10.0, "nonnegative",
              "stretch-reflex gain on the steering-wheel angle"),
    ParamSpec("T_N", "s", (0.01, 1.0), (0.01, 2.0), 0.1, "positive",
              "neuromuscular time constant"),
)
"""Metadata of the driver parameters (docs/model.md), in :meth:`DriverParams.names` order: the
one table that validation, reports, identification (bounds, scaling), the docs and the
driver FMU read."""

DRIVER_UNITS = {name: spec.unit for name, spec in DRIVER_PARAMETERS.items()}
"""Unit of each driver parameter, for reports."""


def _with_sign(sign: str) -> tuple[str, ...]:
    return tuple(name for name, spec in DRIVER_PARAMETERS.items() if spec.sign == sign)


@dataclass(frozen=True)
class DriverParams(_Params):
    """Cybernetic driver model of Mars et al. (2011) (docs/model.md).

    The eight parameters ``Kp, Kc, T_I, T_L, tau_p, Kr, Kt, T_N``: their units,
    descriptions, identification bounds and plausible ranges are the entries of
    :data:`DRIVER_PARAMETERS` (tabulated in docs/model.md).
    """

    name: str = "default"
    Kp: float = 3.40
    Kc: float = 15.0
    T_I: float = 1.0
    T_L: float = 3.0
    tau_p: float = 0.04
    Kr: float = 1.0
    Kt: float = 12.0
    T_N: float = 0.10

    _positive: ClassVar[tuple[str, ...]] = _with_sign("positive")
    _nonnegative: ClassVar[tuple[str, ...]] = _with_sign("nonnegative")
    PLAUSIBLE: ClassVar[dict[str, tuple[float, float]]] = {
        name: spec.plausible for name, spec in DRIVER_PARAMETERS.items()}

    @classmethod
    def _kind(cls) -> str:
        return "driver"

    @classmethod
    def _ignored_keys(cls) -> tuple[str, ...]:
        # ``human`` is the table of a simulated human variant (:func:`load_human`): the
        # driver model read from the same file ignores it.
        return ("angle_fit_percent", "human")


HUMAN_KEYS = ("neuromuscular_order", "T_N2", "far_point", "preview_time", "motor_noise",
              "motor_noise_tau", "reaction_delay")


@dataclass(frozen=True)
class HumanVariant:
    """A simulated human that steers unlike the driver model (docs/robust-shared-control.md).

    The simulator steers with this human; a controller built from the same file keeps the
    plain :class:`DriverParams` (:func:`load_driver` ignores the ``[human]`` table).

    Attributes
    ----------
    driver : DriverParams
        The driver parameters the human starts from.
    neuromuscular_order : {1, 2}
        2 adds a second lag of time constant ``T_N2`` after the neuromuscular lag.
    T_N2 : float
        Second neuromuscular time constant, s (``> 0`` with order 2, else 0).
    far_point : {"tangent", "preview"}
        The far angle the human steers by: the tangent point or the bearing of the
        centre-line point ``preview_time`` ahead (the log records the tangent angle).
    preview_time : float
        Preview time of the far point, s (``> 0`` with ``far_point = "preview"``).
    motor_noise : float
        Std of the motor noise added at the driver's command, N·m, used when the
        simulation asks for none itself.
    motor_noise_tau : float
        Time constant of the first-order filter that colours the motor noise, s
        (0 = white, held over a log sample).
    reaction_delay : float or None
        An exact transport delay, s, in place of the Padé approximation of ``tau_p``
        (``None``: the driver model's Padé state).
    """

    driver: DriverParams
    neuromuscular_order: int = 1
    T_N2: float = 0.0
    far_point: str = "tangent"
    preview_time: float = 0.0
    motor_noise: float = 0.0
    motor_noise_tau: float = 0.0
    reaction_delay: float | None = None

    # Plausible ranges (s or N·m) of the variant's numbers.
    PLAUSIBLE: ClassVar[dict[str, tuple[float, float]]] = {
        "T_N2": (0.0, 2.0), "preview_time": (0.0, 5.0), "motor_noise": (0.0, 100.0),
        "motor_noise_tau": (0.0, 10.0), "reaction_delay": (0.0, 1.0)}

    def __post_init__(self) -> None:
        if not isinstance(self.driver, DriverParams):
            raise ParameterError("human.driver must be a DriverParams")
        order = self.neuromuscular_order
        if isinstance(order, bool) or order not in (1, 2):
            raise ParameterError(f"human.neuromuscular_order must be 1 or 2, got {order!r}")
        if self.far_point not in ("tangent", "preview"):
            raise ParameterError("human.far_point must be 'tangent' or 'preview', got "
                                 f"{self.far_point!r}")
        for key, (lo, hi) in self.PLAUSIBLE.items():
            value = getattr(self, key)
            if value is None:
                continue
            if isinstance(value, bool) or not isinstance(value, (int, float, np.floating)):
                raise ParameterError(f"human.{key} must be a number, got {value!r}")
            if not lo <= float(value) <= hi:  # False for NaN
                raise ParameterError(f"human.{key} = {float(value):g} is outside its "
                                     f"plausible range {lo:g}–{hi:g}")
            object.__setattr__(self, key, float(value))
        if (order == 2) != (self.T_N2 > 0):
            raise ParameterError("human.T_N2 must be > 0 exactly when "
                                 "human.neuromuscular_order = 2")
        if (self.far_point == "preview") != (self.preview_time > 0):
            raise ParameterError("human.preview_time must be > 0 exactly when "
                                 "human.far_point = 'preview'")

    @property
    def name(self) -> str:
        """The driver's name with the variant's features, e.g. ``S1+nm2``."""
        return self.driver.name + "".join(f"+{tag}" for tag in self.features())

    def features(self) -> list[str]:
        """Short tags of what differs from the driver model (empty when nominal)."""
        tags = []
        if self.neuromuscular_order == 2:
            tags.append("nm2")
        if self.far_point == "preview":
            tags.append("preview")
        if self.motor_noise_tau > 0:
            tags.append("coloured-noise")
        if self.reaction_delay is not None:
            tags.append("delay")
        return tags

    def replace(self, **changes: Any) -> HumanVariant:
        """A copy with some fields changed (validated again)."""
        from dataclasses import replace

        return replace(self, **changes)

    @classmethod
    def from_mapping(cls, driver: DriverParams, table: Any, source: str = "") -> HumanVariant:
        """The variant of a ``[human]`` table (a mapping of :data:`HUMAN_KEYS`)."""
        where = f" in {source}" if source else ""
        if not isinstance(table, dict):
            raise ParameterError(f"the human table{where} must be a table of keys")
        unknown = sorted(set(table) - set(HUMAN_KEYS))
        if unknown:
            raise ParameterError(f"unknown human key(s){where}: {', '.join(unknown)} "
                                 f"(expected {', '.join(HUMAN_KEYS)})")
        try:
            return cls(driver, **table)
        except ParameterError as exc:
            raise ParameterError(f"{exc}{where}") from None

    def to_mapping(self) -> dict[str, Any]:
        """The ``[human]`` table of this variant (the keys that differ from the model)."""
        table: dict[str, Any] = {}
        if self.neuromuscular_order == 2:
            table.update(neuromuscular_order=2, T_N2=self.T_N2)
        if self.far_point == "preview":
            table.update(far_point="preview", preview_time=self.preview_time)
        if self.motor_noise > 0:
            table["motor_noise"] = self.motor_noise
        if self.motor_noise_tau > 0:
            table["motor_noise_tau"] = self.motor_noise_tau
        if self.reaction_delay is not None:
            table["reaction_delay"] = self.reaction_delay
        return table

    def to_toml(self, path: str | Path) -> None:
        """Write the driver parameters and the ``[human]`` table as a TOML file."""
        import tomli_w

        data: dict[str, Any] = {"name": self.driver.name, **self.driver.as_dict()}
        table = self.to_mapping()
        if table:
            data["human"] = table
        Path(path).write_text(tomli_w.dumps(data))



def read_toml(path: str | Path, kind: str,
              error: type[ValueError] = ParameterError) -> dict[str, Any]:
    """Parse a TOML file; a missing or malformed file raises ``error`` naming ``kind``."""
    path = Path(path)
    try:
        return tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise error(f"{kind} file not found: {path}") from None
    except tomllib.TOMLDecodeError as exc:
        raise error(f"{kind} file {path} is not valid TOML: {exc}") from None
    except RecursionError:
        raise error(f"{kind} file {path} is nested too deeply to be a {kind} file") from None
    except UnicodeDecodeError:
        raise error(f"{kind} file {path} is not UTF-8 text") from None
    except IsADirectoryError:
        raise error(f"{kind} file {path} is a folder") from None


def load_vehicle(spec: str | Path | VehicleParams = "default") -> VehicleParams:
    """Load a vehicle by built-in name (``default``) or TOML path.

    Examples
    --------
    >>> vehicle = load_vehicle()
    >>> vehicle.M, vehicle.l_s, round(vehicle.T_sb, 3)  # kg, m, N·m/rad
    (1476.0, 5.0, 156.325)
    """
    if isinstance(spec, VehicleParams):
        return spec
    spec = str(spec)
    path = Path(spec)
    if path.suffix.lower() != ".toml":
        if spec not in list_builtin("vehicles"):
            raise ParameterError(
                f"unknown vehicle {spec!r}: use a built-in name "
                f"({', '.join(list_builtin('vehicles'))}) or a .toml file"
            )
        path = data_path("vehicles", spec)
    return VehicleParams.from_mapping(read_toml(path, "vehicle"), name=path.stem, source=str(path))


def load_human(spec: str | Path | DriverParams | HumanVariant = "paper:default"
               ) -> HumanVariant:
    """Load the simulated human of a driver file: its parameters and ``[human]`` table.

    ``spec`` as for :func:`load_driver`; a TOML file's ``[human]`` table or a result
    JSON's ``human`` object makes a variant (docs/robust-shared-control.md), a file
    without one gives the nominal human (the driver model itself).

    Examples
    --------
    >>> load_human("paper:S1").features()
    []
    """
    if isinstance(spec, HumanVariant):
        return spec
    driver = load_driver(spec)
    if isinstance(spec, DriverParams) or str(spec).startswith("paper:"):
        return HumanVariant(driver)
    path = Path(str(spec))
    data = (read_toml(path, "driver") if path.suffix.lower() == ".toml"
            else json.loads(path.read_text()))
    if "human" not in data:
        return HumanVariant(driver)
    return HumanVariant.from_mapping(driver, data["human"], source=str(spec))


# The IPOPT statuses of a fit whose estimates are an optimum (docs/result-format.md).
FIT_SUCCESS_STATUSES = ("Solve_Succeeded", "Solved_To_Acceptable_Level")


def read_result(path: Path) -> dict[str, Any]:
    """An identification result JSON as a dict with a ``params`` object;
    :class:`ParameterError` in one line for a file that is not one."""
    try:
        data = json.loads(path.read_text())
    except FileNotFoundError:
        raise ParameterError(f"driver file not found: {path}") from None
    except json.JSONDecodeError as exc:
        raise ParameterError(f"driver file {path} is not valid JSON: {exc}") from None
    except RecursionError:
        raise ParameterError(f"driver file {path} is nested too deeply to be a result "
                             "JSON") from None
    except (UnicodeDecodeError, IsADirectoryError) as exc:
        raise ParameterError(f"driver file {path} is not a JSON text file "
                             f"({type(exc).__name__})") from None
    if not isinstance(data, dict) or not isinstance(data.get("params"), dict):
        raise ParameterError(f"driver file {path} has no 'params' object")
    return data


def result_driver(data: dict[str, Any], path: Path, spec: str, *, controller: bool = False
                  ) -> DriverParams:
    """The driver parameters of a result read by :func:`read_result` (``controller``: as
    :func:`load_driver`'s)."""
    status = data["solver"].get("status") if isinstance(data.get("solver"), dict) else None
    if controller and status is not None and status not in FIT_SUCCESS_STATUSES:
        # An assist built on estimates that are not an optimum acts on a driver that does
        # not exist (one such fit had Kc at its bound and a fit of -10^7 %).
        raise ParameterError(
            f"{path}: its identification did not converge (solver status {status}), so no "
            "controller is built on it: identify again (a longer or livelier log, or fixed "
            "parameters) or give the controller a paper driver (calibrated on the drive "
            "with simulate --calibrate-on LOG)")
    values: dict[str, Any] = {}
    for key, entry in data["params"].items():
        values[key] = entry.get("value") if isinstance(entry, dict) else entry
        if isinstance(values[key], (dict, list)):
            raise ParameterError(f"driver file {path}: params.{key} must be a number or "
                                 "an object with a numeric 'value'")
    return DriverParams.from_mapping(values, name=path.stem, source=spec)


def load_driver(spec: str | Path | DriverParams | HumanVariant = "paper:default",
                *, controller: bool = False) -> DriverParams:
    """Load a driver parameter set.

    Parameters
    ----------
    spec
        ``paper:default``, ``paper:S1`` … ``paper:S5``, a TOML file of the eight
        parameters, or an identification result JSON (docs/result-format.md).
    controller
        The set becomes a controller's driver model: refuse an identification result
        whose fit did not converge (its solver status is not one of
        :data:`FIT_SUCCESS_STATUSES`), whose estimates are not an optimum. Simulating
        such a driver as the human, or analysing it, is still allowed.

    Examples
    --------
    >>> s1 = load_driver("paper:S1")
    >>> s1.name, s1.Kp, s1.tau_p, DRIVER_UNITS["Kc"], s1.Kc
    ('S1', 3.32, 0.0, 'm/s', 12.21)
    >>> load_driver("paper:S9")  # doctest: +ELLIPSIS
    Traceback (most recent call last):
    ...
    mpc_share.params.ParameterError: unknown driver 'paper:S9': choose paper:S1|...
    """
    if isinstance(spec, DriverParams):
        return spec
    if isinstance(spec, HumanVariant):
        return spec.driver
    spec = str(spec)
    if spec.startswith("paper:"):
        name = spec.split(":", 1)[1]
        if name not in list_builtin("drivers"):
            raise ParameterError(
                f"unknown driver {spec!r}: choose paper:"
                + "|paper:".join(list_builtin("drivers"))
            )
        path = data_path("drivers", name)
        return DriverParams.from_mapping(read_toml(path, "driver"), source=spec)
    path = Path(spec)
    suffix = path.suffix.lower()
    if suffix == ".toml":
        return DriverParams.from_mapping(read_toml(path, "driver"), name=path.stem, source=spec)
    if suffix == ".json":
        return result_driver(read_result(path), path, spec, controller=controller)
    raise ParameterError(
        f"unknown driver {spec!r}: use paper:default|paper:S1..S5, a .toml or a .json file"
    )
