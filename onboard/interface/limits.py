"""Limits that mission validation checks against: the vehicle's (``VehicleLimits``) and the
flying site's (``Geofence``). Defaults come from REFERENCE.md; placeholders are marked."""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any, TypeVar

from onboard.errors import ConfigError

GRAVITY_M_S2 = 9.81


@dataclass(frozen=True)
class VehicleLimits:
    size_min_m: float = 0.284  # S size
    size_max_m: float = 0.414  # L size
    mass_kg: float = 1.665  # Table I
    max_total_thrust_n: float = 25.97
    max_motor_thrust_n: float = 6.5  # per-motor limit used by the controller
    min_thrust_to_weight: float = 1.3  # with the payload
    hover_endurance_l_s: float = 126.39  # full battery, hovering at L size
    hover_endurance_s_s: float = 113.69  # full battery, hovering at S size
    battery_reserve_frac: float = 0.20  # never planned into
    motion_power_factor: float = 1.15  # power while manoeuvring / power in hover
    gap_clearance_m: float = 0.03  # total (both sides) between the ring and an opening
    height_m: float = 0.10  # vertical extent of the vehicle (placeholder)
    grab_opening_offset_m: float = 0.12  # size minus the side of the central free square: 2 x rim width (docs/model.md)
    max_speed_m_s: float = 3.0
    climb_speed_m_s: float = 0.5
    descent_speed_m_s: float = 0.3
    transit_speed_m_s: float = 1.0  # for grasp/release approaches
    morph_rate_m_s: float = 0.05  # size change rate of the servo (placeholder)
    max_steps: int = 200
    max_hold_s: float = 600.0

    @property
    def max_payload_kg(self) -> float:
        """Largest payload keeping thrust-to-weight ≥ min_thrust_to_weight (0.371 kg by default)."""
        return self.max_total_thrust_n / (self.min_thrust_to_weight * GRAVITY_M_S2) - self.mass_kg

    def hover_endurance_s(self, size_m: float, payload_kg: float = 0.0) -> float:
        """Full-battery hover time at a size, linear between S and L, hover power ∝ mass^1.5."""
        span = self.size_max_m - self.size_min_m
        f = min(max((size_m - self.size_min_m) / span, 0.0), 1.0) if span > 0 else 1.0
        base = self.hover_endurance_s_s + f * (self.hover_endurance_l_s - self.hover_endurance_s_s)
        return base / ((self.mass_kg + payload_kg) / self.mass_kg) ** 1.5

    def grab_opening_m(self, size_m: float) -> float:
        """Side of the central free square at a size."""
        return size_m - self.grab_opening_offset_m


@dataclass(frozen=True)
class Geofence:
    """An axis-aligned box in the ENU world frame (the ground is z = 0)."""

    min_enu_m: tuple[float, float, float] = (-5.0, -5.0, 0.0)
    max_enu_m: tuple[float, float, float] = (5.0, 5.0, 3.0)

    def contains(self, p_enu_m) -> bool:
        return all(lo <= x <= hi for lo, x, hi in zip(self.min_enu_m, p_enu_m, self.max_enu_m))


T = TypeVar("T")


def from_table(cls: type[T], table: dict[str, Any] | None, where: str) -> T:
    """Build a frozen dataclass from a TOML table; unknown keys, wrong types and non-finite
    numbers raise :class:`ConfigError` naming the field."""
    table = dict(table or {})
    fields = {f.name: f for f in dataclasses.fields(cls)}
    unknown = sorted(set(table) - set(fields))
    if unknown:
        raise ConfigError(f"{where}: unknown field(s) {', '.join(unknown)}")
    values = {}
    for name, value in table.items():
        default = getattr(cls(), name)
        values[name] = _coerce(value, default, f"{where}.{name}")
    obj = cls(**values)
    if isinstance(obj, Geofence) and not all(a < b for a, b in zip(obj.min_enu_m, obj.max_enu_m)):
        raise ConfigError(f"{where}: min_enu_m must be below max_enu_m on every axis")
    return obj


def _coerce(value: Any, default: Any, where: str) -> Any:
    if isinstance(default, tuple):
        if not isinstance(value, (list, tuple)) or len(value) != len(default):
            raise ConfigError(f"{where}: expected a list of {len(default)} numbers")
        return tuple(_coerce(v, d, f"{where}[{i}]") for i, (v, d) in enumerate(zip(value, default)))
    if isinstance(default, bool) or isinstance(value, bool):
        raise ConfigError(f"{where}: expected a number")
    if isinstance(default, int):
        if not isinstance(value, int):
            raise ConfigError(f"{where}: expected an integer")
        return value
    if not isinstance(value, (int, float)) or not math.isfinite(value):
        raise ConfigError(f"{where}: expected a finite number, got {value!r}")
    return float(value)
