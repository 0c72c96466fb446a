"""Closed-loop mission flights (executor → Lee PID → plant + world), the paper's experiments.

Each flight runs once per module (fixtures); the tests read its log. Run with ``-s`` to see the
figures (clearance, payload-estimate error, thrusts before/after the grasp).
"""
from __future__ import annotations

import math

import numpy as np
import pytest

from onboard.interface.limits import VehicleLimits
from onboard.interface.missionfile import load_mission_file
from onboard.interface.schemas import (
    CrossGap, Event, Goto, Grasp, Hold, Mission, MissionState, Takeoff, decode, encode,
)
from onboard.model import GRAVITY_M_S2

from sim.mission_loop import Sim

G = GRAVITY_M_S2
LIMITS = VehicleLimits()
PASS_AT_1_M_S = math.floor(LIMITS.gap_max_pass_size_m(0.40, 1.0) * 1000 + 1e-6) / 1000   # 0.350 m with the measured margins
SIZE_TOL_M = 0.003   # the executor aims this far below the pass size
M_VEHICLE = 1.665
M_BOX = 0.20


def _fly(sim: Sim, mission: Mission, duration_s: float):
    reply = sim.submit(mission)
    assert reply.accepted, reply.reasons
    return sim.run(duration_s)


# ----------------------------------------------------------------------------- horizontal gap
@pytest.fixture(scope="module")
def gap_flight():
    sim = Sim("gap_horizontal", start_pos_enu_m=(-2.0, 0.0, 0.0))
    m = Mission(mission_id="gap", steps=[
        Takeoff(altitude_m=1.0),
        CrossGap(centre_enu_m=(0.0, 0.0, 1.0), normal_enu=(1.0, 0.0, 0.0), width_m=0.40, height_m=0.60,
                 speed_m_s=1.0, approach_m=1.0),  # pass size chosen by the executor
        Hold(duration_s=0.5)])
    return sim, _fly(sim, m, 30.0)


def test_that_the_gap_is_crossed_without_collision_after_shrinking_before_the_plane(gap_flight):
    sim, f = gap_flight
    assert sim.executor.status().state is MissionState.COMPLETED
    assert sim.world.collisions == []
    done = f.event("step_done", step="cross_gap")
    # 0.40 m less, per side, the fixed 15 mm and 3 sigma of the configured tracking error at 1 m/s
    assert done.data["pass_size_m"] == pytest.approx(PASS_AT_1_M_S, abs=1e-9)
    assert done.data["margin_per_side_m"] == pytest.approx(LIMITS.gap_margin_per_side_m(1.0), abs=1e-4)
    x, size = f.arr("p")[:, 0], f.arr("L")
    assert size[0] == pytest.approx(0.414)
    first_near = np.argmax(x >= -0.30)  # 0.3 m before the plane
    assert size[first_near] <= PASS_AT_1_M_S
    assert size[(x >= -0.30) & (x <= 0.0)].max() <= PASS_AT_1_M_S
    clearance = sim.world.gap_records["slot"].min_clearance_m
    print(f"\nhorizontal gap 0.40 m: pass size {done.data['pass_size_m']} m, size 0.3 m before the plane "
          f"{size[first_near]:.4f} m, at the plane {done.data['size_at_plane_m']} m, "
          f"smallest clearance {clearance * 1000:.1f} mm")
    # at least the fixed clearance, at most what the pass size leaves
    assert LIMITS.gap_clearance_m / 2 < clearance < (0.40 - PASS_AT_1_M_S + SIZE_TOL_M) / 2 + 0.001


def test_that_the_gap_is_passed_at_constant_speed_and_the_size_restored(gap_flight):
    sim, f = gap_flight
    p, v = f.arr("p"), f.arr("v")
    near = np.abs(p[:, 0]) < 0.4
    assert near.sum() > 50
    assert np.allclose(v[near, 0], 1.0, atol=0.05)
    assert np.abs(f.arr("rp")[near, 1:] - p[near, 1:]).max() < 0.01
    assert f.arr("L")[-1] > 0.41


def test_that_the_nmpc_crosses_the_gap_too(tmp_path_factory):
    from onboard.control.nmpc import NmpcConfig
    from onboard.control.nmpc.controller import NmpcController

    sim = Sim("gap_horizontal", start_pos_enu_m=(-2.0, 0.0, 0.0), controller=NmpcController(
        NmpcConfig(cache_dir=str(tmp_path_factory.mktemp("nmpc")), opt_flags=("-O0",))))
    m = Mission(mission_id="gap-nmpc", steps=[
        Takeoff(altitude_m=1.0),
        CrossGap(centre_enu_m=(0.0, 0.0, 1.0), normal_enu=(1.0, 0.0, 0.0), width_m=0.40, height_m=0.60,
                 speed_m_s=1.0)])
    f = _fly(sim, m, 30.0)
    assert sim.executor.status().state is MissionState.COMPLETED
    assert sim.world.collisions == []
    clearance = sim.world.gap_records["slot"].min_clearance_m
    err = np.abs(f.arr("p")[:, 1:] - f.arr("rp")[:, 1:])[np.abs(f.arr("p")[:, 0]) < 0.4].max()
    print(f"\nNMPC, horizontal gap: smallest clearance {clearance * 1000:.1f} mm, "
          f"largest lateral/vertical error in the gap {err * 1000:.1f} mm")
    # Deterministic flight: error 0.3 mm (before the tracking margins: clearance 16.2 mm at 0.37 m).
    # The ring passes at the planned size: at least the fixed clearance, and not shrunk far below
    # the pass size (S size would leave 58 mm); the error within 2x the measured.
    assert f.event("step_done", step="cross_gap").data["pass_size_m"] == pytest.approx(PASS_AT_1_M_S, abs=1e-9)
    assert LIMITS.gap_clearance_m / 2 < clearance < (0.40 - PASS_AT_1_M_S + SIZE_TOL_M) / 2 + 0.001
    assert err < 0.0006


# ----------------------------------------------------------------------------- vertical hole
@pytest.fixture(scope="module")
def hole_flight():
    sim = Sim("hole_vertical", start_pos_enu_m=(0.0, 0.0, 0.0))
    m = Mission(mission_id="hole", steps=[
        Takeoff(altitude_m=0.6),
        CrossGap(centre_enu_m=(0.0, 0.0, 1.2), normal_enu=(0.0, 0.0, 1.0), width_m=0.40, height_m=0.40,
                 speed_m_s=0.4, pass_size_m=0.284, approach_m=0.6),
        Goto(pos_enu_m=(1.0, 0.0, 1.8), speed_m_s=0.5)])
    return sim, _fly(sim, m, 40.0)


def test_that_the_vertical_hole_is_passed_at_s_size_and_the_ring_expands_after(hole_flight):
    sim, f = hole_flight
    assert sim.executor.status().state is MissionState.COMPLETED
    assert sim.world.collisions == []
    z, size = f.arr("p")[:, 2], f.arr("L")
    through = (z > 1.2 - 0.3) & (z < 1.2 + 0.3) & (np.abs(f.arr("p")[:, 0]) < 0.1)
    assert through.sum() > 50
    assert size[through].max() <= 0.284 + 0.0015
    assert f.arr("L")[-1] > 0.41
    clearance = sim.world.gap_records["frame"].min_clearance_m
    print(f"\nvertical 0.40 x 0.40 m frame: largest size within ±0.3 m of the plane "
          f"{size[through].max():.4f} m, smallest clearance {clearance * 1000:.1f} mm")
    assert 0.04 < clearance < 0.06


# ----------------------------------------------------------------------------- grasp and transport
@pytest.fixture(scope="module")
def grasp_flight():
    sim = Sim("grasp_transport", start_pos_enu_m=(0.0, 0.0, 0.0))
    return sim, _fly(sim, load_mission_file("missions/grasp_transport.toml"), 80.0)


def test_that_the_express_box_is_grasped_carried_and_dropped_in_the_unloading_area(grasp_flight):
    sim, f = grasp_flight
    assert sim.executor.status().state is MissionState.COMPLETED
    assert sim.world.collisions == []
    box = sim.world.object("box")
    assert box.state == "resting" and sim.world.in_area(box, "unloading")
    grasp = f.event("step_done", step="grasp")
    assert grasp.data["contact_size_m"] == pytest.approx(0.31, abs=0.003)
    for e in f.events:  # every event goes over the wire as is
        assert decode(encode(e), Event) == e
    assert grasp.data["payload_kg"] == M_BOX and sim.executor.payload() is None


def test_that_thrusts_rise_to_a_new_steady_state_after_capture_and_return_after_release(grasp_flight):
    sim, f = grasp_flight
    box = sim.world.object("box")
    t_grasped = f.event("step_done", step="grasp").t_s
    t_released = f.event("step_done", step="release").t_s
    before = f.mean_thrust(box.captured_t_s - 1.0, box.captured_t_s - 0.1)
    after = f.mean_thrust(t_grasped - 0.7, t_grasped)
    held = f.mean_thrust(box.released_t_s - 0.4, box.released_t_s - 0.05)
    back = f.mean_thrust(t_released - 0.4, t_released)
    print(f"\nexpress box: thrust sum before the grasp {before:.2f} N, after {after:.2f} N "
          f"(expected {(M_VEHICLE + M_BOX) * G:.2f}), held before the release {held:.2f} N, "
          f"after the release {back:.2f} N")
    assert before == pytest.approx(M_VEHICLE * G, rel=0.02)
    assert after == pytest.approx((M_VEHICLE + M_BOX) * G, rel=0.02)
    assert held == pytest.approx((M_VEHICLE + M_BOX) * G, rel=0.03)
    assert back == pytest.approx(M_VEHICLE * G, rel=0.03)
    # the model's mass follows: plus the box from the capture until the drop
    t, m = f.arr("t"), f.arr("m_model")
    assert np.all(m[t < box.captured_t_s] == pytest.approx(M_VEHICLE))
    assert m[(t > t_grasped) & (t < box.released_t_s)] == pytest.approx(M_VEHICLE + M_BOX)
    assert m[-1] == pytest.approx(M_VEHICLE)


# ----------------------------------------------------------------------------- unknown payload
@pytest.fixture(scope="module")
def unknown_flight():
    sim = Sim("grasp_transport", start_pos_enu_m=(0.0, 0.0, 0.0))
    m = Mission(mission_id="unknown", steps=[
        Takeoff(altitude_m=0.5),
        Grasp(object_pos_enu_m=(1.0, 0.0, 0.9), dimensions_m=(0.19, 0.12, 0.35)),  # mass unknown
        Hold(duration_s=1.0)])
    return sim, _fly(sim, m, 40.0)


def test_that_an_unknown_payload_is_estimated_within_2_s_of_capture(unknown_flight):
    sim, f = unknown_flight
    assert sim.executor.status().state is MissionState.COMPLETED
    d = f.event("step_done", step="grasp").data
    assert d["estimated"] and d["baseline"]
    for e in f.events:
        assert decode(encode(e), Event) == e
    err = d["payload_kg"] / M_BOX - 1.0
    assert sim.world.object("box").mass_kg == M_BOX and sim.plant.payload.mass_kg == M_BOX
    sag = 0.9 - f.arr("p")[f.arr("t") > sim.world.object("box").captured_t_s, 2].min()
    print(f"\nunknown payload: estimate {d['payload_kg']:.4f} kg for {M_BOX} kg ({100 * err:+.1f} %), "
          f"adopted {d['estimate_time_s']:.2f} s after contact, rel. std {d['estimate_rel_std']}, "
          f"COG xy {d['offset_xy_m']} m, largest sag before adoption {sag:.3f} m")
    assert abs(err) < 0.10
    assert d["estimate_time_s"] <= 2.0
    assert sim.executor.payload().mass_kg == pytest.approx(d["payload_kg"], abs=1e-4)
    thrust = f.mean_thrust(f.arr("t")[-1] - 0.5, f.arr("t")[-1])
    assert thrust == pytest.approx((M_VEHICLE + M_BOX) * G, rel=0.02)


# ----------------------------------------------------------------------------- servo failure
def test_that_a_stuck_servo_makes_the_vehicle_brake_before_the_wall():
    sim = Sim("gap_horizontal", start_pos_enu_m=(-2.0, 0.0, 0.0))
    assert sim.submit(load_mission_file("missions/gap_horizontal.toml")).accepted
    sim.run(4.3, until_terminal=False)  # climbing
    sim.world.servo.stuck = True
    f = sim.run(20.0)
    assert sim.executor.status().state is MissionState.FAILED
    assert "does not follow the plan" in f.event("mission_failed").message
    assert sim.world.collisions == []
    assert f.arr("p")[:, 0].max() < -0.02 - 0.207  # the front edge stayed before the wall
    # it comes to rest within the 0.5 s after the failure (then the stuck L size, flown with the
    # plan's smaller size in the model, lets it drift back a little: away from the wall)
    v_after = np.linalg.norm(f.arr("v")[f.arr("t") > f.arr("t")[-1] - 0.5], axis=1)
    assert v_after.min() < 0.05
