"""Gap crossings: the opening's geometry and the choice of pass size and speed from the
expected tracking error (VehicleLimits.gap_*). Shared by the planner (onboard/missions) and
mission validation (the ground station's check): numpy-free, no planner dependencies."""
from __future__ import annotations

import math
from dataclasses import dataclass

from onboard.interface.limits import VehicleLimits
from onboard.interface.schemas import CrossGap


@dataclass(frozen=True)
class GapGeometry:
    normal: tuple[float, float, float]   # unit crossing direction
    vertical: bool       # a frame lying flat, crossed up or down
    across_m: float      # the opening's extent the ring's footprint must clear


def gap_geometry(step: CrossGap) -> GapGeometry:
    norm = math.hypot(*step.normal_enu)
    n = tuple(float(x) / norm for x in step.normal_enu)
    vertical = abs(n[2]) > math.cos(math.radians(45))
    across = min(step.width_m, step.height_m) if vertical else step.width_m
    return GapGeometry(n, vertical, float(across))


def gap_yaw_offset_rad(step: CrossGap, yaw_rad: float) -> float:
    """The ring's yaw from the opening's axes, folded into [-45°, 45°] (the square's symmetry):
    a slot's axes are its normal and the horizontal across it; a flat frame's are x and y."""
    geo = gap_geometry(step)
    ref = 0.0 if geo.vertical else math.atan2(geo.normal[1], geo.normal[0])
    return (yaw_rad - ref + math.pi / 4) % (math.pi / 2) - math.pi / 4


def gap_half_extent_m(limits: VehicleLimits, size_m: float, yaw_offset_rad: float = 0.0) -> float:
    """How far the vehicle (rim and props, at ``size_m``) reaches from its centre along ANY axis
    through the opening at any tilt: half the diagonal of its cross-section, the footprint (with
    the yaw error, VehicleLimits.gap_footprint_m) by its height. Level and square to the axis it
    is half the footprint; pitched, a corner of the rim leads."""
    return math.hypot(limits.gap_footprint_m(size_m, yaw_offset_rad) / 2, limits.height_m / 2)


def gap_clear_m(step: CrossGap, limits: VehicleLimits, size_m: float, speed_m_s: float,
                yaw_offset_rad: float = 0.0) -> float:
    """Distance from the opening's plane (along the normal) at which the vehicle's centre has the
    whole vehicle clear of the wall: half the wall's thickness + the vehicle's half extent + the
    per-side margin at the crossing speed. Before the plane: the pass size must be reached there
    (the near face); past it: the ring may start to expand (the far face)."""
    return (step.wall_thickness_m / 2 + gap_half_extent_m(limits, size_m, yaw_offset_rad)
            + limits.gap_margin_per_side_m(speed_m_s))


@dataclass(frozen=True)
class GapChoice:
    """Pass size and crossing speed chosen from the expected tracking error (VehicleLimits)."""

    pass_size_m: float
    speed_m_s: float            # <= the step's speed_m_s
    reason: str | None = None   # why the crossing cannot be flown (numbers named); None: it can


def choose_gap_crossing(step: CrossGap, limits: VehicleLimits, yaw_offset_rad: float = 0.0,
                        holding_size_m: float | None = None) -> GapChoice:
    """The size through the opening (the held size with a payload, the step's, or the largest that
    clears it at the step's speed, at least S) and the fastest speed up to the step's at which it
    clears the opening by ``gap_clearance_m / 2 + k sigma(v)`` per side; a reason when even
    ``gap_min_speed_m_s`` does not clear it. A horizontal slot's height is checked alike."""
    geo = gap_geometry(step)
    across, v = geo.across_m, step.speed_m_s
    if holding_size_m is not None:
        size = holding_size_m
    elif step.pass_size_m is not None:
        size = step.pass_size_m
    else:
        fit = math.floor(limits.gap_max_pass_size_m(across, v, yaw_offset_rad) * 1000 + 1e-6) / 1000
        size = min(limits.size_max_m, max(limits.size_min_m, fit))
    speed = min(v, limits.gap_max_speed_m_s(across, size, yaw_offset_rad))
    what = "opening"
    if not geo.vertical:   # the slot's height against the vehicle's
        free = (step.height_m - limits.height_m) / 2 - limits.gap_clearance_m / 2
        v_h = (free / limits.gap_margin_k_sigma - limits.gap_lateral_sigma_m) / max(limits.gap_lateral_sigma_per_m_s, 1e-12)
        if v_h < speed:
            speed, what = v_h, "opening (height)"
    if speed < limits.gap_min_speed_m_s:
        if what == "opening":
            lead = (f"pass_size_m {size:g} m does not fit the {across:g} m opening with the margins"
                    if step.pass_size_m is not None and holding_size_m is None else
                    f"the {across:g} m opening is narrower than S size {limits.size_min_m:g} m with the margins"
                    if holding_size_m is None else f"the held size {size:g} m does not fit the {across:g} m opening")
            reason = f"{lead}: {limits.gap_shortfall(across, size, v, yaw_offset_rad)}"
        else:
            reason = (f"the {step.height_m:g} m high opening leaves {(step.height_m - limits.height_m) / 2 * 1000:.0f} mm "
                      f"above and below the {limits.height_m:g} m high vehicle; at {v:g} m/s it needs "
                      f"{limits.gap_margin_per_side_m(v) * 1000:.0f} mm ({limits.gap_clearance_m / 2 * 1000:.0f} mm + "
                      f"{limits.gap_margin_k_sigma:g} sigma tracking): no speed >= {limits.gap_min_speed_m_s:g} m/s clears it")
        return GapChoice(size, max(speed, 0.0), reason)
    return GapChoice(size, math.floor(speed * 100 + 1e-6) / 100 if speed < v else v)
