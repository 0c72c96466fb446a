"""The online payload estimator on a synthetic vertical axis with a PD altitude loop."""
from __future__ import annotations

import math

import numpy as np
import pytest

from onboard.missions.payload_estimator import PayloadEstimator

G = 9.81
M0 = 1.665
MOTOR_XY = np.array([[0.197, 0.197], [-0.197, 0.197], [-0.197, -0.197], [0.197, -0.197]])


def fly(est: PayloadEstimator, payload_kg: float, t_capture: float, t_end: float, *, cog_xy=(0.0, 0.0),
        thrust_scale=1.0, seed=0, reset_delay_s=0.08, baseline=True):
    """Hover; the payload is attached at t_capture (mass known to nobody: the PD sags, then
    recovers). Returns the estimates after the reset, per 10 ms."""
    rng = np.random.default_rng(seed)
    z = v = 0.0
    t_act = np.full(4, M0 * G / 4)
    dt, sub = 0.01, 10
    out, marked, reset_done, t = [], False, False, 0.0
    while t < t_end:
        m = M0 + (payload_kg if t >= t_capture else 0.0)
        # PD on z with the (payload-free) model's feed-forward
        total = M0 * (G - 2.0 * z - 2.2 * v)
        # distribute it so the torque about the true COG vanishes (the attitude loop's steady state)
        rx, ry = cog_xy if t >= t_capture else (0.0, 0.0)
        a = np.vstack([np.ones(4), MOTOR_XY[:, 1] - ry, -(MOTOR_XY[:, 0] - rx), [-1, 1, -1, 1]])
        cmd = np.linalg.solve(a, [total, 0.0, 0.0, 0.0])
        for _ in range(sub):
            t_act = t_act + (1 - math.exp(-dt / sub / 0.03)) * (cmd - t_act)
            v += (thrust_scale * t_act.sum() / m - G) * dt / sub
            z += v * dt / sub
        t += dt
        est.update(t, cmd, (1.0, 0.0, 0.0, 0.0), (0.0, 0.0, v + rng.normal(0, 0.005)), MOTOR_XY)
        if baseline and not marked and t >= t_capture - 0.05:  # hovering before the contraction
            assert est.mark_baseline((0.0, 0.0))
            marked = True
        if not reset_done and t >= t_capture + reset_delay_s:  # contact detected
            est.reset()
            reset_done = True
        if reset_done:
            out.append(est.estimate((0.0, 0.0)))
    return out


def test_that_the_mass_of_an_unknown_payload_converges_within_2_s():
    est = PayloadEstimator(M0)
    trace = fly(est, 0.2, t_capture=2.0, t_end=4.5)
    first = next(i for i, e in enumerate(trace) if e.converged)
    assert (first + 1) * 0.01 <= 2.0
    for e in trace[first:]:
        assert e.payload_mass_kg == pytest.approx(0.2, rel=0.05)
    assert trace[-1].payload_mass_kg == pytest.approx(0.2, rel=0.02)
    assert trace[-1].rel_std < trace[first].rel_std


def test_that_the_baseline_cancels_a_thrust_model_error():
    est = PayloadEstimator(M0)
    e = fly(est, 0.2, t_capture=2.0, t_end=4.5, thrust_scale=0.95)[-1]
    assert e.total_mass_kg == pytest.approx((M0 + 0.2) / 0.95, rel=0.01)  # absolute: biased
    assert e.payload_mass_kg == pytest.approx(0.2, rel=0.03)              # relative: not


def test_that_the_payload_cog_offset_is_estimated_from_the_thrust_distribution():
    est = PayloadEstimator(M0)
    # a 0.2 kg payload 4 cm forward, 2 cm left moves the total COG by m_p r_p / M
    r_p = np.array([0.04, 0.02])
    e = fly(est, 0.2, t_capture=2.0, t_end=4.5, cog_xy=tuple(0.2 * r_p / (M0 + 0.2)))[-1]
    assert np.allclose(e.payload_offset_xy_m, r_p, atol=0.004)


def test_that_a_short_or_noisy_record_is_not_declared_converged():
    est = PayloadEstimator(M0)
    trace = fly(est, 0.2, t_capture=2.0, t_end=2.4)
    assert not any(e.converged for e in trace)
    assert not PayloadEstimator(M0).estimate().converged
