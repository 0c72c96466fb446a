"""The ideal plant (the sim's own physics, realism off) and the controller's model (onboard/model,
CasADi) are two independent implementations of the same rigid-body physics: they agree.

This is the evidence that the sim judges with its own code yet the ideal profile is the physics
the controllers assume. Measured: dx/dt within 0.2 % (relative to its largest component) at S,
the middle size and L (the rest is the 5-digit rounding of the sim's vehicle description); a
figure-8 flown closed loop by the same PID on both ends 0.3 mm apart after 6 s (bounds below
with a margin ~3x). A wrong truth (mass +3 %) moves it by far more (checked below).
"""
from __future__ import annotations

import numpy as np
import pytest

from onboard.control.baselines import LeePidController
from onboard.control.trajectories import ConstantSize, Figure8, ReferenceBuilder
from onboard.model import VehicleModel
from onboard.model.dynamics import continuous_dynamics, rk4_step_function
from sim.plant import Mismatch, Plant, PlantConfig

MODEL = VehicleModel.default()
XDOT_BOUND_REL = 0.005
TRACK_BOUND_M = 0.001


@pytest.mark.parametrize("size_m", [0.284, 0.349, 0.414])
def test_that_the_ideal_plant_and_the_model_give_the_same_state_derivative(size_m):
    f = continuous_dynamics()
    p = MODEL.stage_vectors(np.array([size_m]))[0]
    plant = Plant(initial_size_m=size_m)
    rng = np.random.default_rng(7)
    worst = 0.0
    for _ in range(25):
        x = np.concatenate([rng.normal(0, 1, 3) + [0, 0, 2], rng.normal(0, 2, 3), rng.normal(size=4),
                            rng.normal(0, 2, 3)])
        x[6:10] /= np.linalg.norm(x[6:10])
        thrusts_n = rng.uniform(1.0, 6.0, 4)
        ours = plant.xdot(x, np.sqrt(thrusts_n / plant.truth.k_t), size_m)
        theirs = np.asarray(f(x, thrusts_n, p)).ravel()
        worst = max(worst, float(np.abs(ours - theirs).max() / np.abs(theirs).max()))
    assert worst < XDOT_BOUND_REL


def fly(mismatch: Mismatch = Mismatch(), duration_s: float = 6.0) -> float:
    """The same PID flies a figure-8 at L on the ideal plant and on the model's own RK4 (rotor
    thrusts applied at once on both); the distance between the two vehicles at the end."""
    size = MODEL.size_max_m
    builder = ReferenceBuilder(MODEL, Figure8(length_m=3.0, width_m=1.5, v_max_m_s=1.5, ramp_s=1.0),
                               ConstantSize(size))
    ref0, _ = builder.build(0.0, size)
    plant = Plant(PlantConfig(mismatch=mismatch), initial_size_m=size, initial_pos_enu_m=ref0.pos_enu_m[0])
    x0 = np.concatenate([ref0.pos_enu_m[0], ref0.vel_enu_m_s[0], ref0.quat_wxyz[0], np.zeros(3)])
    plant.reset_state(x0)
    step = rk4_step_function(plant.config.dt_s)
    p = MODEL.stage_vectors(np.array([size]))[0]
    x_model = x0.copy()
    ours, theirs = LeePidController(MODEL), LeePidController(MODEL)
    for k in range(int(round(duration_s / 0.01))):
        t = 0.01 * k
        ref, params = builder.build(t, size)
        u_ours = ours.step(t, plant.x.copy(), ref, params).thrusts_n
        u_theirs = theirs.step(t, x_model.copy(), ref, params).thrusts_n
        for _ in range(5):
            plant.set_rotor_thrusts_n(u_ours)     # no lag: the rotors at the command
            plant.step()
            x_model = np.asarray(step(x_model, u_theirs, p)).ravel()
    assert not plant.crashed
    return float(np.linalg.norm(plant.x[0:3] - x_model[0:3]))


def test_that_a_figure8_flown_on_the_ideal_plant_and_on_the_model_ends_at_the_same_place():
    assert fly() < TRACK_BOUND_M


def test_that_a_different_truth_breaks_the_agreement():
    assert fly(Mismatch(mass_scale=1.03)) > 10 * TRACK_BOUND_M
