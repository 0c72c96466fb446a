"""PID (Lee 2010) and body-rate LQR (Faessler 2017): gains, commands, state and cost.

Closed-loop flights on the truth plant are in test_baselines_plant.py.
"""
from __future__ import annotations

import time

import numpy as np
import pytest
import scipy.linalg

from onboard.control.base import ControllerStatus
from onboard.control.baselines import (
    BodyRateLqrController,
    LeeAttitudeGains,
    LeePidController,
    LqrGains,
    PositionGains,
    body_rate_lqr_gain,
)
from onboard.control.trajectories import SIZE_L_M, SIZE_S_M, ConstantSize, Figure8, Hold, PeriodicMorph, ReferenceBuilder
from onboard.errors import ConfigError
from onboard.model import GRAVITY_M_S2, VehicleModel
from sim.plant import Plant

DT_S = 0.01
LAG_S = 0.03
CONTROLLERS = {"pid": LeePidController, "lqr": BodyRateLqrController}
HOVER = np.array([0, 0, 1, 0, 0, 0, 1, 0, 0, 0, 0, 0, 0], dtype=float)


@pytest.fixture(scope="module")
def model():
    return VehicleModel.default()


def hover_window(model, size_m=SIZE_S_M):
    return ReferenceBuilder(model, Hold([0, 0, 1], 5.0), ConstantSize(size_m)).build(0.0)


def lagged_axis(lam, dt_s=DT_S, lag_s=LAG_S):
    """ZOH of one principal axis, state (angle, rate, delivered torque), by the matrix exponential."""
    a_c = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0 / lam], [0.0, 0.0, -1.0 / lag_s]])
    m = scipy.linalg.expm(np.block([[a_c, np.array([[0.0], [0.0], [1.0 / lag_s]])], [np.zeros((1, 4))]]) * dt_s)
    return m[:3, :3], m[:3, 3:]


def min_damping(a_cl, dt_s=DT_S):
    z = np.linalg.eigvals(a_cl).astype(complex)
    s = np.log(z[np.abs(z) > 1e-12]) / dt_s                 # a zero pole (dead filter state) is no mode
    return float(np.min(-s.real / np.abs(s)))


def attitude_loop(lam, k_att, k_e, k_d, filter_s):
    """One axis in closed loop, state (angle, rate, delivered torque, filtered feedback): the rate
    command −k_att·angle through the first-order low-pass, u = −k_e (rate − command) − k_d d."""
    a, b = lagged_axis(lam)
    alpha = np.exp(-DT_S / filter_s) if filter_s > 0 else 0.0
    f_row = np.array([-(1.0 - alpha) * k_att, 0.0, 0.0, alpha])
    u_row = k_e * f_row - np.array([0.0, k_e, k_d, 0.0])
    return np.vstack([np.hstack([a, np.zeros((3, 1))]) + b @ u_row[None], f_row[None]])


@pytest.mark.parametrize("size", [SIZE_S_M, SIZE_L_M])
def test_that_the_lag_free_lqr_gain_solves_the_discrete_riccati_equation(model, size):
    j = model.at(size).inertia_kg_m2
    k = body_rate_lqr_gain(j, DT_S)
    np.testing.assert_allclose(k.rate, body_rate_lqr_gain(j, DT_S, method="scipy").rate, rtol=1e-8, atol=1e-10)
    b = DT_S * np.linalg.inv(j)
    p = scipy.linalg.solve_discrete_are(np.eye(3), b, 10 * np.eye(3), np.eye(3))
    np.testing.assert_allclose(k.rate, np.linalg.solve(np.eye(3) + b.T @ p @ b, b.T @ p), rtol=1e-8, atol=1e-10)
    assert np.all(k.torque == 0.0)


@pytest.mark.parametrize("size", [SIZE_S_M, SIZE_L_M])
def test_that_the_lag_free_gain_with_a_yaw_torque_weight_solves_the_riccati_equation(model, size):
    j = model.at(size).inertia_kg_m2
    k = body_rate_lqr_gain(j, DT_S, r_yaw=100.0)
    np.testing.assert_allclose(k.rate, body_rate_lqr_gain(j, DT_S, method="scipy", r_yaw=100.0).rate,
                               rtol=1e-8, atol=1e-10)


@pytest.mark.parametrize("r_yaw", [None, 100.0])
@pytest.mark.parametrize("size", [SIZE_S_M, 0.35, SIZE_L_M])
def test_that_the_lag_aware_closed_form_matches_the_riccati_solution(model, size, r_yaw):
    """Closed form (Chang-Letov + Ackermann per singular axis of J⁻¹R^-½) against scipy's 6-state
    DARE with R = diag(1, 1, r_yaw), and for R = I against a per-axis DARE from the matrix exponential."""
    j = model.at(size).inertia_kg_m2
    k = body_rate_lqr_gain(j, DT_S, motor_lag_s=LAG_S, r_yaw=r_yaw)
    ref = body_rate_lqr_gain(j, DT_S, motor_lag_s=LAG_S, method="scipy", r_yaw=r_yaw)
    np.testing.assert_allclose(k.rate, ref.rate, rtol=1e-9, atol=1e-11)
    np.testing.assert_allclose(k.torque, ref.torque, rtol=1e-9, atol=1e-11)
    if r_yaw is not None:
        return
    lam, u = np.linalg.eigh(j)
    for i, lam_i in enumerate(lam):
        a, b = lagged_axis(lam_i)
        a, b = a[1:, 1:], b[1:]                                  # (rate error, delivered torque)
        p = scipy.linalg.solve_discrete_are(a, b, np.diag([10.0, 0.0]), np.eye(1))
        k_axis = np.linalg.solve(1.0 + b.T @ p @ b, b.T @ p @ a)[0]
        np.testing.assert_allclose([u[:, i] @ k.rate @ u[:, i], u[:, i] @ k.torque @ u[:, i]], k_axis, rtol=1e-8)


@pytest.mark.parametrize("size", [SIZE_S_M, SIZE_L_M])
def test_that_the_lag_aware_design_damps_the_attitude_loop_that_the_lag_free_one_leaves_ringing(model, size):
    """Linearised per body axis (angle, rate, delivered torque, filtered feedback) with the 30 ms motor
    lag, the default gains (k_rp 12 /s, k_yaw 2 /s, yaw torque weight 100) and the 20 ms attitude filter.
    Measured zeta: roll/pitch 0.72-0.76 (S) / 0.52-0.57 (L), without the filter 0.77 / 0.69; yaw
    1.0 (S) / 0.62 (L); the lag-free design 0.06 (S) / 0.12 (L) without the filter."""
    g = LqrGains()
    j = np.diag(np.diag(model.at(size).inertia_kg_m2))
    aware = body_rate_lqr_gain(j, DT_S, motor_lag_s=LAG_S, r_yaw=g.r_yaw_torque)
    free = body_rate_lqr_gain(j, DT_S, r_yaw=g.r_yaw_torque)
    for axis, k_att in enumerate([g.k_rp_1_s, g.k_rp_1_s, g.k_yaw_1_s]):
        lam, k_e, k_d = j[axis, axis], aware.rate[axis, axis], aware.torque[axis, axis]
        assert min_damping(attitude_loop(lam, k_att, k_e, k_d, g.attitude_filter_s)) > 0.5
        assert min_damping(attitude_loop(lam, k_att, k_e, k_d, 0.0)) > 0.6
        if axis < 2:
            assert min_damping(attitude_loop(lam, k_att, free.rate[axis, axis], 0.0, 0.0)) < 0.2


@pytest.mark.parametrize("size", [SIZE_S_M, SIZE_L_M])
def test_that_the_yaw_torque_weight_cuts_the_yaw_gains_and_keeps_the_roll_pitch_design(model, size):
    """R = diag(1, 1, 100): yaw torque priced like the rotor-thrust difference it needs (lever 15 mm
    against 0.13-0.20 m). Measured: yaw K_e 2.40 -> 0.30 (S), 2.76 -> 0.31 (L); roll/pitch within 0.5 %."""
    j = model.at(size).inertia_kg_m2
    printed = body_rate_lqr_gain(j, DT_S, motor_lag_s=LAG_S)
    weighted = BodyRateLqrController(model).gain(j)
    assert weighted.rate[2, 2] < 0.15 * printed.rate[2, 2]
    np.testing.assert_allclose(np.diag(weighted.rate)[:2], np.diag(printed.rate)[:2], rtol=0.01)
    np.testing.assert_allclose(np.diag(weighted.torque)[:2], np.diag(printed.torque)[:2], rtol=0.01)
    # a roll/pitch rate error asks for almost no yaw torque (measured 0.014 N·m per rad/s at S)
    assert np.abs(weighted.rate[2, :2]).max() < 0.02


def test_that_the_attitude_feedback_is_low_passed_and_restarts_after_reset(model):
    """A tilt step: the rate command rises as 1 − exp(−t/20 ms); without the filter it is there at once."""
    w, p = hover_window(model)
    tilted = HOVER.copy()
    tilted[6:10] = [np.cos(0.05), np.sin(0.05), 0.0, 0.0]
    lqr, raw = BodyRateLqrController(model), BodyRateLqrController(model, gains=LqrGains(attitude_filter_s=0.0))
    lqr.step(0.0, HOVER, w, p)
    cmds = [lqr.step(k * DT_S, tilted, w, p).rate_cmd_flu_rad_s[0] for k in range(1, 6)]
    final = raw.step(0.0, tilted, w, p).rate_cmd_flu_rad_s[0]
    assert final < -1.0
    np.testing.assert_allclose(cmds, final * (1.0 - np.exp(-np.arange(1, 6) * DT_S / 0.02)), rtol=0.02)
    lqr.reset()
    assert lqr.step(1.0, tilted, w, p).rate_cmd_flu_rad_s[0] == pytest.approx(final, rel=1e-9)


def test_that_the_lag_aware_gain_is_cheap_enough_to_recompute_every_step(model):
    """A ratio measured in the same run (absolute times are noise on a shared 2-core machine):
    the closed form must stay well below scipy's Riccati solve of the same problem (measured
    ~40 us against ~0.6 ms, about 15x; the bound 4x is far from both)."""
    j = model.at(0.3).inertia_kg_m2

    def median_s(method: str) -> float:
        times = []
        for _ in range(200):
            t0 = time.perf_counter()
            body_rate_lqr_gain(j, DT_S, motor_lag_s=LAG_S, method=method)
            times.append(time.perf_counter() - t0)
        return float(np.median(times))

    closed, reference = median_s("closed_form"), median_s("scipy")
    assert closed * 4 < reference, (closed, reference)


def test_that_the_lqr_gain_follows_the_current_inertia_and_is_cached(model):
    lqr = BodyRateLqrController(model)
    w, p = hover_window(model, SIZE_L_M)
    out_l = lqr.step(0.0, HOVER, w, p)
    lqr.step(0.01, HOVER, w, p)
    assert len(lqr._cache) == 1
    p_s = model.stage_vectors(np.full(p.shape[0], SIZE_S_M))
    out_s = lqr.step(0.02, HOVER, w, p_s)
    assert len(lqr._cache) == 2
    assert out_s.info["lqr_gain"][0, 0] < out_l.info["lqr_gain"][0, 0]     # less torque per rad/s at S
    assert out_s.info["lqr_torque_gain"][0, 0] > out_l.info["lqr_torque_gain"][0, 0]


def test_that_the_lqr_torque_estimate_matches_the_plant_motors(model):
    """The first-order motor model inside the LQR predicts the torque the truth plant's lagged
    rotors deliver while the vehicle is tilted and turning: its error is only the initial guess
    (the feed-forward), and that decays exactly like the 30 ms lag, exp(-dt/tau) per step."""
    lqr = BodyRateLqrController(model)
    w, p = hover_window(model)
    plant = Plant(initial_size_m=SIZE_S_M, initial_pos_enu_m=(0.0, 0.0, 1.0))
    x0 = HOVER.copy()
    x0[6:10] = [np.cos(0.1), np.sin(0.1), 0.0, 0.0]
    x0[10:13] = [0.5, -0.3, 0.2]
    plant.reset_state(x0)
    plant.thrusts_n = w.thrusts_n[0].copy()
    h = model.at(SIZE_S_M).allocation   # the torque the plant's thrusts give (the plant's own geometry agrees)
    errors, moved = [], []
    for k in range(30):
        out = lqr.step(k * DT_S, plant.x.copy(), w, p)
        truth = (h @ plant.thrusts_n)[1:]
        if k > 0:                                # step 0 starts the estimate at the feed-forward
            errors.append(out.info["torque_delivered_flu_nm"] - truth)
            moved.append(np.abs(truth).max())
        plant.set_thrust_command_n(out.thrusts_n)
        for _ in range(5):
            plant.step()
    assert max(moved) > 0.05                      # the rotors really were turning the vehicle
    errors = np.array(errors)
    assert np.abs(errors[0]).max() > 1e-4
    np.testing.assert_allclose(errors[1:], errors[:-1] * np.exp(-DT_S / LAG_S), rtol=1e-6, atol=1e-12)


@pytest.mark.parametrize("name", CONTROLLERS)
def test_that_the_baseline_fills_rate_and_thrust_commands_at_hover(model, name):
    vp = model.at(0.35)
    w, p = hover_window(model, 0.35)
    out = CONTROLLERS[name](model).step(0.0, HOVER, w, p)
    assert out.collective_thrust_n == pytest.approx(vp.mass_kg * GRAVITY_M_S2)
    np.testing.assert_allclose(out.rate_cmd_flu_rad_s, 0.0, atol=1e-12)
    np.testing.assert_allclose(out.thrusts_n, w.thrusts_n[0], atol=1e-9)
    tilted = HOVER.copy()
    tilted[6:10] = [np.cos(0.1), np.sin(0.1), 0.0, 0.0]       # rolled 0.2 rad left
    out = CONTROLLERS[name](model).step(0.0, tilted, w, p)
    assert out.rate_cmd_flu_rad_s[0] < -0.1 and out.info["torque_flu_nm"][0] < 0.0


@pytest.mark.parametrize("size", [SIZE_S_M, SIZE_L_M])
@pytest.mark.parametrize("name", CONTROLLERS)
def test_that_a_half_degree_yaw_error_moves_no_rotor_by_more_than_a_tenth_of_a_newton(model, name, size):
    """The mocap noise (0.5°) on yaw: measured PID 0.04 N (0.36 N with K_R = 2.5 on yaw), LQR 0.09 N
    (0.7 N with R = I). Yaw authority is κ = 15 mm per newton, ~1/10 of roll/pitch's."""
    w, p = hover_window(model, size)
    yawed = HOVER.copy()
    yawed[6:10] = [np.cos(np.radians(0.25)), 0.0, 0.0, np.sin(np.radians(0.25))]
    out = CONTROLLERS[name](model).step(0.0, yawed, w, p)
    assert abs(out.info["torque_flu_nm"][2]) > 1e-4                  # it does correct the yaw
    assert np.abs(out.thrusts_n - w.thrusts_n[0]).max() < 0.1


def test_that_the_pid_scales_the_printed_gains_on_roll_pitch_only():
    g = LeeAttitudeGains()
    np.testing.assert_allclose(g.k_r_diag, [2.5, 2.5, 0.25])
    np.testing.assert_allclose(g.k_omega_diag, [0.46, 0.46, 0.23])
    np.testing.assert_allclose(LeeAttitudeGains.table_ii_literal().k_r_diag, 0.25)


@pytest.mark.parametrize("gains, field, value", [
    (LeeAttitudeGains, "k_omega_yaw_nm_s_per_rad", 0.0),
    (LqrGains, "attitude_filter_s", -0.01),
    (LqrGains, "r_yaw_torque", 0.0),
    (PositionGains, "k_i_1_s3", 4.5),                  # >= K_p K_v: unstable
    (PositionGains, "k_i_1_s3", -0.1),
    (PositionGains, "integral_limit_m_s2", 0.0),
])
def test_that_invalid_gains_are_refused_naming_the_field(gains, field, value):
    with pytest.raises(ConfigError, match=field):
        gains(**{field: value})


@pytest.mark.parametrize("name", CONTROLLERS)
def test_that_a_far_setpoint_saturates_within_the_motor_limits(model, name):
    w, p = hover_window(model)
    x = np.array([-20, 5, -10, 0, 0, 0, np.cos(0.5), 0.0, np.sin(0.5), 0, 3.0, -2.0, 1.0])
    out = CONTROLLERS[name](model).step(0.0, x, w, p)
    assert out.info["saturated"] and np.all(out.thrusts_n >= 0.0) and np.all(out.thrusts_n <= 6.5)


@pytest.mark.parametrize("name", CONTROLLERS)
def test_that_a_non_finite_state_fails_safe(model, name):
    w, p = hover_window(model)
    assert CONTROLLERS[name](model).step(0.0, np.full(13, np.nan), w, p).status is ControllerStatus.FAILED


def test_that_integral_action_is_off_by_default_and_stable_in_the_fallback():
    assert PositionGains().k_i_1_s3 == 0.0                       # Table II has no K_i
    assert 0.0 < PositionGains.fallback().k_i_1_s3 < 2.0 * 2.2


@pytest.mark.parametrize("name", CONTROLLERS)
def test_that_the_position_integral_is_clamped_and_cleared_by_reset(model, name):
    gains = PositionGains(k_i_1_s3=0.8, integral_limit_m_s2=0.5)
    ctrl = CONTROLLERS[name](model, position_gains=gains)
    w, p = hover_window(model)
    low = HOVER.copy()
    low[2] = 0.9                                                 # 10 cm below the setpoint
    assert "integral_m_s2" not in CONTROLLERS[name](model).step(0.0, low, w, p).info
    thrusts = [ctrl.step(k * DT_S, low, w, p).thrusts_n.sum() for k in range(4)]
    assert thrusts[-1] > thrusts[1]                              # the integral adds thrust
    np.testing.assert_allclose(ctrl.integral_m_s2, [0.0, 0.0, -0.8 * 0.1 * 3 * DT_S], rtol=1e-9)
    for k in range(4, 1000):
        out = ctrl.step(k * DT_S, low, w, p)
    np.testing.assert_allclose(out.info["integral_m_s2"], [0.0, 0.0, -0.5])
    ctrl.reset()
    assert np.all(ctrl.integral_m_s2 == 0.0)


