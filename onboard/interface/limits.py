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
    # Gap margins from measured tracking (docs/missions.md, "Gap margins"). At a crossing at speed
    # v the lateral (and vertical) tracking error is sigma(v) = gap_lateral_sigma_m +
    # gap_lateral_sigma_per_m_s * v (1 sigma, RMS incl. bias), the yaw error gap_yaw_sigma_rad.
    # Measured with `ringrotor-sim bench gap --seeds 10 --json` ("lateral_error", "fit"): realistic
    # profile, NMPC, 10 seeds: sigma 1.17 mm at 1.0 m/s (slot), 1.43 mm at 0.4 m/s (hole), yaw error
    # at most 0.020 rad (docs/missions.md). Per side a crossing needs gap_clearance_m / 2 +
    # k sigma(v) (k = gap_margin_k_sigma) beside the footprint size * (cos a + sin a), a = the
    # yaw offset from the opening's axes + k sigma_yaw. Slower than gap_min_speed_m_s: rejected.
    gap_lateral_sigma_m: float = 0.0015
    gap_lateral_sigma_per_m_s: float = 0.0005
    gap_yaw_sigma_rad: float = 0.007       # 3 sigma >= the largest yaw error measured (0.020 rad)
    gap_margin_k_sigma: float = 3.0
    gap_min_speed_m_s: float = 0.2

    def gap_tracking_margin_m(self, speed_m_s: float) -> float:
        """k sigma of the lateral tracking error at a crossing speed."""
        return self.gap_margin_k_sigma * (self.gap_lateral_sigma_m + self.gap_lateral_sigma_per_m_s * abs(speed_m_s))

    def gap_margin_per_side_m(self, speed_m_s: float) -> float:
        return self.gap_clearance_m / 2 + self.gap_tracking_margin_m(speed_m_s)

    def gap_footprint_m(self, size_m: float, yaw_offset_rad: float = 0.0) -> float:
        """Extent of the square ring (props inside it) across an opening's axis at a yaw offset
        from it, with the yaw error (k sigma) added."""
        a = min(abs(yaw_offset_rad) + self.gap_margin_k_sigma * self.gap_yaw_sigma_rad, math.pi / 4)
        return size_m * (math.cos(a) + math.sin(a))

    def gap_max_pass_size_m(self, across_m: float, speed_m_s: float, yaw_offset_rad: float = 0.0) -> float:
        """The largest size that clears an opening ``across_m`` wide at a speed (may be < S)."""
        return (across_m - 2 * self.gap_margin_per_side_m(speed_m_s)) / self.gap_footprint_m(1.0, yaw_offset_rad)

    def gap_max_speed_m_s(self, across_m: float, size_m: float, yaw_offset_rad: float = 0.0) -> float:
        """The fastest crossing at which ``size_m`` clears the opening (-inf: not even at rest)."""
        free = (across_m - self.gap_footprint_m(size_m, yaw_offset_rad)) / 2 - self.gap_clearance_m / 2
        free = free / self.gap_margin_k_sigma - self.gap_lateral_sigma_m
        if free < 0:
            return -math.inf
        return math.inf if self.gap_lateral_sigma_per_m_s <= 0 else free / self.gap_lateral_sigma_per_m_s

    def gap_shortfall(self, across_m: float, size_m: float, speed_m_s: float,
                      yaw_offset_rad: float = 0.0, what: str = "opening") -> str | None:
        """Why ``size_m`` at ``speed_m_s`` does not clear the opening, naming the numbers; None if it does."""
        foot = self.gap_footprint_m(size_m, yaw_offset_rad)
        side = (across_m - foot) / 2
        need = self.gap_margin_per_side_m(speed_m_s)
        if side >= need - 1e-9:
            return None
        k = self.gap_margin_k_sigma
        yaw = math.degrees(abs(yaw_offset_rad) + k * self.gap_yaw_sigma_rad)
        v_max = self.gap_max_speed_m_s(across_m, size_m, yaw_offset_rad)
        hint = (f"cross at <= {math.floor(v_max * 20) / 20:.2f} m/s" if v_max >= self.gap_min_speed_m_s
                else f"no speed >= {self.gap_min_speed_m_s:g} m/s clears it")
        return (f"size {size_m:.3f} m (footprint {foot:.3f} m at yaw offset {yaw:.1f}° incl. {k:g} sigma) "
                f"leaves {side * 1000:.0f} mm per side of the {across_m:g} m {what}; at {speed_m_s:g} m/s it "
                f"needs {self.gap_clearance_m / 2 * 1000:.0f} mm + {k:g} sigma tracking "
                f"{self.gap_tracking_margin_m(speed_m_s) * 1000:.0f} mm = {need * 1000:.0f} mm: {hint}")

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
