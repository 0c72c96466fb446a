"""The simulator's integrator conserves what rigid-body physics conserves."""
import numpy as np

from onboard.frames import rotmat_from_quat  # checked against an oracle in test_frames.py
from onboard.model import VehicleModel
from onboard.model import layout
from onboard.model.dynamics import rk4_step_function


def test_that_torque_free_motion_conserves_angular_momentum_and_energy():
    """Free tumbling for 10 s at the simulator's 2 ms step: |ΔH|/|H| and |ΔE|/E below 1e-6."""
    params = VehicleModel.default().at(0.35)
    p = params.stage_vector()
    p[layout.SL_DRAG] = 0.0
    j = params.inertia_kg_m2
    step = rk4_step_function(0.002)
    x = np.zeros(13)
    x[6] = 1.0
    x[10:13] = [2.0, -1.0, 3.0]  # rad/s, well away from a principal axis

    def invariants(x):
        w = x[10:13]
        h_world = rotmat_from_quat(x[6:10]) @ (j @ w)
        return h_world, 0.5 * w @ j @ w

    h0, e0 = invariants(x)
    for _ in range(5000):
        x = np.asarray(step(x, np.zeros(4), p)).ravel()
    h1, e1 = invariants(x)
    assert np.linalg.norm(h1 - h0) / np.linalg.norm(h0) < 1e-6
    assert abs(e1 - e0) / e0 < 1e-6
    assert abs(np.linalg.norm(x[6:10]) - 1.0) < 1e-12
    # and it really tumbled (precession changes the body-frame rate)
    assert np.linalg.norm(x[10:13] - [2.0, -1.0, 3.0]) > 0.1


def test_that_free_fall_accelerates_at_g_downward():
    p = VehicleModel.default().at(0.414).stage_vector()
    p[layout.SL_DRAG] = 0.0
    step = rk4_step_function(0.002)
    x = np.zeros(13)
    x[6] = 1.0
    for _ in range(500):
        x = np.asarray(step(x, np.zeros(4), p)).ravel()
    np.testing.assert_allclose(x[2], -0.5 * 9.81 * 1.0**2, rtol=1e-9)
    np.testing.assert_allclose(x[5], -9.81, rtol=1e-9)
