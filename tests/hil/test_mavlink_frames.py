"""The body/world rotation helpers added to onboard/frames.py for ODOMETRY's body-frame velocity."""
import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from onboard.frames import (
    body_to_world_vec, enu_to_ned_vec, flu_to_frd_vec, quat_enu_flu_to_ned_frd, world_to_body_vec,
)

finite = st.floats(-10, 10, allow_nan=False)
quats = st.lists(st.floats(-1, 1, allow_nan=False), min_size=4, max_size=4).filter(
    lambda q: np.linalg.norm(q) > 0.1).map(lambda q: np.asarray(q) / np.linalg.norm(q))
vecs = st.lists(finite, min_size=3, max_size=3).map(np.asarray)


def test_that_a_yaw_of_90_degrees_turns_body_forward_into_world_left():
    q = np.array([math.cos(math.pi / 4), 0.0, 0.0, math.sin(math.pi / 4)])
    np.testing.assert_allclose(body_to_world_vec(q, [1.0, 0.0, 0.0]), [0.0, 1.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(world_to_body_vec(q, [0.0, 1.0, 0.0]), [1.0, 0.0, 0.0], atol=1e-12)


@settings(max_examples=200, deadline=None)
@given(quats, vecs)
def test_that_world_to_body_undoes_body_to_world(q, v):
    np.testing.assert_allclose(world_to_body_vec(q, body_to_world_vec(q, v)), v, atol=1e-9)


@settings(max_examples=200, deadline=None)
@given(quats, vecs)
def test_that_body_velocity_in_frd_agrees_with_the_enu_flu_rotation(q_enu_flu, v_enu):
    """ENU → body FLU → FRD equals ENU → NED → body FRD with PX4's attitude."""
    v_flu = world_to_body_vec(q_enu_flu, v_enu)
    v_frd = world_to_body_vec(quat_enu_flu_to_ned_frd(q_enu_flu), enu_to_ned_vec(v_enu))
    np.testing.assert_allclose(v_frd, flu_to_frd_vec(v_flu), atol=1e-9)
