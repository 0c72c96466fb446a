"""Vehicle model: parameters vs size and payload, allocation, dynamics.

Import :class:`VehicleModel` and :class:`Payload` from here; the CasADi dynamics live in
:mod:`onboard.model.dynamics` (imported explicitly, so light users never load casadi).
"""
from onboard.model.vehicle import GRAVITY_M_S2, Payload, VehicleModel, VehicleParams

__all__ = ["GRAVITY_M_S2", "Payload", "VehicleModel", "VehicleParams"]
