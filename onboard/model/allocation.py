"""Control allocation H_k(L, r_COG) (eq. 9-10) and its saturating inverse.

[T, tau_x, tau_y, tau_z] = H t with t the four rotor thrusts (N, along body +z):
- tau_x =  sum_j (l_yj - r_y) t_j
- tau_y = -sum_j (l_xj - r_x) t_j
- tau_z =  sum_j s_j kappa t_j, s_j = -1 for a rotor spinning counter-clockwise seen from above
  (its drag torque on the body points down), +1 for clockwise; kappa = k_c / k_t = 0.0150 m.

Note: eq. 10 as printed writes "r_y + l_y" and a yaw row without alternating signs; the
moment arm about the COG is l - r_COG and the yaw row must alternate for yaw to be controllable,
so we use the physically consistent form above (docs/model.md).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


def spin_signs(spin_ccw) -> np.ndarray:
    return np.array([-1.0 if ccw else 1.0 for ccw in spin_ccw])


def allocation_matrix(motor_xy_m: np.ndarray, cog_m: np.ndarray, kappa_m: float, spin_ccw) -> np.ndarray:
    xy = np.asarray(motor_xy_m, dtype=float).reshape(4, 2)
    arm_x = xy[:, 0] - cog_m[0]
    arm_y = xy[:, 1] - cog_m[1]
    return np.vstack([np.ones(4), arm_y, -arm_x, kappa_m * spin_signs(spin_ccw)])


@dataclass(frozen=True)
class AllocationResult:
    thrusts_n: np.ndarray
    saturated: bool
    yaw_scale: float      # fraction of the requested yaw torque delivered
    tilt_scale: float     # fraction of the requested roll/pitch torque delivered


def _max_step(base: np.ndarray, direction: np.ndarray, lo: float, hi: float) -> float:
    """Largest s in [0, 1] with lo <= base + s * direction <= hi (base assumed feasible)."""
    s = 1.0
    for b, d in zip(base, direction):
        if d > 1e-12:
            s = min(s, (hi - b) / d)
        elif d < -1e-12:
            s = min(s, (lo - b) / d)
    return max(0.0, s)


def wrench_to_thrusts(allocation: np.ndarray, thrust_n: float, torque_flu_nm, thrust_min_n: float,
                      thrust_max_n: float) -> AllocationResult:
    """Invert the allocation with axis priorities when the request is not feasible.

    Strategy: (1) the exact inverse when it fits in [min, max]; otherwise (2) collective thrust
    is clipped to what four motors can give with room for attitude control, (3) roll/pitch torque
    is kept whole if possible, else scaled down uniformly (direction kept), (4) yaw torque, the
    least important for position control, gets whatever margin remains. The result is always
    within the bounds.
    """
    inv = np.linalg.inv(allocation)
    tau = np.asarray(torque_flu_nm, dtype=float)
    exact = inv @ np.array([thrust_n, tau[0], tau[1], tau[2]])
    lo, hi = thrust_min_n, thrust_max_n
    if np.all(exact >= lo - 1e-9) and np.all(exact <= hi + 1e-9):
        return AllocationResult(np.clip(exact, lo, hi), False, 1.0, 1.0)
    t_coll = float(np.clip(thrust_n, 4 * lo, 4 * hi))
    base = inv @ np.array([t_coll, 0.0, 0.0, 0.0])
    if np.any(base < lo - 1e-9) or np.any(base > hi + 1e-9):
        # COG far off-centre: hover distribution itself infeasible; fall back to clipping.
        return AllocationResult(np.clip(base, lo, hi), True, 0.0, 0.0)
    tilt = inv @ np.array([0.0, tau[0], tau[1], 0.0])
    s_tilt = _max_step(base, tilt, lo, hi)
    base = base + s_tilt * tilt
    yaw = inv @ np.array([0.0, 0.0, 0.0, tau[2]])
    s_yaw = _max_step(base, yaw, lo, hi)
    t = np.clip(base + s_yaw * yaw, lo, hi)
    return AllocationResult(t, True, s_yaw, s_tilt)


def thrust_to_motor_command(thrusts_n: np.ndarray, k_t_n_per_rpm2: float, top_speed_rpm: float) -> np.ndarray:
    """Normalised motor command in [0, 1]: command = Omega / Omega_top, Omega = sqrt(t / k_t)."""
    t = np.clip(np.asarray(thrusts_n, dtype=float), 0.0, None)
    return np.clip(np.sqrt(t / k_t_n_per_rpm2) / top_speed_rpm, 0.0, 1.0)


def motor_command_to_thrust(command: np.ndarray, k_t_n_per_rpm2: float, top_speed_rpm: float) -> np.ndarray:
    """Inverse of :func:`thrust_to_motor_command`: t = k_t (command * Omega_top)^2."""
    c = np.clip(np.asarray(command, dtype=float), 0.0, 1.0)
    return k_t_n_per_rpm2 * (c * top_speed_rpm) ** 2
