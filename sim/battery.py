"""Battery and electrical power of the simulated vehicle: a 1300 mAh 6S LiPo with voltage sag.

Power drawn (W), from the rotor thrusts and the size:
- each rotor: momentum-theory induced power t^1.5 / sqrt(2 rho A), divided by the figure of merit
  and by the motor+ESC efficiency, times an inflow-blockage factor that grows as the ring closes
  (at S the closed gaps sit in the rotor inflow);
- the servo holding the springs compressed (zero at L, where the springs are relaxed);
- constant avionics (flight controller, Jetson, receivers).

Pack: open-circuit voltage from a per-cell LiPo curve vs state of charge, internal resistance:
the current solves P = (V_oc - I R) I. Endurance ends at the usable-capacity floor or when the
loaded cell voltage reaches the cutoff, whichever first.

Calibration: the efficiency and the blockage factor are set so that hover lasts 126.4 s at L and
113.7 s at S (the paper's measurements); tests/hil/test_sim_vehicle_battery.py measures it.
"""
from __future__ import annotations

import bisect
import math
from typing import Annotated

import msgspec
import numpy as np

Pos = Annotated[float, msgspec.Meta(gt=0)]
NonNeg = Annotated[float, msgspec.Meta(ge=0)]
Fraction = Annotated[float, msgspec.Meta(gt=0, le=1)]

# Resting LiPo cell voltage vs state of charge (typical curve).
OCV_SOC = (0.0, 0.05, 0.10, 0.20, 0.30, 0.40, 0.50, 0.60, 0.70, 0.80, 0.90, 1.00)
OCV_CELL_V = (3.27, 3.50, 3.61, 3.69, 3.73, 3.77, 3.81, 3.86, 3.92, 4.00, 4.08, 4.20)


class PowerConfig(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    air_density_kg_m3: Pos = 1.225
    rotor_radius_m: Pos = 0.0508             # GEMFAN 4023: 4.0 in diameter
    figure_of_merit: Fraction = 0.55
    drive_efficiency: Fraction = 0.6553      # motor x ESC, calibrated: 126.4 s hover at L
    inflow_blockage_at_s: NonNeg = 0.0916    # extra rotor power at S, calibrated: 113.7 s at S
    servo_hold_power_w_at_s: NonNeg = 12.0   # DS3230 holding the springs fully compressed
    avionics_power_w: NonNeg = 15.0          # Kakute H7, Jetson Xavier NX, receivers


class BatteryConfig(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    capacity_mah: Pos = 1300.0
    cells: Annotated[int, msgspec.Meta(ge=1, le=14)] = 6
    internal_resistance_ohm: NonNeg = 0.025  # whole pack (130C pack, 6 x ~4 mOhm + wiring)
    usable_fraction: Fraction = 0.80         # capacity planned for flight
    cutoff_cell_v: Pos = 3.30                # loaded cell voltage that ends the flight
    initial_soc: Fraction = 1.0
    power: PowerConfig = msgspec.field(default_factory=PowerConfig)


def ocv_cell_v(soc: float) -> float:
    """Linear in the table, clamped at its ends (scalar: called every physics step)."""
    if soc <= OCV_SOC[0]:
        return OCV_CELL_V[0]
    if soc >= OCV_SOC[-1]:
        return OCV_CELL_V[-1]
    k = bisect.bisect_right(OCV_SOC, soc)
    s0, s1, v0, v1 = OCV_SOC[k - 1], OCV_SOC[k], OCV_CELL_V[k - 1], OCV_CELL_V[k]
    return v0 + (v1 - v0) * (soc - s0) / (s1 - s0)


class PowerModel:
    """Electrical power (W) drawn by the vehicle for given rotor thrusts and size."""

    def __init__(self, config: PowerConfig, size_min_m: float, size_max_m: float):
        self.config = config
        self._size_min_m, self._size_max_m = size_min_m, size_max_m
        area = math.pi * config.rotor_radius_m ** 2
        self._induced_w_per_n15 = 1.0 / math.sqrt(2 * config.air_density_kg_m3 * area)

    def closure(self, size_m: float) -> float:
        """0 at L (springs relaxed), 1 at S (fully retracted)."""
        span = self._size_max_m - self._size_min_m
        return min(1.0, max(0.0, (self._size_max_m - size_m) / span))

    def power_w(self, thrusts_n, size_m: float, motors_on: bool = True) -> float:
        c = self.config
        s = self.closure(size_m)
        p = c.avionics_power_w + c.servo_hold_power_w_at_s * s
        if motors_on:
            induced = sum(max(0.0, float(t)) ** 1.5 for t in thrusts_n) * self._induced_w_per_n15
            p += induced * (1.0 + c.inflow_blockage_at_s * s) / (c.figure_of_merit * c.drive_efficiency)
        return p


class Battery:
    """State of charge, loaded voltage and current. Not thread-safe: the sim loop owns it."""

    def __init__(self, config: BatteryConfig, power: PowerModel):
        self.config = config
        self.power = power
        self._capacity_c = config.capacity_mah * 3.6
        self.soc = config.initial_soc
        self.current_a = 0.0
        self.voltage_v = config.cells * ocv_cell_v(self.soc)
        self.consumed_mah = 0.0
        self.energy_j = 0.0

    def step(self, dt_s: float, power_w: float) -> None:
        r = self.config.internal_resistance_ohm
        v_oc = self.config.cells * ocv_cell_v(self.soc)
        if r > 0:
            disc = v_oc * v_oc - 4 * r * power_w
            i = (v_oc - math.sqrt(disc)) / (2 * r) if disc > 0 else v_oc / (2 * r)
        else:
            i = power_w / v_oc
        self.current_a = i
        self.voltage_v = v_oc - i * r
        self.soc = max(0.0, self.soc - i * dt_s / self._capacity_c)
        self.consumed_mah += i * dt_s / 3.6
        self.energy_j += self.voltage_v * i * dt_s

    @property
    def remaining_fraction(self) -> float:
        """Of the usable capacity: 1 full, 0 at the floor (what BATTERY_STATUS reports)."""
        floor = 1.0 - self.config.usable_fraction
        return max(0.0, min(1.0, (self.soc - floor) / self.config.usable_fraction))

    @property
    def depleted(self) -> bool:
        return (self.remaining_fraction <= 0.0
                or self.voltage_v / self.config.cells <= self.config.cutoff_cell_v)


def hover_endurance_s(size_m: float, config: BatteryConfig | None = None, dt_s: float = 0.01,
                      max_s: float = 3600.0, payload_kg: float = 0.0, vehicle=None) -> float:
    """Simulated hover time at ``size_m`` (carrying ``payload_kg``) until the battery is depleted
    (faster than real time).

    Hover thrusts come from the true vehicle's own allocation (``vehicle``, default the sim's
    sim/truth_vehicle.toml: zero torque, weight-balancing thrust about its COG).
    """
    from sim.plant_types import GRAVITY_M_S2
    from sim.truth_vehicle import allocate, load_truth_vehicle

    config = config or BatteryConfig()
    v = vehicle if vehicle is not None else load_truth_vehicle()
    mass_kg = v.nominal_mass_properties(size_m)[0]
    thrusts = allocate(np.linalg.inv(v.allocation_matrix(size_m)), (mass_kg + payload_kg) * GRAVITY_M_S2,
                       np.zeros(3), 0.0, v.motor_thrust_full_scale_n)
    battery = Battery(config, PowerModel(config.power, v.size_min_m, v.size_max_m))
    power_w = battery.power.power_w(thrusts, size_m)
    t = 0.0
    while not battery.depleted and t < max_s:
        battery.step(dt_s, power_w)
        t += dt_s
    return t
