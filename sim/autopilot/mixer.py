"""PX4 ≤ 1.13 mixing of SET_ACTUATOR_CONTROL_TARGET group 0 (actuator_controls_0).

Group 0 is roll, pitch, yaw (FRD torques, normalised to [-1, 1]) and thrust ([0, 1]); the
airframe's multirotor mixer turns them into motor outputs: out_i = thrust + Σ scale_ij · axis_j,
clipped to [0, 1], the scales from the rotor geometry normalised so that the largest is 1 (as
PX4's generated quad mixers). The airframe mixer of the simulated vehicle comes from its own
rotor layout (the sim's vehicle description, sim/truth_vehicle.toml: its allocation at the
largest size, as PX4's CA_ROTOR* geometry).

With a pass-through mixer loaded (``--mixer passthrough``; docs/operations.md gives the PX4
mixer file) output i is control i: the four controls are per-motor commands, what the onboard
service's "motors" offboard mode sends.
"""
from __future__ import annotations

import numpy as np

from sim.truth_vehicle import TruthVehicle


class AirframeMixer:
    def __init__(self, vehicle: TruthVehicle):
        inv = np.linalg.inv(vehicle.allocation_matrix(vehicle.size_max_m))   # [T, τx, τy, τz] (FLU) → thrusts
        cols = []
        for axis, sign in ((1, 1.0), (2, -1.0), (3, -1.0)):          # roll, pitch, yaw: FRD → FLU
            c = sign * inv[:, axis]
            cols.append(c / np.max(np.abs(c)))
        self.scales = np.column_stack(cols)                           # (4, 3)

    def mix(self, controls) -> np.ndarray:
        """controls[0:4] = roll, pitch, yaw, thrust → four motor outputs in [0, 1]."""
        c = np.asarray(controls[:4], dtype=float)
        return np.clip(c[3] + self.scales @ np.clip(c[:3], -1.0, 1.0), 0.0, 1.0)
