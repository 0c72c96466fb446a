"""The gap crossing: the pass size, the constant-speed line through the opening, the check at
the commit point that the servo follows the plan (else brake before the wall), and the release
of the expansion once the vehicle itself has cleared the wall."""
from __future__ import annotations

import logging
import math

import msgspec
import numpy as np

from onboard.interface.gaps import gap_clear_m
from onboard.interface.schemas import CrossGap
from onboard.missions.context import MissionFailed, ProgramContext, Segment
from onboard.missions.planning import choose_gap_crossing, gap_geometry, gap_yaw_offset_rad, plan_gap
from onboard.missions.programs import program

log = logging.getLogger(__name__)


@program(CrossGap)
def cross_gap(ctx: ProgramContext, s: CrossGap):
    a, cfg = ctx.anchor, ctx.cfg
    holding = ctx.payload_contact_m if ctx.payload is not None else None
    # The ring turns to the opening's axes on the way to the entry (a square: at most 45°); the
    # margins then hold the yaw error only. Pass size and speed come from the expected tracking
    # error at the crossing speed (VehicleLimits.gap_*, onboard/interface/gaps.py).
    yaw_cross = a.yaw_rad - gap_yaw_offset_rad(s, a.yaw_rad)
    choice = choose_gap_crossing(s, ctx.limits, 0.0, holding)
    if choice.reason is not None:
        raise MissionFailed(f"cross_gap: {choice.reason}")
    pass_size = choice.pass_size_m
    if choice.speed_m_s < s.speed_m_s:
        log.info("cross_gap: %.2f m/s instead of %.2f m/s: the tracking margin at that speed",
                 choice.speed_m_s, s.speed_m_s)
        s = msgspec.structs.replace(s, speed_m_s=choice.speed_m_s)
    # Aim a tolerance below the pass size so the measured size is <= it at the ready point;
    # holding a payload the size stays (L_ref keeps squeezing below the contact size).
    aim = max(pass_size - cfg.size_tol_m, ctx.model.size_min_m) if holding is None else a.size_m
    # The whole vehicle (rim, props, at any tilt) is clear of the wall this far from the plane.
    clear = gap_clear_m(s, ctx.limits, max(pass_size, aim), s.speed_m_s)
    plan = plan_gap(s, a.pos_enu_m, a.yaw_rad, a.size_m, aim, cfg.servo, ready_m=cfg.gap_ready_m,
                    cruise_half_m=cfg.gap_cruise_half_m, size_tol_m=cfg.size_tol_m,
                    transit_speed_m_s=ctx.limits.transit_speed_m_s, a_max_m_s2=cfg.a_max_m_s2,
                    brake_a_m_s2=cfg.brake_a_m_s2, size_max_m=max(a.size_m, aim), yaw_cross_rad=yaw_cross,
                    clear_m=clear)
    t_grid = np.arange(0.0, plan.trajectory.duration_s + 1.0, 0.01)
    predicted = cfg.servo.predict(plan.size, a.size_m, t_grid)
    centre, normal = np.asarray(s.centre_enu_m, dtype=float), np.asarray(gap_geometry(s).normal)
    record: dict = {"pass_size_m": round(pass_size, 4), "commanded_size_m": round(aim, 4),
                    "speed_m_s": s.speed_m_s, "yaw_rad": round(yaw_cross, 4),
                    "margin_per_side_m": round(ctx.limits.gap_margin_per_side_m(s.speed_m_s), 4),
                    "clear_m": round(clear, 4)}
    check: dict = {}   # the commit check's newest verdict on fresh telemetry

    def size_check(snap, t_rel) -> str | None:
        # Past the commit point the servo must follow the plan, or we brake before the wall. The
        # measurement is compared with the prediction at ITS time (it is size_age_s old); a
        # measurement older than gap_size_max_age_s says nothing about the size now.
        age = float(snap.size_age_s)
        if t_rel >= plan.t_commit_s - cfg.gap_size_check_window_s and age <= cfg.gap_size_max_age_s \
                and math.isfinite(snap.size_m):
            expect = float(np.interp(t_rel - age, t_grid, predicted))
            check.update(size=float(snap.size_m), expect=expect, age=age)
        if t_rel < plan.t_commit_s:
            return None
        record["commit_checked"] = True
        if not check:
            return (f"cross_gap: no fresh size telemetry at the commit point (newest {age:.2f} s old, "
                    f"limit {cfg.gap_size_max_age_s:g} s): braking")
        record["size_check_age_s"] = round(check["age"], 3)
        if abs(check["size"] - check["expect"]) > cfg.gap_size_check_tol_m:
            return (f"cross_gap: the size ({check['size']:.3f} m) does not follow the plan "
                    f"({check['expect']:.3f} m) before the opening: braking")
        return None

    def monitor(seg, snap, t_rel):
        if "commit_checked" not in record:
            reason = size_check(snap, t_rel)
            if reason:
                return reason
        along = float((np.asarray(snap.pos_enu_m, dtype=float) - centre) @ normal)
        if along >= clear and "cleared" not in record:
            record["cleared"] = True
            plan.size.release(t_rel)   # the expansion may start (not before its planned time)
        if "expand_start_along_m" not in record and t_rel >= plan.size.expand_start_s > -math.inf:
            record["expand_start_along_m"] = round(along, 4)
        if "size_at_plane_m" not in record and t_rel >= plan.t_plane_s:
            record["size_at_plane_m"] = round(float(snap.size_m), 4)
        if "size_at_ready_m" not in record and t_rel >= plan.t_ready_s:
            record["size_at_ready_m"] = round(float(snap.size_m), 4)
        return None

    at_end = ctx.at_end(settle_s=0.2)

    def done(seg, snap, t_rel):
        # the vehicle itself past the wall and the expansion finished (it may start late)
        return "cleared" in record and t_rel >= plan.size.end_time_s and at_end(seg, snap, t_rel)

    yield Segment("cross_gap", plan.trajectory, plan.size, done=done,
                  duration_s=plan.trajectory.duration_s, monitor=monitor)
    record.pop("commit_checked", None)
    record.pop("cleared", None)
    record["ready_before_plane_m"] = round(plan.ready_m, 4)
    return record
