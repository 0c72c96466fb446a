"""sim/world.py: geometry, clearance, capture and release, config files."""
from __future__ import annotations

import math
import re

import numpy as np
import pytest

from onboard.errors import ConfigError
from sim.truth_vehicle import load_truth_vehicle
from sim.world import (
    GapConfig, ObjectConfig, VehicleGeometry, World, WorldConfig, clearance_m, footprint_clearance,
    footprint_extents_m, gap_panels, load_world, prop_discs, rim_boxes,
)

MODEL = load_truth_vehicle()   # the sim's own vehicle (the world's solid)
GEO = VehicleGeometry()


def yaw_rot(deg: float) -> np.ndarray:
    a = math.radians(deg)
    return np.array([[math.cos(a), -math.sin(a), 0], [math.sin(a), math.cos(a), 0], [0, 0, 1]])


def ring_clearance(gap: GapConfig, pos, size, yaw_deg=0.0) -> float:
    return clearance_m(rim_boxes(pos, yaw_rot(yaw_deg), size, MODEL.body.rim_width_m, GEO), gap_panels(gap))


SLOT = GapConfig(name="slot", centre_enu_m=(0.0, 0.0, 1.0), normal_enu=(1.0, 0.0, 0.0), width_m=0.40, height_m=0.60)
FRAME = GapConfig(name="frame", centre_enu_m=(0.0, 0.0, 1.2), normal_enu=(0.0, 0.0, 1.0), width_m=0.40, height_m=0.40)


def test_that_the_clearance_in_a_slot_is_half_the_width_left_over():
    assert ring_clearance(SLOT, (0.0, 0.0, 1.0), 0.30) == pytest.approx(0.05, abs=5e-4)
    assert ring_clearance(SLOT, (0.0, 0.03, 1.0), 0.30) == pytest.approx(0.02, abs=5e-4)
    # yawed, passing: the smallest clearance comes when a corner, L/2 (cos + sin) out, is in the wall
    expect = 0.20 - 0.15 * (math.cos(math.radians(10)) + math.sin(math.radians(10)))
    sweep = min(ring_clearance(SLOT, (x, 0.0, 1.0), 0.30, 10.0) for x in np.arange(-0.25, 0.25, 0.005))
    assert sweep == pytest.approx(expect, abs=1e-3)


def test_that_the_l_size_ring_collides_with_a_0_40_m_slot_but_not_far_from_it():
    assert ring_clearance(SLOT, (0.0, 0.0, 1.0), 0.414) == 0.0
    assert ring_clearance(SLOT, (-0.30, 0.0, 1.0), 0.414) == pytest.approx(0.30 - 0.207 - 0.02, abs=5e-4)


def test_that_a_flat_frame_is_cleared_at_s_size_and_hit_off_centre():
    assert ring_clearance(FRAME, (0.0, 0.0, 1.2), 0.284) == pytest.approx(0.058, abs=5e-4)
    assert ring_clearance(FRAME, (0.07, 0.0, 1.2), 0.284) == 0.0
    # below the plate: the rim's top is 4 cm above the centre, the plate's bottom 2 cm below 1.2 m
    assert ring_clearance(FRAME, (0.0, 0.0, 1.0), 0.414) == pytest.approx(0.14, abs=5e-4)


def test_that_footprints_follow_the_shape_and_the_relative_yaw():
    assert footprint_extents_m("box", (0.19, 0.12, 0.35), 0.0, 0.0) == pytest.approx((0.19, 0.12))
    assert footprint_extents_m("box", (0.19, 0.12, 0.35), math.pi / 2, 0.0) == pytest.approx((0.12, 0.19))
    assert footprint_extents_m("cylinder", (0.2, 0.2, 0.3), 0.7, 0.1) == pytest.approx((0.2, 0.2))
    ex, ey = footprint_extents_m("ellipsoid", (0.2, 0.1, 0.4), 0.0, 0.1)
    assert ex == pytest.approx(0.2 * math.sqrt(1 - 0.25)) and ey == pytest.approx(0.1 * math.sqrt(1 - 0.25))


def _hovering_world(obj_z=1.0, ring_z=1.0, obj_xy=(0.0, 0.0)):
    cfg = WorldConfig(schema_version=1, name="t", objects=[
        ObjectConfig(name="box", object_id="express_box", pos_enu_m=(obj_xy[0], obj_xy[1], obj_z))])
    world = World(cfg)
    plant = world.make_plant()
    x = np.zeros(13)
    x[2], x[6] = ring_z, 1.0
    plant.reset_state(x)
    return world, plant


def _step(world, plant, seconds, climb_m_s=0.0):
    """Step the world with the vehicle moved kinematically (level, optionally climbing)."""
    x = plant.x.copy()
    for _ in range(round(seconds / plant.config.dt_s)):
        x[2] += climb_m_s * plant.config.dt_s
        plant.reset_state(x)
        plant.step()
        world.step(plant)


def test_that_contracting_around_the_box_captures_it_and_the_servo_stalls_at_its_footprint():
    world, plant = _hovering_world()
    box = world.object("box")
    plant.set_size_target_m(0.284)
    _step(world, plant, 3.0)
    assert box.state == "held"
    assert plant.size_m == pytest.approx(0.19 + 0.12, abs=1e-6)
    assert plant.payload is not None and plant.payload.mass_kg == 0.20
    assert plant.mass_kg == pytest.approx(1.865)
    assert world.collisions == []
    plant.set_size_target_m(0.414)
    _step(world, plant, 3.0)
    assert plant.payload is None and box.state == "resting"
    assert box.pos_enu_m[2] == pytest.approx(0.35 / 2)  # on the floor


def test_that_a_ring_below_the_box_closes_without_capturing_it():
    world, plant = _hovering_world(obj_z=1.5, ring_z=1.0)
    plant.set_size_target_m(0.284)
    _step(world, plant, 2.5)
    assert world.object("box").state == "placed" and plant.payload is None
    assert plant.size_m == pytest.approx(0.284, abs=2e-3)


def test_that_rising_into_an_object_outside_the_opening_is_a_collision():
    world, plant = _hovering_world(obj_z=1.2, ring_z=0.95, obj_xy=(0.17, 0.0))
    _step(world, plant, 1.0, climb_m_s=0.3)
    assert any("box" in c.what for c in world.collisions)


def test_that_the_paper_worlds_load_and_a_bad_field_is_named():
    assert load_world("gap_horizontal").gaps[0].width_m == 0.40
    assert load_world("hole_vertical").gaps[0].normal_enu == (0.0, 0.0, 1.0)
    g = load_world("grasp_transport")
    assert g.objects[0].object_id == "express_box" and g.areas[0].name == "unloading"


def test_that_a_world_file_with_an_error_names_the_field(tmp_path):
    p = tmp_path / "w.toml"
    p.write_text('schema_version = 1\nname = "x"\n[[gaps]]\nname = "g"\ncentre_enu_m = [0, 0, 1]\n'
                 'normal_enu = [1, 0, 0]\nwidth_m = "wide"\nheight_m = 0.5\n')
    with pytest.raises(ConfigError, match=r"gaps\[0\]\.width_m"):
        load_world(p)
    p.write_text('schema_version = 2\nname = "x"\n')
    with pytest.raises(ConfigError, match="schema_version"):
        load_world(p)
    p.write_text('schema_version = 1\nname = "x"\ncolour = "red"\n')
    with pytest.raises(ConfigError, match="colour"):
        load_world(p)


def test_that_a_prop_below_the_rim_touching_a_plate_is_a_collision_the_rim_alone_would_miss():
    # Above the flat frame's solid part: the rim's bottom (z - 0.04) clears the plate's top
    # (1.22 m) by 5 mm, the prop discs hang 12 mm lower and cut into it.
    world = World(WorldConfig(schema_version=1, name="t", gaps=[FRAME]))
    rot, pos = np.eye(3), (0.30, 0.0, 1.265)
    assert clearance_m(rim_boxes(pos, rot, 0.414, MODEL.body.rim_width_m, GEO), gap_panels(FRAME)) == pytest.approx(
        0.005, abs=5e-4)
    c, part = footprint_clearance(rim_boxes(pos, rot, 0.414, MODEL.body.rim_width_m, GEO),
                                  prop_discs(pos, rot, MODEL, 0.414, GEO), rot, gap_panels(FRAME))
    assert c == 0.0 and part.startswith("prop")
    plant = world.make_plant()
    x = np.zeros(13)
    x[0:3], x[6] = pos, 1.0
    _step_at(world, plant, x, 0.05)
    assert [(c.what, c.part[:4]) for c in world.collisions] == [("gap frame", "prop")]


def test_that_the_props_keep_the_paper_slot_clearance_of_50_mm_per_side_at_0_30_m():
    rot = np.eye(3)
    c, _ = footprint_clearance(rim_boxes((0, 0, 1.0), rot, 0.30, MODEL.body.rim_width_m, GEO),
                               prop_discs((0, 0, 1.0), rot, MODEL, 0.30, GEO), rot, gap_panels(SLOT))
    assert c == pytest.approx(0.05, abs=1e-3)


def _step_at(world, plant, x, seconds, vz=None):
    """Move the vehicle kinematically from state ``x`` (at vertical speed ``vz``) and step the world."""
    x = x.copy()
    for _ in range(round(seconds / plant.config.dt_s)):
        if vz is not None:
            x[5] = vz
            x[2] += vz * plant.config.dt_s
        plant.reset_state(x)
        plant.step()
        world.step(plant)
        if plant.on_ground:
            break


def _touchdown(vz: float, tilt_deg: float = 0.0) -> list:
    world = World(WorldConfig(schema_version=1, name="t"))
    plant = world.make_plant()
    a = math.radians(tilt_deg) / 2
    x = np.zeros(13)
    x[2], x[6:10] = world.ground_z_m + 0.25, (math.cos(a), math.sin(a), 0.0, 0.0)
    plant.reset_state(x)
    world.step(plant)
    _step_at(world, plant, x, 2.0, vz)
    assert plant.on_ground
    return world.collisions


def test_that_a_floor_contact_is_a_crash_when_fast_or_tilted_and_not_when_gentle_and_level():
    assert _touchdown(-0.3) == []
    assert _touchdown(-0.3, tilt_deg=20.0) == []
    fast = _touchdown(-0.8)
    assert [c.what for c in fast] == ["floor"] and re.search(r"0\.8\d m/s > 0\.5 m/s", fast[0].detail)
    tilted = _touchdown(-0.3, tilt_deg=40.0)
    assert [c.what for c in tilted] == ["floor"] and "tilted 40° > 30°" in tilted[0].detail


def test_that_a_steeply_tilted_vehicle_meets_the_floor_with_a_prop_or_the_frame_not_its_feet():
    world = World(WorldConfig(schema_version=1, name="t"))
    assert world.lowest_part((0, 0, 1.0), np.eye(3), 0.414)[1] == "feet"
    a = math.radians(60)
    rot = np.array([[1, 0, 0], [0, math.cos(a), -math.sin(a)], [0, math.sin(a), math.cos(a)]])
    assert world.lowest_part((0, 0, 1.0), rot, 0.414)[1] != "feet"


def test_that_a_start_inside_a_wall_is_refused_and_the_worlds_own_start_is_free():
    world = World(load_world("gap_horizontal"))
    with pytest.raises(ConfigError, match="inside the wall of gap 'slot'"):
        world.check_start((0.0, 0.0, 0.0), 0.0, 0.414)
    for name in ("gap_horizontal", "hole_vertical", "grasp_transport"):
        w = World(load_world(name))
        pos, yaw = w.start_pose()
        assert w.config.start is not None
        w.check_start(pos, yaw, 0.414)
    assert tuple(World(load_world("gap_horizontal")).start_pose()[0]) == (-2.0, 0.0, 0.06)


def test_that_the_sims_true_objects_agree_with_the_mission_catalogue_today():
    """The world's objects are the sim's own (sim/worlds/objects.toml) and its inertia formulae
    its own; today they match what the mission side is told (the paper knows its objects)."""
    from onboard.interface.catalogue import default_catalogue
    from sim.world import solid_inertia, true_objects

    told, truth = default_catalogue(), true_objects()
    assert set(truth) == set(told)
    for oid, o in truth.items():
        assert (o.shape, o.dimensions_m, o.mass_kg) == (told[oid].shape, told[oid].dimensions_m, told[oid].mass_kg)
        np.testing.assert_allclose(solid_inertia(o.shape, o.dimensions_m, o.mass_kg), told[oid].inertia_kg_m2,
                                   rtol=1e-12)
