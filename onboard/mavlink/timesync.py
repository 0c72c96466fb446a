"""Clock offset between the onboard computer and the autopilot from MAVLink TIMESYNC.

We send requests (``tc1 = 0``, ``ts1`` = our monotonic time in ns); the autopilot answers with
``tc1`` = its time since boot (ns) and our ``ts1``. With the round trip ``rtt = now - ts1``, one
sample of the offset is ``tc1 - (ts1 + now) / 2`` (symmetric path). Samples with a round trip
over ``max_rtt_s`` are refused (a congested link biases them); accepted ones are low-pass
filtered; a sample far from the estimate (``reset_jump_s``, e.g. the autopilot rebooted) resets
it. :meth:`Timesync.autopilot_time_s` stamps our own events in the autopilot's clock (the
ODOMETRY ``time_usec`` the estimator expects).

PX4 also sends TIMESYNC requests to the companion and converts incoming stamps with its own
offset estimate; the link answers those requests in the same autopilot-clock estimate it stamps
with, so PX4's offset converges to ~0 and the stamps pass through unchanged.
"""
from __future__ import annotations

import math
import threading


class Timesync:
    def __init__(self, max_rtt_s: float = 0.05, alpha: float = 0.1, reset_jump_s: float = 0.5):
        self.max_rtt_s = max_rtt_s
        self.alpha = alpha
        self.reset_jump_s = reset_jump_s
        self._lock = threading.Lock()
        self.offset_s = math.nan          # autopilot time - our monotonic time
        self.rtt_s = math.nan             # of the newest accepted sample
        self.samples = 0
        self.rejected = 0
        self.resets = 0

    @property
    def synced(self) -> bool:
        return math.isfinite(self.offset_s)

    @staticmethod
    def request_ts1_ns(now_s: float) -> int:
        return int(now_s * 1e9)

    def on_reply(self, tc1_ns: int, ts1_ns: int, now_s: float) -> bool:
        """An answer to one of our requests; False if it was refused."""
        sent_s = ts1_ns * 1e-9
        rtt = now_s - sent_s
        if not (0.0 <= rtt <= self.max_rtt_s) or tc1_ns <= 0:
            self.rejected += 1
            return False
        sample = tc1_ns * 1e-9 - (sent_s + now_s) / 2.0
        with self._lock:
            if not self.synced:
                self.offset_s = sample
            elif abs(sample - self.offset_s) > self.reset_jump_s:
                self.offset_s = sample
                self.resets += 1
            else:
                self.offset_s += self.alpha * (sample - self.offset_s)
            self.rtt_s = rtt
            self.samples += 1
        return True

    def autopilot_time_s(self, monotonic_s: float) -> float | None:
        off = self.offset_s
        return monotonic_s + off if math.isfinite(off) else None

    def stats(self) -> dict:
        return {"synced": self.synced, "offset_s": self.offset_s if self.synced else None,
                "rtt_ms": round(self.rtt_s * 1000.0, 3) if math.isfinite(self.rtt_s) else None,
                "samples": self.samples, "rejected": self.rejected, "resets": self.resets}
