"""The component model reproduces Table I and obeys rigid-body physics."""
import json
import subprocess
import sys

import numpy as np
import pytest

from onboard.errors import ModelError
from onboard.model import Payload, VehicleModel
from onboard.model.allocation import wrench_to_thrusts
from onboard.model.calibration import TABLE_I, TOL_COG_M, TOL_INERTIA_REL
from onboard.model.components import cuboid_inertia, parallel_axis

MODEL = VehicleModel.default()
SIZES = np.linspace(0.284, 0.414, 14)


def test_that_table_i_mass_inertia_and_cog_are_reproduced():
    at_l, at_s = MODEL.at(0.414), MODEL.at(0.284)
    assert at_l.mass_kg == pytest.approx(TABLE_I["mass_kg"], abs=1e-9)
    np.testing.assert_allclose(np.diag(at_l.inertia_kg_m2), TABLE_I["inertia_l_diag_kg_m2"], rtol=TOL_INERTIA_REL)
    np.testing.assert_allclose(np.diag(at_s.inertia_kg_m2), TABLE_I["inertia_s_diag_kg_m2"], rtol=TOL_INERTIA_REL)
    assert np.all(np.abs(at_l.cog_m - TABLE_I["cog_l_m"]) <= TOL_COG_M)


def test_that_the_cli_json_reproduces_table_i_at_both_sizes():
    for size, key in ((0.414, "inertia_l_diag_kg_m2"), (0.284, "inertia_s_diag_kg_m2")):
        out = subprocess.run([sys.executable, "-m", "onboard.cli", "model", "--size", str(size), "--json"],
                             capture_output=True, text=True, timeout=60, check=True).stdout
        data = json.loads(out)
        assert set(data) >= {"size_m", "mass_kg", "inertia_kg_m2", "cog_m", "motor_positions_m", "allocation",
                             "thrust_max_n"}
        np.testing.assert_allclose(np.diag(data["inertia_kg_m2"]), TABLE_I[key], rtol=TOL_INERTIA_REL)
        assert np.array(data["motor_positions_m"]).shape == (4, 3)
        assert np.array(data["allocation"]).shape == (4, 4)


@pytest.mark.parametrize("bad", ["0.5", "0.2", "nan", "inf", "abc", ""])
def test_that_a_bad_size_gives_a_one_line_error_and_exit_code_2(bad):
    proc = subprocess.run([sys.executable, "-m", "onboard.cli", "model", "--size", bad, "--json"],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2
    assert proc.stdout == ""
    assert len(proc.stderr.strip().splitlines()) == 1


def test_that_inertia_is_symmetric_positive_definite_and_obeys_the_triangle_inequality_at_every_size():
    for size in SIZES:
        j = MODEL.at(size).inertia_kg_m2
        np.testing.assert_allclose(j, j.T, atol=1e-15)
        moments = np.linalg.eigvalsh(j)
        assert np.all(moments > 0)
        a, b, c = moments
        assert a + b >= c and a + c >= b and b + c >= a


def test_that_inertia_between_the_sizes_comes_from_the_component_model_not_interpolation():
    mid = MODEL.at(0.349).inertia_kg_m2
    lin = 0.5 * (MODEL.at(0.284).inertia_kg_m2 + MODEL.at(0.414).inertia_kg_m2)
    # J is quadratic in L, so the midpoint lies strictly below the chord.
    assert np.all(np.diag(mid) < np.diag(lin) - 1e-5)


def test_that_parallel_axis_results_match_an_independent_point_mass_computation():
    # A cuboid discretised into many point masses, about a displaced point.
    rng = np.random.default_rng(1)
    dims, mass, offset = np.array([0.05, 0.08, 0.03]), 0.3, np.array([0.12, -0.07, 0.02])
    n = 40
    g = [(np.arange(n) + 0.5) / n * d - d / 2 for d in dims]
    pts = np.stack(np.meshgrid(*g, indexing="ij"), -1).reshape(-1, 3) + offset
    m = mass / len(pts)
    j_points = m * (np.sum(pts**2, 1).sum() * np.eye(3) - pts.T @ pts)
    j_pa = parallel_axis(cuboid_inertia(mass, dims), mass, offset)
    np.testing.assert_allclose(j_pa, j_points, rtol=2e-3, atol=1e-7)
    del rng


def test_that_the_whole_vehicle_inertia_matches_a_direct_sum_about_the_origin():
    parts = MODEL.parts(0.33)
    mass, cog, j = MODEL.mass_properties(parts)
    # independent route: inertia about the geometric centre, then shift to the COG once
    j_origin = sum(p.inertia_kg_m2 + p.mass_kg * (p.pos_m @ p.pos_m * np.eye(3) - np.outer(p.pos_m, p.pos_m))
                   for p in parts)
    j_cog = j_origin - mass * (cog @ cog * np.eye(3) - np.outer(cog, cog))
    np.testing.assert_allclose(j, j_cog, atol=1e-12)


def test_that_hover_thrusts_give_zero_acceleration_and_zero_torque_with_the_cog_offset():
    from onboard.model.dynamics import continuous_dynamics

    f = continuous_dynamics()
    for size in (0.284, 0.349, 0.414):
        p = MODEL.at(size)
        assert np.linalg.norm(p.cog_m[:2]) > 0.01  # the offset is really there
        res = wrench_to_thrusts(p.allocation, p.hover_thrust_n, np.zeros(3), p.thrust_min_n, p.thrust_max_n)
        assert not res.saturated
        x = np.zeros(13)
        x[6] = 1.0
        xdot = np.asarray(f(x, res.thrusts_n, p.stage_vector())).ravel()
        np.testing.assert_allclose(xdot, 0.0, atol=1e-10)
        np.testing.assert_allclose(p.allocation @ res.thrusts_n, [p.hover_thrust_n, 0, 0, 0], atol=1e-10)


def test_that_a_payload_adds_its_mass_shifts_the_cog_and_adds_inertia_through_the_parallel_axis():
    size = 0.32
    base = MODEL.at(size)
    j_obj = np.diag([1e-3, 2e-3, 1.5e-3])
    pay = Payload(mass_kg=0.2, inertia_kg_m2=j_obj, offset_m=np.array([0.0, 0.0, -0.05]))
    loaded = MODEL.at(size, pay)
    assert loaded.mass_kg == pytest.approx(base.mass_kg + 0.2)
    expected_cog = (base.mass_kg * base.cog_m + 0.2 * pay.offset_m) / loaded.mass_kg
    np.testing.assert_allclose(loaded.cog_m, expected_cog, atol=1e-12)
    # Two-body parallel-axis composition about the new COG
    expected_j = (parallel_axis(base.inertia_kg_m2, base.mass_kg, base.cog_m - expected_cog)
                  + parallel_axis(j_obj, 0.2, pay.offset_m - expected_cog))
    np.testing.assert_allclose(loaded.inertia_kg_m2, expected_j, atol=1e-12)


def test_that_stage_parameters_are_an_exact_quadratic_in_size():
    pay = Payload(mass_kg=0.15, inertia_kg_m2=[1e-3, 1e-3, 2e-3], offset_m=[0.01, 0, -0.04])
    sizes = np.array([0.2871, 0.3, 0.3555, 0.401])
    fast = MODEL.stage_vectors(sizes, pay)
    slow = np.array([MODEL.at(s, pay).stage_vector() for s in sizes])
    np.testing.assert_allclose(fast, slow, atol=1e-12)


def test_that_the_centre_stays_free_for_grasping_at_every_size():
    for size in SIZES:
        half_open = MODEL.inner_opening_m(size) / 2
        for part in MODEL.parts(size):
            if part.name.startswith("module") or part.name.startswith("motor"):
                continue
            cfg = MODEL.config.mounted()[part.name]
            dx, dy, _ = cfg.dims_m
            inner_x = abs(part.pos_m[0]) - dx / 2
            inner_y = abs(part.pos_m[1]) - dy / 2
            assert max(inner_x, inner_y) >= half_open - 1e-9, part.name


@pytest.mark.parametrize("bad", [0.2, 0.5, float("nan"), "x"])
def test_that_model_queries_outside_the_size_range_raise_a_model_error(bad):
    with pytest.raises(ModelError):
        MODEL.at(bad)


def test_that_the_calibration_fit_is_reproducible_and_matches_the_stored_values():
    from onboard.model.calibration import fit

    result = fit()
    for key, value in result.values.items():
        section, name = key.split(".")
        cfg = MODEL.config.mounted().get(section) or getattr(MODEL.config, section)
        assert getattr(cfg, name) == pytest.approx(value, abs=6e-5), key


def test_that_the_props_stay_inside_the_rings_square_at_every_size():
    # The paper's largest dimension (0.414 m at L, 0.284 m at S) is the ring's square itself.
    r = MODEL.config.motor.prop_radius_m
    assert r == pytest.approx(0.0508)  # GEMFAN 4023: 4 inch
    for size in SIZES:
        motors = MODEL.at(size).motor_positions_m
        assert np.all(np.abs(motors[:, :2]) + r <= size / 2 + 1e-9)


def test_that_a_motor_inset_that_puts_the_props_outside_the_ring_is_refused():
    import msgspec

    from onboard.errors import ConfigError
    from onboard.model.config import vehicle_config_from_dict

    raw = msgspec.to_builtins(MODEL.config)
    raw["motor"]["inset_m"] = 0.010
    with pytest.raises(ConfigError, match="prop_radius_m"):
        vehicle_config_from_dict(raw)
