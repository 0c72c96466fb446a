"""Sensing and timing of the realistic closed loop, like the paper's lab.

- Motion capture at ``mocap_rate_hz`` (100-120 Hz) with its latency and sub-millimetre noise;
  the samples reach the estimator ``mocap_latency_s`` after they were taken.
- Velocity is differentiated from successive mocap positions and low-passed (first order at
  ``velocity_filter_hz``): white position noise becomes coloured velocity noise, and the filter
  adds its own lag.
- Gyro: the true body rate ``gyro_latency_s`` ago, white noise, and a bias that starts at a
  random value and drifts as a random walk.
- Size: read through the servo board (its reports at ``size_report_rate_hz``, quantised, late).
- Commands reach the rotors ``compute_delay_s + link_delay_s`` after the measurement they were
  computed from (onboard computer → MAVLink over UART → autopilot → ESC): :class:`CommandDelay`.
"""
from __future__ import annotations

import collections
import math

import numpy as np

from sim.plant_types import PlantState
from sim.profile import SensingCfg, TimingCfg


def _small_rotation(rotvec: np.ndarray) -> np.ndarray:
    angle = math.sqrt(float(rotvec @ rotvec))
    if angle < 1e-12:
        return np.array([1.0, 0.0, 0.0, 0.0])
    return np.concatenate([[math.cos(angle / 2)], math.sin(angle / 2) * rotvec / angle])


def _qmul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return np.array([aw * bw - ax * bx - ay * by - az * bz, aw * bx + ax * bw + ay * bz - az * by,
                     aw * by - ax * bz + ay * bw + az * bx, aw * bz + ax * by - ay * bx + az * bw])


class SensorSuite:
    """Feed it every plant step (:meth:`observe`); read what the onboard side knows (:meth:`estimate`)."""

    def __init__(self, cfg: SensingCfg, seed: int, dt_s: float):
        self.cfg = cfg
        self.dt_s = dt_s
        self._rng = np.random.default_rng([7021, int(seed)])
        self._next_mocap_t = 0.0
        self._next_size_t = 0.0
        self._pending: collections.deque = collections.deque()     # (arrival_t, kind, t_sample, payload)
        self._rate_hist: collections.deque = collections.deque()
        self._last_pos: tuple[float, np.ndarray] | None = None
        self.pos = None
        self.vel = np.zeros(3)
        self.quat = np.array([1.0, 0.0, 0.0, 0.0])
        self.size_m: float | None = None
        self.gyro_bias = self._rng.normal(0, cfg.gyro_bias_initial_rad_s, 3)
        self._alpha_gain = 2 * math.pi * cfg.velocity_filter_hz

    def observe(self, s: PlantState) -> None:
        c, t = self.cfg, s.t_s
        if t + 1e-9 >= self._next_mocap_t:
            pos = s.pos_enu_m + self._rng.normal(0, c.mocap_pos_noise_m, 3)
            q = _qmul(s.quat_wxyz, _small_rotation(self._rng.normal(0, c.mocap_att_noise_rad, 3)))
            self._pending.append((t + c.mocap_latency_s, "mocap", t, (pos, q / np.linalg.norm(q))))
            self._next_mocap_t += 1.0 / c.mocap_rate_hz
        if t + 1e-9 >= self._next_size_t:
            size = s.size_m if c.size_resolution_m <= 0 else round(s.size_m / c.size_resolution_m) * c.size_resolution_m
            self._pending.append((t + c.size_latency_s, "size", t, size))
            self._next_size_t += 1.0 / c.size_report_rate_hz
        self._rate_hist.append((t, s.rate_flu_rad_s.copy()))
        while len(self._rate_hist) > 1 and self._rate_hist[1][0] <= t - c.gyro_latency_s + 1e-9:
            self._rate_hist.popleft()
        self.gyro_bias = self.gyro_bias + self._rng.normal(0, c.gyro_bias_walk_rad_s_sqrt_s * math.sqrt(self.dt_s), 3)
        self._now = t
        self._deliver(t)

    def _deliver(self, t: float) -> None:
        while self._pending and self._pending[0][0] <= t + 1e-9:
            _, kind, t_sample, payload = self._pending.popleft()
            if kind == "size":
                self.size_m = payload
                continue
            pos, q = payload
            if self._last_pos is not None:
                dt = t_sample - self._last_pos[0]
                raw = (pos - self._last_pos[1]) / dt
                alpha = 1.0 - math.exp(-self._alpha_gain * dt)
                self.vel = self.vel + alpha * (raw - self.vel)
            self._last_pos = (t_sample, pos)
            self.pos, self.quat = pos, q

    def prime(self, s: PlantState) -> None:
        """Start converged: the estimator has been running (hovering or moving) before t = 0."""
        self.pos, self.vel, self.quat, self.size_m = s.pos_enu_m.copy(), s.vel_enu_m_s.copy(), s.quat_wxyz.copy(), s.size_m
        self._last_pos = (s.t_s - 1.0 / self.cfg.mocap_rate_hz, s.pos_enu_m - s.vel_enu_m_s / self.cfg.mocap_rate_hz)
        self._rate_hist.append((s.t_s, s.rate_flu_rad_s.copy()))

    def estimate(self) -> np.ndarray:
        """[pos, vel, quat, rate] as the onboard side sees them now."""
        rate = self._rate_hist[0][1] + self.gyro_bias + self._rng.normal(0, self.cfg.gyro_noise_rad_s, 3)
        return np.concatenate([self.pos, self.vel, self.quat, rate])


class CommandDelay:
    """A FIFO between the controller and the rotors: a command computed at t acts at t + delay."""

    def __init__(self, timing: TimingCfg):
        self.delay_s = timing.compute_delay_s + timing.link_delay_s
        self._queue: collections.deque = collections.deque()

    def push(self, t_s: float, thrusts_n: np.ndarray) -> None:
        self._queue.append((t_s + self.delay_s, np.asarray(thrusts_n, dtype=float).copy()))

    def due(self, t_s: float) -> np.ndarray | None:
        """The newest command whose time has come (None if none is due)."""
        out = None
        while self._queue and self._queue[0][0] <= t_s + 1e-9:
            out = self._queue.popleft()[1]
        return out
