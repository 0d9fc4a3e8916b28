"""The driver–vehicle model, defined once, and its named views.

:func:`derivatives` is the whole coupled model of the driver, the vehicle with its
steering column and the visual angles (docs/model.md) on *named* signals. A
:class:`ModelView` says which of those signals a consumer integrates as states and which
it supplies as inputs; the model fills in every other signal it needs from the relations
of :mod:`mpc_share.dynamics._vehicle` and :mod:`mpc_share.dynamics._driver`:

- ``gamma_s`` (self-aligning torque) from ``beta, r, delta`` unless it is an input
  (identification reads it from the log);
- ``theta_near`` from ``psi_L, y_L`` and ``theta_far = D_far·rho`` unless they are inputs
  (the simulator perceives them from the road geometry, the MPC previews the far angle);
- ``y_cg = y_L − l_s·psi_L`` when the road-frame states are there.

A column friction torque ``gamma_friction`` (N·m), when given, brakes the column
(identification fits one, :func:`mpc_share.dynamics._vehicle.column_friction`).

The views of the package: :data:`VEHICLE`, :data:`DRIVER` and :data:`DVR` (road frame,
linear far angle) here; the simulator's world-frame view (:data:`WORLD_STATES`), the
identification views and the MPC prediction views are declared by their consumers from
the layouts below. Inputs missing from a view (``f_w``, ``gamma_a``) are zero.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import casadi as ca

from mpc_share.dynamics._driver import DRIVER_INPUTS, DRIVER_STATES, driver_derivatives
from mpc_share.dynamics._signals import SignalLayout
from mpc_share.dynamics._vehicle import (
    VEHICLE_INPUTS,
    VEHICLE_STATES,
    cg_offset,
    chassis_rhs,
    column_rhs,
    linear_far_angle,
    near_angle,
    road_frame_rhs,
    self_aligning_torque,
    unpack,
    world_frame_rhs,
)
from mpc_share.params import DriverParams

__all__ = [
    "DVR_STATES",
    "DVR_INPUTS",
    "DVR_OUTPUTS",
    "WORLD_STATES",
    "ModelView",
    "derivatives",
    "VEHICLE",
    "DRIVER",
    "DVR",
]

DVR_STATES = VEHICLE_STATES + DRIVER_STATES
DVR_INPUTS = SignalLayout(("gamma_a", "rho", "f_w"))
DVR_OUTPUTS = SignalLayout(("y_cg", "theta_near", "theta_far", "gamma_s", "delta_ref"))
# The simulator integrates the pose of the CoG in world coordinates instead of the
# road-frame (psi_L, y_L): the visual angles then come from the real road geometry.
WORLD_STATES = SignalLayout(("X", "Y", "psi", "beta", "r", "delta", "delta_dot")) + DRIVER_STATES


def _derive(signals: dict[str, Any], pv: dict | None, v) -> None:
    """Add the derived signals that are not given and can be computed (in place)."""
    have = signals.__contains__
    if not have("gamma_s") and all(map(have, ("beta", "r", "delta"))):
        signals["gamma_s"] = self_aligning_torque(signals["beta"], signals["r"],
                                                  signals["delta"], pv, v)
    if all(map(have, ("psi_L", "y_L"))):
        signals.setdefault("y_cg", cg_offset(signals["psi_L"], signals["y_L"], pv["l_s"]))
        if not have("theta_near"):
            signals["theta_near"] = near_angle(signals["psi_L"], signals["y_L"], pv["l_s"])
    if not have("theta_far") and have("rho"):
        signals["theta_far"] = linear_far_angle(signals["rho"], pv)


def _evaluate(wanted: set[str], s: dict[str, Any], pv: dict | None, pd: dict | None,
              v) -> dict[str, Any]:
    """The equations of the blocks that own a state in ``wanted`` (``s`` gains
    ``delta_ref`` when the driver is one of them)."""
    dot: dict[str, Any] = {}
    if {"beta", "r"} & wanted:
        dot["beta"], dot["r"] = chassis_rhs(s["beta"], s["r"], s["delta"], s["f_w"], pv, v)
    if {"psi_L", "y_L"} & wanted:
        dot["psi_L"], dot["y_L"] = road_frame_rhs(s["beta"], s["r"], s["psi_L"], s["rho"], pv, v)
    if {"X", "Y", "psi"} & wanted:
        dot["X"], dot["Y"], dot["psi"] = world_frame_rhs(s["psi"], s["beta"], s["r"], v)
    if {"delta", "delta_dot"} & wanted:
        dot["delta"] = s["delta_dot"]
        dot["delta_dot"] = column_rhs(s["delta_dot"], s["gamma_d"], s["gamma_a"], s["gamma_s"],
                                      pv)
        if "gamma_friction" in s:
            # A friction torque of the column (N·m, opposing the steering rate).
            dot["delta_dot"] = dot["delta_dot"] - s["gamma_friction"] / pv["Is"]
    if set(DRIVER_STATES) & wanted:
        driver_dot, s["delta_ref"] = driver_derivatives(
            s["x1"], s["x2"], s["gamma_d"], s["theta_near"], s["theta_far"], s["delta"],
            s["gamma_s"], s["gamma_a"], pd, v)
        dot.update(zip(DRIVER_STATES, driver_dot, strict=True))
        if "motor_noise" in s:
            # Motor noise is a torque the driver adds to the neuromuscular output (N·m).
            dot["gamma_d"] = dot["gamma_d"] + s["motor_noise"] / pd["T_N"]
    return dot


def derivatives(states: tuple[str, ...], signals: dict[str, Any], pv: dict | None,
                pd: dict | None, v) -> tuple[dict[str, Any], dict[str, Any]]:
    """Time derivatives of ``states`` given every signal by name.

    Parameters
    ----------
    states : names of the integrated states (any view of the model).
    signals : the value of every state and input by name (CasADi expressions or floats).
    pv, pd : vehicle and driver parameters by name (``None`` if the view needs none).
    v : speed, m/s.

    Returns
    -------
    (derivative, signals) : the derivative of each state (SI units per second) and all
        signals, the derived ones (``gamma_s``, ``y_cg``, ``theta_near``, ``theta_far``,
        ``delta_ref``) included.
    """
    s = dict(signals)
    s.setdefault("gamma_a", 0.0)
    s.setdefault("f_w", 0.0)
    _derive(s, pv, v)
    wanted = set(states)
    try:
        dot = _evaluate(wanted, s, pv, pd, v)
    except KeyError as exc:
        raise ValueError(f"a model of the states {', '.join(states)} needs the signal "
                         f"{exc.args[0]!r} as a state or an input") from None
    missing = wanted - set(dot)
    if missing:
        raise ValueError(f"the model has no equation for state(s) {', '.join(sorted(missing))}")
    return {name: dot[name] for name in states}, s


@dataclass(frozen=True)
class ModelView:
    """One view of the driver–vehicle model: its states, inputs and outputs by name.

    Attributes
    ----------
    name : name of the CasADi Function :meth:`function` builds.
    states, inputs, outputs : the layouts of the state, input and output vectors. An
        input named ``v`` is the speed; otherwise the speed is an argument of its own.
    """

    name: str
    states: SignalLayout
    inputs: SignalLayout
    outputs: SignalLayout = SignalLayout(())

    def rhs(self, x, u, p_v, p_d, v=None):
        """``(xdot, y)`` for state ``x``, input ``u`` and parameter vectors (symbolic).

        ``p_v``, ``p_d`` follow ``VehicleParams.names()`` and ``DriverParams.names()``
        (numbers or symbols; ``None`` for a view that does not need them); ``v`` (m/s) is
        needed unless ``v`` is one of the inputs.
        """
        signals = self.states.unpack(x) | self.inputs.unpack(u)
        speed = signals.pop("v") if "v" in self.inputs else v
        pv = None if p_v is None else unpack(p_v)
        pd = None if p_d is None else unpack(p_d, DriverParams)
        dot, every = derivatives(self.states, signals, pv, pd, speed)
        y = self.outputs.pack(every) if self.outputs else ca.SX(0, 1)
        return self.states.pack(dot), y

    def function(self) -> ca.Function:
        """``name(x, u, p_v, p_d[, v]) -> (xdot, y)`` as an SX Function."""
        from mpc_share.params import VehicleParams

        x, u = self.states.sym("x"), self.inputs.sym("u")
        p_v = ca.SX.sym("p_v", len(VehicleParams.names()))
        p_d = ca.SX.sym("p_d", len(DriverParams.names()))
        args, names = [x, u, p_v, p_d], ["x", "u", "p_v", "p_d"]
        v = None
        if "v" not in self.inputs:
            v = ca.SX.sym("v")
            args.append(v)
            names.append("v")
        xdot, y = self.rhs(x, u, p_v, p_d, v)
        return ca.Function(self.name, args, [xdot, y], names, ["xdot", "y"])

    def single_parameter_function(self) -> ca.Function:
        """``name(x, u, p, v) -> (xdot, <output>)`` for a view of the vehicle alone or the
        driver alone: one parameter vector ``p`` (of that part) and one output."""
        from mpc_share.params import VehicleParams

        driver_states = [name in DRIVER_STATES for name in self.states]
        if any(driver_states) and not all(driver_states):
            raise ValueError(f"{self.name} couples driver and vehicle: it needs both "
                             "parameter vectors (use function())")
        uses_vehicle = not any(driver_states)
        cls = VehicleParams if uses_vehicle else DriverParams
        x, u, v = self.states.sym("x"), self.inputs.sym("u"), ca.SX.sym("v")
        p = ca.SX.sym("p", len(cls.names()))
        xdot, y = self.rhs(x, u, p if uses_vehicle else None, None if uses_vehicle else p, v)
        return ca.Function(self.name, [x, u, p, v], [xdot, y], ["x", "u", "p", "v"],
                           ["xdot", self.outputs[0]])


VEHICLE = ModelView("vehicle", VEHICLE_STATES, VEHICLE_INPUTS, SignalLayout(("gamma_s",)))
"""The vehicle and its column alone; the driver torque is an input."""
DRIVER = ModelView("driver", DRIVER_STATES, DRIVER_INPUTS, SignalLayout(("delta_ref",)))
"""The driver alone; its perceived angles, the wheel angle and torques are inputs."""
DVR = ModelView("dvr", DVR_STATES, DVR_INPUTS, DVR_OUTPUTS)
"""The coupled driver–vehicle–road model with the linear far angle (docs/model.md)."""
