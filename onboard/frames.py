"""Frame conversions at the MAVLink boundary: the ONLY place they may happen.

Inside the project: world ENU (x east, y north, z up), body FLU (x forward, y left, z up),
quaternions [w, x, y, z] (Hamilton) rotating body vectors into the world frame.
MAVLink/PX4: world NED (x north, y east, z down), body FRD (x forward, y right, z down).

Both changes of basis are proper rotations by pi, so each conversion is its own inverse;
the functions are still named for their direction so that call sites read correctly.
"""
from __future__ import annotations

import numpy as np

_SQRT1_2 = float(np.sqrt(0.5))
# Rotation taking ENU coordinates to NED coordinates (pi about the (1,1,0)/sqrt2 axis).
R_NED_FROM_ENU = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
# Rotation taking FLU coordinates to FRD coordinates (pi about x).
R_FRD_FROM_FLU = np.diag([1.0, -1.0, -1.0])
_Q_NED_FROM_ENU = np.array([0.0, _SQRT1_2, _SQRT1_2, 0.0])
_Q_FLU_FROM_FRD = np.array([0.0, 1.0, 0.0, 0.0])


def quat_multiply(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product a ⊗ b of [w, x, y, z] quaternions."""
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return np.array([
        aw * bw - ax * bx - ay * by - az * bz,
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
    ])


def _canonical(q: np.ndarray) -> np.ndarray:
    q = np.asarray(q, dtype=float)
    n = np.linalg.norm(q)
    if not np.isfinite(n) or n < 1e-9:
        raise ValueError(f"not a valid quaternion: {q!r}")
    q = q / n
    return -q if q[0] < 0 else q


def enu_to_ned_vec(v_enu: np.ndarray) -> np.ndarray:
    """Position, velocity or acceleration: ENU → NED."""
    v = np.asarray(v_enu, dtype=float)
    return np.array([v[1], v[0], -v[2]])


def ned_to_enu_vec(v_ned: np.ndarray) -> np.ndarray:
    """Position, velocity or acceleration: NED → ENU."""
    v = np.asarray(v_ned, dtype=float)
    return np.array([v[1], v[0], -v[2]])


def flu_to_frd_vec(v_flu: np.ndarray) -> np.ndarray:
    """Body vector (angular rate, force, torque): FLU → FRD."""
    v = np.asarray(v_flu, dtype=float)
    return np.array([v[0], -v[1], -v[2]])


def frd_to_flu_vec(v_frd: np.ndarray) -> np.ndarray:
    """Body vector (angular rate, force, torque): FRD → FLU."""
    v = np.asarray(v_frd, dtype=float)
    return np.array([v[0], -v[1], -v[2]])


def quat_enu_flu_to_ned_frd(q_enu_flu: np.ndarray) -> np.ndarray:
    """Attitude (body FLU → world ENU) to PX4's attitude (body FRD → world NED), w ≥ 0."""
    q = _canonical(q_enu_flu)
    return _canonical(quat_multiply(quat_multiply(_Q_NED_FROM_ENU, q), _Q_FLU_FROM_FRD))


def quat_ned_frd_to_enu_flu(q_ned_frd: np.ndarray) -> np.ndarray:
    """PX4's attitude (body FRD → world NED) to the project's (body FLU → world ENU), w ≥ 0."""
    q = _canonical(q_ned_frd)
    # Both basis changes are their own inverses up to sign.
    return _canonical(quat_multiply(quat_multiply(_Q_NED_FROM_ENU, q), _Q_FLU_FROM_FRD))


def yaw_enu_to_ned_rad(yaw_enu_rad: float) -> float:
    """Heading: ENU yaw (from east, counter-clockwise) → NED yaw (from north, clockwise)."""
    return float(np.arctan2(np.sin(np.pi / 2 - yaw_enu_rad), np.cos(np.pi / 2 - yaw_enu_rad)))


def yaw_ned_to_enu_rad(yaw_ned_rad: float) -> float:
    """Heading: NED yaw → ENU yaw."""
    return yaw_enu_to_ned_rad(yaw_ned_rad)


# --------------------------------------------------------------------------------------------
# Addition by the MAVLink/sim helper (review: lead). ODOMETRY carries its velocity in the body
# frame (child_frame_id MAV_FRAME_BODY_FRD, as PX4 sends it); these rotate a vector between a
# body frame and its world frame with the attitude quaternion of the SAME convention pair
# (q NED←FRD with FRD/NED vectors, or q ENU←FLU with FLU/ENU vectors). No change of basis.
def _rotate(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    q = np.asarray(q, dtype=float)
    q = q / np.linalg.norm(q)
    return quat_multiply(quat_multiply(q, np.concatenate([[0.0], np.asarray(v, dtype=float)])),
                         q * np.array([1.0, -1.0, -1.0, -1.0]))[1:]


def body_to_world_vec(q_world_body: np.ndarray, v_body: np.ndarray) -> np.ndarray:
    """Body vector → world vector: R(q) v (e.g. FRD velocity → NED with PX4's attitude)."""
    return _rotate(q_world_body, v_body)


def world_to_body_vec(q_world_body: np.ndarray, v_world: np.ndarray) -> np.ndarray:
    """World vector → body vector: R(q)ᵀ v."""
    return _rotate(np.asarray(q_world_body, dtype=float) * np.array([1.0, -1.0, -1.0, -1.0]), v_world)
