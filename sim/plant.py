"""The ideal truth plant: the sim's own physics (:mod:`sim.physics`) with the realism switched off
(sim/profiles/ideal.toml): rigid body, one first-order thrust lag per rotor, thrust saturation,
linear body drag, size dynamics, payload and the ground, flying the vehicle of
sim/truth_vehicle.toml. It does not integrate the controller's model (onboard/model): it is an
independent implementation of the physics that model assumes (tests/sim/test_ideal_plant_agrees_with_model.py
shows that the two agree).

One class serves both the in-process closed-loop simulator (stepped as fast as possible) and the
real-time HIL vehicle (stepped at >= 500 Hz by its own clock). It knows nothing of MAVLink or
serial: those endpoints sit on top of it.

The size either follows the paper's first-order servo model internally
(dL/dt = (L_ref - L) / sigma, rate-limited), or comes from an external source (the simulated
servo board's mechanics) through ``size_source``. The internal model stops at
:meth:`Plant.set_size_obstruction_m` (a grasped object) and freezes while ``size_stuck`` (fault).
"""
from __future__ import annotations

from collections.abc import Callable

from sim.physics import RealisticPlant
from sim.plant_types import Mismatch, PlantConfig, PlantState, yaw_only
from sim.profile import load_profile

__all__ = ["Mismatch", "Plant", "PlantConfig", "PlantState", "yaw_only"]


class Plant(RealisticPlant):
    """Truth plant of the ``ideal`` profile. Not thread-safe: one owner steps it. A
    :class:`PlantConfig` ``mismatch`` makes the truth differ from the nominal vehicle on purpose."""

    def __init__(self, config: PlantConfig | None = None, size_source: Callable[[], float] | None = None,
                 initial_size_m: float | None = None, initial_pos_enu_m=(0.0, 0.0, 0.0)):
        if config is not None and not isinstance(config, PlantConfig):
            raise TypeError(f"Plant(config, ...) takes a PlantConfig, not {type(config).__name__}: the ideal plant "
                            "flies the sim's own vehicle (sim/truth_vehicle.toml), not the controller's model")
        super().__init__(load_profile("ideal"), None, config, size_source, initial_size_m, initial_pos_enu_m)
