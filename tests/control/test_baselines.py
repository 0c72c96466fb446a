"""PID (Lee 2010) and body-rate LQR (Faessler 2017) in closed loop against the truth dynamics.

Plant: onboard.model.dynamics RK4, 5 substeps of 2 ms per 10 ms control period (thrusts held),
parameters from the model at the current planned size (optionally perturbed: model mismatch).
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
    body_rate_lqr_gain,
)
from onboard.control.trajectories import SIZE_L_M, SIZE_S_M, ConstantSize, Figure8, Hold, PeriodicMorph, ReferenceBuilder
from onboard.model import GRAVITY_M_S2, VehicleModel, layout
from onboard.model.dynamics import rk4_step_function

DT_S = 0.01
CONTROLLERS = {"pid": LeePidController, "lqr": BodyRateLqrController}


@pytest.fixture(scope="module")
def model():
    return VehicleModel.default()


def fly(controller, model, trajectory, sizes, duration_s, x0=None, plant=lambda p: p):
    """Closed loop; returns (times, position errors, max thrust seen)."""
    step = rk4_step_function(DT_S, 5)
    rb = ReferenceBuilder(model, trajectory, sizes)
    w, _ = rb.build(0.0)
    x = (np.concatenate([w.pos_enu_m[0], w.vel_enu_m_s[0], w.quat_wxyz[0], w.rate_flu_rad_s[0]])
         if x0 is None else np.asarray(x0, dtype=float))
    n = int(round(duration_s / DT_S))
    err = np.empty(n)
    t_max = 0.0
    for k in range(n):
        w, p = rb.build(k * DT_S)
        out = controller.step(k * DT_S, x, w, p)
        assert out.status is ControllerStatus.OK
        assert np.all(out.thrusts_n >= 0.0) and np.all(out.thrusts_n <= 6.5)
        err[k] = np.linalg.norm(x[:3] - w.pos_enu_m[0])
        t_max = max(t_max, out.thrusts_n.max())
        x = np.asarray(step(x, out.thrusts_n, plant(p[0]))).ravel()
    return np.arange(n) * DT_S, err, t_max


def inertia_mismatch(p):
    """Truth inertia 10 % above the controller's model."""
    q = p.copy()
    q[layout.SL_INERTIA] *= 1.10
    return q


@pytest.mark.parametrize("name", CONTROLLERS)
@pytest.mark.parametrize("size", [SIZE_S_M, SIZE_L_M])
def test_that_the_baseline_recovers_from_a_half_metre_offset(model, name, size):
    hover = Hold([0.0, 0.0, 1.5], 10.0)
    x0 = [0.5, 0.0, 1.5, 0, 0, 0, 1, 0, 0, 0, 0, 0, 0]
    t, err, _ = fly(CONTROLLERS[name](model), model, hover, ConstantSize(size), 6.0, x0=x0)
    # measured: PID 2 mm at 4 s (both sizes), LQR 6 mm
    assert err[t >= 4.0].max() < 0.05
    assert err[-100:].max() < 0.02     # and stays there


@pytest.mark.parametrize("name", CONTROLLERS)
def test_that_the_baseline_holds_hover_with_model_mismatch(model, name):
    t, err, _ = fly(CONTROLLERS[name](model), model, Hold([0, 0, 1], 5.0), ConstantSize(SIZE_S_M), 5.0,
                    plant=inertia_mismatch)
    assert err.max() < 0.01


# Measured over the whole 8-figure (v_max = 1.5 m/s, 4 m x 2 m, morphing L<->S every 4 s):
#   exact model:    PID mean 0.15 mm / max 0.54 mm,  LQR mean 0.04 mm / max 0.08 mm
#   inertia +10 %:  PID mean 0.46 mm / max 1.54 mm,  LQR mean 0.07 mm / max 0.16 mm (tested here)
# The bounds leave a ~3x margin. (No sensor noise, delay or motor lag: far below Table III.)
@pytest.mark.parametrize("name, mean_m, max_m", [("pid", 0.0015, 0.005), ("lqr", 0.00025, 0.0006)])
def test_that_the_baseline_tracks_the_figure8_while_morphing(model, name, mean_m, max_m):
    f8 = Figure8(v_max_m_s=1.5)
    _, err, _ = fly(CONTROLLERS[name](model), model, f8, PeriodicMorph(period_s=4.0), f8.duration_s,
                    plant=inertia_mismatch)
    assert err.mean() < mean_m and err.max() < max_m


def test_that_table_ii_gains_read_literally_do_not_hold_the_l_size(model):
    """Documents the interpretation in lee_pid.py: the printed K_R, K_ω unscaled are unstable at L."""
    pid = LeePidController(model, attitude_gains=LeeAttitudeGains.table_ii_literal())
    x0 = [0.5, 0.0, 1.5, 0, 0, 0, 1, 0, 0, 0, 0, 0, 0]
    t, err, _ = fly(pid, model, Hold([0, 0, 1.5], 20.0), ConstantSize(SIZE_L_M), 12.0, x0=x0)
    assert err[t > 6.0].max() > 0.5


@pytest.mark.parametrize("size", [SIZE_S_M, SIZE_L_M])
def test_that_the_lqr_gain_solves_the_discrete_riccati_equation(model, size):
    j = model.at(size).inertia_kg_m2
    k = body_rate_lqr_gain(j, DT_S)
    np.testing.assert_allclose(k, body_rate_lqr_gain(j, DT_S, method="scipy"), rtol=1e-8, atol=1e-10)
    b = DT_S * np.linalg.inv(j)
    p = scipy.linalg.solve_discrete_are(np.eye(3), b, 10 * np.eye(3), np.eye(3))
    np.testing.assert_allclose(k, np.linalg.solve(np.eye(3) + b.T @ p @ b, b.T @ p), rtol=1e-8, atol=1e-10)
    assert np.all(np.abs(np.linalg.eigvals(np.eye(3) - b @ k)) < 1.0)


def test_that_the_lqr_gain_follows_the_current_inertia_and_is_cached(model):
    lqr = BodyRateLqrController(model)
    rb = ReferenceBuilder(model, Hold([0, 0, 1], 5.0), ConstantSize(SIZE_L_M))
    w, p = rb.build(0.0)
    x = np.array([0, 0, 1, 0, 0, 0, 1, 0, 0, 0, 0, 0, 0], dtype=float)
    k_l = lqr.step(0.0, x, w, p).info["lqr_gain"]
    lqr.step(0.01, x, w, p)
    assert len(lqr._cache) == 1
    p_s = model.stage_vectors(np.full(p.shape[0], SIZE_S_M))
    k_s = lqr.step(0.02, x, w, p_s).info["lqr_gain"]
    assert len(lqr._cache) == 2
    assert k_s[0, 0] < k_l[0, 0]           # smaller inertia → smaller torque per rad/s


@pytest.mark.parametrize("name", CONTROLLERS)
def test_that_the_baseline_fills_rate_and_thrust_commands_at_hover(model, name):
    vp = model.at(0.35)
    rb = ReferenceBuilder(model, Hold([0, 0, 1], 5.0), ConstantSize(0.35))
    w, p = rb.build(0.0)
    x = np.array([0, 0, 1, 0, 0, 0, 1, 0, 0, 0, 0, 0, 0], dtype=float)
    out = CONTROLLERS[name](model).step(0.0, x, w, p)
    assert out.collective_thrust_n == pytest.approx(vp.mass_kg * GRAVITY_M_S2)
    np.testing.assert_allclose(out.rate_cmd_flu_rad_s, 0.0, atol=1e-12)
    np.testing.assert_allclose(out.thrusts_n, w.thrusts_n[0], atol=1e-9)
    tilted = x.copy()
    tilted[6:10] = [np.cos(0.1), np.sin(0.1), 0.0, 0.0]       # rolled 0.2 rad left
    out = CONTROLLERS[name](model).step(0.0, tilted, w, p)
    assert out.rate_cmd_flu_rad_s[0] < -0.1 and out.info["torque_flu_nm"][0] < 0.0


@pytest.mark.parametrize("name", CONTROLLERS)
def test_that_a_far_setpoint_saturates_within_the_motor_limits(model, name):
    rb = ReferenceBuilder(model, Hold([0, 0, 1], 5.0), ConstantSize(SIZE_S_M))
    w, p = rb.build(0.0)
    x = np.array([-20, 5, -10, 0, 0, 0, np.cos(0.5), 0.0, np.sin(0.5), 0, 3.0, -2.0, 1.0])
    out = CONTROLLERS[name](model).step(0.0, x, w, p)
    assert out.info["saturated"] and np.all(out.thrusts_n >= 0.0) and np.all(out.thrusts_n <= 6.5)


@pytest.mark.parametrize("name", CONTROLLERS)
def test_that_a_non_finite_state_fails_safe(model, name):
    rb = ReferenceBuilder(model, Hold([0, 0, 1], 5.0), ConstantSize(SIZE_S_M))
    w, p = rb.build(0.0)
    x = np.full(13, np.nan)
    assert CONTROLLERS[name](model).step(0.0, x, w, p).status is ControllerStatus.FAILED


@pytest.mark.parametrize("name", CONTROLLERS)
def test_that_a_baseline_step_is_much_faster_than_a_millisecond(model, name):
    ctrl = CONTROLLERS[name](model)
    rb = ReferenceBuilder(model, Figure8(), PeriodicMorph())
    x = np.array([0.1, 0, 1.4, 0, 0, 0, 1, 0, 0, 0, 0, 0, 0], dtype=float)
    times = []
    for k in range(300):
        w, p = rb.build(2.0 + 0.01 * k)
        t0 = time.perf_counter()
        ctrl.step(0.0, x, w, p)
        times.append(time.perf_counter() - t0)
    # measured ~0.11 ms (PID) and ~0.12 ms (LQR, gain recomputed every step while morphing)
    assert np.median(times) < 0.5e-3
