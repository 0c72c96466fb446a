"""Wiring of motion capture into the service: the forwarder, and the controller's state.

``[mocap] state_source``:
- ``"autopilot"`` (default): the controller flies on the autopilot's fused estimate (mocap →
  ODOMETRY → EKF2/EKF3 → ODOMETRY back), as the vehicle does with a Kakute H7 running PX4 and
  the NMPC on the Jetson. With ``gate_state`` (default), the estimate counts as stale while the
  mocap stream is lost or frozen: the autopilot is then dead-reckoning on its IMU, and the
  service's state-dropout failsafes (docs/safety.md) act at once instead of flying on a drifting
  estimate.
- ``"onboard"``: a fusion on the onboard computer (:class:`OnboardFusion`): position and attitude
  from the newest mocap frame, velocity from a second-order observer on the mocap positions,
  body rates from the autopilot's IMU (the gyro rates in its ATTITUDE_QUATERNION/ODOMETRY).
  One hop shorter (no round trip through the autopilot), but without the autopilot's
  accelerometer-aided velocity.
"""
from __future__ import annotations

import threading
import time

import numpy as np

from onboard.mocap.config import MocapSection
from onboard.mocap.forward import MocapForwarder
from onboard.mocap.source import MocapSample
from onboard.service.ports import StateEstimate


class OnboardFusion:
    """Mocap pose + autopilot gyro → the controller's state. Thread-safe (mocap thread writes)."""

    def __init__(self, rate_hz: float, bandwidth_rad_s: float = 15.0):
        self._lock = threading.Lock()
        self._wn = bandwidth_rad_s
        self._dt_nominal = 1.0 / rate_hz
        self._pos: np.ndarray | None = None
        self._vel = np.zeros(3)
        self._last: MocapSample | None = None

    def on_sample(self, s: MocapSample) -> None:
        with self._lock:
            if self._pos is None or self._last is None:
                self._pos, self._vel = s.pos_enu_m.copy(), np.zeros(3)
            else:
                dt = s.t_mocap_s - self._last.t_mocap_s
                if not 0 < dt < 0.5:
                    dt = max(s.t_rx_s - self._last.t_rx_s, 1e-3)
                pred = self._pos + self._vel * dt
                e = s.pos_enu_m - pred
                zeta = 0.9
                self._pos = pred + min(1.0, 2 * zeta * self._wn * dt) * e
                self._vel = self._vel + self._wn * self._wn * dt * e
            self._last = s

    def state(self, rate_flu_rad_s: np.ndarray | None) -> StateEstimate | None:
        with self._lock:
            s = self._last
            if s is None or self._pos is None:
                return None
            rate = np.zeros(3) if rate_flu_rad_s is None else np.asarray(rate_flu_rad_s, dtype=float)
            return StateEstimate(s.t_rx_s, self._pos.copy(), self._vel.copy(), s.quat_wxyz.copy(), rate)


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
        est = self._inner.latest_state()
        if self._fusion is not None:
            # stamped with the newest good frame's arrival: it ages by itself when mocap stops
            return self._fusion.state(est.rate_flu_rad_s if est is not None else None)
        if not self._cfg.gate_state or self._fwd.healthy():
            self._last_trusted = est
            return est
        return self._last_trusted    # mocap lost/frozen: the estimate ages → state dropout

    def wait_state(self, newer_than_s: float, timeout_s: float) -> StateEstimate | None:
        """The loop's pacing call: a state newer than ``newer_than_s`` within ``timeout_s``, else
        None — gated like :meth:`latest_state` (while the mocap is lost no new state comes)."""
        deadline = time.monotonic() + timeout_s
        if self._fusion is not None:
            while True:
                st = self.latest_state()
                if st is not None and st.t_rx_s > newer_than_s:
                    return st
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    return None
                time.sleep(min(0.002, remaining))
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
    fusion = OnboardFusion(cfg.rate_hz) if cfg.state_source == "onboard" else None
    fwd = MocapForwarder(cfg, link, on_good=fusion.on_sample if fusion is not None else None)
    fwd.start()
    return fwd, MocapStatePort(autopilot_port, fwd, cfg, fusion)
