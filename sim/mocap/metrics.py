"""What the simulator measures about the estimate it does not own: the vision samples'
end-to-end latency (capture in the mocap system → fused by the autopilot) and the autopilot's
estimate error against the truth while airborne. Reported in the sim's status file."""
from __future__ import annotations

import collections
import math

import numpy as np


class EstimateMetrics:
    def __init__(self):
        self.latency_s: collections.deque[float] = collections.deque(maxlen=5000)
        self.unmatched = 0
        self._n = 0
        self._pos_sq = 0.0
        self._pos_max = 0.0
        self._att_sq = 0.0
        self._att_max = 0.0
        self._vel_sq = 0.0

    def vision_arrived(self, sample, captures) -> None:
        """Match the sample to the capture it came from (nearest reported position)."""
        if not captures:
            self.unmatched += 1
            return
        recent = list(captures)[-40:]     # 0.4 s at 100 Hz
        d = np.linalg.norm(np.array([p for _, p in recent]) - sample.pos_enu_m, axis=1)
        i = int(np.argmin(d))
        best_t, best_d = recent[i][0], float(d[i])
        if best_d > 1e-4:
            self.unmatched += 1
            return
        self.latency_s.append(sample.t_rx_s - best_t)

    def step(self, now_s: float, est, truth, valid: bool) -> None:
        if truth.on_ground or not valid:
            return
        self._n += 1
        e = float(np.linalg.norm(est.pos_enu_m - truth.pos_enu_m))
        self._pos_sq += e * e
        self._pos_max = max(self._pos_max, e)
        dot = min(1.0, abs(float(np.dot(est.quat_wxyz, truth.quat_wxyz))))
        a = math.degrees(2.0 * math.acos(dot))
        self._att_sq += a * a
        self._att_max = max(self._att_max, a)
        v = float(np.linalg.norm(est.vel_enu_m_s - truth.vel_enu_m_s))
        self._vel_sq += v * v

    def summary(self) -> dict:
        lat = np.asarray(self.latency_s) * 1000.0
        n = max(self._n, 1)

        def r(x):
            return round(float(x), 4)
        return {
            "vision_latency_ms": {"median": r(np.median(lat)), "p99": r(np.percentile(lat, 99)), "max": r(lat.max()),
                                  "samples": int(lat.size)} if lat.size else None,
            "vision_unmatched": self.unmatched,
            "airborne_steps": self._n,
            "pos_err_m": {"rms": r(math.sqrt(self._pos_sq / n)), "max": r(self._pos_max)},
            "vel_err_m_s": {"rms": r(math.sqrt(self._vel_sq / n))},
            "att_err_deg": {"rms": r(math.sqrt(self._att_sq / n)), "max": r(self._att_max)},
        }
