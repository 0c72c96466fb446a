"""Step programs that move the vehicle or its size: take-off, land, hold, goto, abort, morph,
trajectory, figure-8."""
from __future__ import annotations

import math

import numpy as np

from onboard.control.trajectories.figure8 import Figure8 as Figure8Path
from onboard.control.trajectories.minsnap import MinSnapTrajectory
from onboard.control.trajectories.size_profiles import ConstantSize
from onboard.interface.schemas import Abort, Figure8, Goto, Hold, Land, Morph, Takeoff
from onboard.interface.schemas import Trajectory as TrajectoryStep
from onboard.missions.context import ProgramContext, Segment
from onboard.missions.planning import PeriodicSizeMorph
from onboard.missions.programs import program


@program(Takeoff)
def takeoff(ctx: ProgramContext, s: Takeoff):
    a = ctx.anchor
    goal = np.array([a.pos_enu_m[0], a.pos_enu_m[1], s.altitude_m])
    a.grounded = False
    yield ctx.move("takeoff", goal, ctx.limits.climb_speed_m_s)
    return {"altitude_m": s.altitude_m}


@program(Land)
def land(ctx: ProgramContext, s: Land):
    a = ctx.anchor
    goal = np.array([a.pos_enu_m[0], a.pos_enu_m[1], ctx.cfg.ground_z_m - ctx.cfg.land_below_m])
    since: list[float] = []

    def landed(seg, snap, t_rel):
        if not snap.on_ground:
            since.clear()
            return False
        since.append(snap.t_s)
        return snap.t_s - since[0] >= ctx.cfg.land_settle_s

    seg = ctx.move("land", goal, ctx.limits.descent_speed_m_s)
    seg.done = landed
    # a vehicle behind its descent is not pulled down ever faster onto the ground
    seg.pause = ctx.lag_pause(ctx.cfg.land_max_lag_m, ctx.cfg.overtime_s)
    yield seg
    ctx.anchor.grounded = True
    snap = ctx.snap
    ctx.anchor.pos_enu_m = np.asarray(snap.pos_enu_m, float).copy()
    return {"pos_enu_m": [round(float(x), 3) for x in snap.pos_enu_m], "paused_s": seg.data.get("paused_s", 0.0)}


@program(Hold)
def hold(ctx: ProgramContext, s: Hold):
    yield ctx.hover("hold", ConstantSize(ctx.anchor.size_m),
                      lambda seg, snap, t: t >= s.duration_s, s.duration_s)
    return {}


@program(Goto)
def goto(ctx: ProgramContext, s: Goto):
    yield ctx.move("goto", np.asarray(s.pos_enu_m, float), s.speed_m_s)
    return {}


@program(Abort)
def abort(ctx: ProgramContext, s: Abort):  # handled at submission; a no-op if it ever runs
    return {}
    yield  # pragma: no cover


@program(Morph)
def morph(ctx: ProgramContext, s: Morph):
    sched = ctx.size_move(s.size_m)
    yield ctx.hover("morph", sched, ctx.size_reached(s.size_m), sched.end_time_s,
                      overtime_s=3.0)
    return {"size_m": s.size_m, "measured_size_m": round(float(ctx.snap.size_m), 4)}


@program(TrajectoryStep)
def trajectory(ctx: ProgramContext, s: TrajectoryStep):
    a = ctx.anchor
    pts = [a.pos_enu_m, *[np.asarray(w, float) for w in s.waypoints_enu_m]]
    pts = [p for i, p in enumerate(pts) if i == 0 or np.linalg.norm(p - pts[i - 1]) > 1e-3]
    if len(pts) < 2:
        return {}
    path = MinSnapTrajectory(pts, [a.yaw_rad] * len(pts), v_max_m_s=s.v_max_m_s,
                             a_max_m_s2=ctx.cfg.a_max_m_s2)
    yield Segment("trajectory", path, ConstantSize(a.size_m), done=ctx.at_end(),
                  duration_s=path.duration_s)
    return {"waypoints": len(pts) - 1}


@program(Figure8)
def figure8(ctx: ProgramContext, s: Figure8):
    a = ctx.anchor
    centre = np.asarray(s.centre_enu_m if s.centre_enu_m is not None else a.pos_enu_m, float)
    if s.size_m is not None:
        sched = ctx.size_move(s.size_m)
        if sched.ramps:
            yield ctx.hover("morph", sched, ctx.size_reached(s.size_m), sched.end_time_s,
                              overtime_s=3.0)
    if np.linalg.norm(centre - a.pos_enu_m) > 1e-3:
        yield ctx.move("figure8 transit", centre, ctx.limits.transit_speed_m_s)
    a = ctx.anchor
    omega = s.v_max_m_s / math.hypot(s.length_m / 2, s.width_m)
    ramp = min(3.0, 0.9 * math.pi / omega)
    path = Figure8Path(v_max_m_s=s.v_max_m_s, length_m=s.length_m, width_m=s.width_m,
                       centre_xy_m=centre[:2], height_m=centre[2], yaw_rad=a.yaw_rad,
                       loops=s.loops, ramp_s=ramp)
    if s.size_m is None:
        lo, hi = ctx.model.size_min_m, ctx.model.size_max_m
        other = lo if a.size_m - lo > hi - a.size_m else hi
        cycles = max(1, round(path.duration_s / ctx.cfg.figure8_morph_period_s))
        period = path.duration_s / cycles
        min_period = math.pi * abs(other - a.size_m) / ctx.cfg.servo.plan_rate_m_s
        if period < min_period:
            cycles = max(1, int(path.duration_s / min_period))
            period = path.duration_s / cycles
        size = PeriodicSizeMorph(a.size_m, other, period, cycles)
    else:
        size = ConstantSize(a.size_m)
    yield Segment("figure8", path, size, done=ctx.at_end(0.2), duration_s=path.duration_s)
    return {"v_max_m_s": s.v_max_m_s, "loops": s.loops, "morphing": s.size_m is None}
