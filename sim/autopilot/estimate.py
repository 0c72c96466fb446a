"""The state estimate the autopilot reports: truth delayed by a latency, plus mocap-like noise."""
from __future__ import annotations

import collections
import math
from dataclasses import dataclass

import numpy as np

from onboard.frames import quat_multiply, world_to_body_vec
from sim.plant_types import GRAVITY_M_S2
from sim.autopilot.config import EstimateCfg
from sim.plant_types import PlantState


@dataclass(frozen=True)
class Estimate:
    t_s: float                      # sim time the estimate refers to (measurement time)
    pos_enu_m: np.ndarray
    vel_enu_m_s: np.ndarray
    quat_wxyz: np.ndarray           # body FLU → world ENU
    rate_flu_rad_s: np.ndarray
    acc_enu_m_s2: np.ndarray

    @property
    def specific_force_flu_m_s2(self) -> np.ndarray:
        """What an accelerometer would read (computed only when HIGHRES_IMU is sent)."""
        return world_to_body_vec(self.quat_wxyz, self.acc_enu_m_s2 + np.array([0.0, 0.0, GRAVITY_M_S2]))


def _small_rotation(rotvec: np.ndarray) -> np.ndarray:
    angle = math.sqrt(float(rotvec @ rotvec))
    if angle < 1e-12:
        return np.array([1.0, 0.0, 0.0, 0.0])
    return np.concatenate([[np.cos(angle / 2)], np.sin(angle / 2) * rotvec / angle])


class EstimateSource:
    """Feed it every physics step; read the delayed, noisy estimate. Seeded, deterministic."""

    def __init__(self, config: EstimateCfg, seed: int):
        self.config = config
        self._rng = np.random.default_rng(seed)
        self._history: collections.deque[PlantState] = collections.deque()
        self.latest: Estimate | None = None

    def push(self, truth: PlantState) -> Estimate:
        c = self.config
        self._history.append(truth)
        while len(self._history) > 1 and self._history[1].t_s <= truth.t_s - c.latency_s + 1e-9:
            self._history.popleft()
        s = self._history[0]
        n = self._rng.standard_normal(15)
        q = quat_multiply(s.quat_wxyz, _small_rotation(c.att_noise_rad * n[3:6]))
        q = q / math.sqrt(float(q @ q))
        self.latest = Estimate(
            t_s=s.t_s,
            pos_enu_m=s.pos_enu_m + c.pos_noise_m * n[0:3],
            vel_enu_m_s=s.vel_enu_m_s + c.vel_noise_m_s * n[6:9],
            quat_wxyz=q,
            rate_flu_rad_s=s.rate_flu_rad_s + c.rate_noise_rad_s * n[9:12],
            acc_enu_m_s2=s.acc_enu_m_s2 + c.acc_noise_m_s2 * n[12:15],
        )
        return self.latest
