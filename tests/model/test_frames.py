"""ENU/FLU <-> NED/FRD conversions: round trips and known rotations."""
import numpy as np
import pytest

from onboard import frames

rng = np.random.default_rng(7)


def _rand_quat():
    q = rng.normal(size=4)
    return q / np.linalg.norm(q)


def _rot(q):
    w, x, y, z = q
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ])


def test_that_vector_conversions_round_trip():
    for _ in range(50):
        v = rng.normal(size=3)
        np.testing.assert_allclose(frames.ned_to_enu_vec(frames.enu_to_ned_vec(v)), v)
        np.testing.assert_allclose(frames.frd_to_flu_vec(frames.flu_to_frd_vec(v)), v)


def test_that_a_known_position_maps_east_north_up_to_north_east_down():
    np.testing.assert_allclose(frames.enu_to_ned_vec([1.0, 2.0, 3.0]), [2.0, 1.0, -3.0])
    np.testing.assert_allclose(frames.flu_to_frd_vec([1.0, 2.0, 3.0]), [1.0, -2.0, -3.0])


def test_that_quaternion_conversions_round_trip_and_agree_with_the_rotation_matrices():
    for _ in range(50):
        q = _rand_quat()
        q_ned = frames.quat_enu_flu_to_ned_frd(q)
        back = frames.quat_ned_frd_to_enu_flu(q_ned)
        assert min(np.linalg.norm(back - q), np.linalg.norm(back + q)) < 1e-12
        expected = frames.R_NED_FROM_ENU @ _rot(q) @ frames.R_FRD_FROM_FLU.T
        np.testing.assert_allclose(_rot(q_ned), expected, atol=1e-12)


def test_that_level_attitude_facing_east_is_yaw_90_degrees_in_ned():
    q_enu = np.array([1.0, 0.0, 0.0, 0.0])  # body x along east
    q_ned = frames.quat_enu_flu_to_ned_frd(q_enu)
    # NED yaw of a body whose nose points east is +90 deg
    r = _rot(q_ned)
    assert np.degrees(np.arctan2(r[1, 0], r[0, 0])) == pytest.approx(90.0)
    assert frames.yaw_enu_to_ned_rad(0.0) == pytest.approx(np.pi / 2)
    assert frames.yaw_ned_to_enu_rad(np.pi / 2) == pytest.approx(0.0)


def test_that_a_body_rate_about_flu_z_is_a_negative_frd_yaw_rate():
    np.testing.assert_allclose(frames.flu_to_frd_vec([0.1, 0.2, 0.5]), [0.1, -0.2, -0.5])


def test_that_an_invalid_quaternion_is_rejected():
    with pytest.raises(ValueError):
        frames.quat_enu_flu_to_ned_frd([0, 0, 0, 0])
    with pytest.raises(ValueError):
        frames.quat_enu_flu_to_ned_frd([np.nan, 0, 0, 1])


def test_that_a_rotation_vector_turns_into_the_quaternion_of_that_rotation():
    from onboard.frames import quat_from_rotvec, quat_from_yaw, rotmat_from_quat

    np.testing.assert_allclose(quat_from_rotvec([0.0, 0.0, 0.7]), quat_from_yaw(0.7), atol=1e-12)
    r = rotmat_from_quat(quat_from_rotvec([np.pi / 2, 0.0, 0.0]))      # +90° about x: y → z
    np.testing.assert_allclose(r @ [0.0, 1.0, 0.0], [0.0, 0.0, 1.0], atol=1e-12)
    np.testing.assert_allclose(quat_from_rotvec([0.0, 0.0, 0.0]), [1.0, 0.0, 0.0, 0.0])
