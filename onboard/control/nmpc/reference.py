"""A hover reference window (position hold at one size), for tests, benches and take-over."""
from __future__ import annotations

import numpy as np

from onboard.control.base import ReferenceWindow
from onboard.frames import quat_from_yaw
from onboard.model import GRAVITY_M_S2, VehicleModel


def hover_window(vehicle: VehicleModel, pos_enu_m, size_m: float, horizon_steps: int = 20,
                 dt_s: float = 0.05, yaw_rad: float = 0.0) -> ReferenceWindow:
    """Hold ``pos_enu_m`` at ``yaw_rad``; thrusts from the allocation at ``size_m`` (COG-aware)."""
    n1 = horizon_steps + 1
    params = vehicle.at(size_m)
    thrusts = np.linalg.solve(params.allocation, [params.mass_kg * GRAVITY_M_S2, 0.0, 0.0, 0.0])
    quat = quat_from_yaw(yaw_rad)
    zeros = np.zeros((n1, 3))
    return ReferenceWindow(
        dt_s=dt_s, pos_enu_m=np.tile(np.asarray(pos_enu_m, dtype=float), (n1, 1)), vel_enu_m_s=zeros.copy(),
        acc_enu_m_s2=zeros.copy(), jerk_enu_m_s3=zeros.copy(), yaw_rad=np.full(n1, yaw_rad),
        quat_wxyz=np.tile(quat, (n1, 1)), rate_flu_rad_s=zeros.copy(), thrusts_n=np.tile(thrusts, (n1, 1)),
        size_m=np.full(n1, size_m),
    )
