"""Mocap → autopilot: every good frame becomes a MAVLink ODOMETRY (external vision), at the
mocap rate, stamped in the autopilot's clock (TIMESYNC, :mod:`onboard.mavlink.timesync`).

Fields as PX4's EKF2 (EKF2_EV_CTRL) and ArduPilot's EKF3 (VISO_TYPE = 1, EK3_SRC1_* = 6) read them:
frame_id MAV_FRAME_LOCAL_FRD (PX4 fuses it as vehicle_visual_odometry; MAV_FRAME_MOCAP_NED would
go to vehicle_mocap_odometry, which EKF2 ignores; ArduPilot accepts only LOCAL_FRD), child_frame_id
MAV_FRAME_BODY_FRD, position NED, attitude FRD → NED, velocity and rates NaN (unknown: the
estimator uses its IMU), ``pose_covariance`` diagonal from ``pos_std_m``/``att_std_rad``,
``reset_counter`` increased after a jump (the estimator re-initialises instead of fusing a step),
``quality`` 100 (0 would be "unknown", -1 "failed"), estimator type MOCAP.

Frames the monitor drops (untracked, frozen, stale) are not sent: the autopilot sees the gap and
its own estimate degrades, as it would with a real outage. No stamp is sent before TIMESYNC has
an offset (a wrong clock would make EKF2 fuse the sample at the wrong time).
"""
from __future__ import annotations

import logging
import math
import threading
from collections.abc import Callable

from onboard.errors import LinkError
from onboard.frames import odometry_ned_frd_from_enu
from onboard.mocap.config import MocapSection
from onboard.mocap.monitor import MocapMonitor, Verdict
from onboard.mocap.source import MocapSample, MocapSource, open_source

log = logging.getLogger(__name__)

_DIAG = (0, 6, 11, 15, 18, 20)   # the diagonal of a 6x6 upper triangle stored row by row


def pose_covariance(pos_std_m: float, att_std_rad: float) -> list[float]:
    cov = [0.0] * 21
    for i, idx in enumerate(_DIAG):
        cov[idx] = (pos_std_m if i < 3 else att_std_rad) ** 2
    return cov


class _ClockMap:
    """The mocap system's frame clock → our monotonic clock: offset = the smallest (arrival − frame
    time) over the last ``window`` frames (the least-delayed frame bounds the true offset)."""

    def __init__(self, window: int = 500):
        import collections

        self._offsets = collections.deque(maxlen=window)
        self._min = float("inf")

    def local_time(self, t_mocap_s: float, t_rx_s: float) -> float:
        off = t_rx_s - t_mocap_s
        if self._offsets and abs(off - self._min) > 1.0:   # the system restarted its clock
            self._offsets.clear()
            self._min = float("inf")
        full = len(self._offsets) == self._offsets.maxlen
        dropped = self._offsets[0] if full else None
        self._offsets.append(off)
        if off < self._min or not math.isfinite(self._min):
            self._min = off
        elif dropped is not None and dropped <= self._min:
            self._min = min(self._offsets)
        return t_mocap_s + self._min


class MocapForwarder:
    """Owns the mocap source and its monitor; sends ODOMETRY on ``link`` (a MavlinkLink)."""

    def __init__(self, cfg: MocapSection, link, source: MocapSource | None = None,
                 on_good: Callable[[MocapSample, float, int], None] | None = None):
        self.cfg = cfg
        self.link = link
        self.source = source if source is not None else open_source(cfg)
        self.monitor = MocapMonitor(cfg)
        self.on_good = on_good            # (sample, capture time, reset counter): the onboard fusion
        self.fusion_stats: Callable[[], dict] | None = None   # its counters, in stats() ("fusion")
        self.latest: MocapSample | None = None
        self._cov = pose_covariance(cfg.pos_std_m, cfg.att_std_rad)
        self._lock = threading.Lock()
        self.forwarded = 0
        self.not_synced = 0
        self.send_errors = 0
        self._clock = _ClockMap()

    def start(self) -> None:
        self.source.start(self._on_sample)

    def _on_sample(self, s: MocapSample) -> None:
        with self._lock:
            verdict = self.monitor.check(s)
            reset = self.monitor.counters.reset_counter
        if verdict is Verdict.DROP:
            return
        self.latest = s
        # capture time on our clock: the frame clock mapped by its least-delayed frames, minus the
        # system's own latency (the stamp the autopilot gets, and the time the onboard fusion uses)
        t_capture = min(s.t_rx_s, self._clock.local_time(s.t_mocap_s, s.t_rx_s) - self.cfg.capture_latency_s)
        if self.on_good is not None:
            self.on_good(s, t_capture, reset)
        if not self.cfg.forward:
            return
        t_local = t_capture if self.cfg.stamp == "capture" else s.t_rx_s
        t_ap = self.link.timesync.autopilot_time_s(t_local)
        if t_ap is None:
            self.not_synced += 1
            return
        pos, q, vel, rate = odometry_ned_frd_from_enu(s.pos_enu_m, s.quat_wxyz)
        try:
            self.link.send_odometry(t_ap, pos, q, vel, rate, self._cov, reset, 100)
        except LinkError as exc:
            self.send_errors += 1
            log.debug("ODOMETRY not sent: %s", exc)
            return
        self.forwarded += 1

    def healthy(self) -> bool:
        from onboard.mocap.monitor import MocapHealth

        return self.monitor.health() is MocapHealth.OK

    def stats(self) -> dict:
        out = {**self.source.stats(), **self.monitor.stats(), "forwarded": self.forwarded,
               "not_synced": self.not_synced, "send_errors": self.send_errors,
               "timesync": self.link.timesync.stats(), "state_source": self.cfg.state_source}
        if self.fusion_stats is not None:
            out["fusion"] = self.fusion_stats()
        return {k: (None if isinstance(v, float) and not math.isfinite(v) else v) for k, v in out.items()}

    def close(self) -> None:
        self.source.close()


def vision_fusion_problems(info) -> list[str]:
    """What keeps this autopilot's estimator from fusing the forwarded mocap, from its probed
    parameters (:class:`onboard.mavlink.firmware.AutopilotInfo`); [] when nothing does (or the
    parameters did not answer)."""
    p, out = info.params, []
    if info.firmware == "px4":
        if "EKF2_AID_MASK" in p and not int(p["EKF2_AID_MASK"]) & 8:
            out.append(f"EKF2_AID_MASK {p['EKF2_AID_MASK']:g} lacks bit 3 (vision position): set 24 "
                       "(vision position + yaw) and EKF2_HGT_MODE 3")
        if "EKF2_EV_CTRL" in p and not int(p["EKF2_EV_CTRL"]) & 1:
            out.append(f"EKF2_EV_CTRL {p['EKF2_EV_CTRL']:g} lacks bit 0 (horizontal position): set 15 "
                       "and EKF2_HGT_REF 3")
    elif info.firmware == "ardupilot":
        if "VISO_TYPE" in p and int(p["VISO_TYPE"]) != 1:
            out.append(f"VISO_TYPE {p['VISO_TYPE']:g}: set 1 (MAVLink)")
        if "EK3_SRC1_POSXY" in p and int(p["EK3_SRC1_POSXY"]) != 6:
            out.append(f"EK3_SRC1_POSXY {p['EK3_SRC1_POSXY']:g}: set 6 (ExternalNav), and EK3_SRC1_POSZ/YAW 6")
    return out
