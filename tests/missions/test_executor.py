"""The mission executor without physics: submission, rejection, idle, abort, e-stop, threads."""
from __future__ import annotations

import math
import threading

import numpy as np
import pytest

from onboard.interface.catalogue import default_catalogue
from onboard.interface.limits import Geofence, VehicleLimits
from onboard.interface.missionfile import load_mission_file
from onboard.interface.schemas import (
    Abort, CrossGap, EventKind, Goto, Grasp, Hold, Land, Mission, MissionState, Morph, Takeoff,
)
from onboard.interface.validation import MissionContext, validate_mission
from onboard.missions import MissionExecutor, VehicleSnapshot, builtin_sequence
from onboard.missions.planning import ServoPlanModel, limits_from_model, plan_gap
from onboard.model import VehicleModel

MODEL = VehicleModel.default()


def snap(t=0.0, pos=(0.0, 0.0, 1.0), on_ground=False, size=0.414, servo_ok=True) -> VehicleSnapshot:
    return VehicleSnapshot(t_s=t, pos_enu_m=np.array(pos, float), vel_enu_m_s=np.zeros(3),
                           quat_wxyz=np.array([1.0, 0, 0, 0]), rate_flu_rad_s=np.zeros(3), size_m=size,
                           size_target_m=size, servo_ok=servo_ok, on_ground=on_ground,
                           thrusts_n=np.full(4, 4.08), battery_remaining_frac=1.0, mass_kg_model=1.665)


@pytest.fixture
def ex():
    events = []
    e = MissionExecutor(MODEL, VehicleLimits(), Geofence(), events.append, "v1")
    e.events = events
    e.reference(snap())
    return e


def gap(width_m=0.40, **kw) -> CrossGap:
    args = dict(centre_enu_m=(0.0, 0.0, 1.0), normal_enu=(1.0, 0.0, 0.0), width_m=width_m, height_m=0.6,
                speed_m_s=1.0)
    args.update(kw)
    return CrossGap(**args)


def mission(*steps, mid="m") -> Mission:
    return Mission(mission_id=mid, steps=list(steps))


def state_of(e: MissionExecutor):
    w = e.reference(snap(t=e.ctx.now()))
    return e.status(), e.payload(), e.size_target_m(), w.pos_enu_m[0].copy()


def test_that_limits_take_the_vehicles_facts_from_the_model():
    lim = limits_from_model(MODEL, VehicleLimits(gap_clearance_m=0.05), ServoPlanModel())
    assert lim.grab_opening_offset_m == pytest.approx(0.12)
    assert lim.grab_opening_m(lim.size_min_m) == pytest.approx(0.164)
    assert lim.grab_opening_m(lim.size_max_m) == pytest.approx(0.294)
    assert lim.gap_clearance_m == 0.05  # site settings are kept


def test_that_idle_on_the_ground_references_the_ground_with_zero_thrust():
    e = MissionExecutor(MODEL, VehicleLimits(), Geofence(), lambda ev: None, "v1")
    w = e.reference(snap(pos=(0.5, -0.2, 0.0), on_ground=True))
    assert e.is_grounded()
    assert np.allclose(w.pos_enu_m, [0.5, -0.2, 0.0])
    assert np.all(w.thrusts_n == 0.0)
    assert w.pos_enu_m.shape == (21, 3) and w.dt_s == 0.05


def test_that_idle_in_the_air_holds_the_position_with_hover_thrust(ex):
    w = ex.reference(snap(t=0.5, pos=(0.02, 0.0, 1.01)))
    assert np.allclose(w.pos_enu_m, [0.0, 0.0, 1.0])
    assert w.thrusts_n[0].sum() == pytest.approx(1.665 * 9.81, rel=1e-3)
    assert not ex.is_grounded() and ex.status().state is MissionState.IDLE


def test_that_the_builtin_sequence_is_a_valid_mission_from_the_ground():
    m = builtin_sequence()
    names = [type(s).__name__ for s in m.steps]
    assert names[0] == "Takeoff" and names[-1] == "Land" and "Figure8" in names
    assert [s.size_m for s in m.steps if isinstance(s, Morph)] == [0.284, 0.414]
    e = MissionExecutor(MODEL, VehicleLimits(), Geofence(), lambda ev: None, "v1")
    assert e.submit(m, snap(pos=(0, 0, 0), on_ground=True)).accepted


def test_that_the_paper_mission_files_are_accepted():
    for name, start in (("gap_horizontal", (-2.0, 0, 0)), ("hole_vertical", (0, 0, 0)),
                        ("grasp_transport", (0, 0, 0)), ("morph_figure8", (0, 0, 0))):
        e = MissionExecutor(MODEL, VehicleLimits(), Geofence(), lambda ev: None, "v1")
        r = e.submit(load_mission_file(f"missions/{name}.toml"), snap(pos=start, on_ground=True))
        assert r.accepted, (name, r.reasons)


@pytest.mark.parametrize("bad, fragment", [
    (mission(gap(width_m=0.30)), "narrower than S size"),
    (mission(gap(pass_size_m=0.39)), "does not fit"),
    (mission(gap(approach_m=0.5, speed_m_s=2.0)), "too short"),
    (mission(gap(approach_m=0.3, speed_m_s=0.5, wall_thickness_m=0.3)), "before the vehicle is clear of the 0.3 m wall"),
    (mission(gap(wall_thickness_m=0.0)), "wall_thickness_m 0 must be a positive"),
    (mission(Grasp(object_pos_enu_m=(1, 0, 1.2), dimensions_m=(0.28, 0.12, 0.3))), "does not fit the 0.294 m"),
    (mission(Grasp(object_pos_enu_m=(1, 0, 1.2), dimensions_m=(0.15, 0.10, 0.3))), "narrower than the 0.164 m"),
    (mission(Grasp(object_pos_enu_m=(1, 0, 1.2), dimensions_m=(0.19, 0.12, 0.3), mass_kg=0.5,
                   inertia_kg_m2=(0.01, 0.01, 0.01))), "thrust-to-weight"),
    (mission(Goto(pos_enu_m=(math.nan, 0.0, 1.0))), "not a finite number"),
    (mission(Hold(duration_s=1.0), Abort()), "only step"),
])
def test_that_an_unflyable_mission_is_rejected_with_its_reason_and_changes_nothing(ex, bad, fragment):
    before = state_of(ex)
    reply = ex.submit(bad, snap(t=ex.ctx.now()))
    assert not reply.accepted
    assert any(fragment in r for r in reply.reasons), reply.reasons
    assert ex.events[-1].kind is EventKind.MISSION_REJECTED
    after = state_of(ex)
    assert before[0] == after[0] and before[1] is after[1] and before[2] == after[2]
    assert np.allclose(before[3], after[3])


def test_that_a_rejection_lists_every_reason(ex):
    m = mission(gap(width_m=0.30), Goto(pos_enu_m=(9.0, 0.0, 1.0)), Morph(size_m=0.1))
    reasons = ex.submit(m, snap()).reasons
    assert len(reasons) >= 3
    assert any(r.startswith("step 0") for r in reasons) and any(r.startswith("step 1") for r in reasons)
    assert any(r.startswith("step 2") for r in reasons)


def test_that_catalogue_objects_fit_and_an_object_narrower_than_the_s_opening_does_not(ex):
    airborne = MissionContext(pos_enu_m=(0.0, 0.0, 1.0), airborne=True)
    for object_id in default_catalogue():
        ok = mission(Grasp(object_pos_enu_m=(1, 0, 1.2), object_id=object_id))
        assert validate_mission(ok, ex.limits, Geofence(), airborne, default_catalogue()) == [], object_id
    narrow = mission(Grasp(object_pos_enu_m=(1, 0, 1.2), dimensions_m=(0.15, 0.04, 0.40), mass_kg=0.1,
                           inertia_kg_m2=(2e-3, 2e-3, 2e-4)))  # 0.15 m < the 0.164 m opening at S
    reply = ex.submit(narrow, snap())
    assert not reply.accepted and any("0.15" in r or "held" in r for r in reply.reasons), reply.reasons


def test_that_morphing_steps_are_rejected_when_the_servo_link_is_down(ex):
    reply = ex.submit(mission(Morph(size_m=0.3)), snap(servo_ok=False))
    assert not reply.accepted and "servo" in reply.reasons[0]
    assert ex.submit(mission(Hold(duration_s=1.0)), snap(servo_ok=False)).accepted


def test_that_a_second_mission_is_rejected_while_one_runs_but_an_abort_is_accepted(ex):
    assert ex.submit(mission(Goto(pos_enu_m=(2.0, 0.0, 1.0)), Hold(duration_s=5.0), mid="first"), snap()).accepted
    for k in range(1, 50):
        ex.reference(snap(t=k * 0.01))
    assert ex.status().state is MissionState.RUNNING
    second = ex.submit(mission(Hold(duration_s=1.0), mid="second"), snap(t=0.5))
    assert not second.accepted and "running" in second.reasons[0]
    assert ex.status().mission_id == "first"
    stop = ex.submit(mission(Abort(), mid="stop"), snap(t=0.5))
    assert stop.accepted
    assert ex.status().state is MissionState.ABORTED
    aborted = [e for e in ex.events if e.kind is EventKind.MISSION_ABORTED]
    assert aborted and aborted[-1].mission_id == "first"
    # brakes to rest from the reference it was flying, then holds
    w1 = ex.reference(snap(t=5.0))
    w2 = ex.reference(snap(t=6.0))
    assert np.allclose(w1.pos_enu_m[0], w2.pos_enu_m[0]) and np.allclose(w2.vel_enu_m_s, 0.0, atol=1e-9)
    assert 0.0 < w2.pos_enu_m[0][0] < 2.0


def test_that_estop_ends_the_mission_and_missions_are_accepted_again_on_the_ground(ex):
    ex.submit(mission(Goto(pos_enu_m=(2.0, 0.0, 1.0))), snap())
    ex.reference(snap(t=0.1))
    ex.estop()
    assert ex.status().state is MissionState.ABORTED
    assert ex.events[-1].kind is EventKind.MISSION_ABORTED and "e-stop" in ex.events[-1].message
    w = ex.reference(snap(t=0.2))
    assert np.all(w.thrusts_n == 0.0)
    assert not ex.submit(mission(Takeoff(altitude_m=1.0)), snap(t=0.3)).accepted
    ex.reference(snap(t=2.0, pos=(0.3, 0.0, 0.0), on_ground=True))
    assert ex.submit(mission(Takeoff(altitude_m=1.0)), snap(t=2.0, pos=(0.3, 0.0, 0.0), on_ground=True)).accepted


def test_that_hold_here_finishes_the_segment_then_holds(ex):
    ex.submit(mission(Goto(pos_enu_m=(1.0, 0.0, 1.0)), Goto(pos_enu_m=(1.0, 1.0, 1.0))), snap())
    ex.reference(snap(t=0.0))
    ex.hold_here(snap(t=0.5))
    t, pos = 0.0, None
    while ex.status().state is MissionState.RUNNING and t < 20:
        t += 0.01
        pos = ex.reference(snap(t=t, pos=(min(t / 3, 1.0), 0.0, 1.0))).pos_enu_m[0]
    assert ex.status().state is MissionState.ABORTED
    assert np.allclose(pos, [1.0, 0.0, 1.0], atol=1e-6)
    assert [e.data.get("step_index") for e in ex.events if e.kind is EventKind.STEP_DONE] == []
    assert "hold_here" in ex.events[-1].message


def test_that_steps_report_done_with_data_and_progress_grows(ex):
    ex.submit(mission(Morph(size_m=0.3), Hold(duration_s=0.5)), snap())
    t, size, progress = 0.0, 0.414, []
    while ex.status().state is MissionState.RUNNING or t == 0.0:
        t += 0.01
        ex.reference(snap(t=t, size=size))
        size += (ex.size_target_m() - size) * 0.01 / 0.15  # a first-order servo
        progress.append(ex.status().progress_frac)
        assert t < 10
    done = [e for e in ex.events if e.kind is EventKind.STEP_DONE]
    assert [d.data["step"] for d in done] == ["morph", "hold"]
    assert done[0].data["size_m"] == 0.3
    assert ex.events[-1].kind is EventKind.MISSION_COMPLETED and ex.status().progress_frac == 1.0
    assert all(b >= a for a, b in zip(progress, progress[1:]))


def test_that_the_size_target_is_a_smooth_profile_within_the_servo_rate(ex):
    ex.submit(mission(Morph(size_m=0.284)), snap())
    sizes = []
    for k in range(400):
        ex.reference(snap(t=k * 0.01, size=sizes[-1] if sizes else 0.414))
        sizes.append(ex.size_target_m())
    rate = np.diff(sizes) / 0.01
    assert sizes[-1] == pytest.approx(0.284, abs=1e-6)
    assert np.abs(rate).max() <= ServoPlanModel().max_rate_m_s
    assert np.abs(np.diff(rate)).max() < 0.01  # no steps in the rate


@pytest.mark.parametrize("speed, approach, normal", [(1.0, 1.0, (1, 0, 0)), (2.0, 1.5, (0, 1, 0)),
                                                     (0.4, 0.6, (0, 0, 1)), (0.5, 0.6, (0, 0, -1))])
def test_that_the_gap_plan_reaches_the_pass_size_before_the_plane_at_constant_speed(speed, approach, normal):
    servo = ServoPlanModel()
    step = gap(normal_enu=normal, speed_m_s=speed, approach_m=approach, width_m=0.4, height_m=0.6)
    c = np.array(step.centre_enu_m)
    n = np.array(normal, float)
    start = c - (approach + 1.0) * n
    plan = plan_gap(step, start, 0.0, 0.414, 0.30, servo, ready_m=0.35, cruise_half_m=0.45, size_tol_m=0.003,
                    transit_speed_m_s=1.0, a_max_m_s2=2.0, brake_a_m_s2=4.0, size_max_m=0.414)
    plan.size.release(0.0)   # a vehicle on its reference: the expansion at its planned time
    t = np.arange(0.0, plan.trajectory.duration_s, 0.002)
    f = plan.trajectory.sample(t)
    along = (f.pos_enu_m - c) @ n
    size = servo.predict(plan.size, 0.414, t)
    before = (along > -0.3) & (along < 0.0)
    assert size[before].max() <= 0.30 + 0.0015
    cruise = np.abs(along) < 0.45
    assert np.allclose(f.vel_enu_m_s[cruise] @ n, speed, rtol=1e-6)
    assert np.allclose(np.linalg.norm(f.acc_enu_m_s2[cruise], axis=1), 0.0, atol=1e-6)
    assert plan.size.sample(t[-1])[0] == pytest.approx(0.414)  # expanded after (the servo lags)
    assert size[-1] > 0.405
    assert size[(along > 0.0) & (along < 0.3)].max() <= 0.30 + 0.0015


def test_that_the_gap_plan_keeps_the_pass_size_from_the_near_face_until_the_vehicle_clears_the_far_face():
    # A 0.5 m thick wall: with the fixed 0.35 m before/after the plane the ring reached the pass
    # size with its front 0.06 m inside the wall and opened again with its back 0.06 m inside it.
    from onboard.interface.gaps import gap_clear_m, gap_half_extent_m

    servo, lim = ServoPlanModel(), VehicleLimits()
    step = gap(speed_m_s=1.0, approach_m=1.0, pass_size_m=0.30, wall_thickness_m=0.5)
    c, n = np.array(step.centre_enu_m), np.array([1.0, 0.0, 0.0])
    clear = gap_clear_m(step, lim, 0.30, 1.0)
    half = gap_half_extent_m(lim, 0.30)
    assert clear == pytest.approx(0.25 + half + lim.gap_margin_per_side_m(1.0))
    assert half > 0.30 / 2 * (1 + 1e-3)   # rim pitched or yawed: more than half the size
    plan = plan_gap(step, c - 2.0 * n, 0.0, 0.414, 0.297, servo, ready_m=0.35, cruise_half_m=0.45, size_tol_m=0.003,
                    transit_speed_m_s=1.0, a_max_m_s2=2.0, brake_a_m_s2=4.0, size_max_m=0.414, clear_m=clear)
    plan.size.release(0.0)
    t = np.arange(0.0, plan.trajectory.duration_s, 0.002)
    along = (plan.trajectory.sample(t).pos_enu_m - c) @ n
    size = servo.predict(plan.size, 0.414, t)
    in_wall = (along + half > -0.25) & (along - half < 0.25)      # some part of the vehicle inside the slab
    assert in_wall.any() and size[in_wall].max() <= 0.30 + 0.0015
    assert plan.size.sample(t)[in_wall].max() <= 0.297 + 1e-9     # L_ref at the aim throughout
    assert size[-1] > 0.405


def _fly_gap_lagging(lag_s: float, size_age_s: float = 0.0):
    """The executor with a vehicle that is where its reference was ``lag_s`` ago (the HIL sim at a
    fraction of real time left it 0.9 m behind at 1 m/s) and a first-order rate-limited servo."""
    from onboard.interface.schemas import Event

    events: list[Event] = []
    e = MissionExecutor(MODEL, VehicleLimits(), Geofence(), events.append, "v1")
    start = np.array([-2.0, 0.0, 1.0])
    e.reference(snap(pos=start))
    step = gap(pass_size_m=0.30, wall_thickness_m=0.04)
    assert e.submit(mission(step, Hold(duration_s=0.3)), snap(pos=start)).accepted
    servo = ServoPlanModel()
    dt, size, rows = 0.02, 0.414, []
    ref_t, ref_p = np.zeros(2000), np.zeros((2000, 3))
    for k in range(len(ref_t)):
        t = k * dt
        pos = start if t < lag_s or k == 0 else np.array([np.interp(t - lag_s, ref_t[:k], ref_p[:k, i]) for i in range(3)])
        s = snap(t=t, pos=pos, size=size)
        s.size_age_s = size_age_s
        ref_t[k], ref_p[k] = t, e.reference(s).pos_enu_m[0]
        target = e.size_target_m()
        rows.append((t, pos[0], target, size))
        for _ in range(4):   # the servo at 200 Hz
            size += float(np.clip((target - size) / servo.sigma_s, -servo.max_rate_m_s, servo.max_rate_m_s)) * dt / 4
        if e.status().state is not MissionState.RUNNING:
            break
    return e, events, np.array(rows), step


def test_that_the_ring_stays_at_the_pass_size_until_the_vehicle_has_cleared_the_wall_when_it_lags_its_reference():
    from onboard.interface.gaps import gap_clear_m, gap_half_extent_m

    e, events, rows, step = _fly_gap_lagging(lag_s=0.9)
    assert e.status().state is MissionState.COMPLETED, [ev.message for ev in events][-3:]
    lim = VehicleLimits()
    x, target, size = rows[:, 1], rows[:, 2], rows[:, 3]
    half = gap_half_extent_m(lim, 0.30)
    touching = (x + half > -0.02) & (x - half < 0.02)      # some part of the vehicle in the 4 cm wall
    assert touching.any()
    assert target[touching].max() <= 0.297 + 1e-9 and size[touching].max() <= 0.30 + 0.0015
    opening = np.nonzero(target > 0.297 + 1e-4)[0]
    first = opening[opening > np.argmin(target)][0]
    clear = gap_clear_m(step, lim, 0.30, 1.0)
    assert x[first] >= clear
    done = next(ev for ev in events if ev.kind is EventKind.STEP_DONE and ev.data["step"] == "cross_gap")
    assert done.data["expand_start_along_m"] >= clear and done.data["clear_m"] == pytest.approx(clear, abs=1e-4)
    assert target[-1] == pytest.approx(0.414) and size[-1] > 0.41


def test_that_the_gap_commit_check_brakes_naming_stale_size_telemetry():
    # The board's newest size report is 0.3 s old at the commit point: the size now is unknown
    # (not "does not follow the plan", which compared an old size with the plan of now).
    e, events, rows, _ = _fly_gap_lagging(lag_s=0.0, size_age_s=0.3)
    assert e.status().state is MissionState.FAILED
    failed = [ev.message for ev in events if ev.kind is EventKind.MISSION_FAILED]
    assert failed and "no fresh size telemetry at the commit point (newest 0.30 s old" in failed[-1]
    assert rows[:, 1].max() < -0.2   # braked before the wall


def test_that_the_rise_to_the_object_waits_while_the_vehicle_is_off_its_axis():
    # HIL with the sim at 33 % of real time: the vehicle overshot the approach by 7 cm, rose while
    # swinging back 0.19 m off the box's axis and the rim hit the box's bottom edge.
    e = MissionExecutor(MODEL, VehicleLimits(), Geofence(), lambda ev: None, "v1")
    start = np.array([0.0, 0.0, 0.565])
    e.reference(snap(pos=start))
    assert e.submit(mission(Grasp(object_pos_enu_m=(1.0, 0.0, 0.9), object_id="express_box")),
                    snap(pos=start)).accepted
    pos, t, swing_at, rows = start.copy(), 0.0, None, []
    while t < 30.0:
        w = e.reference(snap(t=t, pos=pos))
        name = e.ctx.seg.name
        if name == "grasp align" and swing_at is None:
            swing_at = t
        off = 0.12 if swing_at is not None and t - swing_at < 1.5 else 0.0   # swung off the axis for 1.5 s
        rows.append((t, name == "grasp align", off, w.pos_enu_m[0][2]))
        pos = w.pos_enu_m[0] + np.array([-off, 0.0, 0.0])
        if name == "grasp contract":
            break
        t += 0.02
    rows = np.array(rows)
    swinging = (rows[:, 1] > 0) & (rows[:, 2] > 0)
    assert swinging.sum() > 50
    z = rows[swinging, 3]
    assert z.max() - z.min() < 0.002     # the rise waited
    assert name == "grasp contract"       # and went on once the vehicle was back on the axis


def test_that_the_descent_waits_for_a_vehicle_that_cannot_keep_up_with_it():
    # HIL with the sim behind real time: the landing reference reached the ground long before the
    # vehicle, which chased it down and touched the floor at 0.89 m/s (limit 0.5 m/s).
    events = []
    e = MissionExecutor(MODEL, VehicleLimits(), Geofence(), events.append, "v1")
    pos = np.array([0.0, 0.0, 1.0])
    e.reference(snap(pos=pos))
    assert e.submit(mission(Land()), snap(pos=pos)).accepted
    dt, gaps = 0.02, []
    for k in range(2000):
        on_ground = pos[2] <= 0.0
        w = e.reference(snap(t=k * dt, pos=pos, on_ground=on_ground))
        gaps.append(pos[2] - w.pos_enu_m[0][2])
        if e.status().state is not MissionState.RUNNING:
            break
        pos = pos + np.array([0, 0, max(-0.12 * dt, w.pos_enu_m[0][2] - pos[2])])   # 40 % of 0.3 m/s at most
        pos[2] = max(pos[2], 0.0)
    assert e.status().state is MissionState.COMPLETED
    assert max(gaps) < 0.15 + 0.01       # the reference stayed with the vehicle
    done = [ev for ev in events if ev.kind is EventKind.STEP_DONE][-1]
    assert done.data["paused_s"] > 1.0


def test_that_submit_and_reference_can_run_on_different_threads():
    e = MissionExecutor(MODEL, VehicleLimits(), Geofence(), lambda ev: None, "v1")
    e.reference(snap())
    errors, stop = [], threading.Event()

    def loop():
        t = 0.0
        try:
            while not stop.is_set():
                t += 0.01
                w = e.reference(snap(t=t))
                assert np.all(np.isfinite(w.pos_enu_m))
        except Exception as exc:  # noqa: BLE001
            errors.append(exc)

    th = threading.Thread(target=loop, daemon=True)
    th.start()
    try:
        replies = []
        for k in range(30):
            replies.append(e.submit(mission(Hold(duration_s=0.05), mid=f"m{k}"), snap()))
            e.abort("test")
    finally:
        stop.set()
        th.join(timeout=5)
    assert not th.is_alive() and not errors
    assert any(r.accepted for r in replies)


def test_that_missing_size_telemetry_still_gives_a_reference():
    e = MissionExecutor(MODEL, VehicleLimits(), Geofence(), lambda ev: None, "v1")
    s = snap(size=math.nan)
    w = e.reference(s)
    assert np.all(np.isfinite(w.thrusts_n)) and w.size_m[0] == pytest.approx(0.414)
    assert e.size_target_m() == pytest.approx(0.414)


def test_that_every_step_type_has_exactly_one_registered_program():
    import typing

    from onboard.interface.schemas import Step
    from onboard.missions.programs import PROGRAMS, program, program_for

    step_types = set(typing.get_args(Step))
    assert set(PROGRAMS) == step_types
    assert program_for(Hold(duration_s=1.0)) is PROGRAMS[Hold]
    with pytest.raises(ValueError, match="already registered"):
        program(Hold)(lambda ctx, s: iter(()))


def test_that_a_ring_yawed_off_the_holes_axes_turns_to_them_before_the_crossing():
    from onboard.missions.planning import gap_yaw_offset_rad

    hole = gap(normal_enu=(0, 0, 1), speed_m_s=0.4, approach_m=0.6, width_m=0.4, height_m=0.4)
    lim = VehicleLimits()
    # At 30° the square's diagonal does not fit the 0.40 m hole even at S: the yaw is checked
    assert lim.gap_footprint_m(0.284, math.radians(30)) > 0.40 - 2 * lim.gap_margin_per_side_m(0.4)
    yaw0 = math.radians(30)
    offset = gap_yaw_offset_rad(hole, yaw0)
    assert offset == pytest.approx(math.radians(30))
    assert gap_yaw_offset_rad(hole, math.radians(80)) == pytest.approx(math.radians(-10))
    c = np.array(hole.centre_enu_m)
    plan = plan_gap(hole, c - 1.2 * np.array([0, 0, 1.0]), yaw0, 0.414, 0.284, ServoPlanModel(), ready_m=0.35,
                    cruise_half_m=0.45, size_tol_m=0.003, transit_speed_m_s=1.0, a_max_m_s2=2.0,
                    brake_a_m_s2=4.0, size_max_m=0.414, yaw_cross_rad=yaw0 - offset)
    t = np.arange(0.0, plan.trajectory.duration_s, 0.01)
    f = plan.trajectory.sample(t)
    near = np.abs(f.pos_enu_m[:, 2] - c[2]) < 0.45
    assert near.any() and np.allclose(f.yaw_rad[near], 0.0, atol=1e-9)   # aligned through the hole
    assert f.yaw_rad[0] == pytest.approx(yaw0)


def test_that_a_crash_fails_the_running_mission_with_the_autopilots_reason():
    events = []
    e = MissionExecutor(MODEL, VehicleLimits(), Geofence(), events.append, "v1")
    assert e.submit(mission(Takeoff(1.0), Hold(5.0)), snap(pos=(0, 0, 0), on_ground=True)).accepted
    for k in range(20):
        e.reference(snap(t=0.01 * k, pos=(0, 0, 0.01 * k)))
    e.crashed("collision: gap slot (ring): motors stopped")
    assert e.status().state is MissionState.FAILED
    failed = [ev for ev in events if ev.kind.value == "mission_failed"]
    assert failed and failed[-1].message == "crashed: collision: gap slot (ring): motors stopped"
    e.reference(snap(t=0.3, pos=(0, 0, 0.2)))   # nothing more is flown, no exception
