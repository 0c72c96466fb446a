"""Trajectories, size profiles and differential flatness (onboard/control/trajectories)."""
from __future__ import annotations


import numpy as np
import pytest

from onboard.control.trajectories import (
    SIZE_L_M,
    SIZE_S_M,
    ConstantSize,
    FastMorph,
    Figure8,
    Goto,
    Hold,
    MinSnapTrajectory,
    PeriodicMorph,
    ReferenceBuilder,
    Sequence,
    flat_state,
    rotor_thrusts,
    takeoff,
)
from onboard.model import GRAVITY_M_S2, VehicleModel, layout
from onboard.model.allocation import spin_signs, wrench_to_thrusts

WAYPOINTS = [[0, 0, 1], [2, 0, 1.5], [2, 2, 1], [0, 3, 2], [-1, 1, 1.2]]
YAWS = [0.0, 1.0, 2.5, -1.0, 0.3]
FIELDS = ("pos_enu_m", "vel_enu_m_s", "acc_enu_m_s2", "jerk_enu_m_s3", "snap_enu_m_s4")


@pytest.fixture(scope="module")
def model():
    return VehicleModel.default()


@pytest.fixture(scope="module")
def minsnap():
    return MinSnapTrajectory(WAYPOINTS, YAWS, v_max_m_s=2.0, a_max_m_s2=4.0)


def _finite_difference_errors(traj, t):
    h = 1e-5
    f, fp, fm = traj.sample(t), traj.sample(t + h), traj.sample(t - h)
    errs = []
    for lo, hi in zip(FIELDS[:-1], FIELDS[1:]):
        fd = (getattr(fp, lo) - getattr(fm, lo)) / (2 * h)
        errs.append(np.abs(fd - getattr(f, hi)).max() / max(1.0, np.abs(getattr(f, hi)).max()))
    return errs


def test_that_minimum_snap_passes_through_the_waypoints(minsnap):
    f = minsnap.sample(minsnap.knot_times_s)
    np.testing.assert_allclose(f.pos_enu_m, WAYPOINTS, atol=1e-9)
    np.testing.assert_allclose(f.yaw_rad, np.unwrap(YAWS), atol=1e-9)


def test_that_minimum_snap_derivatives_are_continuous_at_the_knots(minsnap):
    knots = minsnap.knot_times_s[1:-1]
    left, right = minsnap.sample(knots - 1e-9), minsnap.sample(knots + 1e-9)
    for name in FIELDS:
        scale = max(1.0, np.abs(getattr(left, name)).max())
        assert np.abs(getattr(left, name) - getattr(right, name)).max() < 1e-5 * scale, name


def test_that_minimum_snap_derivatives_are_consistent(minsnap):
    t = np.linspace(0.05, minsnap.duration_s - 0.05, 97)
    assert max(_finite_difference_errors(minsnap, t)) < 1e-4


def test_that_minimum_snap_is_rest_to_rest_and_holds_its_ends(minsnap):
    f = minsnap.sample([-1.0, 0.0, minsnap.duration_s, minsnap.duration_s + 5.0])
    for name in FIELDS[1:4]:
        np.testing.assert_allclose(getattr(f, name), 0.0, atol=1e-9)
    np.testing.assert_allclose(f.pos_enu_m[-1], WAYPOINTS[-1], atol=1e-9)


@pytest.mark.parametrize("v_max, a_max", [(1.0, 4.0), (2.5, 2.0), (3.0, 10.0)])
def test_that_minimum_snap_respects_the_speed_and_acceleration_limits(v_max, a_max):
    traj = MinSnapTrajectory(WAYPOINTS, v_max_m_s=v_max, a_max_m_s2=a_max)
    t = np.linspace(0.0, traj.duration_s, 20001)
    f = traj.sample(t)
    v_peak = np.linalg.norm(f.vel_enu_m_s, axis=1).max()
    a_peak = np.linalg.norm(f.acc_enu_m_s2, axis=1).max()
    assert v_peak <= v_max * 1.005 and a_peak <= a_max * 1.005
    # time allocation is not needlessly slow: one of the limits binds
    assert v_peak >= 0.99 * v_max or a_peak >= 0.99 * a_max


def test_that_minimum_jerk_also_interpolates():
    traj = MinSnapTrajectory(WAYPOINTS, order=3, v_max_m_s=1.5)
    np.testing.assert_allclose(traj.sample(traj.knot_times_s).pos_enu_m, WAYPOINTS, atol=1e-9)


@pytest.mark.parametrize("v_max", [1.5, 2.0, 2.5])
def test_that_the_figure8_peak_speed_equals_v_max(v_max):
    f8 = Figure8(v_max_m_s=v_max, loops=2)
    f = f8.sample(np.linspace(0.0, f8.duration_s, 100001))
    assert np.linalg.norm(f.vel_enu_m_s, axis=1).max() == pytest.approx(v_max, rel=1e-6)


def test_that_the_figure8_starts_and_ends_in_hover_at_its_centre():
    f8 = Figure8(v_max_m_s=2.0, length_m=3.0, centre_xy_m=(1.0, -2.0), height_m=1.2)
    f = f8.sample([0.0, f8.duration_s, f8.duration_s + 3.0])
    np.testing.assert_allclose(f.pos_enu_m, [[1.0, -2.0, 1.2]] * 3, atol=1e-9)
    for name in FIELDS[1:]:
        np.testing.assert_allclose(getattr(f, name), 0.0, atol=1e-9)
    extent = f8.sample(np.linspace(0, f8.duration_s, 5001)).pos_enu_m
    assert np.ptp(extent[:, 0]) == pytest.approx(3.0, rel=1e-3)
    assert np.ptp(extent[:, 1]) == pytest.approx(1.5, rel=1e-3)


def test_that_the_figure8_derivatives_are_consistent_through_the_ramps():
    f8 = Figure8(v_max_m_s=2.0)
    t = np.linspace(0.01, f8.duration_s - 0.01, 301)
    assert max(_finite_difference_errors(f8, t)) < 1e-4


def test_that_a_goto_respects_v_max_and_arrives(model):
    for degree in (5, 7):
        g = Goto([0, 0, 1], [3, 4, 2], v_max_m_s=1.2, a_max_m_s2=5.0, yaw_goal_rad=1.0, degree=degree)
        f = g.sample(np.linspace(0, g.duration_s, 5001))
        assert np.linalg.norm(f.vel_enu_m_s, axis=1).max() == pytest.approx(1.2, rel=1e-3)
        np.testing.assert_allclose(f.pos_enu_m[-1], [3, 4, 2], atol=1e-12)
        assert f.yaw_rad[-1] == pytest.approx(1.0)


def test_that_a_mission_sequence_is_continuous():
    up = takeoff([0, 0, 0], 1.5)
    seq = Sequence([up, Hold([0, 0, 1.5], 1.0), Goto([0, 0, 1.5], [2, 0, 1.5], v_max_m_s=1.0)])
    joints = seq.start_times_s[1:-1]
    left, right = seq.sample(joints - 1e-9), seq.sample(joints + 1e-9)
    for name in FIELDS[:3]:
        np.testing.assert_allclose(getattr(left, name), getattr(right, name), atol=1e-6)
    np.testing.assert_allclose(seq.sample(seq.duration_s).pos_enu_m[0], [2, 0, 1.5])


def test_that_size_profiles_morph_between_s_and_l():
    t = np.linspace(0, 20, 4001)
    periodic = PeriodicMorph(period_s=4.0).sample(t)
    assert periodic[0] == pytest.approx(SIZE_L_M)
    assert periodic.min() == pytest.approx(SIZE_S_M) and periodic.max() == pytest.approx(SIZE_L_M)
    np.testing.assert_allclose(PeriodicMorph(4.0).sample(t + 4.0), periodic, atol=1e-12)
    fast = FastMorph(transition_s=0.3, hold_s=1.0).sample(t)
    assert fast.min() == pytest.approx(SIZE_S_M) and fast.max() == pytest.approx(SIZE_L_M)
    assert np.abs(np.diff(fast)).max() / (t[1] - t[0]) < 2.2 * (SIZE_L_M - SIZE_S_M) / 0.3 * 1.01


def _params(model, n, size=0.35, drag=True):
    p = model.stage_vectors(np.full(n, size))
    if not drag:
        p[:, layout.SL_DRAG] = 0.0
    return p


def test_that_the_reference_z_axis_is_parallel_to_a_minus_g(model):
    f8 = Figure8(v_max_m_s=2.5)
    flat = f8.sample(np.linspace(0, f8.duration_s, 400))
    st = flat_state(flat, _params(model, 400, drag=False))
    a_g = flat.acc_enu_m_s2 + [0.0, 0.0, GRAVITY_M_S2]
    z_b = st.rot[:, :, 2]
    np.testing.assert_allclose(z_b, a_g / np.linalg.norm(a_g, axis=1, keepdims=True), atol=1e-12)
    mass = model.at(0.35).mass_kg
    np.testing.assert_allclose(st.thrust_n, mass * np.linalg.norm(a_g, axis=1), rtol=1e-12)
    # with rotor drag the tilt also cancels the drag along x_B, y_B (Faessler 2018)
    st_d = flat_state(flat, _params(model, 400))
    d = model.at(0.35).drag_coeff_n_s_per_m
    alpha = a_g + d[0] / mass * flat.vel_enu_m_s
    np.testing.assert_allclose(st_d.rot[:, :, 2], alpha / np.linalg.norm(alpha, axis=1, keepdims=True), atol=1e-12)


def test_that_reference_yaw_and_quaternion_agree(model):
    traj = MinSnapTrajectory(WAYPOINTS, YAWS, v_max_m_s=2.0)
    flat = traj.sample(np.linspace(0, traj.duration_s, 300))
    st = flat_state(flat, _params(model, 300))
    heading = np.arctan2(st.rot[:, 1, 0], st.rot[:, 0, 0])
    np.testing.assert_allclose(np.angle(np.exp(1j * (heading - flat.yaw_rad))), 0.0, atol=1e-9)
    w, x, y, z = st.quat_wxyz.T
    np.testing.assert_allclose(st.rot[:, 0, 1], 2 * (x * y - w * z), atol=1e-12)
    np.testing.assert_allclose(st.rot[:, 2, 0], 2 * (x * z - w * y), atol=1e-12)


def test_that_reference_rates_and_angular_accelerations_are_the_attitude_derivatives(model):
    traj = MinSnapTrajectory(WAYPOINTS, YAWS, v_max_m_s=2.5, a_max_m_s2=5.0)
    t = np.linspace(0.1, traj.duration_s - 0.1, 60)
    h = 1e-5
    st = [flat_state(traj.sample(t + d), _params(model, len(t))) for d in (-h, 0.0, h)]
    rdot = (st[2].rot - st[0].rot) / (2 * h)
    omega_hat = np.einsum("mji,mjk->mik", st[1].rot, rdot)
    omega = np.stack([omega_hat[:, 2, 1], omega_hat[:, 0, 2], omega_hat[:, 1, 0]], axis=1)
    np.testing.assert_allclose(omega, st[1].rate_flu_rad_s, atol=1e-6)
    np.testing.assert_allclose((st[2].rate_flu_rad_s - st[0].rate_flu_rad_s) / (2 * h),
                               st[1].ang_acc_flu_rad_s2, atol=1e-5)


@pytest.mark.parametrize("size", [SIZE_S_M, SIZE_L_M])
def test_that_hover_reference_thrusts_equal_the_hover_allocation(model, size):
    vp = model.at(size)
    rb = ReferenceBuilder(model, Hold([0, 0, 1], 5.0), ConstantSize(size))
    window, params = rb.build(1.0)
    expected = wrench_to_thrusts(vp.allocation, vp.hover_thrust_n, np.zeros(3), 0.0, 6.5).thrusts_n
    np.testing.assert_allclose(window.thrusts_n, np.tile(expected, (21, 1)), atol=1e-9)
    assert window.thrusts_n[0].sum() == pytest.approx(vp.mass_kg * GRAVITY_M_S2)
    np.testing.assert_allclose(vp.allocation[1:] @ window.thrusts_n[0], 0.0, atol=1e-12)
    assert np.ptp(window.thrusts_n[0]) > 0.05      # the COG offset makes them unequal
    np.testing.assert_allclose(window.quat_wxyz, [[1, 0, 0, 0]] * 21, atol=1e-12)


def test_that_reference_thrusts_fly_the_reference_open_loop(model):
    """Integrate the flatness thrusts through the truth dynamics for 0.5 s from the reference state."""
    from onboard.model.dynamics import rk4_step_function

    f8 = Figure8(v_max_m_s=2.0)
    sizes = PeriodicMorph(period_s=2.0)
    dt = 0.002
    step = rk4_step_function(dt)
    spin = spin_signs(model.spin_ccw)
    for t0 in (2.0, 6.0, 9.0):
        t = t0 + np.arange(251) * dt
        flat = f8.sample(t + 0.5 * dt)             # hold the mid-interval input (ZOH)
        params = model.stage_vectors(sizes.sample(t + 0.5 * dt))
        st = flat_state(flat, params)
        thrusts = rotor_thrusts(params, st.thrust_n, st.torque_flu_nm, spin, 0.0, 6.5)
        ref = f8.sample(t)
        ref_state = flat_state(ref, model.stage_vectors(sizes.sample(t)))
        x = np.concatenate([ref.pos_enu_m[0], ref.vel_enu_m_s[0], ref_state.quat_wxyz[0], ref_state.rate_flu_rad_s[0]])
        for k in range(250):
            x = np.asarray(step(x, thrusts[k], params[k])).ravel()
        assert np.linalg.norm(x[:3] - ref.pos_enu_m[-1]) < 0.01
        assert np.linalg.norm(x[3:6] - ref.vel_enu_m_s[-1]) < 0.03
        assert abs(np.dot(x[6:10], ref_state.quat_wxyz[-1])) > np.cos(np.radians(1.0) / 2)


def test_that_the_measured_size_sets_row_0_of_the_stage_parameters(model):
    rb = ReferenceBuilder(model, Figure8(), PeriodicMorph())
    window, params = rb.build(3.0, size_now_m=SIZE_S_M)
    np.testing.assert_allclose(params[0], model.at(SIZE_S_M).stage_vector(), atol=1e-12)
    np.testing.assert_allclose(params[5], model.at(window.size_m[5]).stage_vector(), atol=1e-12)
    assert window.thrusts_n.shape == (21, 4) and window.state_ref().shape == (21, 13)
