"""PID (Lee 2010) and body-rate LQR (Faessler 2017) in closed loop on the truth plant.

sim.closed_loop.run_closed_loop with sim.plant.Plant: 30 ms first-order motor lag, thrust
saturation, rotor drag, ground, mocap-like noise on the state (seed 0), 10 ms control period.
Bounds are the measured figures (docs/control.md) plus about 50 % margin.
"""
from __future__ import annotations

import numpy as np
import pytest

from onboard.control.baselines import (
    BodyRateLqrController,
    LeeAttitudeGains,
    LeePidController,
    LqrGains,
    PositionGains,
)
from onboard.control.trajectories import SIZE_L_M, SIZE_S_M, ConstantSize, Figure8, Hold, PeriodicMorph, ReferenceBuilder
from onboard.model import VehicleModel
from sim.closed_loop import ClosedLoopConfig, run_closed_loop
from sim.plant import Mismatch, PlantConfig

CONTROLLERS = {"pid": LeePidController, "lqr": BodyRateLqrController}
THRUST_MAX_N = 6.5


@pytest.fixture(scope="module")
def model():
    return VehicleModel.default()


def fly(controller, model, trajectory, sizes, duration_s, plant=None, initial_pos_enu_m=None):
    """run_closed_loop with one ReferenceBuilder call per control step (window + stage params)."""
    rb = ReferenceBuilder(model, trajectory, sizes)
    built = {}

    def reference(t_s, size_m):
        built[t_s] = rb.build(t_s, size_m)
        return built[t_s][0]

    cfg = ClosedLoopConfig(duration_s=duration_s, plant=plant or PlantConfig(), initial_pos_enu_m=initial_pos_enu_m)
    log = run_closed_loop(controller, reference, model, cfg, lambda t_s, ref, size_m: built.pop(t_s)[1])
    assert not log.crashed
    return log


@pytest.mark.parametrize("name", CONTROLLERS)
@pytest.mark.parametrize("size", [SIZE_S_M, SIZE_L_M])
def test_that_the_baseline_recovers_from_a_half_metre_offset(model, name, size):
    log = fly(CONTROLLERS[name](model), model, Hold([0.0, 0.0, 1.5], 10.0), ConstantSize(size), 6.0,
              initial_pos_enu_m=(0.5, 0.0, 1.5))
    err = log.pos_error_m
    assert err[0] > 0.49
    # measured max after 4 s (noise): PID 3.0 / 3.3 mm, LQR 5.8 / 5.8 mm at S / L
    assert err[log.t_s >= 4.0].max() < 0.02


# Measured, 4 m x 2 m 8-figure morphing L<->S every 4 s (seed 0), mean / max position error [mm],
# fraction of steps with a rotor at 6.5 N, peak rotor command [N]:
#   v_max  PID mean/max  sat  peak    LQR mean/max  sat  peak
#   1.5    5.0 / 11.5    0    5.39    4.6 / 9.9     0    6.14
#   2.0    5.4 / 11.5    0    5.46    4.8 / 10.2    0    6.15
#   2.5    5.6 / 11.5    0    5.64    5.1 / 9.7     0    6.38
# The error is mostly the measurement noise (noise-free: ~1.6 mm mean). Before the yaw gains and
# the LQR's attitude filter the noise put the LQR at 6.5 N on 13-16 % of the steps. With the props
# inside the ring (motor inset 50.8 mm, docs/model.md) the arms are 21 % shorter than the earlier
# fit's: the LQR's peak rose from 5.6-5.9 N to 6.1-6.4 N, so the bound is the 6.5 N limit itself.
@pytest.mark.parametrize("name", CONTROLLERS)
@pytest.mark.parametrize("v_max_m_s", [1.5, 2.0, 2.5])
def test_that_the_baseline_tracks_the_figure8_while_morphing_on_the_plant(model, name, v_max_m_s):
    f8 = Figure8(v_max_m_s=v_max_m_s)
    log = fly(CONTROLLERS[name](model), model, f8, PeriodicMorph(period_s=4.0), f8.duration_s)
    err = log.pos_error_m
    assert log.size_m.min() < SIZE_S_M + 0.01 and log.size_m.max() > SIZE_L_M - 0.01   # it did morph
    assert err.mean() < 0.008 and err.max() < 0.016
    assert log.saturated_fraction(THRUST_MAX_N) < 0.005 and log.thrust_cmd_n.max() < THRUST_MAX_N


# Hover with the mocap noise only (seed 0, after 0.5 s). Measured rotor-command std [N], S / L:
# PID 0.087 / 0.070 (0.41 / 0.39 with K_R = 2.5, K_omega = 0.46 on yaw), LQR 0.29 / 0.23
# (1.19 / 1.12 and 11-14 % saturated with R = I and no attitude filter).
@pytest.mark.parametrize("name, jitter_max_n", [("pid", 0.15), ("lqr", 0.45)])
@pytest.mark.parametrize("size", [SIZE_S_M, SIZE_L_M])
def test_that_mocap_noise_alone_saturates_no_rotor_in_hover(model, name, jitter_max_n, size):
    log = fly(CONTROLLERS[name](model), model, Hold([0.0, 0.0, 1.5], 5.0), ConstantSize(size), 3.0)
    u = log.thrust_cmd_n[log.t_s >= 0.5]
    assert not np.any(u >= THRUST_MAX_N - 1e-3)
    assert np.std(u - u.mean(axis=0)) < jitter_max_n


def test_that_the_printed_lqr_weights_on_yaw_turn_noise_into_saturation(model):
    """The cause, kept visible: R = I (yaw torque as cheap as roll torque) and no attitude filter."""
    lqr = BodyRateLqrController(model, gains=LqrGains(r_yaw_torque=1.0, attitude_filter_s=0.0))
    log = fly(lqr, model, Hold([0.0, 0.0, 1.5], 5.0), ConstantSize(SIZE_S_M), 3.0)
    assert log.saturated_fraction(THRUST_MAX_N) > 0.05             # measured 0.14


@pytest.mark.parametrize("name", CONTROLLERS)
def test_that_the_baseline_tracks_the_fast_figure8_at_s_size(model, name):
    """S size: the smallest inertia, where the constant-gain PID and the motor lag bite most."""
    f8 = Figure8(v_max_m_s=2.5)
    log = fly(CONTROLLERS[name](model), model, f8, ConstantSize(SIZE_S_M), f8.duration_s)
    # measured: PID 5.3 / 10.5 mm, LQR 5.1 / 9.5 mm
    assert log.pos_error_m.mean() < 0.008 and log.pos_error_m.max() < 0.016


def test_that_the_lag_aware_lqr_rings_less_than_the_lag_free_design(model):
    """With the 30 ms motor lag the lag-free LQR's attitude loop has zeta 0.06 at S: noise rings it."""
    def rate_error_rms(controller):
        log = fly(controller, model, Hold([0.0, 0.0, 1.5], 5.0), ConstantSize(SIZE_S_M), 3.0)
        return float(np.sqrt(np.mean((log.rate_flu_rad_s - log.ref_rate_flu_rad_s) ** 2)))

    aware = rate_error_rms(BodyRateLqrController(model))
    lag_free = rate_error_rms(BodyRateLqrController(model, motor_lag_s=0.0))
    # measured: 0.046 vs 0.096 rad/s (8-figure at S: 0.047 vs 0.104)
    assert aware < 0.7 * lag_free


@pytest.mark.parametrize("name", CONTROLLERS)
def test_that_the_baseline_holds_hover_with_a_heavier_inertia(model, name):
    plant = PlantConfig(mismatch=Mismatch(inertia_scale=1.10))
    log = fly(CONTROLLERS[name](model), model, Hold([0.0, 0.0, 1.0], 5.0), ConstantSize(SIZE_S_M), 4.0, plant=plant)
    # measured: PID 10.6 mm, LQR 9.2 mm (noise)
    assert log.pos_error_m.max() < 0.02


# Unknown +5 % mass, hover at 1.5 m at S size, the mismatch present from t = 0. Measured z error:
# without integral -245 mm (= 0.05 g / K_p) for both; with PositionGains.fallback() (K_i = 0.8)
# |e| = 10-11 mm at 8 s and 4-5 mm at 12 s.
@pytest.mark.parametrize("name", CONTROLLERS)
@pytest.mark.parametrize("integral", [False, True])
def test_that_integral_action_removes_the_height_error_of_an_unknown_payload(model, name, integral):
    gains = PositionGains.fallback() if integral else PositionGains()
    plant = PlantConfig(mismatch=Mismatch(mass_scale=1.05))
    log = fly(CONTROLLERS[name](model, position_gains=gains), model, Hold([0.0, 0.0, 1.5], 12.0),
              ConstantSize(SIZE_S_M), 12.0, plant=plant)
    dz = (log.pos_enu_m - log.ref_pos_enu_m)[log.t_s >= 10.0, 2]
    if integral:
        assert np.abs(dz).max() < 0.02
    else:
        assert -0.27 < dz.mean() < -0.22


def test_that_table_ii_gains_read_literally_do_not_hold_the_l_size(model):
    """Documents the interpretation in lee_pid.py: the printed K_R, K_omega unscaled are unstable at L."""
    pid = LeePidController(model, attitude_gains=LeeAttitudeGains.table_ii_literal())
    rb = ReferenceBuilder(model, Hold([0.0, 0.0, 3.0], 20.0), ConstantSize(SIZE_L_M))
    built = {}

    def reference(t_s, size_m):
        built[t_s] = rb.build(t_s, size_m)
        return built[t_s][0]

    cfg = ClosedLoopConfig(duration_s=12.0, initial_pos_enu_m=(0.5, 0.0, 3.0))
    log = run_closed_loop(pid, reference, model, cfg, lambda t_s, ref, size_m: built.pop(t_s)[1])
    assert log.crashed or log.pos_error_m[log.t_s > 6.0].max() > 0.5
