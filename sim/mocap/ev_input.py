"""Vision odometry and TIMESYNC as the simulated autopilot reads them off MAVLink.

What PX4's EKF2 and ArduPilot's EKF3 take as external vision:
- ODOMETRY with ``frame_id`` MAV_FRAME_LOCAL_FRD (PX4 ≥ 1.13, ArduPilot) or MAV_FRAME_LOCAL_NED
  (PX4) and ``child_frame_id`` MAV_FRAME_BODY_FRD: position NED, attitude FRD → NED. PX4 routes
  MAV_FRAME_MOCAP_NED (and ATT_POS_MOCAP) to vehicle_mocap_odometry, which EKF2 does not fuse:
  those are counted as ignored here too. ``quality`` 0 is "unknown", -1 "failed" (refused).
- VISION_POSITION_ESTIMATE: position NED, roll/pitch/yaw (FRD → NED).
- TIMESYNC (protocol 2): a request has ``tc1 = 0``; the answer carries ``tc1`` = our time (ns)
  and the request's ``ts1``. Times are in the autopilot's clock: sim seconds since boot.
"""
from __future__ import annotations

import math

import numpy as np
from pymavlink.dialects.v20 import common as mavlink2

from onboard.frames import ned_to_enu_vec, quat_ned_frd_to_enu_flu, quat_multiply
from sim.mocap.ev_fusion import VisionSample

EV_FRAMES = (mavlink2.MAV_FRAME_LOCAL_FRD, mavlink2.MAV_FRAME_LOCAL_NED)


def _euler_ned_frd_quat(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """MAVLink's roll/pitch/yaw (ZYX, FRD → NED) as a quaternion [w, x, y, z] (FRD → NED)."""
    def axis(i, a):
        q = np.zeros(4)
        q[0], q[1 + i] = math.cos(a / 2), math.sin(a / 2)
        return q
    return quat_multiply(quat_multiply(axis(2, yaw), axis(1, pitch)), axis(0, roll))


def vision_from_message(msg, now_s: float) -> tuple[VisionSample | None, str]:
    """(sample, "") or (None, why it is not fused)."""
    mtype = msg.get_type()
    if mtype == "ODOMETRY":
        if msg.frame_id not in EV_FRAMES:
            return None, f"frame_id {msg.frame_id} is not fused by EKF2 (use MAV_FRAME_LOCAL_FRD)"
        if msg.quality < 0:
            return None, "quality -1 (failed)"
        pos = [msg.x, msg.y, msg.z]
        if not all(math.isfinite(v) for v in pos):
            return None, "non-finite position"
        q = None
        if all(math.isfinite(v) for v in msg.q):
            try:
                q = quat_ned_frd_to_enu_flu(np.asarray(msg.q, dtype=float))
            except ValueError:
                return None, "invalid quaternion"
        return VisionSample(now_s, msg.time_usec * 1e-6, ned_to_enu_vec(pos), q, int(msg.reset_counter)), ""
    if mtype == "VISION_POSITION_ESTIMATE":
        vals = [msg.x, msg.y, msg.z, msg.roll, msg.pitch, msg.yaw]
        if not all(math.isfinite(v) for v in vals):
            return None, "non-finite values"
        q = quat_ned_frd_to_enu_flu(_euler_ned_frd_quat(msg.roll, msg.pitch, msg.yaw))
        return VisionSample(now_s, msg.usec * 1e-6, ned_to_enu_vec([msg.x, msg.y, msg.z]), q,
                            int(getattr(msg, "reset_counter", 0) or 0)), ""
    return None, "not a vision message"


def timesync_reply(enc, msg, now_s: float):
    """The answer to a TIMESYNC request (None for an answer to someone else's request)."""
    if msg.tc1 != 0:
        return None
    return enc.timesync_encode(int(now_s * 1e9), msg.ts1)
