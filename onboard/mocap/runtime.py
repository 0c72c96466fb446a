"""Wiring of motion capture into the service: the forwarder, and the controller's state.

``[mocap] state_source``:
- ``"autopilot"`` (default): the controller flies on the autopilot's fused estimate (mocap →
  ODOMETRY → EKF2/EKF3 → ODOMETRY back), as the vehicle does with a Kakute H7 running PX4 and
  the NMPC on the Jetson. With ``gate_state`` (default), the estimate counts as stale while the
  mocap stream is lost or frozen: the autopilot is then dead-reckoning on its IMU, and the
  service's state-dropout failsafes (docs/safety.md) act at once instead of flying on a drifting
  estimate.
- ``"onboard"``: a fusion on the onboard computer (:class:`OnboardFusion`, the glue around the
  pure :class:`onboard.mocap.fusion.MocapImuFilter`): a Kalman filter per axis fed with each
  mocap position at its capture time (constant-acceleration model; the autopilot's
  accelerometer from HIGHRES_IMU as its input with ``fusion_use_accel``), predicted to the
  frame's arrival; attitude from the mocap turned forward with the gyro; body rates from the
  newest gyro reading (HIGHRES_IMU, ATTITUDE_QUATERNION or the autopilot's ODOMETRY). One hop
  shorter than the autopilot's estimate (no round trip through it).
"""
from __future__ import annotations

import threading
import time

from onboard.frames import frd_to_flu_vec
from onboard.mocap.config import MocapSection
from onboard.mocap.forward import MocapForwarder
from onboard.mocap.fusion import FrameClock, FusionTuning, MocapImuFilter
from onboard.mocap.source import MocapSample
from onboard.service.ports import StateEstimate

_IMU_ACC_GYRO = 0b111111    # HIGHRES_IMU fields_updated: x/y/z acc and x/y/z gyro


class OnboardFusion:
    """Thin glue: mocap frames (the mocap thread), IMU/attitude/odometry messages (the MAVLink
    reader thread) → :class:`MocapImuFilter`; the loop reads :meth:`state` / :meth:`wait_state`.
    The state is stamped with the newest fused frame's arrival (predicted to that instant), so it
    ages by itself when the mocap stops."""

    def __init__(self, tuning: FusionTuning | None = None, rate_hz: float = 100.0):
        self._lock = threading.Lock()
        self._new = threading.Condition(self._lock)
        self.filter = MocapImuFilter(tuning)
        self.frames = FrameClock(rate_hz)
        self._t_rx: float | None = None
        self._reset_counter: int | None = None
        self.imu_messages = 0

    # mocap thread
    def on_mocap(self, s: MocapSample, t_capture_s: float, reset_counter: int = 0) -> None:
        with self._new:
            if self._reset_counter is not None and reset_counter != self._reset_counter:
                self.filter.reset()        # a jump: restart the track instead of fusing a step
            self._reset_counter = reset_counter
            interval = self.frames.interval_s(s.frame_number)
            if self.filter.add_mocap(min(t_capture_s, s.t_rx_s), s.pos_enu_m, s.quat_wxyz, interval):
                self._t_rx = s.t_rx_s
                self._new.notify_all()

    # MAVLink reader thread (link.add_listener / add_state_listener)
    def on_highres_imu(self, msg, t_rx_s: float) -> None:
        if msg.fields_updated and (msg.fields_updated & _IMU_ACC_GYRO) != _IMU_ACC_GYRO:
            return
        f = frd_to_flu_vec([msg.xacc, msg.yacc, msg.zacc])
        w = frd_to_flu_vec([msg.xgyro, msg.ygyro, msg.zgyro])
        with self._lock:
            self.imu_messages += 1
            self.filter.add_imu(t_rx_s, f, w)

    def on_attitude_quaternion(self, msg, t_rx_s: float) -> None:
        w = frd_to_flu_vec([msg.rollspeed, msg.pitchspeed, msg.yawspeed])
        with self._lock:
            self.filter.add_gyro(t_rx_s, w)

    def on_state(self, est: StateEstimate) -> None:
        with self._lock:
            self.filter.add_gyro(est.t_rx_s, est.rate_flu_rad_s)

    # control loop
    def state(self) -> StateEstimate | None:
        with self._lock:
            t = self._t_rx
            out = self.filter.output(t) if t is not None else None
        if out is None:
            return None
        return StateEstimate(t, out.pos_enu_m, out.vel_enu_m_s, out.quat_wxyz, out.rate_flu_rad_s, source="onboard")

    def wait_state(self, newer_than_s: float, timeout_s: float) -> StateEstimate | None:
        deadline = time.monotonic() + timeout_s
        with self._new:
            while self._t_rx is None or self._t_rx <= newer_than_s:
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    return None
                self._new.wait(remaining)
        return self.state()

    def stats(self) -> dict:
        with self._lock:
            return {**self.filter.stats(), "imu_messages": self.imu_messages}


class MocapStatePort:
    """The autopilot port with the controller's state chosen by ``state_source``; every other
    call goes to the wrapped port."""

    def __init__(self, inner, forwarder: MocapForwarder, cfg: MocapSection, fusion: OnboardFusion | None):
        self._inner = inner
        self._fwd = forwarder
        self._cfg = cfg
        self._fusion = fusion
        self._last_trusted: StateEstimate | None = None

    def __getattr__(self, name):
        return getattr(self._inner, name)

    def latest_state(self) -> StateEstimate | None:
        if self._fusion is not None:
            # stamped with the newest good frame's arrival: it ages by itself when mocap stops
            return self._fusion.state()
        est = self._inner.latest_state()
        if not self._cfg.gate_state or self._fwd.healthy():
            self._last_trusted = est
            return est
        return self._last_trusted    # mocap lost/frozen: the estimate ages → state dropout

    def wait_state(self, newer_than_s: float, timeout_s: float) -> StateEstimate | None:
        """The loop's pacing call: a state newer than ``newer_than_s`` within ``timeout_s``, else
        None — gated like :meth:`latest_state` (while the mocap is lost no new state comes)."""
        if self._fusion is not None:
            return self._fusion.wait_state(newer_than_s, timeout_s)
        deadline = time.monotonic() + timeout_s
        est = self._inner.wait_state(newer_than_s, timeout_s)
        if est is None or not self._cfg.gate_state or self._fwd.healthy():
            if est is not None:
                self._last_trusted = est
            return est
        time.sleep(max(0.0, deadline - time.monotonic()))   # nothing trusted arrives: wait it out
        return None

    def stats(self) -> dict:
        s = self._inner.stats()
        s["mocap"] = self._fwd.stats()
        return s


def open_mocap(cfg: MocapSection, link, autopilot_port):
    """Start the mocap source and forwarder; return (forwarder, the port the loop should use)."""
    fusion = None
    if cfg.state_source == "onboard":
        fusion = OnboardFusion(cfg.fusion_tuning(), cfg.rate_hz)
        link.add_listener("HIGHRES_IMU", fusion.on_highres_imu)
        link.add_listener("ATTITUDE_QUATERNION", fusion.on_attitude_quaternion)
        link.add_state_listener(fusion.on_state)
    fwd = MocapForwarder(cfg, link, on_good=fusion.on_mocap if fusion is not None else None)
    if fusion is not None:
        fwd.fusion_stats = fusion.stats
    fwd.start()
    return fwd, MocapStatePort(autopilot_port, fwd, cfg, fusion)
