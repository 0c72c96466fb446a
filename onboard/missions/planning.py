"""Planning pieces the executor combines into segments: size schedules and the servo's
predicted response, the gap pass (size choice, timing, constant-speed line), braking.

Trajectories and size profiles follow onboard/control/trajectories (``sample(t_s)``, vectorised,
times relative to the segment start, ends held).
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from onboard.control.trajectories.minsnap import MinSnapTrajectory
from onboard.control.trajectories.segments import Goto, Hold, Sequence
from onboard.control.trajectories.smoothstep import smoothstep_integral
from onboard.control.trajectories.template import Trajectory, as_times
from onboard.interface.gaps import (  # noqa: F401 - re-exported for the executor
    GapChoice, GapGeometry, choose_gap_crossing, gap_geometry, gap_yaw_offset_rad,
)
from onboard.interface.limits import VehicleLimits
from onboard.interface.schemas import CrossGap
from onboard.servo.model import SERVO_MODEL

# Peak of the derivative of the degree-5 smoothstep: a velocity ramp v·s5(t/T) peaks at 1.875 v/T.
_VEL_RAMP_PEAK = 1.875


def _ramp_integral(u: np.ndarray) -> np.ndarray:
    """∫₀ᵘ s5 for any u >= 0 (s5 = 1 beyond u = 1)."""
    return smoothstep_integral(np.clip(u, 0.0, 1.0), 5) + np.maximum(u - 1.0, 0.0)


@dataclass(frozen=True)
class SizeRamp:
    """One size move: constant rate with smooth (degree-5) rate changes of ``smooth_s``."""

    start_s: float
    duration_s: float
    delta_m: float
    smooth_s: float

    def fraction(self, t: np.ndarray) -> np.ndarray:
        ta = self.smooth_s
        x = t - self.start_s
        return ta / (self.duration_s - ta) * (_ramp_integral(x / ta) - _ramp_integral((x - self.duration_s + ta) / ta))


class SizeSchedule:
    """L_ref(t) = size0 + Σ Δ_i f_i(t): smooth, rate-limited size moves."""

    def __init__(self, size0_m: float, ramps: tuple[SizeRamp, ...] = ()):
        self.size0_m = float(size0_m)
        self.ramps = tuple(ramps)

    def sample(self, t_s) -> np.ndarray:
        t = as_times(t_s)
        out = np.full(t.shape, self.size0_m)
        for r in self.ramps:
            out += r.delta_m * r.fraction(t)
        return out

    @property
    def end_size_m(self) -> float:
        return self.size0_m + sum(r.delta_m for r in self.ramps)

    @property
    def end_time_s(self) -> float:
        return max((r.start_s + r.duration_s for r in self.ramps), default=0.0)


class PassSize:
    """A gap crossing's size profile: the shrink to the pass size as planned; the expansion back
    starts at its planned time AND not before :meth:`release` (the vehicle's estimate has cleared
    the wall: a vehicle lagging its reference must not open the ring in the opening). Until
    released the pass size is held, over the whole horizon."""

    def __init__(self, size0_m: float, shrink: SizeRamp | None, expand: SizeRamp | None):
        self.size0_m = float(size0_m)
        self.shrink, self.expand = shrink, expand
        self.released_s: float | None = None if expand is not None else 0.0

    def release(self, t_s: float) -> None:
        if self.released_s is None:
            self.released_s = float(t_s)

    @property
    def expand_start_s(self) -> float:
        """When the expansion starts (inf: not yet released; -inf: there is none)."""
        if self.expand is None:
            return -math.inf
        return math.inf if self.released_s is None else max(self.expand.start_s, self.released_s)

    @property
    def end_time_s(self) -> float:
        """When the profile has reached its end size (inf: the expansion is not released yet)."""
        ends = [r.start_s + r.duration_s for r in (self.shrink,) if r is not None]
        if self.expand is not None:
            ends.append(self.expand_start_s + self.expand.duration_s)
        return max(ends, default=0.0)

    def sample(self, t_s) -> np.ndarray:
        t = as_times(t_s)
        out = np.full(t.shape, self.size0_m)
        if self.shrink is not None:
            out += self.shrink.delta_m * self.shrink.fraction(t)
        start = self.expand_start_s
        if self.expand is not None and math.isfinite(start):
            out += self.expand.delta_m * dataclasses.replace(self.expand, start_s=start).fraction(t)
        return out


class ShiftedSize:
    """A size profile continued from ``offset_s`` into it (the rest of an unfinished move)."""

    def __init__(self, profile, offset_s: float):
        self.profile, self.offset_s = profile, float(offset_s)

    def sample(self, t_s) -> np.ndarray:
        return self.profile.sample(as_times(t_s) + self.offset_s)


class PeriodicSizeMorph:
    """Constant morphing between ``size_a`` (at t = 0 and at the end) and ``size_b``:
    L(t) = a + (b − a)(1 − cos(2π t / P)) / 2 for t in [0, n P], then a."""

    def __init__(self, size_a_m: float, size_b_m: float, period_s: float, cycles: int):
        self.size_a_m, self.size_b_m = float(size_a_m), float(size_b_m)
        self.period_s, self.cycles = float(period_s), int(cycles)

    def sample(self, t_s) -> np.ndarray:
        t = np.clip(as_times(t_s), 0.0, self.period_s * self.cycles)
        return self.size_a_m + (self.size_b_m - self.size_a_m) * 0.5 * (1 - np.cos(2 * math.pi * t / self.period_s))


@dataclass(frozen=True)
class ServoPlanModel:
    """The planner's model of the size servo: first order (eq. 13) with the DS3230's rate limit
    (about 1.6 s from L to S). ``sigma_s`` and ``max_rate_m_s`` default to the one onboard
    source, onboard/servo/model.py; the service sets them from ``[control]`` (the same values the
    NMPC's prediction uses). ``max_rate_m_s`` may be ``inf`` (no rate limit)."""

    sigma_s: float = SERVO_MODEL.sigma_s
    max_rate_m_s: float = SERVO_MODEL.max_rate_m_s
    plan_rate_m_s: float = 0.065  # rate of planned L_ref moves (margin below max_rate)
    smooth_s: float = 0.3         # rate changes of a move

    def ramp(self, start_s: float, delta_m: float) -> SizeRamp:
        """A move of ``delta_m`` starting at ``start_s`` at the planning rate."""
        ta = max(min(self.smooth_s, abs(delta_m) / self.plan_rate_m_s), 0.05)
        return SizeRamp(start_s, abs(delta_m) / self.plan_rate_m_s + ta, delta_m, ta)

    def ramp_duration_s(self, delta_m: float) -> float:
        return self.ramp(0.0, delta_m).duration_s

    @property
    def mean_rate_m_s(self) -> float:
        """Average rate of a full S↔L move (for duration estimates)."""
        return 0.130 / self.ramp_duration_s(0.130)

    def predict(self, profile, size0_m: float, t_s: np.ndarray) -> np.ndarray:
        """Predicted measured size at the (increasing) times ``t_s`` following ``profile``."""
        t_s = np.asarray(t_s, dtype=float)
        ref = profile.sample(t_s)
        out = np.empty_like(ref)
        size = size0_m
        for k, r in enumerate(ref):
            dt = t_s[k] - t_s[k - 1] if k else 0.0
            rate = (r - size) / self.sigma_s
            rate = max(-self.max_rate_m_s, min(self.max_rate_m_s, rate))
            size += rate * dt
            out[k] = size
        return out

    def settle_after_ramp_s(self, delta_m: float, tol_m: float, dt_s: float = 0.005) -> float:
        """Time from the end of a ramp of ``delta_m`` until the size is within ``tol_m``."""
        ramp = self.ramp(0.0, delta_m)
        dur = ramp.duration_s
        sched = SizeSchedule(0.0, (ramp,))
        t = np.arange(0.0, dur + 20 * self.sigma_s, dt_s)
        err = np.abs(self.predict(sched, 0.0, t) - delta_m)
        inside = np.nonzero(err > tol_m)[0]
        last_out = t[inside[-1]] if inside.size else 0.0
        return max(last_out + dt_s - dur, 0.0)


def limits_from_model(model, limits: VehicleLimits, servo: ServoPlanModel) -> VehicleLimits:
    """The site's limits with the vehicle's facts taken from the model (sizes, mass, thrust,
    grabbing-area offset = 2 × rim width, morph rate)."""
    r = model.config.rotor
    return dataclasses.replace(
        limits, size_min_m=model.size_min_m, size_max_m=model.size_max_m,
        mass_kg=model.config.mass.total_kg, max_total_thrust_n=r.max_total_thrust_n,
        max_motor_thrust_n=r.thrust_max_n, grab_opening_offset_m=2 * model.rim_width_m,
        morph_rate_m_s=servo.mean_rate_m_s)


# ----------------------------------------------------------------------------- gap
# Geometry and the margin rule live in onboard/interface/gaps.py (the ground station's check
# uses them too, without the planner's dependencies).


@dataclass(frozen=True)
class GapTiming:
    accel_m: float       # distance to reach the crossing speed
    accel_s: float
    cruise_half_m: float  # constant speed within ±cruise_half_m of the plane
    peak_acc_m_s2: float


def gap_timing(step: CrossGap, cruise_half_m: float) -> GapTiming:
    d_a = step.approach_m - cruise_half_m
    v = step.speed_m_s
    if d_a <= 0.0:
        return GapTiming(d_a, 0.0, cruise_half_m, math.inf)
    t_a = 2.0 * d_a / v
    return GapTiming(d_a, t_a, cruise_half_m, _VEL_RAMP_PEAK * v / t_a)


@dataclass
class GapPlan:
    trajectory: Trajectory
    size: PassSize
    t_plane_s: float        # when the centre crosses the opening's plane
    t_ready_s: float        # size must be reached (within tolerance) by then
    t_commit_s: float       # last moment to brake before the wall if the servo lags
    pass_size_m: float
    ready_m: float          # the pass size is reached this far before the plane
    clear_m: float          # the vehicle is clear of the wall this far past the plane (expansion)


def plan_gap(step: CrossGap, start_enu_m, yaw_rad: float, size0_m: float, pass_size_m: float,
             servo: ServoPlanModel, *, ready_m: float, cruise_half_m: float, size_tol_m: float,
             transit_speed_m_s: float, a_max_m_s2: float, brake_a_m_s2: float, size_max_m: float,
             yaw_cross_rad: float | None = None, clear_m: float = 0.0) -> GapPlan:
    """Fly to the entry point, accelerate along the normal, cross at constant speed with the
    pass size reached ``max(ready_m, clear_m)`` before the plane, decelerate to rest
    ``approach_m`` after it; restore ``size0_m`` once the reference is as far past the plane (and,
    :class:`PassSize`, once the vehicle itself is ``clear_m`` past it: the gap program releases
    it). ``clear_m``: half the wall's thickness + the vehicle's half extent + the tracking margin
    (onboard/interface/gaps.py gap_clear_m)."""
    ready_m = max(ready_m, clear_m)
    geo = gap_geometry(step)
    n, v, c = np.asarray(geo.normal), step.speed_m_s, np.asarray(step.centre_enu_m, dtype=float)
    tm = gap_timing(step, cruise_half_m)
    entry, exit_ = c - step.approach_m * n, c + step.approach_m * n
    a_pt, b_pt = c - cruise_half_m * n, c + cruise_half_m * n
    # yaw_cross_rad: the yaw through the opening, reached on the way to the entry
    yc = yaw_rad if yaw_cross_rad is None else yaw_cross_rad
    yaw = [yc, yc]
    goto = Goto(start_enu_m, entry, v_max_m_s=transit_speed_m_s, a_max_m_s2=a_max_m_s2, yaw_start_rad=yaw_rad,
                yaw_goal_rad=yc)
    turn = abs((yc - yaw_rad + math.pi) % (2 * math.pi) - math.pi) > 1e-3
    t_goto = goto.duration_s if np.linalg.norm(entry - np.asarray(start_enu_m)) > 1e-3 or turn else 0.0
    yaw_rad = yc
    t_cruise = 2 * cruise_half_m / v
    t_ready_rel = tm.accel_s + (cruise_half_m - ready_m) / v  # from the start of the acceleration
    delta = pass_size_m - size0_m
    ramps = []
    wait = 0.0
    if abs(delta) > 1e-4:
        lead = servo.ramp_duration_s(delta) + servo.settle_after_ramp_s(delta, size_tol_m / 2)
        wait = max(0.0, lead - (t_goto + t_ready_rel))
        ramps.append(servo.ramp(t_goto + wait + t_ready_rel - lead, delta))
    t0 = t_goto + wait  # start of the acceleration
    parts: list[Trajectory] = []
    if t_goto > 0:
        parts.append(goto)
    if wait > 0:
        parts.append(Hold(entry, wait, yaw_rad))
    parts += [
        MinSnapTrajectory([entry, a_pt], yaw, end_vel_enu_m_s=v * n, segment_times_s=[tm.accel_s]),
        MinSnapTrajectory([a_pt, b_pt], yaw, start_vel_enu_m_s=v * n, end_vel_enu_m_s=v * n,
                          segment_times_s=[t_cruise]),
        MinSnapTrajectory([b_pt, exit_], yaw, start_vel_enu_m_s=v * n, segment_times_s=[tm.accel_s]),
    ]
    t_plane = t0 + tm.accel_s + cruise_half_m / v
    if abs(delta) > 1e-4:
        t_expand = t0 + tm.accel_s + (cruise_half_m + ready_m) / v
        ramps.append(servo.ramp(t_expand, -delta))
        t_end = t0 + 2 * tm.accel_s + t_cruise
        if ramps[-1].start_s + ramps[-1].duration_s > t_end:  # hover after the exit until expanded
            parts.append(Hold(exit_, ramps[-1].start_s + ramps[-1].duration_s - t_end, yaw_rad))
    # Commit: from here a brake at brake_a must stop the front edge before the plane.
    brake_m = v * v / brake_a_m_s2 * _VEL_RAMP_PEAK / 2 + 0.10
    commit_dist = brake_m + size_max_m / 2
    t_commit = t_plane - commit_dist / v
    shrink, expand = (ramps[0], ramps[1]) if ramps else (None, None)
    return GapPlan(Sequence(parts), PassSize(size0_m, shrink, expand), t_plane,
                   t0 + t_ready_rel, t_commit, pass_size_m, ready_m, clear_m)


def braking(pos_enu_m, vel_enu_m_s, yaw_rad: float, brake_a_m_s2: float) -> Trajectory:
    """A smooth stop from ``vel`` (deceleration peak ``brake_a``), or a hold when at rest."""
    p = np.asarray(pos_enu_m, dtype=float)
    v = np.asarray(vel_enu_m_s, dtype=float)
    speed = float(np.linalg.norm(v))
    if speed < 0.02:
        return Hold(p, 1.0, yaw_rad)
    t_b = max(_VEL_RAMP_PEAK * speed / brake_a_m_s2, 0.3)
    return MinSnapTrajectory([p, p + v * t_b / 2], [yaw_rad, yaw_rad], start_vel_enu_m_s=v,
                             segment_times_s=[t_b])
