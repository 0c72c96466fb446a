"""The realistic plant (sim/physics.py): its own physics, checked against first principles."""
from __future__ import annotations

import math
import subprocess
import sys

import numpy as np
import pytest

from sim.physics import RealisticPlant, Truth
from sim.plant_types import PlantConfig
from sim.profile import PlantProfile, load_profile


@pytest.fixture(scope="module")
def profile() -> PlantProfile:
    return load_profile("realistic")


def hovering(profile, seed=None, **kw) -> RealisticPlant:
    plant = RealisticPlant(profile, seed=seed, initial_pos_enu_m=(0.0, 0.0, 1.5), **kw)
    plant.reset_state(plant.x.copy())
    return plant


def test_that_the_realistic_plant_never_imports_the_controllers_model():
    code = ("import sys, sim.physics, sim.sensing, sim.profile; "
            "bad = [m for m in sys.modules if m.startswith('onboard.model') or m.startswith('onboard.control')]; "
            "print(bad); raise SystemExit(1 if bad else 0)")
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert res.returncode == 0, res.stdout + res.stderr


def test_that_the_fast_dynamics_equal_the_numpy_reference_when_moving_and_morphing(profile):
    plant = hovering(profile, seed=3)
    x = plant.x.copy()
    x[3:6] = [1.2, -0.7, 0.4]
    x[6:10] = np.array([0.97, 0.12, -0.1, 0.15]) / np.linalg.norm([0.97, 0.12, -0.1, 0.15])
    x[10:13] = [0.6, -0.4, 0.3]
    x[2] = 0.08   # in ground effect
    c = plant._step_constants(np.array([2400.0, 2500.0, 2450.0, 2550.0]), 0.33, -0.06)
    assert np.allclose(plant._xdot_fast(x.tolist(), c), plant._xdot_numpy(x, c), atol=1e-10)


def test_that_the_truth_is_drawn_within_the_issue_bounds_and_differs_per_seed(profile):
    u, b = profile.uncertainty, profile.body
    draws = [Truth.draw(profile, s) for s in range(40)]
    masses = np.array([d.mass_kg for d in draws])
    assert np.all(np.abs(masses / b.mass_kg - 1) <= u.mass_bound_frac + 1e-12)
    jl = np.array([np.diag(d.inertia_l) for d in draws])
    assert np.all(np.abs(jl / b.inertia_l_kg_m2[:3] - 1) <= u.inertia_bound_frac)
    assert np.all(np.abs(np.array([d.cog_s_m for d in draws]) - b.cog_s_m) <= u.cog_bound_m + 1e-12)
    tilt = np.degrees(np.arccos(np.array([d.thrust_axes[:, 2] for d in draws])))
    assert tilt.max() <= u.motor_tilt_bound_deg + 1e-9 and tilt.max() > 0.1
    assert len(set(masses.round(6))) == 40
    # size-dependent shape: the S/L inertia ratio differs between seeds
    ratio = np.array([d.inertia_s[0, 0] / d.inertia_l[0, 0] for d in draws])
    assert ratio.std() > 0.02


def test_that_rotors_spin_up_faster_than_they_spin_down(profile):
    plant = hovering(profile)
    plant.set_rotor_thrusts_n(np.full(4, 3.0))
    plant.set_thrust_command_n(np.full(4, 5.0))
    start, goal = plant.omega_rad_s.copy(), plant.omega_cmd_rad_s.copy()
    for _ in range(10):     # 20 ms
        plant._advance_rotors(plant.config.dt_s)
    up = (plant.omega_rad_s - start) / (goal - start)
    plant.set_rotor_thrusts_n(np.full(4, 5.0))
    plant.set_thrust_command_n(np.full(4, 3.0))
    start, goal = plant.omega_rad_s.copy(), plant.omega_cmd_rad_s.copy()
    for _ in range(10):
        plant._advance_rotors(plant.config.dt_s)
    down = (plant.omega_rad_s - start) / (goal - start)
    r = profile.rotor
    assert np.allclose(up, 1 - math.exp(-0.02 / r.tau_up_s), atol=1e-6)
    assert np.allclose(down, 1 - math.exp(-0.02 / r.tau_down_s), atol=1e-6)
    assert np.all(up > down)


def test_that_the_thrust_ceiling_falls_as_the_pack_drains(profile):
    fresh = hovering(profile)
    fresh.set_rotor_thrusts_n(np.full(4, 4.0))
    drained_profile = PlantProfile(**{**{f: getattr(profile, f) for f in profile.__struct_fields__},
                                      "battery": type(profile.battery)(enabled=True, initial_soc=0.3)})
    drained = hovering(drained_profile)
    for p in (fresh, drained):
        p.set_thrust_command_n(np.full(4, 6.5))
        for _ in range(300):
            p.step()
    k_t = profile.rotor.k_t_n_per_rad_s2
    t_fresh = k_t * fresh.omega_max_rad_s() ** 2
    t_drained = k_t * drained.omega_max_rad_s() ** 2
    assert t_fresh > 6.3          # fresh pack: about the paper's 6.5 N
    assert t_drained < t_fresh - 0.5


def test_that_angular_momentum_is_kept_while_the_ring_contracts(profile):
    """Spinning about z with no torque while the size shrinks: |J(L) ω| stays (the J̇ω term; the
    body-frame momentum only rotates); ω_z grows as the inertia falls (free fall, far from the floor)."""
    plant = hovering(profile, config=PlantConfig(ground_z_m=-100.0))
    plant.profile = PlantProfile(**{**{f: getattr(profile, f) for f in profile.__struct_fields__},
                                    "aero": type(profile.aero)(rotor_drag_k_d_kg_rad=0.0, induced_inflow_k_z_kg_rad=0.0,
                                                               frame_drag_c_d_n_s2_m2=[0.0, 0.0, 0.0],
                                                               ground_effect=False)})
    plant.omega_rad_s = np.zeros(4)
    plant.omega_cmd_rad_s = np.zeros(4)
    x = plant.x.copy()
    x[10:13] = [0.0, 0.0, 2.0]
    plant.reset_state(x)
    plant.set_size_target_m(profile.body.size_min_m)
    h0 = np.linalg.norm(plant.mass_properties()[1] @ plant.x[10:13])
    for _ in range(500):
        plant.step()
    h1 = np.linalg.norm(plant.mass_properties()[1] @ plant.x[10:13])
    assert plant.size_m < 0.34
    assert h1 == pytest.approx(h0, rel=2e-3)
    assert plant.x[12] > 2.2


def test_that_ground_effect_and_the_closed_gaps_change_the_thrust(profile):
    plant = hovering(profile)
    omega = np.full(4, 2500.0)
    x = plant.x.copy()
    high = plant.wrench_body(x, omega, profile.body.size_max_m)[0][2]
    x[2] = 0.0
    low = plant.wrench_body(x, omega, profile.body.size_max_m)[0][2]
    x[2] = 1.5
    small = plant.wrench_body(x, omega, profile.body.size_min_m)[0][2]
    assert low > 1.1 * high
    assert small == pytest.approx(high * (1 - profile.aero.thrust_loss_at_s_frac), rel=1e-6)


def test_that_the_ideal_profile_is_the_default_of_the_batch_simulator_and_reports_its_name():
    from sim.closed_loop import ClosedLoopConfig

    assert not ClosedLoopConfig(duration_s=1.0).realistic
    assert load_profile("ideal").summary() == {"name": "ideal", "kind": "ideal"}
    assert load_profile().summary()["name"] == "realistic"
    assert 20.0 <= load_profile().summary()["sensor_to_actuator_delay_ms"] <= 40.0


def test_that_a_bad_profile_name_is_one_clear_error():
    from onboard.errors import ConfigError

    with pytest.raises(ConfigError, match="no such profile"):
        load_profile("nope")
