"""The fast forms of the per-step reference math (CasADi kernels, onboard/control/kernels.py, and
plain floats for the observer's 3-vectors) compute the same numbers as their readable numpy
reference forms, on random valid inputs and on the edge cases the numpy code handles (rotations
> 139°, yaw wrap, degenerate thrust axes, the zero-rotation guard, clipping)."""
from __future__ import annotations

import threading

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from onboard.control.base import ReferenceWindow
from onboard.control.delay import shift_reference, shift_reference_numpy
from onboard.control.nmpc.disturbance import (
    correct_reference,
    correct_reference_numpy,
    filter_step,
    filter_step_numpy,
)
from onboard.control.trajectories import ConstantSize, Figure8, FlatState, Goto, Hold, PeriodicMorph, ReferenceBuilder
from onboard.control.trajectories.flatness import flat_state, flat_state_numpy, rotor_thrusts, rotor_thrusts_numpy
from onboard.control.trajectories.smoothstep import smoothstep_all, smoothstep_all_numpy
from onboard.control.trajectories.template import FlatOutputs
from onboard.model import VehicleModel, layout
from onboard.model.allocation import spin_signs

MODEL = VehicleModel.default()
SPIN = spin_signs(MODEL.spin_ccw)
RTOL = 1e-12
FIELDS = ("rot", "quat_wxyz", "rate_flu_rad_s", "ang_acc_flu_rad_s2", "thrust_n", "torque_flu_nm")
WINDOW_FIELDS = ("pos_enu_m", "vel_enu_m_s", "acc_enu_m_s2", "jerk_enu_m_s3", "yaw_rad", "quat_wxyz",
                 "rate_flu_rad_s", "thrusts_n", "size_m")
SETTINGS = settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])


def assert_same(fast: np.ndarray, ref: np.ndarray, what: str) -> None:
    """Equal to RTOL relative to the array's scale (NaN where the reference has NaN)."""
    assert fast.shape == ref.shape, what
    scale = max(1.0, float(np.nanmax(np.abs(ref)))) if np.isfinite(ref).any() else 1.0
    np.testing.assert_allclose(fast, ref, rtol=0, atol=RTOL * scale, equal_nan=True, err_msg=what)


def random_flat(rng: np.random.Generator, m: int, acc_scale: float = 6.0, yaw_span: float = 12.0) -> FlatOutputs:
    yaw = rng.uniform(-yaw_span, yaw_span) + np.cumsum(rng.normal(0, 0.3, m))   # wraps past ±π
    return FlatOutputs(np.arange(m) * 0.05, rng.normal(0, 2, (m, 3)), rng.normal(0, 2, (m, 3)),
                       rng.normal(0, acc_scale, (m, 3)), rng.normal(0, 10, (m, 3)), rng.normal(0, 30, (m, 3)),
                       yaw, rng.normal(0, 1.5, m), rng.normal(0, 3, m))


def random_params(rng: np.random.Generator, m: int, geometry_noise_m: float = 0.0) -> np.ndarray:
    p = MODEL.stage_vectors(rng.uniform(MODEL.size_min_m, MODEL.size_max_m, m))
    p[:, layout.SL_F_EXT] = rng.normal(0, 1.5, (m, 3))
    p[:, layout.SL_TAU_EXT] = rng.normal(0, 0.05, (m, 3))
    p[:, layout.SL_DRAG] *= rng.uniform(0, 2, (m, 1))
    p[:, layout.SL_MOTOR_XY] += rng.normal(0, geometry_noise_m, (m, 8))
    p[:, layout.SL_COG] += rng.normal(0, geometry_noise_m, (m, 3))
    return p


def assert_same_flat_state(fast: FlatState, ref: FlatState) -> None:
    for name in FIELDS:
        assert_same(getattr(fast, name), getattr(ref, name), name)


@SETTINGS
@given(seed=st.integers(0, 2**32 - 1), m=st.sampled_from([1, 2, 21]), use_drag=st.booleans(),
       acc_scale=st.sampled_from([1.0, 6.0, 20.0]))
def test_that_flat_state_equals_its_numpy_form_on_random_flat_outputs(seed, m, use_drag, acc_scale):
    rng = np.random.default_rng(seed)
    flat, params = random_flat(rng, m, acc_scale), random_params(rng, m)
    with np.errstate(all="ignore"):
        assert_same_flat_state(flat_state(flat, params, use_drag), flat_state_numpy(flat, params, use_drag))


def test_that_flat_state_takes_the_slow_quaternion_path_for_rotations_beyond_139_degrees():
    rng = np.random.default_rng(7)
    flat = random_flat(rng, 21, acc_scale=1.0)
    flat.acc_enu_m_s2[:, 2] = -20.0                      # thrust axis pointing down: the vehicle upside down
    flat.yaw_rad[:] = np.linspace(-4.0, 4.0, 21)          # through 180° of heading, past ±π
    params = random_params(rng, 21)
    ref = flat_state_numpy(flat, params)
    assert np.trace(ref.rot, axis1=1, axis2=2).min() < -0.5     # the case the fast path must not take
    assert_same_flat_state(flat_state(flat, params), ref)
    signs = np.sign(np.sum(ref.quat_wxyz[1:] * ref.quat_wxyz[:-1], axis=1))
    assert np.all(signs > 0)                              # and the signs stay continuous


def test_that_flat_state_gives_nan_where_numpy_does_for_a_zero_thrust_axis():
    rng = np.random.default_rng(8)
    flat, params = random_flat(rng, 21), random_params(rng, 21)
    params[:, layout.SL_F_EXT] = 0.0
    params[:, layout.SL_DRAG] = 0.0
    flat.acc_enu_m_s2[3] = [0.0, 0.0, -9.81]             # free fall at row 3: no thrust direction
    with np.errstate(all="ignore"):
        ref = flat_state_numpy(flat, params)
        fast = flat_state(flat, params)
    assert np.isnan(ref.rot[3]).all()
    assert_same_flat_state(fast, ref)


@SETTINGS
@given(seed=st.integers(0, 2**32 - 1), m=st.sampled_from([1, 21]), limits=st.sampled_from([(0.0, 6.5), (1.0, 3.0)]))
def test_that_rotor_thrusts_equal_their_numpy_form_with_clipping_and_any_geometry(seed, m, limits):
    rng = np.random.default_rng(seed)
    params = random_params(rng, m, geometry_noise_m=0.03)
    thrust = rng.uniform(0.0, 25.0, m)
    torque = rng.normal(0, 0.5, (m, 3))
    fast = rotor_thrusts(params, thrust, torque, SPIN, *limits)
    ref = rotor_thrusts_numpy(params, thrust, torque, SPIN, *limits)
    assert_same(fast, ref, "thrusts")
    if limits == (1.0, 3.0):
        assert fast.min() >= 1.0 and fast.max() <= 3.0


def test_that_the_kernels_are_safe_to_call_from_two_threads_at_once():
    rng = np.random.default_rng(9)
    cases = [(random_flat(rng, 21), random_params(rng, 21)) for _ in range(2)]
    expected = [flat_state_numpy(f, p) for f, p in cases]
    errors = []

    def run(i):
        try:
            for _ in range(200):
                assert_same_flat_state(flat_state(*cases[i]), expected[i])
        except AssertionError as exc:       # reported below (an exception in a thread is lost)
            errors.append(exc)

    threads = [threading.Thread(target=run, args=(i,)) for i in range(2)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(30.0)
    assert not errors


def test_that_the_reference_builder_returns_fresh_arrays_every_call():
    rb = ReferenceBuilder(MODEL, Figure8(v_max_m_s=2.0), PeriodicMorph())
    w1, _ = rb.build(4.0)
    q1, t1 = w1.quat_wxyz.copy(), w1.thrusts_n.copy()
    w2, _ = rb.build(4.5)
    np.testing.assert_array_equal(w1.quat_wxyz, q1)     # a later call does not overwrite a kept window
    np.testing.assert_array_equal(w1.thrusts_n, t1)
    assert not np.allclose(w2.quat_wxyz, q1)


@pytest.mark.parametrize("t_s", [0.5, 4.0, 9.3])
def test_that_the_reference_window_equals_the_numpy_form_along_a_figure8(t_s):
    rb = ReferenceBuilder(MODEL, Figure8(v_max_m_s=2.0), PeriodicMorph())
    window, params = rb.build(t_s, size_now_m=0.33)
    flat = rb.trajectory.sample(t_s + np.arange(21) * rb.dt_s)
    ref = flat_state_numpy(flat, params)
    assert_same(window.quat_wxyz, ref.quat_wxyz, "quat")
    assert_same(window.rate_flu_rad_s, ref.rate_flu_rad_s, "rate")
    cfg = MODEL.config.rotor
    assert_same(window.thrusts_n, rotor_thrusts_numpy(params, ref.thrust_n, ref.torque_flu_nm, SPIN,
                                                      cfg.thrust_min_n, cfg.thrust_max_n), "thrusts")


# ------------------------------------------------------------ offset-free target (correct_reference)
def random_quats(rng: np.random.Generator, m: int, tilt_rad: float) -> np.ndarray:
    """Unit quaternions tilted up to ``tilt_rad`` from level, any heading, w >= 0."""
    axis = rng.normal(size=(m, 3))
    axis[:, 2] = 0.0
    axis /= np.linalg.norm(axis, axis=1, keepdims=True)
    tilt = rng.uniform(0, tilt_rad, m)
    yaw = rng.uniform(-np.pi, np.pi, m)
    q_tilt = np.column_stack([np.cos(tilt / 2), np.sin(tilt / 2)[:, None] * axis])
    q_yaw = np.column_stack([np.cos(yaw / 2), np.zeros((m, 2)), np.sin(yaw / 2)])
    w1, x1, y1, z1 = q_tilt.T
    w2, _, _, z2 = q_yaw.T
    return np.column_stack([w1 * w2 - z1 * z2, x1 * w2 + y1 * z2, y1 * w2 - x1 * z2, w1 * z2 + z1 * w2])


@SETTINGS
@given(seed=st.integers(0, 2**32 - 1), m=st.sampled_from([2, 21]), force_scale=st.sampled_from([0.0, 0.5, 3.0]),
       limits=st.sampled_from([(0.0, 6.5), (1.5, 3.5)]))
def test_that_correct_reference_equals_its_numpy_form(seed, m, force_scale, limits):
    rng = np.random.default_rng(seed)
    params = random_params(rng, m, geometry_noise_m=0.02)
    quat = random_quats(rng, m, 1.2)
    u_ref = rng.uniform(0.5, 6.0, (m - 1, 4))
    force, torque = rng.normal(0, force_scale, 3), rng.normal(0, 0.1 * force_scale, 3)
    args = (params, quat, u_ref, force, torque, MODEL.spin_ccw, *limits)
    q_fast, u_fast = correct_reference(*args)
    q_ref, u_ref_new = correct_reference_numpy(*args)
    assert_same(q_fast, q_ref, "quat")
    assert_same(u_fast, u_ref_new, "thrusts")
    if force_scale == 0.0:        # no estimate: no rotation (the zero-axis guard), thrusts as given but clipped
        assert_same(q_fast, quat, "quat unchanged")
        assert_same(u_fast, np.clip(u_ref, *limits), "thrusts unchanged")


def test_that_correct_reference_gives_nan_where_numpy_does_for_a_cancelled_thrust():
    rng = np.random.default_rng(11)
    params, quat = random_params(rng, 21), random_quats(rng, 21, 0.3)
    u_ref = np.full((20, 4), 1.0)
    z_ref = np.array([2 * (quat[4, 1] * quat[4, 3] + quat[4, 0] * quat[4, 2]),
                      2 * (quat[4, 2] * quat[4, 3] - quat[4, 0] * quat[4, 1]),
                      1 - 2 * (quat[4, 1] ** 2 + quat[4, 2] ** 2)])
    force = 4.0 * z_ref          # the estimate cancels stage 4's thrust vector (4 × 1 N along z_ref)
    with np.errstate(all="ignore"):
        fast = correct_reference(params, quat, u_ref, force, np.zeros(3), MODEL.spin_ccw, 0.0, 6.5)
        ref = correct_reference_numpy(params, quat, u_ref, force, np.zeros(3), MODEL.spin_ccw, 0.0, 6.5)
    assert np.isnan(ref[0][4]).all() and np.isfinite(ref[0][5]).all()
    for a, b, what in zip(fast, ref, ("quat", "thrusts")):
        assert_same(a, b, what)


# ------------------------------------------------------------------- delay shift (shift_reference)
def random_window(rng: np.random.Generator, m: int, yaw_step: float) -> ReferenceWindow:
    return ReferenceWindow(dt_s=0.05, pos_enu_m=rng.normal(0, 2, (m, 3)), vel_enu_m_s=rng.normal(0, 2, (m, 3)),
                           acc_enu_m_s2=rng.normal(0, 3, (m, 3)), jerk_enu_m_s3=rng.normal(0, 10, (m, 3)),
                           yaw_rad=rng.uniform(-np.pi, np.pi) + np.cumsum(rng.normal(0, yaw_step, m)),
                           quat_wxyz=random_quats(rng, m, 0.8), rate_flu_rad_s=rng.normal(0, 1, (m, 3)),
                           thrusts_n=rng.uniform(0, 6.5, (m, 4)), size_m=rng.uniform(0.284, 0.414, m))


@SETTINGS
@given(seed=st.integers(0, 2**32 - 1), m=st.sampled_from([2, 21]), delta_s=st.floats(-0.01, 0.08),
       yaw_step=st.sampled_from([0.05, 3.0]))
def test_that_shift_reference_equals_its_numpy_form(seed, m, delta_s, yaw_step):
    window = random_window(np.random.default_rng(seed), m, yaw_step)
    fast, ref = shift_reference(window, delta_s), shift_reference_numpy(window, delta_s)
    for name in WINDOW_FIELDS:
        assert_same(getattr(fast, name), getattr(ref, name), name)
    assert fast.dt_s == ref.dt_s


def test_that_shift_reference_moves_yaw_along_the_shorter_arc_across_pi():
    window = random_window(np.random.default_rng(12), 21, 0.05)
    window.yaw_rad = np.angle(np.exp(1j * np.linspace(2.5, 4.0, 21)))    # wraps from +π to −π at row ~9
    fast = shift_reference(window, 0.025)
    steps = np.angle(np.exp(1j * (fast.yaw_rad - window.yaw_rad)))[:-1]
    np.testing.assert_allclose(steps, 0.0375, atol=1e-12)                 # half a row ahead, never 2π off
    assert_same(fast.yaw_rad, shift_reference_numpy(window, 0.025).yaw_rad, "yaw")


# -------------------------------------------------------------- disturbance observer (filter_step)
@SETTINGS
@given(seed=st.integers(0, 2**32 - 1), scale=st.sampled_from([0.01, 1.0, 50.0]))
def test_that_the_observer_filter_step_equals_its_numpy_form_clipped_or_not(seed, scale):
    rng = np.random.default_rng(seed)
    row = random_params(rng, 1)[0]
    state, predicted = rng.normal(0, 1, 13), rng.normal(0, 1, 13)
    predicted[3:6] = state[3:6] + rng.normal(0, 1e-3 * scale, 3)
    predicted[10:13] = state[10:13] + rng.normal(0, 1e-2 * scale, 3)
    force, torque = rng.normal(0, 1, 3), rng.normal(0, 0.05, 3)
    args = (row, state, predicted, 0.01, 0.05, 0.05, 5.0, 0.3)
    fast = filter_step(force.tolist(), torque.tolist(), *(a.tolist() for a in args[:3]), *args[3:])
    ref = filter_step_numpy(force, torque, *args)
    for a, b, what in zip(fast, ref, ("force", "torque")):
        assert_same(np.array(a), b, what)
    assert np.linalg.norm(fast[0]) <= 5.0 + 1e-12 and np.linalg.norm(fast[1]) <= 0.3 + 1e-12


# ----------------------------------------------------------------------- trajectory sampling
FLAT_FIELDS = ("pos_enu_m", "vel_enu_m_s", "acc_enu_m_s2", "jerk_enu_m_s3", "snap_enu_m_s4", "yaw_rad",
               "yaw_rate_rad_s", "yaw_acc_rad_s2")


def assert_same_flat_outputs(fast: FlatOutputs, ref: FlatOutputs) -> None:
    for name in FLAT_FIELDS:
        assert_same(getattr(fast, name), getattr(ref, name), name)


@SETTINGS
@given(seed=st.integers(0, 2**32 - 1), m=st.sampled_from([1, 5, 21]), degree=st.sampled_from([5, 7]))
def test_that_smoothstep_equals_its_numpy_form_inside_and_outside_zero_one(seed, m, degree):
    u = np.random.default_rng(seed).uniform(-0.5, 1.5, m)
    u[: m // 3] = np.clip(u[: m // 3], 0.0, 1.0)             # the ends exactly, where derivatives are zeroed
    assert_same(smoothstep_all(u, degree), smoothstep_all_numpy(u, degree), "smoothstep")


@SETTINGS
@given(seed=st.integers(0, 2**32 - 1), m=st.sampled_from([1, 21]), degree=st.sampled_from([5, 7]),
       hold=st.booleans())
def test_that_goto_and_hold_sampling_equal_their_numpy_form_before_during_and_after(seed, m, degree, hold):
    rng = np.random.default_rng(seed)
    start = rng.normal(0, 2, 3)
    if hold:
        goto = Hold(start, rng.uniform(0.5, 5.0), yaw_rad=rng.uniform(-4, 4))
    else:
        goto = Goto(start, rng.normal(0, 2, 3), v_max_m_s=rng.uniform(0.3, 3.0),
                    yaw_start_rad=rng.uniform(-4, 4), yaw_goal_rad=rng.uniform(-4, 4), degree=degree)
    t = rng.uniform(-1.0, goto.duration_s + 1.0) + np.arange(m) * 0.05
    assert_same_flat_outputs(goto.sample(t), goto.sample_numpy(t))


@SETTINGS
@given(seed=st.integers(0, 2**32 - 1), m=st.sampled_from([1, 21]))
def test_that_figure8_sampling_equals_its_numpy_form_in_ramps_and_cruise(seed, m):
    rng = np.random.default_rng(seed)
    v, length = rng.uniform(0.5, 3.0), rng.uniform(2, 6)
    ramp_max = np.pi * np.hypot(length / 2, length / 2) / v          # the ramps within a quarter loop
    f8 = Figure8(v_max_m_s=v, length_m=length, centre_xy_m=rng.normal(0, 2, 2), height_m=rng.uniform(0.5, 3),
                 yaw_rad=rng.uniform(-3, 3), ramp_s=rng.uniform(0.2, 0.95) * ramp_max)
    t = rng.uniform(-1.0, f8.duration_s + 1.0) + np.arange(m) * 0.05
    assert_same_flat_outputs(f8.sample(t), f8.sample_numpy(t))


def test_that_making_a_reference_builder_builds_the_kernels_the_loop_will_use():
    from onboard.control import kernels

    rows = 30                                    # a horizon no other test uses (they use up to 21 rows)
    assert not any(key[-1] == rows for key in kernels.built())
    ReferenceBuilder(MODEL, Hold([0, 0, 1], 1.0), ConstantSize(), horizon=rows - 1)
    expected = {("flat_state", rows), ("rotor_thrusts", rows), ("figure8", rows), ("goto", 5, rows),
                ("goto", 7, rows), ("correct_reference", rows), ("shift_reference", rows)}
    expected |= {("smoothstep", 7, k) for k in range(1, rows + 1)}
    assert expected <= kernels.built()     # none is left to build (15-120 ms) in the first control steps
