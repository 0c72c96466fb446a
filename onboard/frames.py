"""Frame conversions at the MAVLink boundary: the ONLY place they may happen.

Inside the project: world ENU (x east, y north, z up), body FLU (x forward, y left, z up),
quaternions [w, x, y, z] (Hamilton) rotating body vectors into the world frame.
MAVLink/PX4: world NED (x north, y east, z down), body FRD (x forward, y right, z down).

Both changes of basis are proper rotations by pi, so each conversion is its own inverse;
the functions are still named for their direction so that call sites read correctly.
"""
from __future__ import annotations

import math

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


def _canonical_floats(q) -> tuple[float, float, float, float]:
    """Unit quaternion with w ≥ 0 as four floats (plain math: called at every physics step,
    where numpy's per-call cost on a 4-vector would dominate)."""
    try:
        w, x, y, z = (float(v) for v in q)
    except (TypeError, ValueError):
        raise ValueError(f"not a valid quaternion: {q!r}") from None
    n = math.sqrt(w * w + x * x + y * y + z * z)
    if not math.isfinite(n) or n < 1e-9:
        raise ValueError(f"not a valid quaternion: {q!r}")
    s = (-1.0 if w < 0 else 1.0) / n
    return w * s, x * s, y * s, z * s


def _canonical(q: np.ndarray) -> np.ndarray:
    return np.array(_canonical_floats(q))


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


# --------------------------------------------------------------------------------------------
# Motion capture (onboard/mocap, sim/mocap). A mocap system reports a rigid body in its own lab
# frame (Qualisys: millimetres, a rotation matrix stored column by column, or Euler angles).
# ``MocapAlignment`` says how that lab frame and the rigid body's local frame sit relative to
# ENU and FLU; the conversions below are the only place where mocap poses change frame.
def quat_from_rotmat(r: np.ndarray) -> np.ndarray:
    """3x3 rotation matrix → [w, x, y, z], w ≥ 0 (Shepperd's method)."""
    r = np.asarray(r, dtype=float)
    tr = r[0, 0] + r[1, 1] + r[2, 2]
    if tr > 0:
        s = 2.0 * np.sqrt(tr + 1.0)
        q = np.array([0.25 * s, (r[2, 1] - r[1, 2]) / s, (r[0, 2] - r[2, 0]) / s, (r[1, 0] - r[0, 1]) / s])
    elif r[0, 0] > r[1, 1] and r[0, 0] > r[2, 2]:
        s = 2.0 * np.sqrt(1.0 + r[0, 0] - r[1, 1] - r[2, 2])
        q = np.array([(r[2, 1] - r[1, 2]) / s, 0.25 * s, (r[0, 1] + r[1, 0]) / s, (r[0, 2] + r[2, 0]) / s])
    elif r[1, 1] > r[2, 2]:
        s = 2.0 * np.sqrt(1.0 + r[1, 1] - r[0, 0] - r[2, 2])
        q = np.array([(r[0, 2] - r[2, 0]) / s, (r[0, 1] + r[1, 0]) / s, 0.25 * s, (r[1, 2] + r[2, 1]) / s])
    else:
        s = 2.0 * np.sqrt(1.0 + r[2, 2] - r[0, 0] - r[1, 1])
        q = np.array([(r[1, 0] - r[0, 1]) / s, (r[0, 2] + r[2, 0]) / s, (r[1, 2] + r[2, 1]) / s, 0.25 * s])
    return _canonical(q)


def rotmat_from_quat(q: np.ndarray) -> np.ndarray:
    """[w, x, y, z] → 3x3 rotation matrix (rotating local vectors into the parent frame)."""
    w, x, y, z = _canonical_floats(q)
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ])


# --------------------------------------------------------------------------------------------
# Rotation helpers: pure math, ONE home for the whole tree (onboard/ and sim/ alike: the sim has
# its own physics but shares these identities, which are not controller knowledge).
# tests/model/test_rotation_helpers_home.py fails when a second copy appears anywhere.
def yaw_from_quat(q: np.ndarray) -> float:
    """Heading (rad, about z, from x) of a [w, x, y, z] quaternion (ZYX yaw)."""
    w, x, y, z = (float(v) for v in q)
    return math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))


def quat_from_yaw(yaw_rad: float) -> np.ndarray:
    """[w, x, y, z] of a pure rotation about z."""
    return np.array([np.cos(yaw_rad / 2), 0.0, 0.0, np.sin(yaw_rad / 2)])


def quat_from_rotvec(rotvec: np.ndarray) -> np.ndarray:
    """[w, x, y, z] of the rotation by ``|rotvec|`` rad about ``rotvec`` (e.g. a gyro rate times
    a time step: ``q_next = quat_multiply(q, quat_from_rotvec(rate_body * dt))``)."""
    v = np.asarray(rotvec, dtype=float)
    angle = math.sqrt(float(v @ v))
    if angle < 1e-12:
        return np.array([1.0, 0.5 * v[0], 0.5 * v[1], 0.5 * v[2]])
    return np.concatenate([[math.cos(angle / 2)], math.sin(angle / 2) / angle * v])


def rot_z(yaw_rad: float) -> np.ndarray:
    """3x3 rotation about z by ``yaw_rad``."""
    c, s = np.cos(yaw_rad), np.sin(yaw_rad)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def quat_from_qtm_euler_deg(roll_deg: float, pitch_deg: float, yaw_deg: float) -> np.ndarray:
    """QTM's "Qualisys standard" Euler angles (degrees): roll about x, then pitch about the new y,
    then yaw about the newest z (local, rotated axes; positive by the right-hand rule), i.e.
    R = Rx(roll) · Ry(pitch) · Rz(yaw)."""
    def axis(i: int, deg: float) -> np.ndarray:
        a = np.radians(deg) / 2.0
        q = np.zeros(4)
        q[0], q[1 + i] = np.cos(a), np.sin(a)
        return q
    return _canonical(quat_multiply(quat_multiply(axis(0, roll_deg), axis(1, pitch_deg)), axis(2, yaw_deg)))


def qtm_euler_deg_from_quat(q: np.ndarray) -> np.ndarray:
    """Inverse of :func:`quat_from_qtm_euler_deg`: [roll, pitch, yaw] in degrees, pitch in [-90, 90]."""
    r = rotmat_from_quat(q)
    # R = Rx Ry Rz: r02 = sin(pitch), r12 = -sin(roll) cos(pitch), r22 = cos(roll) cos(pitch),
    # r01 = -cos(pitch) sin(yaw), r00 = cos(pitch) cos(yaw).
    pitch = np.arcsin(np.clip(r[0, 2], -1.0, 1.0))
    roll = np.arctan2(-r[1, 2], r[2, 2])
    yaw = np.arctan2(-r[0, 1], r[0, 0])
    return np.degrees([roll, pitch, yaw])


def qtm_rotmat_from_floats(values) -> np.ndarray:
    """QTM's 9 rotation floats are the matrix stored column by column (r11 r21 r31 r12 …)."""
    return np.asarray(values, dtype=float).reshape(3, 3).T


def qtm_floats_from_rotmat(r: np.ndarray) -> list[float]:
    return np.asarray(r, dtype=float).T.reshape(9).tolist()


class MocapAlignment:
    """Where the mocap lab frame and the rigid body's local frame sit.

    ``lab_to_enu_wxyz``: rotation taking lab-frame vectors into ENU (identity for a Z-up lab whose
    x points east); ``lab_origin_enu_m``: the lab origin expressed in ENU; ``flu_to_body_wxyz``:
    rotation taking the vehicle's FLU vectors into the rigid body's local frame (identity when the
    body was defined with x forward, z up)."""

    def __init__(self, lab_to_enu_wxyz=(1.0, 0.0, 0.0, 0.0), lab_origin_enu_m=(0.0, 0.0, 0.0),
                 flu_to_body_wxyz=(1.0, 0.0, 0.0, 0.0)):
        self.q_enu_lab = _canonical(lab_to_enu_wxyz)
        self.r_enu_lab = rotmat_from_quat(self.q_enu_lab)
        self.origin_enu_m = np.asarray(lab_origin_enu_m, dtype=float)
        self.q_body_flu = _canonical(flu_to_body_wxyz)

    def lab_to_enu(self, pos_lab_m: np.ndarray, q_lab_body: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Lab-frame pose of the rigid body → ENU position and attitude (body FLU → ENU)."""
        pos = self.r_enu_lab @ np.asarray(pos_lab_m, dtype=float) + self.origin_enu_m
        q = quat_multiply(quat_multiply(self.q_enu_lab, _canonical(q_lab_body)), self.q_body_flu)
        return pos, _canonical(q)

    def enu_to_lab(self, pos_enu_m: np.ndarray, q_enu_flu: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The inverse (what a mocap system would report for a vehicle at this ENU pose)."""
        pos = self.r_enu_lab.T @ (np.asarray(pos_enu_m, dtype=float) - self.origin_enu_m)
        inv = np.array([1.0, -1.0, -1.0, -1.0])
        q = quat_multiply(quat_multiply(self.q_enu_lab * inv, _canonical(q_enu_flu)), self.q_body_flu * inv)
        return pos, _canonical(q)


def odometry_ned_frd_from_enu(pos_enu_m, quat_enu_flu, vel_enu_m_s=None, rate_flu_rad_s=None):
    """An ENU/FLU pose (and optional velocity/rates) as MAVLink ODOMETRY carries it for external
    vision (frame_id MAV_FRAME_LOCAL_FRD, child_frame_id MAV_FRAME_BODY_FRD): position NED, attitude
    FRD → NED, velocity in the body FRD frame, rates FRD. Unknown velocity/rates come back as NaN."""
    q = quat_enu_flu_to_ned_frd(quat_enu_flu)
    nan3 = np.full(3, np.nan)
    vel = nan3 if vel_enu_m_s is None else world_to_body_vec(q, enu_to_ned_vec(vel_enu_m_s))
    rate = nan3 if rate_flu_rad_s is None else flu_to_frd_vec(rate_flu_rad_s)
    return enu_to_ned_vec(pos_enu_m), q, vel, rate
