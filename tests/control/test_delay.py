"""Delay compensation (onboard/control/delay.py): the prediction against a fine integration of
the same dynamics, the learnt send latency, the reference shift, and a delayed truth plant
flown with and without it."""
from __future__ import annotations

import math

import numpy as np
import pytest

from onboard.control.base import ControlOutput
from onboard.control.delay import DelayCompensatedController, DelayCompensator, shift_reference
from onboard.control.trajectories import ConstantSize, Figure8, Hold, ReferenceBuilder
from onboard.model import GRAVITY_M_S2, VehicleModel
from onboard.model.dynamics import continuous_dynamics


@pytest.fixture(scope="module")
def model():
    return VehicleModel.default()


def tilted_state() -> np.ndarray:
    x = np.zeros(13)
    x[0:3] = [0.2, -0.1, 1.0]
    x[3:6] = [1.5, -0.4, 0.2]
    half = math.radians(10) / 2
    x[6:10] = [math.cos(half), math.sin(half), 0.0, 0.0]
    x[10:13] = [0.8, -0.5, 0.3]
    return x


def fine_truth(model, x0, t0, t1, cmds, delay_s, tau_s, u_eff0, params, h=2e-5):
    """Forward Euler at 20 µs of the continuous dynamics with the delayed, lagged thrusts."""
    f = continuous_dynamics(model.spin_ccw)
    x, u_eff, t = x0.copy(), u_eff0.copy(), t0
    while t < t1 - 1e-12:
        step = min(h, t1 - t)
        active = [u for ts, u in cmds if ts + delay_s <= t + 1e-12]
        u_cmd = active[-1] if active else cmds[0][1]
        x = x + step * np.asarray(f(x, u_eff, params)).ravel()
        x[6:10] /= np.linalg.norm(x[6:10])
        u_eff = u_eff + step / tau_s * (u_cmd - u_eff)
        t += step
    return x


def test_that_the_prediction_matches_a_fine_integration_when_commands_change_inside_the_latency(model):
    params = model.stage_vectors(np.full(2, model.size_max_m))[0]
    hover = model.config.mass.total_kg * GRAVITY_M_S2 / 4
    comp = DelayCompensator(model, actuation_delay_s=0.006)
    tau = comp.motor_time_constant_s
    # Commands every 10 ms, sent up to just before the state; the motors have settled on the first.
    cmds = [(t, hover * np.array(k)) for t, k in ((-0.05, (1.0, 1.0, 1.0, 1.0)), (-0.01, (1.3, 0.8, 1.2, 0.9)),
                                                 (0.0, (0.7, 1.1, 0.9, 1.2)), (0.004, (1.1, 1.1, 0.6, 1.0)))]
    for t, u in cmds:
        comp.record_command(t, u)
    x0 = tilted_state()
    t_state, t_target = 0.001, 0.013
    truth = _truth_with_lag(model, x0, t_state, t_target, cmds, 0.006, tau, params)
    pred = comp.predict(x0, t_state, t_target, params)
    assert comp.last_horizon_s == pytest.approx(0.012)
    np.testing.assert_allclose(pred[0:3], truth[0:3], atol=2e-6)
    np.testing.assert_allclose(pred[3:6], truth[3:6], atol=2e-4)
    np.testing.assert_allclose(pred[6:10], truth[6:10], atol=2e-5)
    np.testing.assert_allclose(pred[10:13], truth[10:13], atol=2e-3)
    # ... and it is not the state held still or propagated with the newest command only.
    assert np.linalg.norm(pred[10:13] - x0[10:13]) > 50 * 2e-3


def _truth_with_lag(model, x0, t0, t1, cmds, delay_s, tau, params):
    """The lag state at t0 from the command history (exact exponentials), then the fine run."""
    u_eff = cmds[0][1].copy()
    t = cmds[0][0] + delay_s
    for (_, u_a), (t_b, _) in zip(cmds, cmds[1:]):
        t_switch = min(t_b + delay_s, t0)
        if t_switch > t:
            u_eff = u_a + (u_eff - u_a) * math.exp(-(t_switch - t) / tau)
            t = t_switch
    active = [u for ts, u in cmds if ts + delay_s <= t0]
    if t < t0:
        u_eff = active[-1] + (u_eff - active[-1]) * math.exp(-(t0 - t) / tau)
    return fine_truth(model, x0, t0, t1, cmds, delay_s, tau, u_eff, params)


def test_that_the_state_passes_unchanged_when_no_command_was_sent_or_the_target_is_not_later(model):
    params = model.stage_vectors(np.full(2, model.size_max_m))[0]
    comp = DelayCompensator(model, actuation_delay_s=0.005)
    x0 = tilted_state()
    np.testing.assert_array_equal(comp.predict(x0, 1.0, 1.01, params), x0)
    comp.record_command(0.99, np.full(4, 2.0))
    np.testing.assert_array_equal(comp.predict(x0, 1.0, 1.0, params), x0)
    moved = comp.predict(x0, 1.0, 5.0, params)          # capped at max_horizon_s, not 4 s
    assert comp.last_horizon_s == pytest.approx(comp.max_horizon_s)
    assert np.linalg.norm(moved[0:3] - x0[0:3]) < 2.0 * comp.max_horizon_s


def test_that_the_send_latency_is_learnt_from_the_reported_send_times(model):
    comp = DelayCompensator(model, actuation_delay_s=0.004, send_latency_s=0.0, latency_filter=0.2)
    params = model.stage_vectors(np.full(2, model.size_max_m))[0]
    for k in range(60):
        t_state = 0.01 * k
        comp.predict(tilted_state(), t_state, comp.apply_time(t_state), params)
        comp.record_command(t_state + comp.send_latency_s, np.full(4, 2.0))
        comp.mark_sent(t_state + 0.0015)
    assert comp.send_latency_s == pytest.approx(0.0015, abs=1e-5)
    assert comp.latency_s == pytest.approx(0.0055, abs=1e-5)
    assert comp._cmds[-1][0] == pytest.approx(0.59 + 0.0015)


def test_that_the_shifted_reference_is_the_reference_sampled_later(model):
    traj = Figure8(length_m=3.0, width_m=1.5, v_max_m_s=1.5)
    builder = ReferenceBuilder(model, traj, ConstantSize(model.size_max_m))
    ref, _ = builder.build(2.0)
    later, _ = builder.build(2.012)
    shifted = shift_reference(ref, 0.012)
    np.testing.assert_allclose(shifted.pos_enu_m[:-1], later.pos_enu_m[:-1], atol=1e-4)
    np.testing.assert_allclose(shifted.vel_enu_m_s[:-1], later.vel_enu_m_s[:-1], atol=1e-3)
    np.testing.assert_allclose(np.linalg.norm(shifted.quat_wxyz, axis=1), 1.0)
    assert shift_reference(ref, 0.0) is ref


class _Recorder:
    name = "rec"

    def __init__(self):
        self.calls = []

    def reset(self):
        self.calls.clear()

    def step(self, t_s, state, ref, params):
        self.calls.append((t_s, state.copy(), ref))
        return ControlOutput(thrusts_n=np.full(4, 2.0))


def test_that_the_wrapped_controller_solves_from_the_predicted_state_at_the_apply_time(model):
    params = model.stage_vectors(np.full(21, model.size_max_m))
    ref, _ = ReferenceBuilder(model, Hold([0, 0, 1], 5.0), ConstantSize(model.size_max_m)).build(0.0)
    comp = DelayCompensator(model, actuation_delay_s=0.008, send_latency_s=0.002)
    inner = _Recorder()
    ctrl = DelayCompensatedController(inner, comp)
    x0 = tilted_state()
    ctrl.step(0.0, x0, ref, params)                     # no command yet: the state as measured
    np.testing.assert_array_equal(inner.calls[0][1], x0)
    ctrl.step(0.01, x0, ref, params)
    t_s, state, _ = inner.calls[1]
    assert t_s == pytest.approx(0.02)
    expected = x0[0:3] + 0.01 * x0[3:6]
    np.testing.assert_allclose(state[0:3], expected, atol=1e-3)
    off = DelayCompensatedController(_Recorder(), DelayCompensator(model), enabled=False)
    off.step(0.0, x0, ref, params)
    off.step(0.01, x0, ref, params)
    np.testing.assert_array_equal(off.inner.calls[1][1], x0)


def _fly_delayed(model, compensate: bool, delay_s: float = 0.04, duration_s: float = 4.0) -> float:
    """The truth plant (sim.plant) with every command held back ``delay_s``, LQR on a figure-8:
    RMS position error after the first second (inf on a crash)."""
    from collections import deque

    from onboard.control.factory import make_controller
    from sim.plant import Plant, PlantConfig

    builder = ReferenceBuilder(model, Figure8(length_m=3.0, width_m=1.5, v_max_m_s=1.5, ramp_s=1.0),
                               ConstantSize(model.size_max_m))
    comp = DelayCompensator(model, actuation_delay_s=delay_s)
    ctrl = DelayCompensatedController(make_controller("lqr", model), comp, enabled=compensate)
    ref0, _ = builder.build(0.0)
    plant = Plant(PlantConfig(), initial_size_m=model.size_max_m, initial_pos_enu_m=ref0.pos_enu_m[0])
    x0 = np.concatenate([ref0.pos_enu_m[0], ref0.vel_enu_m_s[0], ref0.quat_wxyz[0], np.zeros(3)])
    plant.reset_state(x0)
    plant.thrusts_n = ref0.thrusts_n[0].copy()
    ctrl.reset()
    # The hover command was sent before the start (the rotors are not left without one).
    plant.set_thrust_command_n(ref0.thrusts_n[0])
    comp.record_command(-delay_s, ref0.thrusts_n[0])
    queue = deque()
    errors = []
    substeps = int(round(0.01 / PlantConfig().dt_s))
    for k in range(int(duration_s / 0.01)):
        t = 0.01 * k
        s = plant.state()
        x = np.concatenate([s.pos_enu_m, s.vel_enu_m_s, s.quat_wxyz, s.rate_flu_rad_s])
        ref, params = builder.build(t, s.size_m)
        out = ctrl.step(t, x, ref, params)
        queue.append((t + delay_s, out.thrusts_n))
        for j in range(substeps):
            now = t + j * PlantConfig().dt_s
            while queue and queue[0][0] <= now + 1e-9:
                plant.set_thrust_command_n(queue.popleft()[1])
            plant.step()
        if t >= 1.0:
            errors.append(np.linalg.norm(s.pos_enu_m - ref.pos_enu_m[0]))
        if plant.crashed:
            return math.inf
    return float(np.sqrt(np.mean(np.square(errors))))


def test_that_compensation_reduces_the_tracking_error_when_the_plant_acts_late(model):
    plain = _fly_delayed(model, compensate=False)
    compensated = _fly_delayed(model, compensate=True)
    undelayed = _fly_delayed(model, compensate=False, delay_s=0.0)
    # 40 ms late, the plain loop goes unstable and crashes; compensated it tracks within ~1.6 mm
    # RMS (0.6 mm with no delay at all). On the NMPC at 2.5 m/s, 20 ms late: 9.1 mm plain, 3.7 mm
    # compensated, 3.8 mm undelayed (too slow to compile here; see the report of issue 12).
    assert compensated < 0.2 * plain, (compensated, plain)
    assert compensated < 3 * undelayed + 1e-3, (compensated, undelayed)


def test_that_a_step_starting_after_its_state_predicts_over_the_wait_as_well(model):
    params = model.stage_vectors(np.full(21, model.size_max_m))
    traj = Figure8(length_m=3.0, width_m=1.5, v_max_m_s=1.5, ramp_s=1.0)
    builder = ReferenceBuilder(model, traj, ConstantSize(model.size_max_m))
    comp = DelayCompensator(model, actuation_delay_s=0.003, send_latency_s=0.001)
    comp.record_command(0.0, np.full(4, 2.0))
    inner = _Recorder()
    ctrl = DelayCompensatedController(inner, comp)
    ref_now, _ = builder.build(2.012)
    ctrl.step_at(2.0, 2.012, tilted_state(), ref_now, params)      # the state is 12 ms old
    t_s, state, ref = inner.calls[0]
    assert t_s == pytest.approx(2.016)
    assert comp.last_horizon_s == pytest.approx(0.016)
    later, _ = builder.build(2.016)
    np.testing.assert_allclose(ref.pos_enu_m[0], later.pos_enu_m[0], atol=1e-5)
    comp.mark_sent(2.0135)
    assert comp.send_latency_s == pytest.approx(0.001 + comp._latency_filter * 0.0005)
