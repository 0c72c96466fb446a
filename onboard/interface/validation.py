"""Mission validation: pure functions used by the vehicle and by ``ringrotor-gs mission check``.

:func:`check_mission` walks the steps while tracking where the vehicle is (position, size,
airborne, payload), collects EVERY problem as a one-line reason and estimates the mission's
duration and battery use. An empty reason list means the mission may be flown.
"""
from __future__ import annotations

import math
import re
from dataclasses import dataclass, field, replace

import msgspec

from onboard.interface.catalogue import PayloadObject, default_catalogue
from onboard.interface.gaps import choose_gap_crossing, gap_clear_m, gap_half_extent_m
from onboard.interface.limits import Geofence, VehicleLimits
from onboard.interface.schemas import (
    MAX_MISSION_BYTES, Abort, CrossGap, Figure8, Goto, Grasp, Hold, Land, Mission, Morph, Release, Takeoff,
    Trajectory, Vec3, encode, step_name,
)

_MISSION_ID = re.compile(r"^[A-Za-z0-9_.:-]{1,64}$")
MAX_WAYPOINTS = 1000
MAX_LOOPS = 50


@dataclass(frozen=True)
class MissionContext:
    """The vehicle's state when the mission would start."""

    pos_enu_m: Vec3 = (0.0, 0.0, 0.0)
    size_m: float = 0.414
    battery_frac: float = 1.0
    airborne: bool = False
    payload_attached: bool = False
    payload_kg: float | None = 0.0  # None: attached, mass unknown


@dataclass(frozen=True)
class MissionEstimate:
    duration_s: float
    battery_frac_used: float
    step_durations_s: tuple[float, ...]


@dataclass
class _State:
    ctx: MissionContext
    duration_s: float = 0.0
    energy_frac: float = 0.0
    step_s: list[float] = field(default_factory=list)


def validate_mission(mission: Mission, limits: VehicleLimits = VehicleLimits(),
                     geofence: Geofence = Geofence(), context: MissionContext = MissionContext(),
                     catalogue: dict[str, PayloadObject] | None = None) -> list[str]:
    """Every reason the mission must be rejected; empty when it is acceptable."""
    return check_mission(mission, limits, geofence, context, catalogue)[0]


def check_mission(mission: Mission, limits: VehicleLimits = VehicleLimits(),
                  geofence: Geofence = Geofence(), context: MissionContext = MissionContext(),
                  catalogue: dict[str, PayloadObject] | None = None,
                  ) -> tuple[list[str], MissionEstimate]:
    """(reasons, estimate) for a mission started in ``context``."""
    chk = _Checker(limits, geofence, catalogue if catalogue is not None else default_catalogue())
    reasons = chk.run(mission, context)
    st = chk.state
    return reasons, MissionEstimate(st.duration_s, st.energy_frac, tuple(st.step_s))


def input_errors(mission: Mission, limits: VehicleLimits = VehicleLimits()) -> list[str]:
    """The reasons no vehicle state can fix: non-finite numbers, too many steps, too large a
    message. ``mission run`` refuses to send such a mission."""
    reasons = [f"not a finite number: {p}" for p in non_finite_paths(mission)]
    if len(mission.steps) > limits.max_steps:
        reasons.append(f"{len(mission.steps)} steps, more than {limits.max_steps}")
    size = len(encode(mission))
    if size > MAX_MISSION_BYTES:
        reasons.append(f"the mission encodes to {size} bytes, more than the {MAX_MISSION_BYTES}-"
                       f"byte limit of a mission message")
    return reasons


def non_finite_paths(obj, path: str = "") -> list[str]:
    """Paths of every NaN/inf number inside a schema message."""
    if isinstance(obj, msgspec.Struct):
        return [p for f in obj.__struct_fields__
                for p in non_finite_paths(getattr(obj, f), f"{path}.{f}" if path else f)]
    if isinstance(obj, (list, tuple)):
        return [p for i, v in enumerate(obj) for p in non_finite_paths(v, f"{path}[{i}]")]
    if isinstance(obj, float) and not math.isfinite(obj):
        return [f"{path} = {obj}"]
    return []


def _dist(a, b) -> float:
    return math.dist(a, b)


def figure8_length_m(length_m: float, width_m: float, n: int = 400) -> float:
    """Path length of one loop of x = L/2 sin(th), y = W/2 sin(2 th)."""
    pts = [(length_m / 2 * math.sin(t), width_m / 2 * math.sin(2 * t))
           for t in (2 * math.pi * k / n for k in range(n + 1))]
    return sum(math.dist(p, q) for p, q in zip(pts, pts[1:]))


class _Checker:
    def __init__(self, limits: VehicleLimits, geofence: Geofence, catalogue):
        self.lim, self.fence, self.catalogue = limits, geofence, catalogue
        self.reasons: list[str] = []
        self.state = _State(MissionContext())
        self._prefix = ""

    # -- helpers
    def bad(self, msg: str) -> None:
        self.reasons.append(f"{self._prefix}{msg}")

    def in_fence(self, what: str, p) -> None:
        if not self.fence.contains(p):
            self.bad(f"{what} {_fmt(p)} is outside the geofence "
                     f"{_fmt(self.fence.min_enu_m)}..{_fmt(self.fence.max_enu_m)}")

    def speed(self, what: str, v: float) -> None:
        if not 0.0 < v <= self.lim.max_speed_m_s:
            self.bad(f"{what} {v:g} m/s must be in (0, {self.lim.max_speed_m_s:g}]")

    def size(self, what: str, s: float) -> bool:
        lo, hi = self.lim.size_min_m, self.lim.size_max_m
        if not lo <= s <= hi:
            self.bad(f"{what} {s:g} m is outside [{lo:g}, {hi:g}] m")
            return False
        return True

    def airborne(self) -> None:
        if not self.state.ctx.airborne:
            self.bad("the vehicle is on the ground here: take off first")

    def no_payload_morph(self) -> None:
        if self.state.ctx.payload_attached:
            self.bad("the size cannot change while holding a payload (use release)")

    def advance(self, duration_s: float, moving: bool = True, **ctx_changes) -> None:
        st, ctx = self.state, self.state.ctx
        payload = ctx.payload_kg if ctx.payload_kg is not None else self.lim.max_payload_kg
        rate = (self.lim.motion_power_factor if moving else 1.0) / self.lim.hover_endurance_s(
            ctx.size_m, payload if ctx.payload_attached else 0.0)
        if ctx.airborne or ctx_changes.get("airborne"):
            st.energy_frac += duration_s * rate
        st.duration_s += duration_s
        st.step_s.append(duration_s)
        st.ctx = replace(ctx, **ctx_changes)

    def morph_s(self, target_m: float) -> float:
        return abs(target_m - self.state.ctx.size_m) / self.lim.morph_rate_m_s

    # -- walk
    def run(self, mission: Mission, context: MissionContext) -> list[str]:
        self.state = _State(context)
        if not _MISSION_ID.match(mission.mission_id):
            self.bad(f"mission_id {mission.mission_id!r}: use 1-64 letters, digits or _.:-")
        if not mission.steps:
            self.bad("the mission has no steps")
        if len(mission.steps) > self.lim.max_steps:
            self.bad(f"{len(mission.steps)} steps, more than {self.lim.max_steps}")
        size = len(encode(mission))
        if size > MAX_MISSION_BYTES:
            self.bad(f"the mission encodes to {size} bytes, more than the {MAX_MISSION_BYTES}-"
                     f"byte limit of a mission message")
        if any(isinstance(s, Abort) for s in mission.steps) and len(mission.steps) > 1:
            self.bad("abort must be a mission's only step")
        for i, step in enumerate(mission.steps):
            self._prefix = f"step {i} ({step_name(step)}): "
            bad_numbers = non_finite_paths(step)
            if bad_numbers:
                self.bad(f"not a finite number: {', '.join(bad_numbers)}")
                self.state.step_s.append(0.0)
                continue
            getattr(self, f"_{step_name(step)}")(step)
        self._prefix = ""
        usable = context.battery_frac - self.lim.battery_reserve_frac
        if self.state.energy_frac > usable:
            self.bad(f"the mission needs an estimated {100 * self.state.energy_frac:.0f} % of the "
                     f"battery ({self.state.duration_s:.0f} s) but only {100 * max(usable, 0):.0f} % "
                     f"is available above the {100 * self.lim.battery_reserve_frac:.0f} % reserve")
        return self.reasons

    # -- one method per primitive, named _<tag>
    def _takeoff(self, s: Takeoff) -> None:
        ctx = self.state.ctx
        if ctx.airborne:
            self.bad("already airborne")
        if s.altitude_m <= 0.0:
            self.bad(f"altitude_m {s.altitude_m:g} must be above the ground")
        target = (ctx.pos_enu_m[0], ctx.pos_enu_m[1], s.altitude_m)
        self.in_fence("takeoff point", target)
        dz = max(s.altitude_m - ctx.pos_enu_m[2], 0.0)
        self.advance(dz / self.lim.climb_speed_m_s + 2.0, airborne=True, pos_enu_m=target)

    def _land(self, s: Land) -> None:
        ctx = self.state.ctx
        self.airborne()
        if ctx.payload_attached:
            self.bad("landing while holding a payload: release it first")
        z = ctx.pos_enu_m[2]
        self.advance(z / self.lim.descent_speed_m_s + 2.0, moving=False, airborne=False,
                     pos_enu_m=(ctx.pos_enu_m[0], ctx.pos_enu_m[1], 0.0))

    def _hold(self, s: Hold) -> None:
        if not 0.0 <= s.duration_s <= self.lim.max_hold_s:
            self.bad(f"duration_s {s.duration_s:g} must be in [0, {self.lim.max_hold_s:g}]")
        self.advance(min(max(s.duration_s, 0.0), self.lim.max_hold_s), moving=False)

    def _goto(self, s: Goto) -> None:
        self.airborne()
        self.speed("speed_m_s", s.speed_m_s)
        self.in_fence("pos_enu_m", s.pos_enu_m)
        d = _dist(self.state.ctx.pos_enu_m, s.pos_enu_m)
        self.advance(d / _pos(s.speed_m_s) + 1.0, pos_enu_m=s.pos_enu_m)

    def _abort(self, s: Abort) -> None:
        self.advance(0.0, moving=False)

    def _morph(self, s: Morph) -> None:
        self.no_payload_morph()
        if self.size("size_m", s.size_m):
            self.advance(self.morph_s(s.size_m) + 0.5, moving=False, size_m=s.size_m)
        else:
            self.advance(0.0, moving=False)

    def _trajectory(self, s: Trajectory) -> None:
        self.airborne()
        self.speed("v_max_m_s", s.v_max_m_s)
        if not 1 <= len(s.waypoints_enu_m) <= MAX_WAYPOINTS:
            self.bad(f"{len(s.waypoints_enu_m)} waypoints: give 1 to {MAX_WAYPOINTS}")
        for k, w in enumerate(s.waypoints_enu_m):
            self.in_fence(f"waypoint {k}", w)
        pts = [self.state.ctx.pos_enu_m, *s.waypoints_enu_m]
        length = sum(_dist(a, b) for a, b in zip(pts, pts[1:]))
        self.advance(length / (0.8 * _pos(s.v_max_m_s)) + 1.0, pos_enu_m=pts[-1])

    def _figure8(self, s: Figure8) -> None:
        self.airborne()
        self.speed("v_max_m_s", s.v_max_m_s)
        if s.size_m is not None:
            self.size("size_m", s.size_m)
        if s.size_m is None or abs(s.size_m - self.state.ctx.size_m) > 1e-3:
            self.no_payload_morph()  # size_m None: morphs continuously
        if not 1 <= s.loops <= MAX_LOOPS:
            self.bad(f"loops {s.loops} must be in [1, {MAX_LOOPS}]")
        if s.length_m <= 0 or s.width_m <= 0:
            self.bad("length_m and width_m must be positive")
        c = s.centre_enu_m or self.state.ctx.pos_enu_m
        for sx in (-1, 1):
            for sy in (-1, 1):
                self.in_fence("figure-8 corner",
                              (c[0] + sx * s.length_m / 2, c[1] + sy * s.width_m / 2, c[2]))
        loop_m = figure8_length_m(abs(s.length_m), abs(s.width_m))
        t = (_dist(self.state.ctx.pos_enu_m, c) / self.lim.transit_speed_m_s
             + max(s.loops, 1) * loop_m / (0.7 * _pos(s.v_max_m_s)) + 2.0)
        self.advance(t, pos_enu_m=c, size_m=s.size_m if s.size_m is not None else self.state.ctx.size_m)

    def _cross_gap(self, s: CrossGap) -> None:
        self.airborne()
        self.speed("speed_m_s", s.speed_m_s)
        lim, ctx = self.lim, self.state.ctx
        n_norm = math.hypot(*s.normal_enu)
        if n_norm < 1e-6:
            self.bad("normal_enu must not be zero")
            self.advance(0.0)
            return
        if s.approach_m < 0.2:
            self.bad(f"approach_m {s.approach_m:g} must be at least 0.2 m")
        n = tuple(x / n_norm for x in s.normal_enu)
        vertical = abs(n[2]) > math.cos(math.radians(45))
        # The ring's footprint (props inside it) must clear the opening's horizontal extent(s) by
        # the tracking margin at the crossing speed (VehicleLimits.gap_*); its height the rest.
        across = min(s.width_m, s.height_m) if vertical else s.width_m
        pass_size = s.pass_size_m
        if ctx.payload_attached:
            if pass_size is not None and abs(pass_size - ctx.size_m) > 1e-3:
                self.bad("the size cannot change while holding a payload (use release)")
            pass_size = ctx.size_m
        elif pass_size is not None and not self.size("pass_size_m", pass_size):
            pass_size = None
        speed = s.speed_m_s
        if math.isfinite(s.speed_m_s) and s.speed_m_s > 0:
            choice = _gap_choice(s, lim, pass_size)
            if choice.reason is not None:
                self.bad(choice.reason)
            pass_size, speed = choice.pass_size_m, max(choice.speed_m_s, lim.gap_min_speed_m_s)
        elif pass_size is None:
            pass_size = lim.size_min_m
        if not (math.isfinite(s.wall_thickness_m) and s.wall_thickness_m > 0):
            self.bad(f"wall_thickness_m {s.wall_thickness_m:g} must be a positive number of metres")
        elif math.isfinite(speed) and speed > 0 and pass_size is not None and math.isfinite(pass_size):
            clear = gap_clear_m(s, lim, pass_size, speed)
            if s.approach_m < clear:
                self.bad(f"approach_m {s.approach_m:g} m ends the crossing before the vehicle is clear of the "
                         f"{s.wall_thickness_m:g} m wall (needs {clear:.2f} m: half the wall, the vehicle's half "
                         f"extent {gap_half_extent_m(lim, pass_size):.3f} m and the "
                         f"{lim.gap_margin_per_side_m(speed) * 1000:.0f} mm margin)")
        entry = tuple(p - s.approach_m * k for p, k in zip(s.centre_enu_m, n))
        exit_ = tuple(p + s.approach_m * k for p, k in zip(s.centre_enu_m, n))
        self.in_fence("gap entry point", entry)
        self.in_fence("gap exit point", exit_)
        d = _dist(ctx.pos_enu_m, entry) + 2 * s.approach_m
        t = max(d / _pos(speed) + 1.0, self.morph_s(pass_size) * 2)
        self.advance(t, pos_enu_m=exit_)

    def _resolve_object(self, s: Grasp) -> tuple[Vec3 | None, float | None]:
        """(dimensions, mass or None when unknown) of the object, or reasons."""
        if s.object_id is not None:
            if any(v is not None for v in (s.dimensions_m, s.mass_kg, s.inertia_kg_m2)):
                self.bad("give either object_id or the object's dimensions_m/mass_kg/inertia_kg_m2")
            obj = self.catalogue.get(s.object_id)
            if obj is None:
                self.bad(f"unknown object_id {s.object_id!r} (catalogue: "
                         f"{', '.join(sorted(self.catalogue))})")
                return None, None
            return obj.dimensions_m, obj.mass_kg
        if s.dimensions_m is None:
            self.bad("give object_id, or dimensions_m (+ mass_kg and inertia_kg_m2 when known)")
            return None, None
        if min(s.dimensions_m) <= 0:
            self.bad("dimensions_m must be positive")
        if (s.mass_kg is None) != (s.inertia_kg_m2 is None):
            self.bad("give mass_kg and inertia_kg_m2 together (or neither, for an unknown mass)")
        if s.mass_kg is not None and s.mass_kg <= 0:
            self.bad(f"mass_kg {s.mass_kg:g} must be positive")
        if s.inertia_kg_m2 is not None and min(s.inertia_kg_m2) <= 0:
            self.bad("inertia_kg_m2 must be positive")
        return s.dimensions_m, s.mass_kg

    def _grasp(self, s: Grasp) -> None:
        lim, ctx = self.lim, self.state.ctx
        self.airborne()
        if ctx.payload_attached:
            self.bad("already holding a payload")
        dims, mass = self._resolve_object(s)
        grip_size = ctx.size_m
        if dims is not None:
            if mass is not None and mass > lim.max_payload_kg:
                self.bad(f"payload {mass:g} kg exceeds the {lim.max_payload_kg:.3f} kg that keeps "
                         f"thrust-to-weight >= {lim.min_thrust_to_weight:g} "
                         f"({lim.max_total_thrust_n:g} N for {lim.mass_kg:g} kg + payload)")
            wide = max(dims[0], dims[1])
            open_l, open_s = lim.grab_opening_m(lim.size_max_m), lim.grab_opening_m(lim.size_min_m)
            if wide + lim.gap_clearance_m > open_l:
                self.bad(f"object {wide:g} m wide does not fit the {open_l:g} m grabbing area at L "
                         f"size with {lim.gap_clearance_m:g} m clearance")
            elif wide < open_s:
                self.bad(f"object {wide:g} m wide is narrower than the {open_s:g} m grabbing area "
                         f"at S size: it cannot be held")
            grip_size = min(max(wide + lim.grab_opening_offset_m, lim.size_min_m), lim.size_max_m)
            below = (s.object_pos_enu_m[0], s.object_pos_enu_m[1],
                     s.object_pos_enu_m[2] - dims[2] / 2 - lim.height_m)
            self.in_fence("approach point below the object", below)
        self.in_fence("object_pos_enu_m", s.object_pos_enu_m)
        t = _dist(ctx.pos_enu_m, s.object_pos_enu_m) / lim.transit_speed_m_s + 6.0
        self.advance(t + self.morph_s(grip_size), pos_enu_m=s.object_pos_enu_m, size_m=grip_size,
                     payload_attached=True, payload_kg=mass)

    def _release(self, s: Release) -> None:
        ctx = self.state.ctx
        self.airborne()
        if not ctx.payload_attached:
            self.bad("nothing to release: no payload is held")
        self.in_fence("pos_enu_m", s.pos_enu_m)
        t = _dist(ctx.pos_enu_m, s.pos_enu_m) / self.lim.transit_speed_m_s + 3.0
        self.advance(t + self.morph_s(self.lim.size_max_m), pos_enu_m=s.pos_enu_m,
                     size_m=self.lim.size_max_m, payload_attached=False, payload_kg=0.0)


def _pos(v: float) -> float:
    """A positive divisor even for an invalid speed (already reported)."""
    return v if v > 0 else 1.0


def _fmt(p) -> str:
    return "(" + ", ".join(f"{x:g}" for x in p) + ")"


def _gap_choice(step: CrossGap, lim: VehicleLimits, pass_size_m: float | None):
    """The planner's own choice (onboard/interface/gaps.py), with the size the mission fixes."""
    return choose_gap_crossing(msgspec.structs.replace(step, pass_size_m=pass_size_m), lim)
