"""Behaviour of the morph-aware and frozen stage parameters (no solver needed)."""
from __future__ import annotations

import numpy as np
import pytest

from onboard.control.nmpc import StageParamProvider
from onboard.errors import ConfigError
from onboard.model import Payload, VehicleModel
from onboard.model import layout

S_SIZE, L_SIZE = 0.284, 0.414
N, DT, SIGMA = 20, 0.05, 0.15
JXX = layout.IDX["j_xx"]


@pytest.fixture(scope="module")
def vehicle():
    return VehicleModel.default()


def test_that_a_size_step_gives_stage_inertias_moving_monotonically_to_the_target(vehicle):
    provider = StageParamProvider(vehicle, N, DT, "morph_aware", servo_sigma_s=SIGMA)
    params = provider.stage_params(L_SIZE, np.full(N + 1, S_SIZE))
    jxx = params[:, JXX]
    assert np.all(np.diff(jxx) < 0)
    assert jxx[0] == pytest.approx(vehicle.at(L_SIZE).inertia_kg_m2[0, 0])
    assert abs(jxx[-1] - vehicle.at(S_SIZE).inertia_kg_m2[0, 0]) < 0.01 * jxx[0]
    # Matches the first-order prediction L(t) = L_target + (L0 - L_target) e^(-t/σ), stage by stage.
    t = np.arange(N + 1) * DT
    expected_sizes = S_SIZE + (L_SIZE - S_SIZE) * np.exp(-t / SIGMA)
    expected = np.array([vehicle.at(s).stage_vector() for s in expected_sizes])
    np.testing.assert_allclose(params, expected, rtol=1e-9, atol=1e-12)
    # Motor arms shrink with the size along the horizon.
    assert np.all(np.diff(params[:, layout.IDX["m1_x_m"]]) < 0)


def test_that_frozen_mode_repeats_the_current_parameters(vehicle):
    provider = StageParamProvider(vehicle, N, DT, "frozen")
    params = provider.stage_params(L_SIZE, np.full(N + 1, S_SIZE))
    np.testing.assert_allclose(params, np.tile(vehicle.at(L_SIZE).stage_vector(), (N + 1, 1)), atol=1e-12)


def test_that_the_rate_limit_slows_the_predicted_size_change(vehicle):
    free = StageParamProvider(vehicle, N, DT, "morph_aware", servo_sigma_s=SIGMA)
    limited = StageParamProvider(vehicle, N, DT, "morph_aware", servo_sigma_s=SIGMA, servo_max_rate_m_s=0.2)
    ref = np.full(N + 1, S_SIZE)
    l_free, l_lim = free.predict_sizes(L_SIZE, ref), limited.predict_sizes(L_SIZE, ref)
    assert np.all(np.abs(np.diff(l_lim)) <= 0.2 * DT + 1e-12)
    assert np.all(l_lim[1:] > l_free[1:])            # slower shrink
    assert l_lim[-1] == pytest.approx(S_SIZE, abs=2e-3)


def test_that_a_payload_and_an_external_force_appear_on_every_stage(vehicle):
    box = Payload(mass_kg=0.3, inertia_kg_m2=np.array([1e-3, 1e-3, 1e-3]))
    provider = StageParamProvider(vehicle, N, DT, "frozen", payload=box)
    params = provider.stage_params(S_SIZE, f_ext_enu_n=(0.5, 0.0, 0.0))
    assert np.allclose(params[:, 0], vehicle.at(S_SIZE).mass_kg + 0.3)
    assert np.allclose(params[:, layout.SL_F_EXT], [0.5, 0.0, 0.0])


def test_that_an_unknown_mode_is_rejected(vehicle):
    with pytest.raises(ConfigError, match="mode"):
        StageParamProvider(vehicle, mode="psychic")
