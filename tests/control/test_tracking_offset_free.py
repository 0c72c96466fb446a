"""Offset-free NMPC: the disturbance observer removes the steady error that unmodelled mass,
an external force or a COG error leave (onboard/control/nmpc/disturbance.py)."""
from __future__ import annotations

import numpy as np
import pytest

from onboard.control.nmpc import NmpcConfig, StageParamProvider, hover_window
from onboard.control.nmpc.controller import NmpcController
from onboard.model import GRAVITY_M_S2, VehicleModel
from sim.plant import Mismatch, Plant, PlantConfig

TARGET = np.array([0.0, 0.0, 1.5])
S_SIZE, L_SIZE = 0.284, 0.414


@pytest.fixture(scope="module")
def vehicle():
    return VehicleModel.default()


@pytest.fixture(scope="module")
def cache_dir(tmp_path_factory):
    return str(tmp_path_factory.mktemp("nmpc_cache_dob"))


def controller(vehicle, cache_dir, observer: bool) -> NmpcController:
    return NmpcController(NmpcConfig(cache_dir=cache_dir, opt_flags=("-O0",), disturbance_observer=observer), vehicle)


def hover(ctrl, vehicle, plant_config, size_m, duration_s=5.0):
    """Hover at TARGET on the truth plant; returns (position errors per step, last output)."""
    plant = Plant(plant_config, initial_size_m=size_m, initial_pos_enu_m=TARGET)
    ref = hover_window(vehicle, TARGET, size_m)
    plant.thrusts_n = ref.thrusts_n[0].copy()
    provider = StageParamProvider(vehicle, mode="frozen")
    ctrl.reset()
    errors, out = [], None
    for i in range(int(round(duration_s / 0.01))):
        st = plant.state()
        out = ctrl.step(i * 0.01, st.vector(), ref, provider.stage_params(st.size_m, ref.size_m))
        plant.set_thrust_command_n(out.thrusts_n)
        for _ in range(5):
            plant.step()
        errors.append(np.linalg.norm(plant.state().pos_enu_m - TARGET))
    assert not plant.crashed
    return np.array(errors), out


@pytest.mark.parametrize("size_m", [S_SIZE, L_SIZE])
def test_that_ten_percent_unmodelled_mass_leaves_under_2_cm_with_the_observer(vehicle, cache_dir, size_m):
    heavy = PlantConfig(mismatch=Mismatch(mass_scale=1.10))
    errors, out = hover(controller(vehicle, cache_dir, True), vehicle, heavy, size_m)
    assert errors[-100:].max() < 0.02
    # The estimate is the missing weight: -0.1 m g along z.
    expected = -0.10 * vehicle.at(size_m).mass_kg * GRAVITY_M_S2
    assert out.info["f_ext_hat_enu_n"][2] == pytest.approx(expected, rel=0.05)


def test_that_without_the_observer_the_same_mass_error_leaves_a_steady_offset(vehicle, cache_dir):
    heavy = PlantConfig(mismatch=Mismatch(mass_scale=1.10))
    errors, _ = hover(controller(vehicle, cache_dir, False), vehicle, heavy, L_SIZE)
    assert errors[-100:].min() > 0.04


def test_that_a_lateral_force_and_a_cog_error_are_estimated_and_rejected(vehicle, cache_dir):
    cfg = PlantConfig(mismatch=Mismatch(cog_offset_m=(0.005, -0.004, 0.0)), f_ext_enu_n=(0.8, -0.5, 0.0))
    errors, out = hover(controller(vehicle, cache_dir, True), vehicle, cfg, S_SIZE)
    assert errors[-100:].max() < 0.02
    np.testing.assert_allclose(out.info["f_ext_hat_enu_n"][:2], [0.8, -0.5], atol=0.08)
    # A COG error of (dx, dy) under the weight W gives τ = (−dy W, dx W) about the model's COG.
    weight = vehicle.at(S_SIZE).mass_kg * GRAVITY_M_S2
    np.testing.assert_allclose(out.info["tau_ext_hat_flu_nm"][:2], [0.004 * weight, 0.005 * weight], rtol=0.15)
