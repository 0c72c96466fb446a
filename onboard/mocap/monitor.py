"""Quality checks on the mocap stream: dropouts, frozen frames, jumps. Counted and exposed
(service status, telemetry, ``check``).

- dropout: the system reports the body untracked (NaN), or no frame at all for ``lost_after_s``;
  each episode counts once in ``dropouts`` (``untracked_frames`` counts the frames).
- frozen: the same pose, bit for bit, in ``frozen_after_frames`` consecutive frames (a stuck
  pipeline resends its last solution; real measurements always carry noise). Frozen frames are
  not forwarded.
- jump: the pose moves faster than ``max_speed_m_s`` / ``max_rate_rad_s`` allow between two frames
  (a body swap or a mis-fit). The frame is forwarded with a new ODOMETRY ``reset_counter`` so the
  autopilot's estimator re-initialises on it rather than fusing a step.
- frames whose number does not increase are stale (a duplicate or reordered datagram) and dropped;
  a frame number more than 0.1 s of frames (at least 10) behind the last is a restarted system
  (QTM or Motive started again: its numbering starts over), counted in ``restarts`` and taken.
"""
from __future__ import annotations

import enum
import math
import time
from dataclasses import asdict, dataclass

import numpy as np

from onboard.mocap.config import MocapSection
from onboard.mocap.source import MocapSample


class MocapHealth(enum.Enum):
    WAITING = "waiting"    # no good frame yet
    OK = "ok"
    LOST = "lost"          # untracked, or silent for lost_after_s
    FROZEN = "frozen"


class Verdict(enum.Enum):
    FORWARD = "forward"
    RESET = "reset"        # forward, with a new reset counter (after a jump)
    DROP = "drop"


@dataclass
class MocapCounters:
    frames: int = 0
    good_frames: int = 0
    untracked_frames: int = 0
    dropouts: int = 0
    frozen_frames: int = 0
    freezes: int = 0
    jumps: int = 0
    stale_frames: int = 0
    restarts: int = 0
    reset_counter: int = 0


class MocapMonitor:
    """Feed every sample (:meth:`check`) and call :meth:`health` from anywhere (thread-safe reads)."""

    def __init__(self, cfg: MocapSection):
        self.cfg = cfg
        self.counters = MocapCounters()
        self._last_good: MocapSample | None = None
        self._last_frame_number: int | None = None
        self._same = 0
        self._in_dropout = False
        self._frozen = False
        self.last_good_rx_s = -math.inf
        self._last_rx_s = math.inf

    def check(self, s: MocapSample) -> Verdict:
        c = self.counters
        c.frames += 1
        silent = s.t_rx_s - self._last_rx_s > self.cfg.lost_after_s
        self._last_rx_s = s.t_rx_s
        if self._last_frame_number is not None and s.frame_number <= self._last_frame_number:
            if self._last_frame_number - s.frame_number <= max(10, int(0.1 * self.cfg.rate_hz)):
                c.stale_frames += 1
                return Verdict.DROP
            c.restarts += 1
        self._last_frame_number = s.frame_number
        if not s.tracked:
            c.untracked_frames += 1
            self._start_dropout()
            return Verdict.DROP
        prev = self._last_good
        if prev is not None and np.array_equal(prev.pos_enu_m, s.pos_enu_m) and np.array_equal(prev.quat_wxyz, s.quat_wxyz):
            self._same += 1
            if self._same + 1 >= self.cfg.frozen_after_frames:
                if not self._frozen:
                    c.freezes += 1
                    self._frozen = True
                c.frozen_frames += 1
                return Verdict.DROP
        else:
            self._same = 0
            self._frozen = False
        if prev is not None and silent:
            self._start_dropout()   # no frame at all for too long (counted once per episode)
        verdict = Verdict.FORWARD
        if prev is not None and not self._in_dropout and self._jumped(prev, s):
            c.jumps += 1
            c.reset_counter = (c.reset_counter + 1) % 256
            verdict = Verdict.RESET
        self._in_dropout = False
        self._last_good = s
        self.last_good_rx_s = s.t_rx_s
        c.good_frames += 1
        return verdict

    def _start_dropout(self) -> None:
        if not self._in_dropout:
            self._in_dropout = True
            self.counters.dropouts += 1

    def _jumped(self, a: MocapSample, b: MocapSample) -> bool:
        dt = b.t_mocap_s - a.t_mocap_s
        if not (0 < dt < 1.0):
            dt = max(b.t_rx_s - a.t_rx_s, 1.0 / self.cfg.rate_hz)
        dt = max(dt, 0.5 / self.cfg.rate_hz)
        dist = float(np.linalg.norm(b.pos_enu_m - a.pos_enu_m))
        dot = abs(float(np.dot(a.quat_wxyz, b.quat_wxyz)))
        angle = 2.0 * math.acos(min(1.0, dot))
        margin_m = 5.0 * self.cfg.pos_std_m
        return dist > self.cfg.max_speed_m_s * dt + margin_m or angle > self.cfg.max_rate_rad_s * dt + 0.05

    def health(self, now_s: float | None = None) -> MocapHealth:
        now = time.monotonic() if now_s is None else now_s
        if self._last_good is None:
            return MocapHealth.WAITING
        if self._frozen:
            return MocapHealth.FROZEN
        if self._in_dropout or now - self.last_good_rx_s > self.cfg.lost_after_s:
            return MocapHealth.LOST
        return MocapHealth.OK

    def stats(self, now_s: float | None = None) -> dict:
        now = time.monotonic() if now_s is None else now_s
        age = now - self.last_good_rx_s
        return {"health": self.health(now).value, "last_good_age_s": round(age, 4) if math.isfinite(age) else None,
                **asdict(self.counters)}
