"""mpc_share: shared steering control between a human driver and an automation.

Implements the cybernetic driver model of Mars, Saleh, Chevrel, Lafay & Claveau (HFES
2011) symbolically in CasADi, a closed-loop simulator, grey-box identification of a
driver's parameters, a shared-control MPC and its C export. See ``SPEC.md`` sections
cited in each module.
"""

from mpc_share.params import DriverParams, ParameterError, VehicleParams, load_driver, load_vehicle

__version__ = "0.1.0"

__all__ = ["DriverParams", "VehicleParams", "ParameterError", "load_driver", "load_vehicle",
           "__version__"]
